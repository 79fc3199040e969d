"""Self-adaptive sampling (paper Sec. III-C): pure functions on the per-frame hand-speed array.

The hand moves slowly when it touches or lets go of an object, so the slowest frames of the
right segment are good first guesses ("keyframes"); one of them, drawn uniformly, is the anchor,
and the N_adj^2 - 1 frames around it complete the grid.

The "adaptive" sampling (the default of `LocateConfig`, not in the paper) adds `grid_stride`
(tiles spaced to span a fixed time), `strided_frames`, `slow_run_edge` (a keyframe moved to the
edge of its dwell) and `valley_keyframes` (keyframes as distinct speed valleys).

Conventions used by every function here:
- a segment is a half-open frame range ``[lo, hi)``;
- ``speed`` is float (N,), NaN where unknown. An unknown speed is never treated as slow: NaN frames
  are never keyframes and never pass a speed test;
- when a segment holds no frame with a known speed (or none slower than a threshold), keyframes
  fall back to ``n_key`` frames spread uniformly over the segment, and the returned
  `Keyframes.fallback` says so (it is recorded in result.json).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

N_ADJ_RANGE = (2, 4)


@dataclass(frozen=True)
class Keyframes:
    """The keyframe set of one sampling round."""

    frames: tuple[int, ...]         # sorted frame indices
    lo: int                         # the segment they were drawn from, [lo, hi)
    hi: int
    fallback: str | None = None     # None, "uniform: no known speed", "uniform: none slower" ...

    def to_dict(self) -> dict:
        return {"frames": list(self.frames), "segment": [self.lo, self.hi], "fallback": self.fallback}


# ---- segments -------------------------------------------------------------------------------

def contact_segment(num_frames: int) -> tuple[int, int]:
    """The first half of the clip, where the paper looks for contact keyframes (at least 1 frame)."""
    return 0, max(1, min(num_frames, (num_frames + 1) // 2))


def separation_segment(num_frames: int, contact: int) -> tuple[int, int]:
    """The segment after the final contact estimate (empty when the contact is the last frame)."""
    return min(num_frames, contact + 1), num_frames


def active_span(speed: np.ndarray) -> tuple[int, int]:
    """``[first, last + 1)`` of the frames where the hand moves faster than the clip's median
    known speed: the part of the clip between the hand's first and last real movement.

    Why: the paper's premise is that the hand is slow at contact and separation and moves in the
    stages around them; a hand resting before it first reaches out (or after it has withdrawn)
    is slow too, but no interaction happens there. Returns (0, n) when nothing moves."""
    s = np.asarray(speed, dtype=np.float64)
    n = len(s)
    ok = np.isfinite(s)
    if not ok.any():
        return 0, n
    med = float(np.median(s[ok]))
    moving = np.nonzero(ok & (s > med))[0]
    if moving.size == 0:
        return 0, n
    return int(moving[0]), int(moving[-1]) + 1


def clip_to(seg: tuple[int, int], span: tuple[int, int]) -> tuple[int, int]:
    """`seg` intersected with `span`, or `seg` itself when they do not overlap."""
    lo, hi = max(seg[0], span[0]), min(seg[1], span[1])
    return (lo, hi) if lo < hi else seg


def past_contact_valley(speed: np.ndarray, contact: int, mu_vel: float) -> int:
    """The first frame after `contact` where the hand is no longer slow (speed above the slowest
    `mu_vel` of the clip): the end of the contact's own low-speed valley.

    Why: the hand is slowest AT the contact and stays slow while it closes its grip, so the
    slowest frames "after the contact" would otherwise be the grip itself, not the release.
    Separation keyframes are drawn from here on (the grid may still show any frame after the
    contact). Returns contact + 1 when the hand never speeds up again (a brief touch)."""
    s = np.asarray(speed, dtype=np.float64)
    thr = slow_threshold(s, mu_vel)
    n = len(s)
    if not np.isfinite(thr):
        return min(n, contact + 1)
    after = np.nonzero(np.isfinite(s[contact + 1:]) & (s[contact + 1:] > thr))[0]
    if after.size == 0:
        return min(n, contact + 1)
    return int(contact + 1 + after[0])


def after_segment(estimate: int, lo: int, hi: int, num_frames: int) -> tuple[int, int]:
    """Re-sampling segment after a visual "no" at `estimate` (paper Sec. III-E: the event must be
    later): ``[estimate + 1, hi)`` of the stage segment; if that is empty, up to the clip end."""
    start = max(lo, estimate + 1)
    if start < hi:
        return start, hi
    return min(estimate + 1, num_frames), num_frames


# ---- keyframes ------------------------------------------------------------------------------

def _uniform(lo: int, hi: int, n: int) -> tuple[int, ...]:
    if hi <= lo:
        return ()
    return tuple(sorted({int(round(x)) for x in np.linspace(lo, hi - 1, num=min(n, hi - lo))}))


def keyframes(speed: np.ndarray, lo: int, hi: int, n_key: int = 4, *,
              slower_than: float | None = None, exclude: tuple[int, ...] = ()) -> Keyframes:
    """The `n_key` slowest frames with a known speed in ``[lo, hi)`` (ties: earlier frame first).

    `slower_than` keeps only frames strictly slower than that speed (the re-sampling after a speed
    "no"); `exclude` drops frames already tried. Falls back to uniform frames of the segment when
    nothing qualifies (see the module docstring)."""
    speed = np.asarray(speed, dtype=np.float64)
    n = len(speed)
    lo, hi = max(0, int(lo)), min(n, int(hi))
    if hi <= lo:
        return Keyframes((), lo, hi, "empty segment")
    idx = np.arange(lo, hi)
    s = speed[lo:hi]
    ok = np.isfinite(s)
    if exclude:
        ok &= ~np.isin(idx, np.asarray(exclude, dtype=np.int64))
    if slower_than is not None:
        if not np.isfinite(slower_than):
            ok &= False
        else:
            ok &= s < slower_than
    if not ok.any():
        why = "no known speed" if not np.isfinite(s).any() else (
            "none slower" if slower_than is not None else "none left")
        pool = [f for f in _uniform(lo, hi, n_key + len(exclude)) if f not in exclude] or list(_uniform(lo, hi, n_key))
        return Keyframes(tuple(pool[:n_key]), lo, hi, f"uniform: {why}")
    cand, cs = idx[ok], s[ok]
    order = np.lexsort((cand, cs))           # by speed, then by frame
    chosen = np.sort(cand[order[:n_key]])
    return Keyframes(tuple(int(f) for f in chosen), lo, hi, None)


def draw_anchor(kf: Keyframes, rng: np.random.Generator) -> int:
    """An anchor drawn uniformly from the keyframes (paper: uniform sampling on I_key)."""
    if not kf.frames:
        raise ValueError("no keyframes to draw an anchor from")
    return int(kf.frames[int(rng.integers(len(kf.frames)))])


def adjacent_frames(anchor: int, n_adj: int, lo: int, hi: int) -> list[int]:
    """The N_adj^2 consecutive frames around `anchor`, sorted, clamped to ``[lo, hi)``.

    The window is symmetric about the anchor: (k-1)//2 frames before it and k-1-(k-1)//2 after
    (k = N_adj^2). For an even k the extra frame goes AFTER the anchor (k=4: 1 before, 2 after, the
    anchor is tile 2; k=9: the anchor is tile 5 as in the paper's Fig. 2; k=16: 7 before, 8
    after). At a clip or segment end the window slides inward (no duplicates, constant time);
    a range shorter than k yields all its frames."""
    if not N_ADJ_RANGE[0] <= n_adj <= N_ADJ_RANGE[1]:
        raise ValueError(f"n_adj must be in {N_ADJ_RANGE[0]}..{N_ADJ_RANGE[1]} (got {n_adj})")
    lo, hi = int(lo), int(hi)
    if hi <= lo:
        return []
    anchor = min(max(int(anchor), lo), hi - 1)
    k = n_adj * n_adj
    if hi - lo <= k:
        return list(range(lo, hi))
    start = anchor - (k - 1) // 2
    start = max(lo, min(start, hi - k))
    return list(range(start, start + k))


# ---- speed discriminator --------------------------------------------------------------------

def slow_threshold(speed: np.ndarray, mu_vel: float) -> float:
    """The speed below which a frame is among the slowest `mu_vel` fraction of the known speeds
    (NaN when no speed is known)."""
    s = np.asarray(speed, dtype=np.float64)
    s = s[np.isfinite(s)]
    if s.size == 0:
        return float("nan")
    return float(np.quantile(s, float(mu_vel), method="lower"))


def is_slow(speed: np.ndarray, frame: int, mu_vel: float) -> bool:
    """Paper Sec. III-E speed discriminator: is the speed at `frame` within the slowest
    `mu_vel` of the clip's known speeds? An unknown speed is not slow."""
    v = float(np.asarray(speed, dtype=np.float64)[frame])
    thr = slow_threshold(speed, mu_vel)
    return bool(np.isfinite(v) and np.isfinite(thr) and v <= thr)


def uniform_frames(lo: int, hi: int, k: int) -> list[int]:
    """`k` frames spread evenly over ``[lo, hi)`` including both ends (fewer if the range is
    shorter): the T-PIVOT and Greedy grids."""
    return list(_uniform(lo, hi, k))


# ---- adaptive sampling (sampling="adaptive"; not in the paper) -------------------------------

def grid_stride(fps: float, k: int, span_s: float) -> int:
    """Frames between consecutive tiles so that a grid of `k` tiles spans about `span_s` seconds:
    ``max(1, round(span_s * fps / (k - 1)))``. At 5 FPS (and for big grids) this is 1, i.e. the
    paper's consecutive frames; at 30 FPS with k=4 and 0.4 s it is 4."""
    if k <= 1 or not span_s or span_s <= 0 or not np.isfinite(fps) or fps <= 0:
        return 1
    return max(1, int(round(float(span_s) * float(fps) / (k - 1))))


def strided_frames(anchor: int, k: int, stride: int, lo: int, hi: int, *, before: int | None = None) -> list[int]:
    """`k` frames spaced `stride` apart with `anchor` among them, `before` of them before it
    (default: the layout of `adjacent_frames`, (k-1)//2 before), slid inside ``[lo, hi)``.
    When the range is shorter than the grid's span the stride shrinks (down to 1; a range
    shorter than k yields all its frames). Sorted, no duplicates."""
    lo, hi = int(lo), int(hi)
    if hi <= lo:
        return []
    if hi - lo <= k:
        return list(range(lo, hi))
    stride = max(1, min(int(stride), (hi - lo - 1) // (k - 1)))
    b = (k - 1) // 2 if before is None else min(max(0, int(before)), k - 1)
    anchor = min(max(int(anchor), lo), hi - 1)
    start = anchor - b * stride
    start = max(lo, min(start, hi - 1 - (k - 1) * stride))
    return [start + j * stride for j in range(k)]


def slow_run_edge(speed: np.ndarray, frame: int, thr: float, side: str, lo: int = 0, hi: int | None = None,
                  gap: int = 0) -> int:
    """The first (`side="start"`) or last (`side="end"`) frame of the run of slow frames (known
    speed <= `thr`) that contains `frame`, within ``[lo, hi)``. Up to `gap` consecutive frames
    that are not slow may interrupt the run (speed noise inside a dwell). A `frame` that is not
    slow itself is its own run. NaN speeds end a run."""
    s = np.asarray(speed, dtype=np.float64)
    hi = len(s) if hi is None else int(hi)
    lo = int(lo)
    f = int(frame)
    if not (lo <= f < hi) or not np.isfinite(thr):
        return f

    def slow(i: int) -> bool:
        return bool(np.isfinite(s[i]) and s[i] <= thr)

    if not slow(f):
        return f
    step = -1 if side == "start" else 1
    edge, i, misses = f, f + step, 0
    while lo <= i < hi:
        if slow(i):
            edge, misses = i, 0
        elif np.isfinite(s[i]) and misses < gap:
            misses += 1
        else:
            break
        i += step
    return edge


def valley_keyframes(speed: np.ndarray, lo: int, hi: int, n_key: int = 4, *, min_gap: int = 1,
                     slower_than: float | None = None, exclude: tuple[int, ...] = ()) -> Keyframes:
    """Like `keyframes`, but with non-maximum suppression: the slowest frame, then the slowest
    frame at least `min_gap` frames from every one already chosen, and so on: distinct speed
    valleys instead of `n_key` neighbours inside one dwell. ``min_gap <= 1`` is `keyframes`."""
    if min_gap <= 1:
        return keyframes(speed, lo, hi, n_key, slower_than=slower_than, exclude=exclude)
    base = keyframes(speed, lo, hi, hi - lo if hi > lo else 1, slower_than=slower_than, exclude=exclude)
    if base.fallback is not None or not base.frames:
        kf = keyframes(speed, lo, hi, n_key, slower_than=slower_than, exclude=exclude)
        return kf
    s = np.asarray(speed, dtype=np.float64)
    cand = sorted(base.frames, key=lambda f: (s[f], f))
    chosen: list[int] = []
    for f in cand:
        if all(abs(f - c) >= min_gap for c in chosen):
            chosen.append(f)
            if len(chosen) == n_key:
                break
    return Keyframes(tuple(sorted(chosen)), base.lo, base.hi, None)
