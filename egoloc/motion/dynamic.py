"""What moves in the background besides the hand: the forearm, its cast shadow, a carried object.

Why: the hand mask covers the hand only. On a desk with faint texture the strongest corners and
edges in the picture are often those of the arm's and hand's cast shadow, which sweeps across
the desk with the hand; the registration then follows the shadow instead of the desk (measured
on the synthetic clips: rendered without cast shadows, every strong-ego-motion clip stays under
1 cm; with them, 2 cm, see BENCHMARKS.md).

How (`register.py` calls it between two solves of each frame's joint refinement): warp the
reference frame's smoothed grey image into the current frame with the current depth and the
first solve's camera motion, and compare. A static point keeps its brightness and is misplaced
only by the estimate's error, well under a pixel; so a brightness change that a shift of
`max_flow_px` along the local gradient cannot explain ("normal flow") marks something that moved
on its own. The marks are cleaned (opened) and dilated; the frame is solved again without them,
and they are also taken out of the next frame before it is registered (a shadow that moved in
this frame likely still moves). A mask covering more than `max_share` of the picture means the
first solve is off, not the scene, and is not used. Pure function over arrays at tracking scale;
no ground truth, no scene knowledge.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True)
class DynamicConfig:
    enabled: bool = True
    max_flow_px: float = 1.5     # normal flow a static point may show under the estimated motion
    min_change: float = 10.0     # grey levels: below this no change is "motion" (noise, shading)
    min_grad: float = 2.0        # grey levels per pixel: gradient floor of the normal-flow ratio
    dilate_px: int = 8           # growth of the marked regions (tracking pixels)
    open_px: int = 1             # opening radius that removes isolated marks (noise)
    resolve_iterations: int = 1  # Gauss-Newton iterations of the second solve (it starts converged;
                                 # 1 and 2 equally accurate on 15 strong clips)
    min_share: float = 0.002     # fewer marked pixels: nothing to re-solve for
    max_share: float = 0.35      # more: the estimate itself is off, not the scene (mask not used)

    def to_dict(self) -> dict:
        return asdict(self)


def camera_points(cur_z: np.ndarray, fx: float, fy: float, cx: float, cy: float
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(X, Y, Z) float32 camera coordinates of every pixel (Z 0 where the depth is invalid): the
    part of `moving_mask` that needs the current frame only, made beside the detector."""
    h, w = cur_z.shape
    z = np.where(np.isfinite(cur_z) & (cur_z > 0), cur_z, 0.0).astype(np.float32)
    us = np.arange(w, dtype=np.float32)[None, :]
    vs = np.arange(h, dtype=np.float32)[:, None]
    return (us - cx) / fx * z, (vs - cy) / fy * z, z


def gradient_floor(cur_grey: np.ndarray, cfg: DynamicConfig = DynamicConfig()) -> np.ndarray:
    """|gradient| of the current picture, floored at cfg.min_grad: what `moving_mask` needs of
    that picture alone."""
    import cv2

    gx = cv2.Sobel(cur_grey, cv2.CV_32F, 1, 0, ksize=3, scale=1 / 8)
    gy = cv2.Sobel(cur_grey, cv2.CV_32F, 0, 1, ksize=3, scale=1 / 8)
    np.multiply(gx, gx, out=gx)
    np.multiply(gy, gy, out=gy)
    np.add(gx, gy, out=gx)
    np.sqrt(gx, out=gx)
    return np.maximum(gx, cfg.min_grad, out=gx)


def moving_mask(ref_grey: np.ndarray, cur_grey: np.ndarray, cur_z: np.ndarray, ref_from_cur: np.ndarray,
                fx: float, fy: float, cx: float, cy: float, cfg: DynamicConfig = DynamicConfig(),
                points: tuple | None = None, grad: np.ndarray | None = None) -> np.ndarray:
    """(h,w) bool at tracking scale: pixels of the current frame whose brightness the estimated
    camera motion does not explain. ref_grey / cur_grey: float32, smoothed alike; cur_z: metres, 0
    or NaN where invalid; ref_from_cur: the camera motion; fx..cy: intrinsics at this scale;
    points, grad: `camera_points` of cur_z and `gradient_floor` of cur_grey, when already made.
    (The whole-picture steps write into their own temporaries: a tenth of the registration's time
    went to allocating them.)"""
    import cv2

    X, Y, z = points if points is not None else camera_points(cur_z, fx, fy, cx, cy)
    R, t = ref_from_cur[:3, :3].astype(np.float32), ref_from_cur[:3, 3].astype(np.float32)
    tmp = np.empty_like(X)

    def row(i: int) -> np.ndarray:   # R[i] . (X, Y, z) + t[i], summed in that order
        out = np.multiply(X, R[i, 0])
        out += np.multiply(Y, R[i, 1], out=tmp)
        out += np.multiply(z, R[i, 2], out=tmp)
        out += t[i]
        return out

    Xr, Yr, Zr = row(0), row(1), row(2)
    ok = z > 0
    ok &= Zr > 0.05
    bad = ~ok
    Zr[bad] = 1.0
    mu, mv = Xr, Yr
    for m, f, c in ((mu, fx, cx), (mv, fy, cy)):
        m *= f
        m /= Zr
        m += c
        m[bad] = -10.0
    warped = cv2.remap(ref_grey, mu, mv, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=-1.0)
    ok &= warped >= 0
    diff = np.subtract(warped, cur_grey, out=warped)
    np.abs(diff, out=diff)
    g = (grad if grad is not None else gradient_floor(cur_grey, cfg)) * np.float32(cfg.max_flow_px)
    ok &= diff > cfg.min_change
    ok &= diff > g
    m = ok.view(np.uint8)
    if cfg.open_px > 0:
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * cfg.open_px + 1,) * 2)
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, k)
    if cfg.dilate_px > 0:
        m = cv2.dilate(m, np.ones((2 * cfg.dilate_px + 1,) * 2, np.uint8))
    return m.astype(bool)
