"""What moves with the hand: the hand mask grown, for the ego-motion only, over the surfaces
that are attached to it in depth (the forearm, a held object).

Why: a hand mask (a detector's, a dataset's) covers the hand and not the forearm. The forearm is
large, near the camera and moves with the hand; a carried object does too. The registration
then takes part of their motion for the camera's. When the wearer turns the head towards where
the hand reaches, that part is biased, not noise: measured on rendered two-hand clips, the
camera's yaw came out 3.5-7 % short and the chained pose drifted 2-6 cm over 19 s, and with
two forearms in view a hand's median position error reached 1.6-2.1 cm (its lifting alone
was 0.3 mm off).

How: the depth map, taken at a coarse stride, is cut at depth edges (neighbours whose depth
differs by more than `edge_rel` of the depth, or invalid depth). A connected part is joined to a
hand when it starts within `reach_frac` of the hand mask at the hand's depth there (`near_m`;
a forearm lying over the back of the hand starts beside it, with a step), and when it stands in
front of what surrounds it (most of its depth steps have the far side outside: a forearm over
the desk, not the desk beside it). A part larger than `max_share` of the valid pixels is the
background itself (a palm resting flat on the desk joins the desk) and is left out; a part that
runs into the desk without a step (a forearm reaching down to it) is split again at folds of
the surface. A part that lies behind the hands (mean depth more than `behind_m` beyond the
farther hand's median) is left out as well: the forearm comes from the hand towards the wearer
and a held thing stays at the hand, while the desk that a forearm cuts off against the picture's
border (a part of its own once split at the forearm's fold, in front of nothing) recedes behind
it. And where the background has a dominant plane, a joined part must stand off it (mean height
`min_height_m`): seen at a grazing angle, the desk's slope and its depth noise cut it into
small parts at the hand's depth that passed every other test and took most of the desk out of
the registration (rendered two-hand clips, BENCHMARKS.md). With the forearms left out this
way the camera error on the clip examined halves, and masking the true forearms does no better
(BENCHMARKS.md). The lifting never uses this region;
only the registration's exclusion does.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True)
class AttachedConfig:
    enabled: bool = True
    edge_rel: float = 0.02      # a depth step above this share of the depth between neighbours separates surfaces
    max_share: float = 0.25     # a joined part larger than this share of the valid pixels is the background
    reach_frac: float = 0.02    # parts starting this close to the hand mask (share of the width) ...
    near_m: float = 0.06        # ... at a depth this close to the hand's median depth are joined to it
    crease_deg: float = 35.0    # where a joined part is the background, it is split again at folds (normals
    crease_share: float = 0.12  # turning by more than this) into parts of at most this share
    behind_m: float = 0.1       # a joined part whose mean depth lies more than this behind the (farther)
                                # hand is the surface beyond it (the desk), not the arm or a held thing
    min_height_m: float = 0.02  # ... and so is one whose mean height above the dominant plane is below this
    plane_tol_m: float = 0.01   # the plane's inliers (at 1 m; grows with the depth squared, as depth noise)
    plane_share: float = 0.3    # a plane holding fewer of the background pixels is no dominant plane
    width: int = 160            # the depth map is examined about this wide (coarse: cheap, gaps bridged)
    min_depth_m: float = 0.1
    max_depth_m: float = 10.0

    def to_dict(self) -> dict:
        return asdict(self)


def _creases(z: np.ndarray, valid: np.ndarray, fx: float, fy: float, cx: float, cy: float,
             max_deg: float) -> np.ndarray:
    """(h,w) bool: where the surface normal turns by more than max_deg between neighbours (a
    forearm entering the desk, an object's edge): the fold has no depth step."""
    h, w = z.shape
    vs, us = np.mgrid[0:h, 0:w].astype(np.float32)
    P = np.stack([(us - cx) / fx * z, (vs - cy) / fy * z, z], axis=-1)
    du = np.zeros_like(P)
    dv = np.zeros_like(P)
    du[:, 1:-1] = P[:, 2:] - P[:, :-2]
    dv[1:-1] = P[2:] - P[:-2]
    N = np.cross(du, dv)
    N /= np.maximum(np.linalg.norm(N, axis=-1, keepdims=True), 1e-12)
    cos = np.cos(np.radians(max_deg))
    out = np.zeros((h, w), bool)
    cx_ = np.einsum("ijk,ijk->ij", N[:, 1:], N[:, :-1]) < cos
    cy_ = np.einsum("ijk,ijk->ij", N[1:], N[:-1]) < cos
    out[:, 1:] |= cx_
    out[:, :-1] |= cx_
    out[1:] |= cy_
    out[:-1] |= cy_
    return out & valid


def _steps(zz: np.ndarray, valid: np.ndarray, rel: float) -> tuple[np.ndarray, np.ndarray]:
    """(front, back): pixels with a neighbour farther (they are the near side of a depth step),
    and pixels with a neighbour nearer."""
    front = np.zeros(zz.shape, bool)
    back = np.zeros(zz.shape, bool)
    for ax in (0, 1):
        a = [slice(None)] * 2
        b = [slice(None)] * 2
        a[ax], b[ax] = slice(None, -1), slice(1, None)
        a, b = tuple(a), tuple(b)
        d = zz[b] - zz[a]                         # the next pixel's depth minus this one's
        both = valid[a] & valid[b]
        thr = rel * np.minimum(zz[a], zz[b])
        far_next, near_next = both & (d > thr), both & (d < -thr)
        front[a] |= far_next
        back[b] |= far_next
        back[a] |= near_next
        front[b] |= near_next
    return front, back


def _joined(edge: np.ndarray, ring: np.ndarray, cap: float, front: np.ndarray, back: np.ndarray,
            zz: np.ndarray, deepest: float, height: np.ndarray | None, min_height: float
            ) -> tuple[np.ndarray, bool]:
    """The connected parts (between edges) that reach into `ring`, have at most `cap` pixels,
    stand in front of what surrounds them (more of their depth steps have the far side outside:
    a forearm over the desk, not the desk beside it) and do not lie behind the hands (mean depth
    at most `deepest`: the forearm runs from the hand towards the wearer and a held thing stays
    at the hand, while a piece of desk cut off between the forearm and the picture's border
    recedes behind it) and, where the scene has a dominant plane, stand off it (mean `height`
    above it at least `min_height`: a forearm lying on the desk is still its thickness above it,
    a piece of the desk is not); and whether a part reaching in was larger."""
    import cv2

    n, lab = cv2.connectedComponents((~edge).astype(np.uint8), connectivity=4)
    inside = ring & ~edge
    touched = np.unique(lab[inside])
    touched = touched[touched > 0]
    flat = lab.ravel()
    size = np.bincount(flat, minlength=n)[touched]
    small = size <= cap

    def mean(v: np.ndarray) -> np.ndarray:   # of each touched part
        return np.bincount(flat, weights=v.ravel(), minlength=n)[touched] / np.maximum(size, 1)

    # a step pixel counts for the parts next to it (the step pixels themselves are edges)
    n_front = np.zeros(n, np.int64)
    n_back = np.zeros(n, np.int64)
    lp = np.pad(lab, 1)
    h, w = lab.shape
    for dy, dx in ((0, 1), (2, 1), (1, 0), (1, 2)):
        nb = lp[dy:dy + h, dx:dx + w]
        n_front += np.bincount(nb[front], minlength=n)
        n_back += np.bincount(nb[back], minlength=n)
    ahead = n_front[touched] > n_back[touched]
    keep = small & ahead & (mean(zz) <= deepest)
    if height is not None:
        keep &= mean(height) >= min_height
    return np.isin(lab, touched[keep]), not small.all()


def _hand_depth(core: np.ndarray, zz: np.ndarray) -> float:
    """The median depth of the farther hand: each hand's pixels (a connected part of the mask
    as given, not grown: grown cells beside the fingers see the desk behind them) give theirs."""
    import cv2

    n, lab = cv2.connectedComponents(core.astype(np.uint8), connectivity=8)
    if n <= 1:          # no hand pixel with depth at this stride: no limit
        return float("inf")
    lab, z = lab[core], zz[core]
    order = np.argsort(lab, kind="stable")
    parts = np.split(z[order], np.cumsum(np.bincount(lab, minlength=n))[:-1])[1:]
    big = [p for p in parts if len(p) >= 4] or [p for p in parts if len(p)]
    return max(float(np.median(p)) for p in big)


_SAMPLE = 600
_TRIPLES = np.random.default_rng(0).integers(0, _SAMPLE, (64, 3))   # fixed hypotheses: the same frame, the same plane


def _plane_height(zz: np.ndarray, use: np.ndarray, fx: float, fy: float, cx: float, cy: float,
                  cfg: AttachedConfig) -> np.ndarray | None:
    """(h,w) height of every pixel's point above the dominant plane of the pixels `use` (the
    background: the desk, a floor, a wall), on the camera's side positive; None where no plane
    holds `plane_share` of them. RANSAC on an evenly spread sample, then least squares on the
    inliers."""
    h, w = zz.shape
    idx = np.flatnonzero(use.ravel())
    if len(idx) < 50:
        return None
    idx = idx[np.linspace(0, len(idx) - 1, min(len(idx), _SAMPLE)).astype(int)]
    v, u = np.divmod(idx, w)
    z = zz.ravel()[idx]
    pts = np.stack([(u - cx) / fx * z, (v - cy) / fy * z, z], axis=1)
    tri = _TRIPLES % len(pts)
    a, b, c = pts[tri[:, 0]], pts[tri[:, 1]], pts[tri[:, 2]]
    nrm = np.cross(b - a, c - a)
    ln = np.linalg.norm(nrm, axis=1)
    ok = ln > 1e-9
    if not ok.any():
        return None
    nrm, a = nrm[ok] / ln[ok, None], a[ok]
    tol = np.maximum(cfg.plane_tol_m * z ** 2, 0.004)
    d = np.abs(nrm @ pts.T - np.einsum("hk,hk->h", nrm, a)[:, None])     # (hypotheses, points)
    inl = d[int(np.argmax((d < tol).sum(axis=1)))] < tol
    if inl.mean() < cfg.plane_share:
        return None
    Q = pts[inl]
    c0 = Q.mean(axis=0)
    n = np.linalg.svd(Q - c0, full_matrices=False)[2][-1]
    if n @ c0 > 0:          # towards the camera (the origin)
        n = -n
    # n . (X - c0) with X = z * ((u - cx) / fx, (v - cy) / fy, 1)
    ray = (n[0] * (np.arange(w, dtype=np.float32) - cx) / fx)[None, :] + (n[1] * (np.arange(h, dtype=np.float32) - cy) / fy)[:, None] + n[2]
    return zz * ray - float(n @ c0)


def attached_region(depth: np.ndarray | None, hand_mask: np.ndarray | None, K=None,
                    cfg: AttachedConfig = AttachedConfig()) -> np.ndarray | None:
    """hand_mask (HxW bool) grown over the depth-connected surfaces it touches (HxW bool), or the
    mask itself where there is nothing to grow over (no depth, no mask, disabled). K: the
    intrinsics (for the folds; None: depth steps only)."""
    import cv2

    if not cfg.enabled or depth is None or hand_mask is None or not hand_mask.any():
        return hand_mask
    h, w = hand_mask.shape
    s = max(1, int(round(w / cfg.width)))
    z = depth[::s, ::s].astype(np.float32)
    hm = hand_mask[::s, ::s]
    if s > 1:   # a hand pixel anywhere in the cell marks the cell (thin fingers survive the stride)
        hm = cv2.dilate(hm.view(np.uint8) if hm.dtype == bool else hm.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    valid = np.isfinite(z) & (z >= cfg.min_depth_m) & (z <= cfg.max_depth_m)
    zz = np.where(valid, z, 0.0)
    edge = ~valid.copy()
    thr = cfg.edge_rel * zz
    dx = np.abs(np.diff(zz, axis=1)) > np.minimum(thr[:, 1:], thr[:, :-1])
    dy = np.abs(np.diff(zz, axis=0)) > np.minimum(thr[1:, :], thr[:-1, :])
    edge[:, 1:] |= dx
    edge[:, :-1] |= dx
    edge[1:, :] |= dy
    edge[:-1, :] |= dy
    hv = hm & valid
    if not hv.any():
        return hand_mask
    # near a hand and at its depth there (the nearest and farthest hand depth around each pixel:
    # two hands at different depths each keep their own)
    r = max(1, int(round(cfg.reach_frac * z.shape[1])))
    k = np.ones((2 * r + 1, 2 * r + 1), np.uint8)
    far = cv2.dilate(np.where(hv, zz, 0.0).astype(np.float32), k)
    near = -cv2.dilate(np.where(hv, -zz, -1e6).astype(np.float32), k)
    ring = (far > 0) & (zz >= near - cfg.near_m) & (zz <= far + cfg.near_m)
    cap = cfg.max_share * max(int(valid.sum()), 1)
    deepest = _hand_depth(hand_mask[::s, ::s] & valid, zz) + cfg.behind_m
    height = None
    if K is not None and cfg.min_height_m > 0:
        height = _plane_height(zz, valid & ~cv2.dilate(hv.astype(np.uint8), k).astype(bool),
                               K.fx / s, K.fy / s, K.cx / s, K.cy / s, cfg)
    front, back = _steps(zz, valid, cfg.edge_rel)
    grown, merged = _joined(edge, ring, cap, front, back, zz, deepest, height, cfg.min_height_m)
    if merged and K is not None and cfg.crease_deg > 0:
        # a surface joined to the hand runs into the background without a depth step (a forearm
        # reaching down to the desk): that part is split again at folds
        more, _ = _joined(edge | _creases(zz, valid, K.fx / s, K.fy / s, K.cx / s, K.cy / s, cfg.crease_deg),
                          ring, cfg.crease_share * max(int(valid.sum()), 1), front, back, zz, deepest, height, cfg.min_height_m)
        grown |= more
    if not grown.any():
        return hand_mask
    grown = cv2.dilate(grown.astype(np.uint8), np.ones((3, 3), np.uint8))   # the edge pixels on its rim
    if s > 1:
        grown = cv2.resize(grown, (grown.shape[1] * s, grown.shape[0] * s), interpolation=cv2.INTER_NEAREST)
    return hand_mask | (grown[:h, :w] > 0)
