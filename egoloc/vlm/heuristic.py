"""`heuristic`: the offline, VLM-free judge (the default when no key is configured).

It answers EgoLoc's two questions from the clip itself -- depth, the hand masks of the track and
the track's ego-motion and speed -- and NEVER from annotation.json or gt/.

How it decides (3D clips, depth + intrinsics):

1. The target before and after the interaction. In the first frame (hand not yet there) and the
   last frame (hand withdrawn) the desk plane is fitted by RANSAC; what rises above it, is not
   hand, and does not touch the image border (the forearm/sleeve enters from the border) is an
   object candidate, split at depth edges (camera coordinates of the frame they are seen in).
2. Hand-object gap per frame: the distance from the frame's hand points (mask + depth, camera
   coordinates of that frame) to each candidate's points, brought into the frame with the
   track's ego-motion. The target is the candidate the hand gets closest to. Then, once, the
   object is found again in a frame NEAR each event -- the last frame before the contact and the
   first after the separation where the hand is still (again) `snapshot_mm` away -- and the gap
   is measured to that snapshot: the ego-motion then only has to hold over the few frames from
   there, not over the whole clip (measured at 160x120: the chained ego-motion is off by a
   centimetre or more by the event, and the judge is within 3 frames for 65 % of events with the
   track's poses against 95 % with the true ones).
3. Contact is the first frame where the gap to the object's INITIAL position is small (under
   `near_mm`) and the approach is over: the fast closing has ended (it drops less than
   `arrive_mm_s` x `arrive_s` over the next `arrive_s`) and no further approach follows (less
   than `arrive_tol_mm` over the next `settle_s`; a pause on the way is followed by one). The
   fingers still close around the object after the touch, so waiting until the gap stops
   shrinking altogether comes several frames late at 30 FPS. Separation: once the hand has
   carried the object off and set it down (the gap to the object's FINAL position settles, under
   `plateau_mm` over `settle_s`), the frame where that gap opens by more than `open_mm` above its
   plateau and stays open -- but never before the LAST frame the hand is still settled on the
   object (the hand does not come back once it let go; an earlier opening is a wobble of the
   plateau, e.g. the track's ego-motion error, which is several cm late in a clip). Visible hand
   points are the back of the fingers, so an absolute "3 mm" test cannot work; the plateau is
   relative to what this clip shows.
4. Kinematics settle ties: if no object is found (or the clip is RGB-only), the hand's slow
   dwells are used instead -- contact at the start of the first dwell after the hand first moved,
   separation after the last dwell before it last moved (the paper's premise: the hand is slow
   while it grasps and releases). The fallback used is recorded in `describe()`.

Answers: a grid is answered with the first tile judged "after the event" ("-1" if none), a
state question with "yes"/"no" ("yes" = in contact for contact, separated for separation).
The whole-clip estimate is computed once per bound clip (a few ms per frame).

Questions about one hand (`--interactions all`: several interactions, both hands) use a
per-frame rule instead, computed once per hand (`hand_intervals`):

5. In each frame, the desk plane is fitted (RANSAC refitted to its inliers, hands left out);
   the points standing off it that are not a hand, split at depth jumps and not connected to
   the image border (the forearm), larger than a speck, are "things" (`frame_gap`); the hand's
   gap is the robust distance from its own mask's depth points (`masks_right/`, `masks_left/`,
   or the tracked hand's mask) to them, in that frame alone (no ego-motion needed, so several
   objects that move between interactions are followed). The hand touches where the gap is at
   most `touch_mm` plus `touch_px` pixels at the hand's depth (`touch_spans`: runs shorter than
   `min_touch_s` are noise; breaks of up to 2 frames are bridged), holds a thing grasped from
   above where the gap stays on a low plateau for `hold_s` (`hold_spans`), and carries a thing
   that hangs in the air next to it (`lifted_spans`: things do not float). Each such span grows
   over the frames where the gap stays within `band_mm` (`extend_spans`: a grasp from the side
   shows its visible points a few millimetres off while the fingers close and open), and an edge
   where no thing is seen near the hand at all (it hides the thing) is placed by the hand's
   dwell: the still stretch it came down onto the thing in, or set it down in (`dwell_edges`).
   Contact = the first frame of a span, separation = the first frame after it (`hand_spans`).
   Without depth or a mask of that hand: one interaction per scene (between scene cuts) from
   the kinematic dwells of that hand's speed (rule 4).
6. A question about event E of hand h is answered against the estimated E event of h nearest to
   the middle of the frames shown (ties: the earlier), and a pair question by the estimated
   in-contact state of its two frames.
7. The per-frame state question (kind "frames") is answered per tile from the same spans: "not
   visible" where the hand has no mask (the detector lost it), "holding <colour> object" inside
   a span of rule 5 (rule 1's contact to separation for a question with no hand), else "free".
   The colour is the colour word (egoloc.colors) of the mean colour of the thing nearest the
   hand in that frame (`frame_gap` with its pixels), so a hand that moves from one object to
   another of another colour within one span is seen to change objects; "object" when no thing
   is measured there.
"""
from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np

from .base import Backend, ClipContext, VLMReply, VLMRequest


@dataclass
class HeuristicEstimate:
    contact: int | None
    separation: int | None
    source: str                               # "geometry" | "kinematics" | "none"
    gap_start: np.ndarray | None = None       # (N,) m, hand to the object's initial position
    gap_end: np.ndarray | None = None         # (N,) m, hand to the object's final position
    notes: list[str] = field(default_factory=list)


# ---- geometry helpers -------------------------------------------------------------------------

def _points(depth: np.ndarray, K) -> np.ndarray:
    h, w = depth.shape
    vs, us = np.mgrid[0:h, 0:w]
    return np.dstack([(us - K.cx) / K.fx * depth, (vs - K.cy) / K.fy * depth, depth])


def _points_at(depth: np.ndarray, K, sel: np.ndarray) -> np.ndarray:
    """`_points(depth, K)[sel]` (the same values, in the same order) without the whole frame's points."""
    vs, us = np.nonzero(sel)
    z = depth[vs, us]
    return np.stack([(us - K.cx) / K.fx * z, (vs - K.cy) / K.fy * z, z], axis=1)


def fit_plane(P: np.ndarray, rng: np.random.Generator, iters: int = 80, thr: float = 0.008):
    """RANSAC plane (unit normal n, offset d with n.x + d = 0) through the most points."""
    best, best_n = None, -1
    n = len(P)
    if n < 3:
        return None
    for _ in range(iters):
        a, b, c = P[rng.choice(n, 3, replace=False)]
        nv = np.cross(b - a, c - a)
        nn = np.linalg.norm(nv)
        if nn < 1e-9:
            continue
        nv = nv / nn
        d = -float(nv @ a)
        cnt = int(np.sum(np.abs(P @ nv + d) < thr))
        if cnt > best_n:
            best_n, best = cnt, (nv, d)
    return best


def refine_plane(P: np.ndarray, plane, thr: float = 0.008, rounds: int = 2):
    """A RANSAC plane refitted by least squares to its inliers (`rounds` times): three sampled
    points tilt the plane by their depth noise, enough to lift a far image border above a
    1 cm threshold."""
    if plane is None:
        return None
    nv, d = plane
    for _ in range(rounds):
        inl = P[np.abs(P @ nv + d) < thr]
        if len(inl) < 3:
            break
        c = inl.mean(axis=0)
        _, _, vt = np.linalg.svd(inl - c, full_matrices=False)
        n2 = vt[-1] / np.linalg.norm(vt[-1])
        if n2 @ nv < 0:
            n2 = -n2
        nv, d = n2, -float(n2 @ c)
    return nv, d


def depth_components(mask: np.ndarray, depth: np.ndarray, step_m: float) -> tuple[int, np.ndarray]:
    """Connected components (4-neighbours) of `mask` whose neighbours differ in depth by at most
    `step_m`: a thing seen through or beside something in front of it (an object under the
    forearm) is its own component. Labels 0..n-1, -1 outside the mask."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    h, w = mask.shape
    idx = np.arange(h * w).reshape(h, w)
    D = np.where(mask, depth, np.nan)
    with np.errstate(invalid="ignore"):
        right = mask[:, :-1] & mask[:, 1:] & (np.abs(D[:, :-1] - D[:, 1:]) <= step_m)
        down = mask[:-1] & mask[1:] & (np.abs(D[:-1] - D[1:]) <= step_m)
    r = np.r_[idx[:, :-1][right], idx[:-1][down]]
    c = np.r_[idx[:, 1:][right], idx[1:][down]]
    g = coo_matrix((np.ones(len(r), np.int8), (r, c)), shape=(h * w, h * w))
    _, lab = connected_components(g, directed=False)
    lab = lab.reshape(h, w)
    keep = np.flatnonzero(mask.ravel())
    uniq, inv = np.unique(lab.ravel()[keep], return_inverse=True)
    out = np.full(h * w, -1, dtype=np.int64)
    out[keep] = inv
    return len(uniq), out.reshape(h, w)


def object_candidates(depth: np.ndarray, hand: np.ndarray | None, K, rng: np.random.Generator,
                      min_px: int = 8, above_m: float = 0.012) -> list[np.ndarray]:
    """3D point sets (camera coordinates) of the things standing on the desk in one frame: off
    the RANSAC plane, not hand, not touching the image border, split at depth edges."""
    import cv2

    valid = np.isfinite(depth)
    P = _points(depth, K)
    hand = np.zeros_like(valid) if hand is None else hand.astype(bool)
    grow = max(1, int(round(0.02 * depth.shape[1])))
    hand_zone = cv2.dilate(hand.astype(np.uint8), np.ones((2 * grow + 1, 2 * grow + 1), np.uint8)).astype(bool)
    bg = valid & ~hand_zone
    idx = np.flatnonzero(bg)
    if idx.size < 50:
        return []
    sub = rng.choice(idx, min(2000, idx.size), replace=False)
    pl = fit_plane(P.reshape(-1, 3)[sub], rng)
    if pl is None:
        return []
    nv, d = pl
    off = bg & (np.abs(P @ nv + d) > above_m)
    Dz = np.where(valid, depth, 0).astype(np.float32)
    k3 = np.ones((3, 3), np.uint8)
    edge = (cv2.dilate(Dz, k3) - cv2.erode(Dz, k3)) > 0.03
    src = (off & ~edge).astype(np.uint8)
    n, lab = cv2.connectedComponents(src, connectivity=4)
    border = set(np.unique(np.r_[lab[0], lab[-1], lab[:, 0], lab[:, -1]]).tolist())
    touching = set(np.unique(lab[cv2.dilate(hand_zone.astype(np.uint8), k3).astype(bool)]).tolist())
    out = []
    for k in range(1, n):
        if k in border or k in touching:
            continue
        m = lab == k
        if m.sum() >= min_px:
            out.append(P[m])
    return out


def gap(hand_pts: np.ndarray, obj_pts: np.ndarray, q: float = 2.0) -> float:
    """A robust smallest distance between two point sets (the q-th percentile of each hand
    point's nearest object distance): depth noise makes the plain minimum jitter."""
    if len(hand_pts) == 0 or len(obj_pts) == 0:
        return float("nan")
    best = np.full(len(hand_pts), np.inf)
    for s in range(0, len(obj_pts), 512):
        o = obj_pts[s:s + 512]
        d2 = ((hand_pts[:, None, :] - o[None, :, :]) ** 2).sum(-1)
        best = np.minimum(best, d2.min(1))
    return float(np.sqrt(np.percentile(best, q)))


def settle_start(g: np.ndarray, tol: float, near: float, w: int) -> int | None:
    """First frame where the gap is small (at most `near`) and stops closing: it will not drop
    by more than `tol` within the next `w` frames (the hand has arrived, e.g. not a pause on
    the way, which happens farther away)."""
    ok = np.isfinite(g)
    if not ok.any():
        return None
    for f in np.nonzero(ok & (g <= near))[0]:
        if g[f] - np.nanmin(g[f:f + w + 1]) <= tol:
            return int(f)
    return None


def arrival(g: np.ndarray, near: float, w_long: int, tol_long: float, w_short: int, tol_short: float,
            stay: float = np.inf) -> int | None:
    """First frame where the gap is small (at most `near`) and the approach is over: within the
    next `w_short` frames it drops by at most `tol_short` (the fast closing has ended) and rises
    by at most `stay` (the hand stays: a pass close by is not a touch), and within the next
    `w_long` frames it drops by at most `tol_long` (not a pause on the way, which is followed by
    a further approach). After the touch the visible gap still shrinks slowly (the fingers close
    around the object), so "stops closing altogether" comes late at a high frame rate."""
    ok = np.isfinite(g)
    if not ok.any():
        return None
    for f in np.nonzero(ok & (g <= near))[0]:
        short = g[f:f + w_short + 1]
        if (g[f] - np.nanmin(short) <= tol_short and np.nanmax(short) - g[f] <= stay
                and g[f] - np.nanmin(g[f:f + w_long + 1]) <= tol_long):
            return int(f)
    return None


def settle_end(g: np.ndarray, tol: float, near: float, w: int) -> int | None:
    """Last frame where the gap is small (at most `near`) and has not yet opened: it was no
    more than `tol` below its current value within the previous `w` frames (the hand is still
    there)."""
    ok = np.isfinite(g)
    if not ok.any():
        return None
    for b in np.nonzero(ok & (g <= near))[0][::-1]:
        if g[b] - np.nanmin(g[max(0, b - w):b + 1]) <= tol:
            return int(b)
    return None


def gap_opens(g: np.ndarray, start: int, open_m: float, run: int = 2) -> int | None:
    """First frame after `start` where the gap rises more than `open_m` above its plateau (the
    median gap since `start`) and stays there for `run` frames: the hand has let go and backs off."""
    n = len(g)
    for f in range(start + 1, n - run + 1):
        base = g[start:f]
        if not np.isfinite(base).any() or not np.isfinite(g[f:f + run]).all():
            continue
        if (g[f:f + run] > float(np.nanmedian(base)) + open_m).all():
            return f
    return None


def departure(g: np.ndarray, speed: np.ndarray, start: int, lift: float, w: int, run: int = 2) -> int | None:
    """First frame from `start` on where the hand moves off -- `run` consecutive frames faster
    than the clip's median speed (one fast frame is depth noise) -- AND the gap to the object
    opens by more than `lift` within `w` frames: the hand leaving the object it has let go of
    (opening the fingers alone moves the visible hand little)."""
    s = np.asarray(speed, dtype=np.float64)
    ok = np.isfinite(s)
    if not ok.any():
        return None
    fast = ok & (s > float(np.median(s[ok])))
    n = len(g)
    for f in range(max(0, start), n - run + 1):
        if not (fast[f:f + run].all() and np.isfinite(g[f])):
            continue
        ahead = g[f:f + w + 1]
        if np.isfinite(ahead).any() and np.nanmax(ahead) > g[f] + lift:
            return f
    return None


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    out, start = [], None
    for i, v in enumerate(list(mask) + [False]):
        if v and start is None:
            start = i
        elif not v and start is not None:
            out.append((start, i))
            start = None
    return out


def kinematic_events(speed: np.ndarray) -> tuple[int | None, int | None]:
    """Contact at the start of the first slow dwell after the hand first moves fast, separation
    right after the last slow dwell before it last moves fast ("slow": the slowest 30 % of the
    known speeds; "fast": at least the median and not slow)."""
    s = np.asarray(speed, dtype=np.float64)
    ok = np.isfinite(s)
    if ok.sum() < 4:
        return None, None
    slow_thr = float(np.quantile(s[ok], 0.3))
    fast_thr = float(np.median(s[ok]))
    fast = np.nonzero(ok & (s >= fast_thr) & (s > slow_thr))[0]
    if fast.size == 0:
        return None, None
    first, last = int(fast[0]), int(fast[-1])
    slow = ok & (s <= slow_thr)
    dwells = [r for r in _runs(slow) if r[0] > first and r[1] <= last + 1]
    if not dwells:
        return None, None
    return dwells[0][0], min(len(s) - 1, dwells[-1][1])


def frame_gap(depth: np.ndarray, K, hand: np.ndarray, hands: np.ndarray, rng: np.random.Generator,
              max_points: int = 300, step_m: float = 0.02, touch_m: float = 0.008,
              touch_px: float = 2.0, min_px: int = 6, hand_px: int = 1, component: bool = False):
    """One frame's gap from `hand` (its mask) to the nearest thing standing on the desk, less the
    contact tolerance (`touch_m` plus `touch_px` pixels at the hand's depth); <= 0 = touching,
    NaN when it cannot be measured.

    Things: the points more than 12 mm off the desk plane (RANSAC, refitted to its inliers;
    every hand in `hands` left out), split where neighbouring depths jump by more than `step_m`,
    less the components that reach the image border (the forearm and sleeve enter from it; an
    object under the forearm is cut from it by that depth jump).

    Also returns how high the thing nearest to the hand is off the desk (the 5th percentile of
    its points' heights; NaN when not measured): a thing standing on the desk starts just above
    the plane, one held up in the air does not -- and things do not float, so a hand next to a
    lifted thing holds it, even when it hides the thing's top from the camera. `component`: also
    return that thing's pixels (a mask; None when nothing was measured)."""
    import cv2

    nan = (float("nan"), float("nan"), None) if component else (float("nan"), float("nan"))
    valid = np.isfinite(depth)
    P = _points(depth, K)
    k3 = np.ones((3, 3), np.uint8)
    kh = np.ones((2 * hand_px + 1, 2 * hand_px + 1), np.uint8)
    bg = valid & ~cv2.dilate(hands.astype(np.uint8), kh).astype(bool)
    idx = np.flatnonzero(bg)
    if idx.size < 50:
        return nan
    flat = P.reshape(-1, 3)
    pl = refine_plane(flat[bg.ravel()], fit_plane(flat[rng.choice(idx, min(2000, idx.size), replace=False)], rng))
    if pl is None:
        return nan
    nv, d = pl
    height = P @ nv + d
    off = bg & (np.abs(height) > 0.012)
    if step_m > 0:
        _, lab = depth_components(off, np.where(valid, depth, np.nan), step_m)
    else:
        _, lab = cv2.connectedComponents(off.astype(np.uint8), connectivity=4)
        lab = np.where(off, lab, -1)
    border = np.unique(np.r_[lab[0], lab[-1], lab[:, 0], lab[:, -1]])
    keep = off & ~np.isin(lab, border[border >= 0])
    if min_px > 1 and keep.any():
        sizes = np.bincount(lab[keep].ravel(), minlength=int(lab.max()) + 1)
        keep &= np.where(lab >= 0, sizes[np.clip(lab, 0, None)] >= min_px, False)
    sel = np.flatnonzero(keep.ravel())
    if sel.size == 0:
        return nan
    if sel.size > 1500:
        sel = rng.choice(sel, 1500, replace=False)
    O = flat[sel]
    mm = cv2.erode(hand.astype(np.uint8), k3).astype(bool) if hand.sum() > 40 else hand
    H = P[mm & valid]
    if len(H) > max_points:
        H = H[rng.choice(len(H), max_points, replace=False)]
    if len(H) == 0:
        return nan
    px = float(np.median(H[:, 2])) / float(K.fx)
    near = np.full(len(O), np.inf)
    for s0 in range(0, len(O), 512):
        near[s0:s0 + 512] = ((O[s0:s0 + 512, None, :] - H[None, :, :]) ** 2).sum(-1).min(1)
    comp = lab.ravel()[sel[int(np.argmin(near))]]
    hs = np.abs(height.ravel()[(lab.ravel() == comp) & keep.ravel()])
    lifted = float(np.percentile(hs, 5)) if hs.size else float("nan")
    if component:
        return gap(H, O) - (touch_m + touch_px * px), lifted, (lab == comp) & keep
    return gap(H, O) - (touch_m + touch_px * px), lifted


def touch_spans(g: np.ndarray, fps: float, min_s: float = 0.2, bridge: int = 2,
                level: float = 0.0, keep: float = 0.005) -> list[tuple[int, int]]:
    """[start, end) runs where the gap is at most `level`, breaks of up to `bridge` frames
    bridged, and longer breaks too where the gap stays within `keep` of the level (a hand that
    holds on does not let go by half a centimetre of depth noise); runs shorter than `min_s`
    dropped."""
    gi = np.nan_to_num(g, nan=np.inf)
    spans: list[tuple[int, int]] = []
    for a, b in _runs(gi <= level):
        if spans and (a - spans[-1][1] <= bridge or bool(np.all(gi[spans[-1][1]:a] <= level + keep))):
            spans[-1] = (spans[-1][0], b)
        else:
            spans.append((a, b))
    min_len = max(1, int(round(min_s * fps)))
    return [(a, b) for a, b in spans if b - a >= min_len]


def hold_spans(g: np.ndarray, fps: float, touches: list[tuple[int, int]], near_m: float = 0.015,
               hold_s: float = 1.5, rise_m: float = 0.02, min_s: float = 0.2) -> list[tuple[int, int]]:
    """Holds the gap test misses: a hand that grasps a small thing from above hides it, and its
    visible points stay a centimetre or two off the thing's visible sides. A hand that stays
    within `near_m` (beyond the contact tolerance) of a thing for `hold_s` or longer holds it
    (hovering over a thing or resting beside it stays several centimetres off); the hold begins
    and ends where the gap leaves its plateau (its median over the run) by `rise_m`. Runs that
    overlap a touch span are left to it."""
    gi = np.nan_to_num(g, nan=np.inf)
    out = []
    for a, b in touch_spans(g, fps, hold_s, level=near_m):
        if any(x < b and y > a for x, y in touches):
            continue
        thr = float(np.nanmedian(g[a:b])) + rise_m
        while a > 0 and gi[a - 1] <= thr:
            a -= 1
        while b < len(g) and gi[b] <= thr:
            b += 1
        if b - a >= max(1, int(round(min_s * fps))):
            out.append((a, b))
    return out


def merge_spans(spans: list[tuple[int, int]], bridge: int) -> list[tuple[int, int]]:
    """[start, end) spans sorted and joined where they overlap or are at most `bridge` frames apart."""
    out: list[tuple[int, int]] = []
    for a, b in sorted(spans):
        if out and a - out[-1][1] <= bridge:
            out[-1] = (out[-1][0], max(out[-1][1], b))
        else:
            out.append((a, b))
    return out


def extend_spans(spans: list[tuple[int, int]], g: np.ndarray, level: float, bridge: int = 2) -> list[tuple[int, int]]:
    """Each span grown outward over the frames where the gap stays at most `level` (runs of up
    to `bridge` frames above it crossed): hysteresis. A touch is found where the gap reaches the
    contact tolerance, but the hand that touches from the side or wraps around a thing shows
    its visible points a few millimetres farther off while it closes in and before it lets go;
    the contact begins and ends where the gap leaves that band, not where it crosses zero."""
    gi = np.nan_to_num(g, nan=np.inf)
    n = len(gi)
    out = []
    for a, b in spans:
        f, miss = a - 1, 0
        while f >= 0 and miss <= bridge:
            a, miss = (f, 0) if gi[f] <= level else (a, miss + 1)
            f -= 1
        f, miss = b, 0
        while f < n and miss <= bridge:
            b, miss = (f + 1, 0) if gi[f] <= level else (b, miss + 1)
            f += 1
        out.append((a, b))
    return out


def lifted_spans(g: np.ndarray, lifted: np.ndarray, fps: float, lift_m: float = 0.06, near_m: float = 0.04,
                 bridge_s: float = 0.5, min_s: float = 0.2) -> list[tuple[int, int]]:
    """Frames where the thing nearest the hand hangs in the air (its lowest visible point more
    than `lift_m` off the desk) and the hand is within `near_m` of it: things do not float, so
    the hand carries it -- even when it hides most of the thing (a grasp from above, where the
    gap to the visible sliver stays centimetres). Breaks up to `bridge_s` joined; runs shorter
    than `min_s` dropped."""
    li = (np.nan_to_num(lifted, nan=0.0) > lift_m) & (np.nan_to_num(g, nan=np.inf) <= near_m)
    runs = merge_spans(_runs(li), max(1, int(round(bridge_s * fps))))
    return [(a, b) for a, b in runs if b - a >= max(2, int(round(min_s * fps)))]


def still_runs(pos: np.ndarray, fps: float, still_m_s: float = 0.15, dwell_s: float = 0.3) -> list[tuple[int, int]]:
    """[start, end) runs of at least `dwell_s` where the hand (the median of its mask's depth
    points, camera coordinates) moves slower than `still_m_s` (a 3-frame median of the frame to
    frame speed; unknown frames are not still)."""
    from scipy.ndimage import median_filter

    p = np.asarray(pos, dtype=np.float64)
    sp = np.full(len(p), np.inf)
    if len(p) > 1:
        d = np.linalg.norm(np.diff(p, axis=0), axis=1) * float(fps)
        sp[1:] = np.nan_to_num(d, nan=np.inf)
    sp = median_filter(sp, 3, mode="nearest") if len(sp) >= 3 else sp
    k = max(2, int(round(dwell_s * fps)))
    return [(a, b) for a, b in _runs(sp <= still_m_s) if b - a >= k]


def dwell_edges(spans: list[tuple[int, int]], g: np.ndarray, pos: np.ndarray, fps: float, seen_m: float = 0.025,
                still_m_s: float = 0.15, dwell_s: float = 0.3, reach_s: float = 0.3) -> list[tuple[int, int]]:
    """Span edges the gap cannot place, placed by the hand's own stillness: where the gap at a
    span's first (last) frame is above `seen_m` the thing is hidden under the hand there, so the
    contact is the start of the hand's last still dwell ending at most `reach_s` before the span
    (it came down onto the thing, then lifted it), and the separation the end of its first still
    dwell starting at most `reach_s` after it (it set the thing down, then moved off)."""
    gi = np.nan_to_num(g, nan=np.inf)
    runs = still_runs(pos, fps, still_m_s, dwell_s)
    reach = max(1, int(round(reach_s * fps)))
    out = []
    for a, b in spans:
        if gi[a] > seen_m:
            before = [r for r in runs if r[1] <= a + 1]
            if before and a - before[-1][1] <= reach:
                a = min(a, before[-1][0])
        if gi[b - 1] > seen_m:
            after = [r for r in runs if r[0] >= b - 1]
            if after and after[0][0] - b <= reach:
                b = max(b, after[0][1])
        out.append((a, b))
    return out


@dataclass(frozen=True)
class HandRule:
    """The per-hand contact rule's settings (module doc, 5.); gaps beyond the contact tolerance."""

    min_touch_s: float = 0.2
    hold_mm: float = 15.0
    hold_s: float = 1.5
    hold_rise_mm: float = 20.0
    band_mm: float = 8.0             # hysteresis: a touch lasts while the gap stays within this
    lift_mm: float = 60.0            # a thing this far off the desk is in the air
    lift_near_mm: float = 40.0       # ... and a hand this close to it carries it
    seen_mm: float = 25.0            # a span edge farther than this from any thing: hidden, use the dwell
    still_m_s: float = 0.15          # the hand is still below this speed ...
    dwell_s: float = 0.3             # ... for at least this long


def hand_spans(g: np.ndarray, lifted: np.ndarray, pos: np.ndarray | None, fps: float,
               rule: HandRule = HandRule()) -> list[tuple[int, int]]:
    """One hand's [contact, separation) spans from its per-frame gap (less the contact
    tolerance), the height of the thing nearest to it and its own position (module doc, 5.):
    touches, holds from above and carried things, joined, grown over the gap's contact band,
    and edges the gap cannot see placed by the hand's dwell."""
    touches = touch_spans(g, fps, rule.min_touch_s)
    spans = touches + hold_spans(g, fps, touches, rule.hold_mm / 1000.0, rule.hold_s, rule.hold_rise_mm / 1000.0,
                                 rule.min_touch_s)
    spans += [(a, b) for a, b in lifted_spans(g, lifted, fps, rule.lift_mm / 1000.0, rule.lift_near_mm / 1000.0)
              if not any(x < b and y > a for x, y in touches)]     # a touch places its own edges
    spans = merge_spans(extend_spans(merge_spans(spans, 2), g, rule.band_mm / 1000.0), 2)
    if pos is not None and len(spans):
        spans = merge_spans(dwell_edges(spans, g, pos, fps, rule.seen_mm / 1000.0, rule.still_m_s, rule.dwell_s), 2)
    min_len = max(1, int(round(rule.min_touch_s * fps)))
    return [(int(a), int(b)) for a, b in spans if b - a >= min_len]


# ---- the backend ------------------------------------------------------------------------------

_CURVES: "OrderedDict[str, tuple]" = OrderedDict()   # the per-hand curves of recent clips (a few KB each)
_CURVES_MAX = 64

class HeuristicBackend(Backend):
    name = "heuristic"
    # one version for both rules, in the provenance and in the cache key (answers of another
    # version are never replayed): change it whenever either rule changes
    model = "geometry-v5"
    simulated = False

    def __init__(self, plateau_mm: float = 4.0, near_mm: float = 45.0, settle_s: float = 0.3, open_mm: float = 15.0,
                 arrive_s: float = 0.1, arrive_mm_s: float = 40.0, arrive_tol_mm: float = 20.0, stay_mm: float = 15.0,
                 max_points: int = 300, snapshot_mm: float = 60.0, match_mm: float = 50.0, snapshot_tries: int = 15,
                 seed: int = 0, touch_mm: float = 8.0, touch_px: float = 2.0, min_touch_s: float = 0.2,
                 step_mm: float = 20.0, min_px: int = 6, hold_mm: float = 15.0, hold_s: float = 1.5,
                 hold_rise_mm: float = 20.0, band_mm: float = 8.0, lift_mm: float = 60.0, lift_near_mm: float = 40.0,
                 seen_mm: float = 25.0, still_m_s: float = 0.15, dwell_s: float = 0.3):
        self.plateau_mm = float(plateau_mm)
        self.near_mm = float(near_mm)
        self.settle_s = float(settle_s)
        self.open_mm = float(open_mm)
        self.arrive_s = float(arrive_s)
        self.arrive_mm_s = float(arrive_mm_s)
        self.arrive_tol_mm = float(arrive_tol_mm)
        self.stay_mm = float(stay_mm)
        self.max_points = int(max_points)
        self.snapshot_mm = float(snapshot_mm)    # the object re-found near each event (module doc, 2.); 0 = off
        self.match_mm = float(match_mm)
        self.snapshot_tries = int(snapshot_tries)
        self.seed = int(seed)
        self.touch_mm = float(touch_mm)
        self.touch_px = float(touch_px)
        self.step_mm = float(step_mm)            # a depth jump that splits things (frame_gap)
        self.min_px = int(min_px)                # smaller things are depth speckle (frame_gap)
        self.rule = HandRule(float(min_touch_s), float(hold_mm), float(hold_s), float(hold_rise_mm), float(band_mm),
                             float(lift_mm), float(lift_near_mm), float(seen_mm), float(still_m_s), float(dwell_s))
        self.ctx: ClipContext | None = None
        self._est: HeuristicEstimate | None = None
        self._hand_iv: dict[str, list[tuple[int, int]]] = {}

    def params(self) -> dict:
        return {"plateau_mm": self.plateau_mm, "near_mm": self.near_mm, "settle_s": self.settle_s, "open_mm": self.open_mm,
                "arrive_s": self.arrive_s, "arrive_mm_s": self.arrive_mm_s, "arrive_tol_mm": self.arrive_tol_mm, "stay_mm": self.stay_mm,
                "max_points": self.max_points, "snapshot_mm": self.snapshot_mm, "match_mm": self.match_mm, "snapshot_tries": self.snapshot_tries,
                "seed": self.seed}

    def bind(self, ctx: ClipContext) -> None:
        self.ctx = ctx
        self._est = None
        self._hand_iv = {}

    def cache_scope(self) -> str:
        if self.ctx is None:
            return ""
        clip, tr = self.ctx.clip, self.ctx.track
        key = clip.content_key() if hasattr(clip, "content_key") else str(getattr(clip, "path", ""))
        tkey = (getattr(tr, "params", {}) or {}).get("cache_key", "") if tr is not None else ""
        # the version and the per-hand rule's settings keep cached answers of another rule from being replayed
        rule = ",".join(f"{v:g}" for v in vars(self.rule).values())
        return (f"{key}:{tkey}:{getattr(tr, 'mode', '')}:{self.model}:touch{self.touch_mm:g}/{self.touch_px:g}/"
                f"{self.step_mm:g}/{self.min_px}:{rule}")

    # ---- the whole-clip estimate --------------------------------------------------------------
    def estimate(self) -> HeuristicEstimate:
        if self._est is None:
            self._est = self._compute()
        return self._est

    def _pose(self, i: int):
        T = getattr(self.ctx.track, "cam0_from_cam", None)
        if T is None or not np.all(np.isfinite(T[i])):
            return np.eye(4)
        return T[i]

    def _hand_points(self, i: int, rng: np.random.Generator) -> np.ndarray:
        """The hand's points (eroded mask, valid depth, at most max_points), camera coordinates of i."""
        import cv2

        from ..hands import frame_mask

        clip, tr = self.ctx.clip, self.ctx.track
        m = frame_mask(clip, tr, i)
        if m is None or not m.any():
            return np.empty((0, 3))
        m = cv2.erode(m.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool) if m.sum() > 40 else m
        D = clip.depth(i)
        sel = m & np.isfinite(D)
        P = _points_at(D, clip.intrinsics, sel)
        if len(P) > self.max_points:
            P = P[rng.choice(len(P), self.max_points, replace=False)]
        return P

    def _objects(self, i: int, rng: np.random.Generator) -> list[dict]:
        """The object candidates standing on the desk in frame i: points (camera coordinates of
        i, at most 1500) and the frame they come from."""
        from ..hands import frame_mask

        clip, tr = self.ctx.clip, self.ctx.track
        out = []
        for c in object_candidates(clip.depth(i), frame_mask(clip, tr, i), clip.intrinsics, rng):
            if len(c) > 1500:
                c = c[rng.choice(len(c), 1500, replace=False)]
            out.append({"frame": i, "points": c})
        return out

    def _in_frame(self, obj: dict, t: int) -> np.ndarray:
        """The object's points in frame t's camera coordinates (by the track's ego-motion)."""
        T = np.linalg.inv(self._pose(t)) @ self._pose(obj["frame"])
        return obj["points"] @ T[:3, :3].T + T[:3, 3]

    def _gap_curves(self, objs: list[dict], hands: list[np.ndarray]) -> list[np.ndarray]:
        """Per object, the hand-object gap in every frame (NaN without hand points)."""
        n = len(hands)
        curves = [np.full(n, np.nan) for _ in objs]
        for t in range(n):
            if len(hands[t]):
                for k, o in enumerate(objs):
                    curves[k][t] = gap(hands[t], self._in_frame(o, t))
        return curves

    def _snapshot(self, obj: dict, g: np.ndarray, frames, hands: list[np.ndarray], rng) -> tuple[dict, np.ndarray] | None:
        """The same object found again in the first of `frames` where the hand is at least
        `snapshot_mm` from it and it stands clear in the picture (the candidate nearest to where
        the track puts `obj`, within `match_mm`; at most `snapshot_tries` frames are tried), with
        its gap curve; None if there is no such frame."""
        far = self.snapshot_mm / 1000.0
        tries = 0
        for f in frames:
            if not (np.isfinite(g[f]) and g[f] >= far):
                continue
            tries += 1
            if tries > self.snapshot_tries:
                return None
            cands = self._objects(f, rng)      # none when the arm or hand still touches it in the picture
            if not cands:
                continue
            ref = self._in_frame(obj, f).mean(axis=0)
            d = [np.linalg.norm(c["points"].mean(axis=0) - ref) for c in cands]
            k = int(np.argmin(d))
            if d[k] <= self.match_mm / 1000.0:
                return cands[k], self._gap_curves([cands[k]], hands)[0]
        return None

    def _compute(self) -> HeuristicEstimate:
        if self.ctx is None:
            raise RuntimeError("heuristic backend used before bind()")
        clip, tr = self.ctx.clip, self.ctx.track
        speed = np.asarray(tr.speed, dtype=np.float64) if tr is not None else np.full(clip.num_frames, np.nan)
        kc, ks = kinematic_events(speed)
        if not clip.has_depth or tr is None or getattr(tr, "mode", "3d") != "3d":
            return HeuristicEstimate(kc, ks, "kinematics" if kc is not None else "none",
                                     notes=["no depth: kinematic dwells"])
        rng = np.random.default_rng(self.seed)
        n = clip.num_frames
        detected = np.asarray(tr.hand_detected, dtype=bool)
        hands = [self._hand_points(i, rng) if detected[i] else np.empty((0, 3)) for i in range(n)]
        first, last = self._objects(0, rng), self._objects(n - 1, rng)
        c_first, c_last = self._gap_curves(first, hands), self._gap_curves(last, hands)
        notes: list[str] = []
        W = max(2, int(round(self.settle_s * clip.fps)))

        def best(gs: list[np.ndarray], lo: int, hi: int) -> int | None:
            """Index of the candidate the hand comes closest to within [lo, hi)."""
            mins = [np.nanmin(g[lo:hi]) if np.isfinite(g[lo:hi]).any() else np.inf for g in gs]
            return int(np.argmin(mins)) if mins and np.isfinite(min(mins)) else None

        contact = lift = separation = None
        k0 = best(c_first, 0, n)
        g0 = g1 = None
        if k0 is not None:
            g0 = c_first[k0]
            contact = self._contact(g0, W, clip.fps)
            if contact is not None and self.snapshot_mm > 0:
                snap = self._snapshot(first[k0], g0, range(contact - 1, -1, -1), hands, rng)
                if snap is not None:
                    c2 = self._contact(snap[1], W, clip.fps)
                    if c2 is not None:
                        contact, g0 = c2, snap[1]
                        notes.append(f"contact measured to the object as seen in frame {snap[0]['frame']}")
            if contact is not None:
                up = np.nonzero(np.nan_to_num(g0[contact + 1:], nan=-1) > g0[contact] + 0.015)[0]   # the hand has left the spot
                lift = contact + 1 + int(up[0]) if up.size else contact + 1
        else:
            notes.append("no object in the first frame")
        lo = lift if lift is not None else 0
        k1 = best(c_last, lo, n)
        if k1 is not None:
            g1 = c_last[k1]
            separation = self._separation(g1, lo, W, notes)
            if separation is not None and self.snapshot_mm > 0:
                snap = self._snapshot(last[k1], g1, range(separation, n), hands, rng)
                if snap is not None:
                    s2 = self._separation(snap[1], lo, W, [])
                    if s2 is not None:
                        separation, g1 = s2, snap[1]
                        notes.append(f"separation measured to the object as seen in frame {snap[0]['frame']}")
        else:
            notes.append("no object in the last frame")
        if contact is None:
            contact = kc
            notes.append("contact from kinematics")
        if separation is None or (contact is not None and separation <= contact):
            separation = ks if ks is not None and (contact is None or ks > contact) else None
            notes.append("separation from kinematics")
        fallback = any(x.startswith(("no object", "contact from", "separation from")) for x in notes)
        src = "geometry" if not fallback else ("geometry+kinematics" if g0 is not None or g1 is not None else "kinematics")
        return HeuristicEstimate(contact, separation, src, g0, g1, notes)

    def _contact(self, g: np.ndarray, W: int, fps: float) -> int | None:
        ws = max(1, int(round(self.arrive_s * fps)))
        return arrival(g, self.near_mm / 1000.0, W, self.arrive_tol_mm / 1000.0, ws, self.arrive_mm_s / 1000.0 * ws / fps,
                       self.stay_mm / 1000.0)

    def _separation(self, g1: np.ndarray, lo: int, W: int, notes: list[str]) -> int | None:
        tol, near = self.plateau_mm / 1000.0, self.near_mm / 1000.0
        g1c = g1.copy()
        g1c[:lo] = np.nan
        placed = settle_start(g1c, tol, near, W)        # the object is down, the hand still on it
        dep = gap_opens(g1c, placed, self.open_mm / 1000.0) if placed is not None else None
        if dep is not None:
            # the hand is still on the placed object later on (the gap came back down: the
            # first opening was a wobble of the plateau, e.g. ego-motion error): the
            # separation is after the LAST such frame -- the hand never returns once it let go
            b = settle_end(g1c, tol, near, W)
            if b is not None and b + 1 > dep:
                dep = b + 1
        if dep is None:
            b = settle_end(g1c, tol, near, W)
            dep = None if b is None else b + 1
            if dep is not None:
                notes.append("separation where the gap opens (no clear departure)")
        return None if dep is None else int(min(len(g1) - 1, dep))

    # ---- answering ------------------------------------------------------------------------------
    def after(self, event: str, frame: int) -> bool:
        """Is `frame` judged to be after `event` (in contact / separated)?"""
        est = self.estimate()
        t = est.contact if event == "contact" else est.separation
        if t is None:
            return False
        return frame >= t

    # ---- one hand, several interactions (module doc, 5.-6.) ------------------------------------
    def _hand_mask(self, i: int, hand: str) -> np.ndarray | None:
        clip, tr = self.ctx.clip, self.ctx.track
        if hand in getattr(clip, "hand_mask_files", {}):
            return clip.mask(i, hand)
        if (getattr(tr, "diagnostics", None) or {}).get("hand") == hand and not getattr(tr, "hands", None):
            from ..hands import frame_mask

            return frame_mask(clip, tr, i)
        return None

    def _hand_speed(self, hand: str) -> np.ndarray:
        tr = self.ctx.track
        hands = getattr(tr, "hands", None) or {}
        if hand in hands:
            return np.asarray(hands[hand].speed, dtype=np.float64)
        return np.asarray(tr.speed, dtype=np.float64)

    def _geometric_gaps(self, hand: str) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """Per frame: the gap from `hand` to the nearest thing standing on the desk, less the
        contact tolerance of that frame (`touch_mm` + `touch_px` pixels at the hand's depth: the
        visible gap of a touching hand is a few pixels, whatever the resolution; <= 0 =
        touching), how high that thing is off the desk, and the hand's position (the median of
        its mask's depth points, camera coordinates); NaN without hand points. None when the
        clip has no depth or no mask of this hand."""
        clip, tr = self.ctx.clip, self.ctx.track
        if not clip.has_depth or (tr is not None and getattr(tr, "mode", "3d") != "3d"):
            return None
        if self._hand_mask(0, hand) is None and not (hand in getattr(clip, "hand_mask_files", {})):
            return None
        # every method run on a clip binds the judge anew (evaluate: egoloc, then the published
        # method): the curves, its costly part, are measured once per clip, hand and setting
        memo = f"{self.cache_scope()}:{hand}:{self.max_points}:{self.seed}"
        if memo in _CURVES:
            _CURVES.move_to_end(memo)
            return _CURVES[memo]
        rng = np.random.default_rng(self.seed)
        out = np.full((clip.num_frames, 2), np.nan)
        pos = np.full((clip.num_frames, 3), np.nan)
        for t in range(clip.num_frames):
            m = self._hand_mask(t, hand)
            if m is None or not m.any():
                continue
            U = clip.mask(t) if clip.mask_files else m
            D = clip.depth(t)
            out[t] = frame_gap(D, clip.intrinsics, m, m if U is None else (U | m), rng,
                               self.max_points, self.step_mm / 1000.0,
                               self.touch_mm / 1000.0, self.touch_px, self.min_px)
            sel = m.astype(bool) & np.isfinite(D)
            if sel.sum() >= 5:
                pos[t] = np.median(_points_at(D, clip.intrinsics, sel), axis=0)
        _CURVES[memo] = (out[:, 0], out[:, 1], pos)
        while len(_CURVES) > _CURVES_MAX:
            _CURVES.popitem(last=False)
        return _CURVES[memo]

    def hand_intervals(self, hand: str) -> list[tuple[int, int]]:
        """The [contact, separation) spans of `hand` this judge sees (module doc, 5.); a span still
        open at the last frame ends at the clip's length."""
        if hand in self._hand_iv:
            return self._hand_iv[hand]
        clip, tr = self.ctx.clip, self.ctx.track
        n = clip.num_frames
        g = self._geometric_gaps(hand)
        spans: list[tuple[int, int]] = []
        if g is not None:
            spans = hand_spans(g[0], g[1], g[2], clip.fps, self.rule)
        else:                                   # one interaction per scene, from that hand's dwells
            speed = self._hand_speed(hand)
            cuts = [0] + [int(c) for c in (getattr(tr, "cuts", None) or []) if 0 < int(c) < n] + [n]
            for lo, hi in zip(cuts, cuts[1:]):
                c, s = kinematic_events(speed[lo:hi])
                if c is not None and s is not None and s > c:
                    spans.append((lo + c, lo + s))
        self._hand_iv[hand] = spans
        return spans

    def _hand_after(self, event: str, frames, hand: str) -> list[bool]:
        spans = self.hand_intervals(hand)
        evs = [a if event == "contact" else b for a, b in spans if event == "contact" or b < self.ctx.clip.num_frames]
        if not evs:
            return [False] * len(frames)
        mid = (min(frames) + max(frames)) / 2
        t = min(evs, key=lambda f: (abs(f - mid), f))
        return [int(f) >= t for f in frames]

    def _in_contact(self, frame: int, hand: str) -> bool:
        return any(a <= frame < b for a, b in self.hand_intervals(hand))

    def _complete_hand(self, req: VLMRequest) -> VLMReply:
        hand = str(req.hand)
        if req.kind == "pair":
            a, b = (self._in_contact(int(f), hand) for f in req.frames[:2])
            text = "contact" if (b and not a) else "separation" if (a and not b) else "neither"
        elif req.kind == "tile":
            after = self._hand_after(req.event, req.frames, hand)
            text = str(next((k + 1 for k, v in enumerate(after) if v), -1))
        else:
            text = "yes" if self._hand_after(req.event, req.frames[:1], hand)[0] else "no"
        return VLMReply(text=text, prompt_tokens=0, completion_tokens=0)

    def _visible(self, frame: int, hand: str | None) -> bool:
        """Whether the hand was found in this frame (its mask, else the track's detection)."""
        if hand is not None:
            m = self._hand_mask(frame, hand)
            if m is not None:
                return bool(m.any())
            hands = getattr(self.ctx.track, "hands", None) or {}
            if hand in hands:
                return bool(np.asarray(hands[hand].hand_detected)[frame])
        tr = self.ctx.track
        return tr is None or bool(np.asarray(tr.hand_detected)[frame])

    def held_name(self, frame: int, hand: str | None) -> str:
        """"<colour> object": the colour word of the thing nearest the hand in this frame (rule 7)."""
        from ..colors import color_name
        from ..hands import frame_mask

        clip = self.ctx.clip
        m = self._hand_mask(frame, hand) if hand is not None else None
        if m is None:
            m = frame_mask(clip, self.ctx.track, frame)
        if m is None or not m.any() or not clip.has_depth or clip.intrinsics is None:
            return "object"
        U = clip.mask(frame) if clip.mask_files else m
        rng = np.random.default_rng([self.seed, int(frame)])
        out = frame_gap(clip.depth(frame), clip.intrinsics, m, m if U is None else (U | m), rng, self.max_points,
                        self.step_mm / 1000.0, self.touch_mm / 1000.0, self.touch_px, self.min_px, component=True)
        thing = out[2]
        if thing is None or not thing.any():
            return "object"
        rgb = clip.read_frames([frame])[frame]
        return f"{color_name(rgb[thing].reshape(-1, 3).mean(axis=0))} object"

    def _complete_frames(self, req: VLMRequest) -> VLMReply:
        hand = getattr(req, "hand", None)
        lines = []
        for k, f in enumerate(req.frames, 1):
            f = int(f)
            if not self._visible(f, hand):
                lines.append(f"{k}: not visible")
                continue
            held = self._in_contact(f, hand) if hand is not None else \
                (self.after("contact", f) and not self.after("separation", f))
            lines.append(f"{k}: holding {self.held_name(f, hand)}" if held else f"{k}: free")
        return VLMReply(text="\n".join(lines), prompt_tokens=0, completion_tokens=0)

    def complete(self, req: VLMRequest) -> VLMReply:
        if req.kind == "frames":
            return self._complete_frames(req)
        if getattr(req, "hand", None) is not None:
            return self._complete_hand(req)
        if req.kind == "pair":   # in contact = after the contact and not yet after the separation
            a, b = (self.after("contact", int(f)) and not self.after("separation", int(f)) for f in req.frames[:2])
            text = "contact" if (b and not a) else "separation" if (a and not b) else "neither"
            return VLMReply(text=text, prompt_tokens=0, completion_tokens=0)
        if req.kind == "tile":
            for k, f in enumerate(req.frames):
                if self.after(req.event, int(f)):
                    return VLMReply(text=str(k + 1), prompt_tokens=0, completion_tokens=0)
            return VLMReply(text="-1", prompt_tokens=0, completion_tokens=0)
        return VLMReply(text="yes" if self.after(req.event, int(req.frames[0])) else "no",
                        prompt_tokens=0, completion_tokens=0)
