"""Where in a long recording a hand may touch or let go of something, from its speed curve alone.

Pure functions of one hand's speed array (NaN where unknown) and the frame rate. Every window is
in seconds, so the same settings hold for a 200-frame clip and a 20000-frame recording.

- `smooth_speed`: a centred running median (spikes of tracking noise) then a running mean, each
  `smooth_s` long, over the known frames; unknown frames stay unknown.
- `motion_runs`: the hand's fast movements -- maximal runs where the smoothed speed exceeds the
  "fast" level -- with hysteresis: a run starts above `fast` and ends below `slow`; runs shorter
  than `min_run_s` are dropped, runs closer than `merge_gap_s` are one. The levels are relative
  to the hand's own movement: `fast_frac` / `slow_frac` of the speed its smoothed curve exceeds
  for `top_s` seconds in all, and at least `floor_ratio` times its idle speed (the median of its
  stillest quarter) and `noise_k` robust standard deviations above that. So a hand that rests
  most of an hour-long recording still has its movements found (one is enough), and idle
  jitter is not a movement.
- `partition`: the frames that cut the recording into brackets: frame 0, the peak of every
  movement, the middle of every slow valley between two movements, the last frame (per scene,
  when scene cuts are given). A contact
  or separation happens at a slow moment after a fast one (the hand decelerates into a grasp,
  holds still before it lets go, then moves off), so each event falls between a movement's
  peak and the next valley's middle, or between that middle and the next peak: one state
  change per bracket. The number of brackets grows with the number of movements, not with the
  recording's length (a long rest is one valley).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class CandidateConfig:
    smooth_s: float = 0.2          # running median, then running mean, of this length (s)
    fast_frac: float = 0.2         # a movement starts above this fraction of the top speed
    slow_frac: float = 0.1         # ... and ends below this fraction
    floor_ratio: float = 3.0       # the fast level is at least this times the idle speed (the stillest quarter's median)
    noise_k: float = 6.0           # ... and this many of its robust standard deviations above it
    top_s: float = 0.5             # "the hand's fast movements": the speed it exceeds for this long in all
    min_run_s: float = 0.1         # shorter movements are noise
    merge_gap_s: float = 0.15      # movements closer than this are one


@dataclass(frozen=True)
class Bracket:
    """Frames [a, b] that hold at most one state change of the hand (a < b)."""

    a: int
    b: int
    kind: str                       # "entry" (movement peak -> valley middle) | "exit" | "start" | "end"


def _odd(n: float) -> int:
    k = max(1, int(round(n)))
    return k if k % 2 else k + 1


def smooth_speed(speed: np.ndarray, fps: float, smooth_s: float = 0.2) -> np.ndarray:
    """Running median then running mean over `smooth_s` seconds (known frames only)."""
    from scipy.ndimage import median_filter, uniform_filter1d

    s = np.asarray(speed, dtype=np.float64)
    ok = np.isfinite(s)
    out = np.full(s.shape, np.nan)
    if ok.sum() == 0:
        return out
    idx = np.arange(len(s))
    filled = np.interp(idx, idx[ok], s[ok]) if ok.sum() > 1 else np.where(ok, s, s[ok][0])
    w = _odd(float(smooth_s) * float(fps))
    if w > 1:
        filled = uniform_filter1d(median_filter(filled, size=w, mode="nearest"), size=w, mode="nearest")
    out[ok] = filled[ok]
    return out


def levels(smoothed: np.ndarray, cfg: CandidateConfig = CandidateConfig(), fps: float = 30.0) -> tuple[float, float]:
    """(fast, slow) speed levels of one hand (NaN, NaN when nothing is known)."""
    v = smoothed[np.isfinite(smoothed)]
    if v.size < 3:
        return float("nan"), float("nan")
    k = max(1, min(v.size, int(round(cfg.top_s * fps))))
    top = float(np.partition(v, v.size - k)[v.size - k])   # exceeded during top_s seconds in all
    rest = v[v <= np.quantile(v, 0.25)]           # the hand's stillest quarter: its idle level and noise
    base = float(np.median(rest))
    noise = base + cfg.noise_k * 1.4826 * float(np.median(np.abs(rest - base)))
    fast = max(cfg.fast_frac * top, cfg.floor_ratio * base, noise)
    slow = min(fast * 0.999, max(cfg.slow_frac * top, base))
    return fast, slow


def motion_runs(speed: np.ndarray, fps: float, cfg: CandidateConfig = CandidateConfig()) -> list[tuple[int, int]]:
    """The hand's movements as half-open frame runs [start, end), in order (module doc)."""
    sm = smooth_speed(speed, fps, cfg.smooth_s)
    fast, slow = levels(sm, cfg, fps)
    if not np.isfinite(fast) or fast <= 0:
        return []
    runs: list[list[int]] = []
    start = None
    for i, v in enumerate(sm):
        if start is None:
            if np.isfinite(v) and v > fast:
                start = i
        elif not np.isfinite(v) or v < slow:
            runs.append([start, i])
            start = None
    if start is not None:
        runs.append([start, len(sm)])
    gap = max(1, int(round(cfg.merge_gap_s * fps)))
    merged: list[list[int]] = []
    for r in runs:
        if merged and r[0] - merged[-1][1] <= gap:
            merged[-1][1] = r[1]
        else:
            merged.append(r)
    min_len = max(1, int(round(cfg.min_run_s * fps)))
    return [(a, b) for a, b in merged if b - a >= min_len]


def partition(speed: np.ndarray, fps: float, cfg: CandidateConfig = CandidateConfig(),
              cuts: tuple[int, ...] = ()) -> list[Bracket]:
    """The brackets of one hand (module doc), covering frames 0..n-1 end to end. A scene cut
    splits the recording into scenes, each with its own speed levels (a scene may be filmed at
    another scale), and no bracket spans a cut. Empty for a clip shorter than 2 frames."""
    s = np.asarray(speed, dtype=np.float64)
    n = len(s)
    if n < 2:
        return []
    bounds = [0] + sorted({int(c) for c in cuts if 0 < int(c) < n}) + [n]
    out: list[Bracket] = []
    for lo, hi in zip(bounds, bounds[1:]):
        if hi - lo < 2:
            continue
        seg = s[lo:hi]
        sm = smooth_speed(seg, fps, cfg.smooth_s)
        runs = motion_runs(seg, fps, cfg)
        pts: dict[int, str] = {0: "start"}
        for k, (a, b) in enumerate(runs):
            v = np.where(np.isfinite(sm[a:b]), sm[a:b], -np.inf)
            pts.setdefault(a + int(np.argmax(v)), "peak")
            if k + 1 < len(runs):
                pts.setdefault((b + runs[k + 1][0]) // 2, "valley")
        pts.setdefault(hi - lo - 1, "end")
        fs = sorted(pts)
        for x, y in zip(fs, fs[1:]):
            kind = {"peak": "entry", "valley": "exit"}.get(pts[x], "start" if x == 0 else "other")
            out.append(Bracket(lo + int(x), lo + int(y), kind))
    return out


def valleys(speed: np.ndarray, fps: float, cfg: CandidateConfig = CandidateConfig()) -> list[tuple[int, int]]:
    """The slow stretches between two movements, [end of one, start of the next)."""
    runs = motion_runs(speed, fps, cfg)
    return [(runs[k][1], runs[k + 1][0]) for k in range(len(runs) - 1)]
