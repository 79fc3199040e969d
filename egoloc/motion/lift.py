"""3D lifting: one robust hand point per frame from the depth inside the hand mask.

The paper lifts the mean of the mask pixels. A depth sensor leaves holes exactly where that mean
is most sensitive: along the hand's silhouette (stereo fails at depth edges), which on a curved
hand are the deeper pixels, so averaging only the valid pixels pulls the point towards the camera
(measured on the synthetic clips: 5 mm at 320x240, 13 mm at 160x120). So:
- depth outliers (background seen through a dilated detector mask, flying pixels) are rejected
  around the median depth with a MAD band, and leave the average entirely;
- holes (invalid depth inside the mask) take the depth of the nearest inlier pixel of the mask
  and keep their own (u, v), so every hand pixel counts once, as in the paper;
- the inlier and filled pixels are back-projected and averaged (the mean 3D point, not the
  back-projection of the mean pixel). Error then: 0.5 mm at 320x240, 2.4 mm at 160x120.
Depth outside a plausible range (LiftConfig.min_depth_m..max_depth_m, 0.1-10 m) counts as a hole.
A mask with too few valid pixels gives an unknown position (NaN), never a guess.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..clip import Intrinsics


@dataclass(frozen=True)
class LiftConfig:
    erode_px: int = 0            # rim pixels dropped before lifting (0: keep, holes are filled instead)
    mad_k: float = 5.0           # inliers: |z - median| <= max(mad_k * 1.4826 * MAD, min_band_m)
    min_band_m: float = 0.06     # a hand spans up to ~10 cm in depth: never reject inside +-6 cm
    fill_holes: bool = True      # invalid pixels take the nearest inlier's depth
    min_points: int = 8          # fewer valid pixels than this: the position is unknown
    min_valid_frac: float = 0.05  # ... or fewer than this share of the mask's pixels
    min_depth_m: float = 0.1     # depth outside [min_depth_m, max_depth_m] is invalid (a hole), not a
    max_depth_m: float = 10.0    # measurement: e.g. 65535 in a uint16 PNG is a sensor's "no data", not 65.5 m


@dataclass(frozen=True)
class Lifted:
    point: np.ndarray    # (3,) metres in camera coordinates, NaN if unknown
    n_inliers: int
    reason: str          # "ok" | "no_mask" | "no_depth"


def _erode(mask: np.ndarray, r: int) -> np.ndarray:
    import cv2

    if r <= 0:
        return mask
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    return cv2.erode(mask.astype(np.uint8), k).astype(bool)


def _nearest_fill(sub_z: np.ndarray, inlier: np.ndarray) -> np.ndarray:
    """Depth of the nearest inlier pixel, for every pixel of the (cropped) window."""
    import cv2

    _, lab = cv2.distanceTransformWithLabels((~inlier).astype(np.uint8), cv2.DIST_L2, 3,
                                             labelType=cv2.DIST_LABEL_PIXEL)
    vy, vx = np.nonzero(inlier)
    owner = np.zeros(int(lab.max()) + 1, dtype=np.int64)
    owner[lab[vy, vx]] = np.arange(vy.size)
    nearest = owner[lab]
    return sub_z[vy[nearest], vx[nearest]]


def lift_hand(depth: np.ndarray, mask: np.ndarray | None, K: Intrinsics,
              cfg: LiftConfig = LiftConfig()) -> Lifted:
    """Robust 3D hand point (camera coordinates, metres) from depth (HxW metres, NaN invalid)."""
    nan = np.full(3, np.nan)
    if mask is None or not mask.any():
        return Lifted(nan, 0, "no_mask")
    core = _erode(mask, cfg.erode_px)
    if not core.any():
        core = mask
    vs, us = np.nonzero(core)
    y0, y1, x0, x1 = vs.min(), vs.max() + 1, us.min(), us.max() + 1
    sub = depth[y0:y1, x0:x1]
    m = core[y0:y1, x0:x1]
    valid = m & np.isfinite(sub) & (sub >= cfg.min_depth_m) & (sub <= cfg.max_depth_m)
    need = max(cfg.min_points, int(cfg.min_valid_frac * vs.size))
    if valid.sum() < need:
        return Lifted(nan, int(valid.sum()), "no_depth")
    z = sub[valid]
    med = float(np.median(z))
    mad = float(np.median(np.abs(z - med)))
    band = max(cfg.mad_k * 1.4826 * mad, cfg.min_band_m)
    inlier = valid & (np.abs(np.where(valid, sub, med) - med) <= band)
    if inlier.sum() < need:
        return Lifted(nan, int(inlier.sum()), "no_depth")
    if cfg.fill_holes:
        use = m & (inlier | ~valid)          # outliers leave; holes are filled
        zf = _nearest_fill(sub, inlier) if (m & ~valid).any() else sub   # (no holes: nothing to fill)
    else:
        use, zf = inlier, sub
    yy, xx = np.nonzero(use)
    zz = zf[yy, xx].astype(np.float64)
    x = (xx + x0 - K.cx) / K.fx * zz
    y = (yy + y0 - K.cy) / K.fy * zz
    return Lifted(np.array([x.mean(), y.mean(), zz.mean()]), int(inlier.sum()), "ok")
