"""RGB-D feature odometry: the rigid motion between two RGB-D frames from tracked corners.

Why it exists beside point-cloud ICP: a desk seen from above is a plane (plus a wall), and ICP on
such geometry slides along the plane; texture pins those directions down. Measured on the
synthetic strong-ego-motion clips (320x240, 60 frames): frame-to-frame GICP drifts 13-25 cm,
these features 0.5-1.8 cm (BENCHMARKS.md). Corners (hand masked out) are tracked with pyramidal
Lucas-Kanade both ways, lifted with bilinear depth where all four neighbours agree, and a rigid
transform is fitted by RANSAC over 3-point Kabsch hypotheses (vectorised), then refined on the
inliers with weights for the depth noise (which grows with the square of the depth).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from ..clip import Intrinsics


@dataclass(frozen=True)
class OdometryConfig:
    max_side: int = 320          # features are tracked on a copy at most this wide (speed)
    max_corners: int = 200
    quality: float = 0.005
    min_distance_frac: float = 0.015
    win: int = 13                # Lucas-Kanade window and pyramid levels
    fb_max_px: float = 0.5       # forward-backward tracking error allowed (tracking pixels): drops
                                 # tracks that slide along wood grain and edges
    levels: int = 3
    depth_agree: float = 0.02    # the 4 depth neighbours agree within this share of the depth
    edge_frac: float = 0.05      # no corners where depth jumps by this share within 5x5 pixels
    hypotheses: int = 64
    inlier_m: float = 0.015      # RANSAC inlier distance at 1 m (scaled by depth^2, floored at 40 %)
    min_inliers: int = 12
    min_inlier_ratio: float = 0.2
    strong_ratio: float = 0.3    # weaker support must agree with the constant-velocity prediction
    grid_x: int = 4              # corners are detected per cell of this grid (see `_detect`)
    grid_y: int = 3
    min_isotropy: float = 0.1    # corner's structure-tensor eigenvalue ratio (see `_corners`); 0 = off
    seed: int = 0

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class OdometryResult:
    T: np.ndarray | None     # ref_from_cur (4x4), None when it failed
    n_tracked: int
    n_inliers: int
    rmse: float              # of the inliers, metres
    A: np.ndarray | None = None   # inlier 3D points in the current frame ...
    B: np.ndarray | None = None   # ... and their partners in the reference frame


def kabsch(A: np.ndarray, B: np.ndarray, w: np.ndarray | None = None) -> np.ndarray:
    """Rigid T minimising sum w |T A - B|^2. A, B: (..., n, 3) (batched over leading axes)."""
    if w is None:
        w = np.ones(A.shape[:-1])
    w = w / w.sum(axis=-1, keepdims=True)
    ca = np.einsum("...n,...nk->...k", w, A)
    cb = np.einsum("...n,...nk->...k", w, B)
    H = np.einsum("...n,...ni,...nj->...ij", w, A - ca[..., None, :], B - cb[..., None, :])
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(np.swapaxes(Vt, -1, -2) @ np.swapaxes(U, -1, -2)))
    D = np.zeros(H.shape)
    D[..., 0, 0] = 1
    D[..., 1, 1] = 1
    D[..., 2, 2] = np.where(d == 0, 1, d)
    R = np.swapaxes(Vt, -1, -2) @ D @ np.swapaxes(U, -1, -2)
    T = np.zeros(H.shape[:-2] + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = cb - np.einsum("...ij,...j->...i", R, ca)
    T[..., 3, 3] = 1
    return T


def inv_rigid(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid 4x4 transform (no general matrix inversion)."""
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


def lift_points(uv: np.ndarray, depth: np.ndarray, K: Intrinsics, agree: float) -> np.ndarray:
    """(n,2) full-resolution pixels -> (n,3) points (NaN where the depth is missing or at an edge)."""
    h, w = depth.shape
    out = np.full((len(uv), 3), np.nan)
    u0 = np.floor(uv[:, 0]).astype(int)
    v0 = np.floor(uv[:, 1]).astype(int)
    ok = (u0 >= 0) & (v0 >= 0) & (u0 < w - 1) & (v0 < h - 1)
    if not ok.any():
        return out
    u0o, v0o = u0[ok], v0[ok]
    z4 = np.stack([depth[v0o, u0o], depth[v0o, u0o + 1], depth[v0o + 1, u0o], depth[v0o + 1, u0o + 1]], axis=1)
    good = np.all(np.isfinite(z4), axis=1)
    zmin, zmax = np.nanmin(np.where(good[:, None], z4, 1.0), axis=1), np.nanmax(np.where(good[:, None], z4, 1.0), axis=1)
    good &= (zmax - zmin) <= agree * zmin
    fu = uv[ok, 0] - u0o
    fv = uv[ok, 1] - v0o
    z = (z4[:, 0] * (1 - fu) * (1 - fv) + z4[:, 1] * fu * (1 - fv) + z4[:, 2] * (1 - fu) * fv + z4[:, 3] * fu * fv)
    z = np.where(good, z, np.nan)
    idx = np.flatnonzero(ok)
    out[idx, 0] = (uv[ok, 0] - K.cx) / K.fx * z
    out[idx, 1] = (uv[ok, 1] - K.cy) / K.fy * z
    out[idx, 2] = z
    return out


def structure_eigenvalues(grey: np.ndarray, pts: np.ndarray, r: int) -> tuple[np.ndarray, np.ndarray]:
    """(smaller, larger) eigenvalue of the gradient structure tensor summed over the
    (2r+1)^2 window at each point: computed at the points only (a whole-image eigenvalue map
    cost 5 ms a frame at 320x240)."""
    import cv2

    g = grey.astype(np.float32)
    gx = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3)
    h, w = g.shape
    d = np.arange(-r, r + 1)
    u = np.clip(np.rint(pts[:, 0]).astype(int)[:, None, None] + d[None, None, :], 0, w - 1)
    v = np.clip(np.rint(pts[:, 1]).astype(int)[:, None, None] + d[None, :, None], 0, h - 1)
    X, Y = gx[v, u], gy[v, u]
    a, b, c = (X * X).sum((1, 2)), (X * Y).sum((1, 2)), (Y * Y).sum((1, 2))
    m, s = 0.5 * (a + c), np.sqrt(0.25 * (a - c) ** 2 + b * b)
    return m - s, m + s


def detect_corners(grey: np.ndarray, mask: np.ndarray, n: int, quality: float, min_distance: float,
                   grid_x: int = 4, grid_y: int = 3, min_isotropy: float = 0.1) -> np.ndarray | None:
    """Up to n Shi-Tomasi corners (float32 (k,2), or None) for tracking, chosen so that they follow
    the scene and not an artefact of it:
    - per cell of a grid_x x grid_y grid, each cell with its own relative `quality` threshold: one
      high-contrast object (a green box on a pale desk) otherwise sets the threshold for the whole
      picture and the desk's faint texture, which is what stays still, gets no corners at all
      (measured: 4-10 corners a frame);
    - only points textured both ways (structure-tensor eigenvalue ratio >= min_isotropy): a point
      on a straight edge (a plank seam, a shadow's border) has one strong gradient direction, the
      tracker slides along the edge (measured: 2-3 px a frame on the synthetic desks) and the
      motion estimate follows it. 0 keeps every point."""
    import cv2

    h, w = grey.shape
    gx, gy = max(1, grid_x), max(1, grid_y)
    per = max(4, int(np.ceil(n * (2 if min_isotropy > 0 else 1) / (gx * gy))))
    out = []
    for i in range(gy):
        y0, y1 = i * h // gy, (i + 1) * h // gy
        for j in range(gx):
            x0, x1 = j * w // gx, (j + 1) * w // gx
            m = np.ascontiguousarray(mask[y0:y1, x0:x1])
            if y1 - y0 < 8 or x1 - x0 < 8 or not m.any():
                continue
            q = cv2.goodFeaturesToTrack(np.ascontiguousarray(grey[y0:y1, x0:x1]), per, quality, min_distance, mask=m)
            if q is not None:
                out.append(q.reshape(-1, 2) + np.array([x0, y0], np.float32))
    if not out:
        return None
    p = np.concatenate(out).astype(np.float32)
    if min_isotropy > 0:
        lo, hi = structure_eigenvalues(grey, p, 3)
        p = p[lo >= min_isotropy * np.maximum(hi, 1e-12)]
    # at most n, in reading order of the cells (spreading the cut evenly over the cells instead
    # was measured worse: 2 of 15 strong clips over 1 cm instead of 0)
    return p[:n]


_NONE = object()
DERIVED = ("photo", "photo_grads", "move_grad")   # what the registration derives from a frame's "gs"


class FeatureOdometry:
    """Prepares frames (downscaled grey + feature mask) and estimates ref_from_cur.

    Corners are detected once and then handed on: the inlier tracks of a registered frame become
    its corners as the next reference (KLT style); new corners are detected only when fewer than
    half remain. Tracks that do not come back (forward-backward check) are dropped; outliers that
    do (the forearm, the carried object) are left to RANSAC."""

    def __init__(self, K: Intrinsics, shape: tuple[int, int], cfg: OdometryConfig = OdometryConfig()):
        h, w = shape
        self.K, self.cfg = K, cfg
        self.s = min(1.0, cfg.max_side / max(h, w))
        self.size = (max(8, int(round(w * self.s))), max(8, int(round(h * self.s))))
        self.rng = np.random.default_rng(cfg.seed)

    def prepare(self, rgb: np.ndarray, excl: np.ndarray | None, depth: np.ndarray,
                gain: np.ndarray | None = None, keep_raw: bool = False) -> dict:
        """-> frame features at tracking scale: grey, mask (no hand, valid depth), corners (lazy).
        gain: (h,w) brightness factor at tracking scale applied to the grey picture (the camera's
        falloff undone, vignette.py); keep_raw: also keep the uncorrected grey ("raw")."""
        return self.finish(self.prepare_base(rgb, excl, depth), gain, keep_raw)

    def prepare_base(self, rgb: np.ndarray, excl: np.ndarray | None, depth: np.ndarray) -> dict:
        """The part of `prepare` that needs no other frame (no falloff correction yet): grey
        ("raw"), mask and depth at tracking scale. `finish` completes it."""
        import cv2

        g = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
        z = depth
        if self.s != 1.0:   # work at tracking scale from here on (nearest keeps NaN as NaN)
            g = cv2.resize(g, self.size, interpolation=cv2.INTER_AREA)
            z = cv2.resize(depth, self.size, interpolation=cv2.INTER_NEAREST)
        ok = np.isfinite(z)
        if excl is not None:
            ok &= ~(cv2.resize(excl.view(np.uint8), self.size, interpolation=cv2.INTER_NEAREST) > 0
                    if self.s != 1.0 else excl)
        m = ok.astype(np.uint8) * 255
        z = np.where(ok, z, 0.0).astype(np.float32)
        # corners on occluding contours (the forearm's silhouette against the desk) are
        # T-junctions that slide as either side moves: keep features off depth edges
        k = np.ones((5, 5), np.uint8)
        edge = (cv2.dilate(z, k) - cv2.erode(z, k)) > self.cfg.edge_frac * np.maximum(z, 0.2)
        m[edge] = 0
        return {"grey": g, "raw": g, "mask": m, "corners": None, "z": z}

    def finish(self, f: dict, gain: np.ndarray | None = None, keep_raw: bool = False) -> dict:
        """`prepare_base`'s features with brightness factor `gain` applied (see `prepare`); as
        they are where that factor was applied already."""
        if not ("gs" in f and f.get("gain", _NONE) is gain):
            self.correct(f, gain)        # from the raw grey: before it is let go
        if not keep_raw:
            f.pop("raw", None)
        return f

    @staticmethod
    def correct(f: dict, gain: np.ndarray | None) -> None:
        """(Re)derive a prepared frame's tracked grey and smoothed grey from its uncorrected grey
        ("raw" when kept, else "grey" as prepared) with brightness factor `gain` (None: as is)."""
        import cv2

        g = f.get("raw", f["grey"])
        if gain is not None:
            g = np.clip(np.rint(g * gain), 0, 255).astype(np.uint8)
        f["grey"] = g
        f["gs"] = cv2.GaussianBlur(g.astype(np.float32), (5, 5), 1.0)   # for the direct term and motion masks
        f["gain"] = gain
        for k in DERIVED:   # made from the corrected grey: made again when next needed
            f.pop(k, None)

    def _corners(self, f: dict) -> np.ndarray | None:

        c = self.cfg
        p = f["corners"]
        if p is None or len(p) < c.max_corners // 2:
            p = detect_corners(f["grey"], f["mask"], c.max_corners, c.quality,
                               max(2.0, c.min_distance_frac * f["grey"].shape[1]), c.grid_x, c.grid_y, c.min_isotropy)
            f["corners"] = p
        return p

    def estimate(self, ref: dict, cur: dict, ref_depth: np.ndarray, cur_depth: np.ndarray,
                 init: np.ndarray | None = None) -> OdometryResult:
        """ref_from_cur from corners tracked ref -> cur. init: predicted motion, the tracker's
        starting guess (after a gap)."""
        import cv2

        c = self.cfg
        p0 = self._corners(ref)
        if p0 is None or len(p0) < c.min_inliers:
            return OdometryResult(None, 0, 0, np.inf)
        P0 = ref.get("corner_points")
        if P0 is None or ref.get("lifted") is not p0:   # handed-on tracks come with their 3D points
            P0 = lift_points(p0 / self.s, ref_depth, self.K, c.depth_agree)
        keep = np.all(np.isfinite(P0), axis=1)
        p0, P0 = p0[keep], P0[keep]
        if len(p0) < c.min_inliers:
            return OdometryResult(None, len(p0), 0, np.inf)
        p1, flags = None, 0
        if init is not None:   # predict where the corners went (helps after a gap)
            Ti = inv_rigid(init)
            q = P0 @ Ti[:3, :3].T + Ti[:3, 3]
            pu = np.stack([q[:, 0] / q[:, 2] * self.K.fx + self.K.cx, q[:, 1] / q[:, 2] * self.K.fy + self.K.cy], 1) * self.s
            pu = np.where(np.isfinite(pu), pu, p0)
            p1, flags = pu.reshape(-1, 1, 2).astype(np.float32), cv2.OPTFLOW_USE_INITIAL_FLOW
        p1, st, _ = cv2.calcOpticalFlowPyrLK(ref["grey"], cur["grey"], p0.reshape(-1, 1, 2), p1,
                                             winSize=(c.win, c.win), maxLevel=c.levels, flags=flags)
        pb, st2, _ = cv2.calcOpticalFlowPyrLK(cur["grey"], ref["grey"], p1, None,
                                              winSize=(c.win, c.win), maxLevel=c.levels)
        q1 = p1.reshape(-1, 2)
        g1, m1 = cur["grey"], cur["mask"]
        ok = (st.ravel() == 1) & (st2.ravel() == 1) & (np.linalg.norm(pb.reshape(-1, 2) - p0, axis=1) < c.fb_max_px)
        ok &= (q1[:, 0] >= 0) & (q1[:, 1] >= 0) & (q1[:, 0] < g1.shape[1] - 1) & (q1[:, 1] < g1.shape[0] - 1)
        ui, vi = np.clip(q1[:, 0].astype(int), 0, g1.shape[1] - 1), np.clip(q1[:, 1].astype(int), 0, g1.shape[0] - 1)
        ok &= m1[vi, ui] > 0   # landed on the current hand or on invalid depth: drop
        A = lift_points(q1 / self.s, cur_depth, self.K, c.depth_agree)
        ok &= np.all(np.isfinite(A), axis=1)
        A, B, q1 = A[ok], P0[ok], q1[ok]
        n = len(A)
        if n < c.min_inliers:
            return OdometryResult(None, n, 0, np.inf)
        z2 = np.maximum(0.5 * (A[:, 2] + B[:, 2]), 0.2) ** 2
        thr = c.inlier_m * np.maximum(z2, 0.4)
        idx = self.rng.integers(0, n, (c.hypotheses, 3))
        idx = idx[(idx[:, 0] != idx[:, 1]) & (idx[:, 0] != idx[:, 2]) & (idx[:, 1] != idx[:, 2])]
        Th = kabsch(A[idx], B[idx])                                           # (h,4,4)
        res = np.linalg.norm(np.matmul(A[None], np.swapaxes(Th[:, :3, :3], 1, 2)) + Th[:, None, :3, 3] - B, axis=2)
        best = (res < thr)[np.argmax((res < thr).sum(axis=1))]
        w = 1.0 / z2
        T = kabsch(A[best], B[best], w[best])
        for f in (1.0, 0.6):     # re-select inliers under the refined motion, tighten once
            r = np.linalg.norm(A @ T[:3, :3].T + T[:3, 3] - B, axis=1)
            best = r < f * thr
            if best.sum() < c.min_inliers:
                return OdometryResult(None, n, int(best.sum()), np.inf)
            T = kabsch(A[best], B[best], w[best])
        r = np.linalg.norm(A[best] @ T[:3, :3].T + T[:3, 3] - B[best], axis=1)
        ni = int(best.sum())
        rmse = float(np.sqrt(np.mean(r ** 2)))
        if ni < c.min_inliers or ni < c.min_inlier_ratio * n:
            return OdometryResult(None, n, ni, rmse, A[best], B[best])
        cur["corners"] = q1[best].astype(np.float32)   # hand the good tracks on, with their 3D points
        cur["lifted"], cur["corner_points"] = cur["corners"], A[best]
        return OdometryResult(T, n, ni, rmse, A[best], B[best])
