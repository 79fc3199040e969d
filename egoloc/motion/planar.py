"""2D camera-motion compensation: image-plane hand positions in frame 0's image plane.

For EgoLoc-2D and RGB-only video. Background corners (hand masks and a border removed) are
tracked with pyramidal Lucas-Kanade from each frame to the next, a forward-backward check drops
bad tracks, and a RANSAC homography (or a partial affine when too few points support one) maps
frame t to frame t-1; chaining gives frame0_from_t. A frame with too little texture keeps the
previous motion (flagged). Works on a copy downscaled to `max_side` pixels for speed.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from .odometry import detect_corners


@dataclass(frozen=True)
class PlanarConfig:
    model: str = "homography"       # "homography" | "affine"
    max_side: int = 480              # 640 px with 400 corners: 2x the CPU for the same accuracy on
    max_corners: int = 200           # 640x480 strong-ego-motion clips (BENCHMARKS.md, the track stage)
    quality: float = 0.01
    min_distance_frac: float = 0.02  # of the (downscaled) width
    ransac_px: float = 2.0
    min_inliers: int = 12
    fb_max_px: float = 1.0
    win: int = 21                    # Lucas-Kanade window (px) and pyramid levels above the image
    levels: int = 3
    hand_dilate_frac: float = 0.03
    grid_x: int = 4                  # corners per cell of this grid (odometry.detect_corners); measured on
    grid_y: int = 3                  # 15 strong synthetic clips: hand position error in frame 0's image
                                     # 15.6 -> 5.5 px median, worst speed correlation 0.23 -> 0.98 (1x1)
    min_isotropy: float = 0.0        # dropping edge points did not help here (6.4 px)
    retry_corners: int = 600         # a frame pair that fails is tried once more with this many corners

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class PlanarInput:
    grey: np.ndarray              # at the working scale
    mask: np.ndarray              # uint8, 0 where no feature may lie
    corners: np.ndarray | None    # (K,1,2) float32, cfg.max_corners at most


class PlanarMotion:
    """Streaming: `add(rgb, hand_mask)` per frame -> frame0_from_frame (3x3, full-resolution px)."""

    def __init__(self, shape: tuple[int, int], cfg: PlanarConfig = PlanarConfig()):
        h, w = shape
        self.cfg = cfg
        self.s = min(1.0, cfg.max_side / max(h, w))
        self.size = (max(1, int(round(w * self.s))), max(1, int(round(h * self.s))))
        self.S = np.diag([self.s, self.s, 1.0])
        self.Sinv = np.diag([1 / self.s, 1 / self.s, 1.0])
        self.poses: list[np.ndarray] = []
        self.status: list[str] = []
        self.inliers: list[int] = []
        self._prev = None     # (gray, feature mask)
        self._vel = np.eye(3)

    def prepare(self, rgb: np.ndarray, hand_mask: np.ndarray | None) -> "PlanarInput":
        """What `add` needs of one frame, from that frame alone (the detect stage computes it
        beside the detector; the chain itself is sequential): the grey picture at the working
        scale, where features may lie (not on the hand, not on the border), and its corners."""
        import cv2

        c = self.cfg
        g = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
        if self.s != 1.0:
            g = cv2.resize(g, self.size, interpolation=cv2.INTER_AREA)
        m = np.full(g.shape, 255, np.uint8)
        b = max(2, int(0.02 * g.shape[1]))
        m[:b], m[-b:], m[:, :b], m[:, -b:] = 0, 0, 0, 0
        if hand_mask is not None and hand_mask.any():
            hm = cv2.resize(hand_mask.view(np.uint8) if hand_mask.dtype == bool else hand_mask.astype(np.uint8),
                            self.size, interpolation=cv2.INTER_NEAREST)
            r = max(1, int(c.hand_dilate_frac * g.shape[1]))
            _dilate_into(m, hm, r)
        return PlanarInput(g, m, self._corners(g, m, c.max_corners))

    def _corners(self, g: np.ndarray, m: np.ndarray, max_corners: int):
        c = self.cfg
        return detect_corners(g, m, max_corners, c.quality, max(2.0, c.min_distance_frac * g.shape[1]),
                              c.grid_x, c.grid_y, c.min_isotropy)

    def _relative(self, prev, cur) -> tuple[np.ndarray | None, int]:
        """cur -> prev transform in downscaled px, or None. Few corners suffice on most frame
        pairs; a pair they fail (fast motion, little texture) is tried again with more."""
        H, n = self._relative_with(prev, cur, self.cfg.max_corners)
        if H is None and self.cfg.retry_corners > self.cfg.max_corners:
            H, n = self._relative_with(prev, cur, self.cfg.retry_corners)
        return H, n

    def _relative_with(self, prev: "PlanarInput", cur: "PlanarInput", max_corners: int
                       ) -> tuple[np.ndarray | None, int]:
        import cv2

        g0, g1, m1 = prev.grey, cur.grey, cur.mask
        c = self.cfg
        p0 = prev.corners if max_corners == c.max_corners else self._corners(g0, prev.mask, max_corners)
        if p0 is None or len(p0) < c.min_inliers:
            return None, 0
        p0 = p0.reshape(-1, 1, 2)
        lk = dict(winSize=(c.win, c.win), maxLevel=c.levels)
        p1, st, _ = cv2.calcOpticalFlowPyrLK(g0, g1, p0, None, **lk)
        pb, st2, _ = cv2.calcOpticalFlowPyrLK(g1, g0, p1, None, **lk)
        fb = np.linalg.norm((pb - p0).reshape(-1, 2), axis=1)
        ok = (st.ravel() == 1) & (st2.ravel() == 1) & (fb < c.fb_max_px)
        q1 = p1.reshape(-1, 2)
        inside = (q1[:, 0] >= 0) & (q1[:, 1] >= 0) & (q1[:, 0] < g1.shape[1] - 1) & (q1[:, 1] < g1.shape[0] - 1)
        ok &= inside
        ok[inside] &= m1[q1[inside, 1].astype(int), q1[inside, 0].astype(int)] > 0   # not on the current hand
        a, b = q1[ok], p0.reshape(-1, 2)[ok]
        if len(a) < c.min_inliers:
            return None, int(len(a))
        if c.model == "homography" and len(a) >= 2 * c.min_inliers:
            H, inl = cv2.findHomography(a, b, cv2.RANSAC, c.ransac_px)
            if H is not None and inl is not None and inl.sum() >= c.min_inliers:
                return H, int(inl.sum())
        A, inl = cv2.estimateAffinePartial2D(a, b, method=cv2.RANSAC, ransacReprojThreshold=c.ransac_px)
        if A is None or inl is None or inl.sum() < c.min_inliers:
            return None, int(len(a))
        return np.vstack([A, [0, 0, 1]]), int(inl.sum())

    def add(self, rgb: np.ndarray | None, hand_mask: np.ndarray | None = None,
            prepared: "PlanarInput | None" = None) -> np.ndarray:
        """The next frame: its picture and hand mask, or what `prepare` made of them."""
        cur = prepared if prepared is not None else self.prepare(rgb, hand_mask)
        if self._prev is None:
            pose, st, n = np.eye(3), "ref", 0
        else:
            H, n = self._relative(self._prev, cur)
            if H is None:
                H, st = self._vel, "failed"
            else:
                st, self._vel = "ok", H
            pose = self.poses[-1] @ (self.Sinv @ H @ self.S)
        self._prev = cur
        self.poses.append(pose)
        self.status.append(st)
        self.inliers.append(n)
        return pose

    def repeat(self) -> np.ndarray:
        """The next frame repeats the previous picture (motion/repeats.py): the same pose, no work."""
        pose = self.poses[-1].copy() if self.poses else np.eye(3)
        self.poses.append(pose)
        self.status.append("repeat" if len(self.poses) > 1 else "ref")
        self.inliers.append(0)
        return pose

    def diagnostics(self) -> dict:
        return {"status": self.status, "inliers": self.inliers, "scale": self.s,
                "failed_frames": [i for i, s in enumerate(self.status) if s == "failed"]}


def _dilate_into(m: np.ndarray, hm: np.ndarray, r: int) -> None:
    """Zero m where hm, dilated by a disc of radius r, is set. The dilation runs on the hand's
    bounding box grown by r only (the same pixels as a whole-image dilation, at a fraction of its
    cost: the disc is ~40 px wide at 640 px)."""
    import cv2

    ys, xs = np.nonzero(hm.any(axis=1))[0], np.nonzero(hm.any(axis=0))[0]
    if not len(ys):
        return
    h, w = hm.shape
    y0, y1 = max(0, ys[0] - r), min(h, ys[-1] + r + 1)
    x0, x1 = max(0, xs[0] - r), min(w, xs[-1] + r + 1)
    d = cv2.dilate(np.ascontiguousarray(hm[y0:y1, x0:x1]),
                   cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1)))
    m[y0:y1, x0:x1][d > 0] = 0


def apply_homography(H: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """(3x3, (2,)) -> (2,) ; NaN in, NaN out."""
    if not np.all(np.isfinite(uv)):
        return np.full(2, np.nan)
    p = H @ np.array([uv[0], uv[1], 1.0])
    return p[:2] / p[2]
