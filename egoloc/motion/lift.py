"""3D lifting: one robust hand point per frame from the depth inside the hand mask.

The paper lifts the mean of the mask pixels; depth at a mask's rim mixes hand and background
(and a dilated detector mask contains background outright), so: the mask is eroded (edge pixels
dropped, unless too little would remain), invalid depth (NaN, holes) is ignored, depth outliers
are rejected around the median with a MAD band, and the inlier pixels are back-projected and
averaged (the mean 3D point, not the back-projection of the mean pixel).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..clip import Intrinsics


@dataclass(frozen=True)
class LiftConfig:
    erode_px: int = 1            # rim pixels dropped before lifting
    mad_k: float = 3.0           # inliers: |z - median| <= max(mad_k * 1.4826 * MAD, min_band_m)
    min_band_m: float = 0.03     # a hand is ~3-10 cm deep: never reject inside this band
    min_points: int = 8          # fewer valid pixels than this: the position is unknown
    min_valid_frac: float = 0.05  # ... or fewer than this share of the mask's pixels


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


def lift_hand(depth: np.ndarray, mask: np.ndarray | None, K: Intrinsics,
              cfg: LiftConfig = LiftConfig()) -> Lifted:
    """Robust 3D hand point (camera coordinates, metres) from depth (HxW metres, NaN invalid)."""
    nan = np.full(3, np.nan)
    if mask is None or not mask.any():
        return Lifted(nan, 0, "no_mask")
    n_mask = int(mask.sum())
    need = max(cfg.min_points, int(cfg.min_valid_frac * n_mask))
    core = _erode(mask, cfg.erode_px)
    vs, us = np.nonzero(core)
    z = depth[vs, us]
    ok = np.isfinite(z) & (z > 0)
    if ok.sum() < need:   # a thin or mostly-invalid mask: use the rim rather than give up
        vs, us = np.nonzero(mask)
        z = depth[vs, us]
        ok = np.isfinite(z) & (z > 0)
    if ok.sum() < need:
        return Lifted(nan, int(ok.sum()), "no_depth")
    vs, us, z = vs[ok], us[ok], z[ok]
    med = np.median(z)
    mad = np.median(np.abs(z - med))
    band = max(cfg.mad_k * 1.4826 * mad, cfg.min_band_m)
    keep = np.abs(z - med) <= band
    vs, us, z = vs[keep], us[keep], z[keep].astype(np.float64)
    x = (us - K.cx) / K.fx * z
    y = (vs - K.cy) / K.fy * z
    return Lifted(np.array([x.mean(), y.mean(), z.mean()]), int(z.size), "ok")


def backproject_pixel(uv: np.ndarray, z: float, K: Intrinsics) -> np.ndarray:
    return np.array([(uv[0] - K.cx) / K.fx * z, (uv[1] - K.cy) / K.fy * z, z])
