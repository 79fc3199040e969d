"""Hand speed from a position track (paper Section III-C): V_t = |H_{t+1} - H_t| / delta, V_N = V_{N-1}.

Unknown stays unknown: a speed is NaN wherever either position is missing. Short gaps (at most
`MAX_GAP` frames, i.e. 0.1 s at 30 fps: a blink of the detector, a depth hole) are filled by
linear interpolation between the known positions on both sides and flagged; longer gaps, and
gaps at the start or end of the clip, are left NaN because a hand that left the view for a while
may have done anything meanwhile.
"""
from __future__ import annotations

import numpy as np

MAX_GAP = 3


def fill_gaps(pos: np.ndarray, max_gap: int = MAX_GAP) -> tuple[np.ndarray, np.ndarray]:
    """Interpolate interior runs of at most max_gap missing rows. -> (filled copy, filled flags)."""
    pos = np.array(pos, dtype=np.float64, copy=True)
    flat = pos.reshape(len(pos), -1)
    ok = np.all(np.isfinite(flat), axis=1)
    filled = np.zeros(len(pos), dtype=bool)
    idx = np.flatnonzero(ok)
    for a, b in zip(idx[:-1], idx[1:]):
        gap = b - a - 1
        if 0 < gap <= max_gap:
            w = (np.arange(1, gap + 1) / (gap + 1))[:, None]
            flat[a + 1:b] = flat[a] * (1 - w) + flat[b] * w
            filled[a + 1:b] = True
    return flat.reshape(pos.shape), filled


def smooth_positions(pos: np.ndarray, window: int | None) -> np.ndarray:
    """Centred moving average over the known positions within +-window//2 frames (off when
    window is None or < 2). Known positions stay known, unknown ones stay unknown; it trades a
    little timing sharpness for less depth noise in the speed, which is why it is off by default."""
    if not window or window < 2:
        return np.array(pos, dtype=np.float64, copy=True)
    pos = np.asarray(pos, dtype=np.float64)
    ok = np.all(np.isfinite(pos), axis=1)
    r = int(window) // 2
    out = np.full_like(pos, np.nan)
    vals = np.where(ok[:, None], pos, 0.0)
    cs = np.vstack([np.zeros((1, pos.shape[1])), np.cumsum(vals, axis=0)])
    cn = np.concatenate([[0], np.cumsum(ok)])
    for t in np.flatnonzero(ok):
        a, b = max(0, t - r), min(len(pos), t + r + 1)
        out[t] = (cs[b] - cs[a]) / (cn[b] - cn[a])
    return out


def speed_from_positions(pos: np.ndarray, fps: float, times_s: np.ndarray | None = None) -> np.ndarray:
    """(N,k) positions -> (N,) speed in position units per second; NaN where unknown. With
    `times_s` (variable-frame-rate video) each step is divided by its own duration."""
    pos = np.asarray(pos, dtype=np.float64)
    n = len(pos)
    v = np.full(n, np.nan)
    if n >= 2:
        step = np.linalg.norm(pos[1:] - pos[:-1], axis=1)
        if times_s is None:
            v[:-1] = step * fps
        else:
            dt = np.diff(np.asarray(times_s, dtype=np.float64))
            v[:-1] = np.where(dt > 0, step / np.where(dt > 0, dt, 1.0), np.nan)
        v[-1] = v[-2]
    return v


def scene_speed(world: np.ndarray, repeated: np.ndarray, cuts, max_gap: int, smoothing: int | None, fps: float,
                times_s: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Positions -> (filled and smoothed positions, speed, interpolated flags), scene by scene:
    repeats and gaps are filled, positions smoothed and speeds taken within each scene between
    cuts (motion/cuts.py), so nothing is interpolated, averaged or differenced across a cut; the
    last frame of a scene repeats its previous speed, like the last frame of a clip."""
    from .cuts import segments

    world = np.asarray(world, dtype=np.float64)
    n = len(world)
    out = np.full_like(world, np.nan)
    speed = np.full(n, np.nan)
    interp = np.zeros(n, dtype=bool)
    for a, b in segments(n, cuts):
        w_r, rep_filled = fill_repeats(world[a:b], repeated[a:b])
        w_f, filled = fill_gaps(w_r, max_gap)
        out[a:b] = smooth_positions(w_f, smoothing)
        interp[a:b] = filled | rep_filled
        speed[a:b] = speed_from_positions(out[a:b], fps, None if times_s is None else times_s[a:b])
    return out, speed, interp


def fill_repeats(pos: np.ndarray, repeated: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions at repeated frames (motion/repeats.py) -> linear interpolation between the frame
    whose picture they repeat and the next new picture; NaN where either end is unknown (or at the
    end of the clip). -> (filled copy, flags of the frames that got an interpolated position)."""
    pos = np.array(pos, dtype=np.float64, copy=True)
    flat = pos.reshape(len(pos), -1)
    rep = np.asarray(repeated, dtype=bool)
    filled = np.zeros(len(pos), dtype=bool)
    n, i = len(pos), 0
    while i < n:
        if not rep[i]:
            i += 1
            continue
        j = i
        while j < n and rep[j]:
            j += 1
        a, b = i - 1, j            # the repeated picture's first frame, the next new picture
        if a >= 0 and b < n and np.all(np.isfinite(flat[a])) and np.all(np.isfinite(flat[b])):
            w = (np.arange(1, b - a) / (b - a))[:, None]
            flat[i:j] = flat[a] * (1 - w) + flat[b] * w
            filled[i:j] = True
        else:
            flat[i:j] = np.nan
        i = j
    return flat.reshape(pos.shape), filled
