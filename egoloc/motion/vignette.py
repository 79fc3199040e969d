"""The camera's brightness falloff (vignetting, lens shading), estimated from the registered
frames themselves and divided out of the pictures the registration tracks.

Why: the falloff is a pattern fixed to the image, so a scene point that moves across the picture
darkens or brightens with the move. Lucas-Kanade and the direct photometric term match raw
brightness and read part of that change as the point not having moved: the estimated turns come
out short, a bias that the chained pose accumulates. Measured on rendered clips with the
renderer's vignette (25 % darker in the corners): yaw 2.5-4 % short, up to 1.4 cm of hand error
over 16-19 s; dividing the true vignette out gave 0.3-0.8 cm (BENCHMARKS.md). Dividing each
picture by its own local mean removes the falloff too, but also mixes the moving hand's cast
shadow into the desk around it, and was measured worse.

How: once two frames are registered, a static background pixel x of the current frame and the
point it maps to in the reference frame, x', saw the same surface, so
log I_cur(x) - log I_ref(x') = f(x) - f(x') + c, with f the log falloff and c the frames' overall
exposure difference. f is a low-order polynomial in the centred, size-normalised image
coordinates (even terms, and a linear tilt); c is removed by centring each frame pair. Pixels are
taken where the picture is smooth (a misregistration of a pixel changes them little), off the hand,
depth edges and what moved; residuals are trimmed. After `frames` registered pairs the estimate is
fixed; from `apply_after` pairs on, the estimate so far already corrects every frame, and the
stored reference frames are corrected again whenever it changes, so two frames are always
compared under the same correction. With the camera at rest the pairs carry no
information and the estimate stays at "no falloff" (a ridge towards zero).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True)
class VignetteConfig:
    enabled: bool = True
    frames: int = 30            # registered pairs accumulated before the estimate is fixed ...
    apply_after: int = 5        # ... and used (updated each frame) from this many pairs on
    sample_step: int = 3        # every this many tracking pixels, along both axes
    max_grad: float = 2.0       # grey levels per pixel: smoother pixels only
    min_grey: float = 12.0      # darker or brighter pixels (noise-dominated, clipped) are left out
    max_grey: float = 245.0
    trim: float = 0.04          # log-brightness residuals beyond this (4 %: a shadow, a highlight) are dropped
    ridge: float = 1e-3         # pulls the coefficients towards no falloff where the motion does not inform them
    max_falloff: float = 0.6    # a fit darker than this share of the centre anywhere is rejected (implausible)

    def to_dict(self) -> dict:
        return asdict(self)


def basis(u: np.ndarray, v: np.ndarray, w: int, h: int) -> np.ndarray:
    """(n, 7) falloff terms at pixels (u, v) of a w x h picture (pixel centres at integers)."""
    x = (u - (w - 1) / 2) / w
    y = (v - (h - 1) / 2) / h
    x2, y2 = x * x, y * y
    return np.stack([x, y, x2, y2, x2 * x2, x2 * y2, y2 * y2], axis=-1)


def falloff_gain(theta: np.ndarray, w: int, h: int) -> np.ndarray:
    """(h, w) float32 factor that undoes the falloff exp(basis . theta). The terms are separable
    (one row and one column polynomial and one product), so this costs a few whole-picture
    operations instead of a (h, w, 7) basis."""
    t = np.asarray(theta, dtype=np.float64)
    x = (np.arange(w, dtype=np.float64) - (w - 1) / 2) / w
    y = (np.arange(h, dtype=np.float64) - (h - 1) / 2) / h
    x2, y2 = x * x, y * y
    fx = t[0] * x + t[2] * x2 + t[4] * x2 * x2
    fy = t[1] * y + t[3] * y2 + t[6] * y2 * y2
    f = fy[:, None] + fx[None, :] + (t[5] * y2)[:, None] * x2[None, :]
    return np.exp(-f).astype(np.float32)


def _bilinear(img: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    u0, v0 = np.floor(u).astype(int), np.floor(v).astype(int)
    a, b = u - u0, v - v0
    return ((1 - a) * (1 - b) * img[v0, u0] + a * (1 - b) * img[v0, u0 + 1]
            + (1 - a) * b * img[v0 + 1, u0] + a * b * img[v0 + 1, u0 + 1])


def pair_equations(ref_grey: np.ndarray, cur_grey: np.ndarray, cur_z: np.ndarray, usable: np.ndarray,
                   ref_usable: np.ndarray, ref_from_cur: np.ndarray, fx: float, fy: float, cx: float, cy: float,
                   cfg: VignetteConfig = VignetteConfig()) -> tuple[np.ndarray, np.ndarray] | None:
    """(rows (n,7), log-brightness differences (n,)) of one registered pair, centred (the exposure
    difference removed), or None with too few pixels. Greys: float32 raw (uncorrected), smoothed
    alike, at tracking scale; cur_z: metres (0 invalid); usable: current pixels to use (background,
    valid depth, not moving); ref_usable: the same in the reference frame."""
    import cv2

    h, w = cur_grey.shape
    s = max(1, cfg.sample_step)
    vs, us = np.mgrid[s // 2:h:s, s // 2:w:s]
    vs, us = vs.ravel(), us.ravel()
    gx = cv2.Sobel(cur_grey, cv2.CV_32F, 1, 0, ksize=3, scale=1 / 8)
    gy = cv2.Sobel(cur_grey, cv2.CV_32F, 0, 1, ksize=3, scale=1 / 8)
    I1 = cur_grey[vs, us]
    z = cur_z[vs, us]
    ok = (usable[vs, us] & (z > 0) & (I1 >= cfg.min_grey) & (I1 <= cfg.max_grey)
          & (gx[vs, us] ** 2 + gy[vs, us] ** 2 <= cfg.max_grad ** 2))
    us, vs, z, I1 = us[ok], vs[ok], z[ok].astype(np.float64), I1[ok].astype(np.float64)
    if len(z) < 50:
        return None
    P = np.stack([(us - cx) / fx * z, (vs - cy) / fy * z, z], 1)
    Q = P @ ref_from_cur[:3, :3].T + ref_from_cur[:3, 3]
    good = Q[:, 2] > 0.05
    zq = np.where(good, Q[:, 2], 1.0)
    u2, v2 = fx * Q[:, 0] / zq + cx, fy * Q[:, 1] / zq + cy
    good &= (u2 >= 0) & (v2 >= 0) & (u2 < w - 1) & (v2 < h - 1)
    ui, vi = np.rint(np.where(good, u2, 0)).astype(int), np.rint(np.where(good, v2, 0)).astype(int)
    good &= ref_usable[vi, ui]
    if good.sum() < 50:
        return None
    I0 = _bilinear(ref_grey, u2[good], v2[good]).astype(np.float64)
    keep = (I0 >= cfg.min_grey) & (I0 <= cfg.max_grey)
    y = np.log(I1[good][keep]) - np.log(I0[keep])
    rows = basis(us[good][keep].astype(np.float64), vs[good][keep].astype(np.float64), w, h) \
        - basis(u2[good][keep], v2[good][keep], w, h)
    if len(y) < 50:
        return None
    return rows - rows.mean(0), y - np.median(y)


class FalloffEstimate:
    """Accumulates pair equations (robustly) and fixes the estimate after `cfg.frames` pairs."""

    def __init__(self, cfg: VignetteConfig = VignetteConfig()):
        self.cfg = cfg
        self.H = np.zeros((7, 7))
        self.b = np.zeros(7)
        self.pairs = 0
        self.theta: np.ndarray | None = None    # fixed estimate (None while accumulating)

    @property
    def fixed(self) -> bool:
        return self.theta is not None

    def current(self) -> np.ndarray:
        return np.linalg.solve(self.H + self.cfg.ridge * np.eye(7), self.b)

    def add(self, rows: np.ndarray, y: np.ndarray) -> bool:
        """Adds one pair; True when this fixed the estimate."""
        if self.fixed:
            return False
        th = self.current() if self.pairs else np.zeros(7)
        r = y - rows @ th
        r -= np.median(r)                       # re-centre under the current estimate
        keep = np.abs(r) <= self.cfg.trim
        if keep.sum() < 50:
            return False
        A, yy = rows[keep], (y - np.median(y - rows @ th))[keep]
        self.H += A.T @ A
        self.b += A.T @ yy
        self.pairs += 1
        if self.pairs >= self.cfg.frames:
            th = self.current()
            self.theta = th if self._plausible(th) else np.zeros(7)
            return True
        return False

    def _plausible(self, th: np.ndarray) -> bool:
        g = np.linspace(-0.5, 0.5, 21)
        x, y = np.meshgrid(g, g)
        x2, y2 = x * x, y * y
        f = np.stack([x, y, x2, y2, x2 * x2, x2 * y2, y2 * y2], -1) @ th
        return bool(np.all(np.isfinite(f)) and np.exp(f.min()) >= self.cfg.max_falloff and np.exp(f.max()) <= 1 / self.cfg.max_falloff)
