"""Where the every-interaction search asks a hand's state, and what the answers bracket.

Pure functions on picture indices (repeated frames collapsed) and the picture rate, so they can
be tested without a clip or a model:

- `coverage_frames`: frames no more than `max_gap_s` apart and at each end (and on both sides of
  every scene cut), whether or not the hand was tracked, however flat its speed. As many as the
  state questions hold (`tiles` each) are spread evenly -- a question's unused tiles make the
  spacing finer, not cheaper -- and each is moved onto a nearby cut point of the speed curve
  (a movement's peak, a valley's middle) when that keeps every gap within `max_gap_s`: the speed
  says where to look, the spacing guarantees nothing is skipped.
- `changes`: the brackets between consecutive observed frames whose states differ ("not
  visible" frames are observed but bracket nothing). A change of the named object is a
  separation then a contact. Two equal states never mean "no event" beyond their distance:
  that distance is at most `max_gap_s`.
- `refine_frames`: frames inside brackets too wide for one grid, where to ask again (densely).
- `lone`, `confirm_frames`, `confirmed`: a state seen at one observation only, between two
  neighbours that both disagree with it (free, holding, free; or holding one object between two
  others), is what one misread tile looks like, and it would open two brackets. Its nearest
  frames are asked too before it brackets anything; it stands when one of them agrees with it
  (a short interaction seen once) and is set aside when every one disagrees.
- `grid_window`: a bracket's grid, reaching past both ends by max(`margin_s`, one stride) and
  clipped at scene cuts and the clip's ends (a state seen near the event may be misperceived:
  the event can sit just outside its bracket).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

FREE, HOLDING, NOT_VISIBLE = "free", "holding", "not_visible"


@dataclass(frozen=True)
class Observation:
    """A hand's state at one picture: "free", "holding" (`object` named) or "not_visible"."""

    frame: int
    state: str
    object: str | None = None

    @property
    def key(self) -> tuple[str, str | None] | None:
        """What a change compares (None: not visible, brackets nothing)."""
        if self.state == NOT_VISIBLE:
            return None
        return (HOLDING, self.object) if self.state == HOLDING else (FREE, None)


@dataclass(frozen=True)
class Change:
    """Frames a < b observed in different states: the events between them, in order."""

    a: int
    b: int
    events: tuple[str, ...]          # ("contact",), ("separation",) or ("separation", "contact")


def _segments(n: int, cuts: tuple[int, ...]) -> list[tuple[int, int]]:
    bounds = [0] + sorted({int(c) for c in cuts if 0 < int(c) < n}) + [n]
    return [(lo, hi - 1) for lo, hi in zip(bounds, bounds[1:]) if hi > lo]


def coverage_frames(n: int, fps: float, max_gap_s: float, tiles: int, cuts: tuple[int, ...] = (),
                    points: tuple[int, ...] = ()) -> list[int]:
    """The frames a hand's state is first asked at (module doc), sorted."""
    if n <= 0:
        return []
    gap = max(1, int(math.floor(float(max_gap_s) * float(fps))))
    segs = _segments(n, cuts)
    need = sum(1 + math.ceil((hi - lo) / gap) for lo, hi in segs)
    total = max(need, int(tiles) * math.ceil(need / max(1, int(tiles))))
    out: list[int] = []
    length = sum(hi - lo for lo, hi in segs) or 1
    for lo, hi in segs:
        k = max(1 + math.ceil((hi - lo) / gap), round(total * (hi - lo) / length))
        k = min(k, hi - lo + 1)
        fs = sorted({lo + round(i * (hi - lo) / (k - 1)) for i in range(k)}) if k > 1 else [lo]
        pts = sorted(p for p in points if lo < p < hi)
        for i in range(1, len(fs) - 1):
            near = [p for p in pts if fs[i - 1] < p < fs[i + 1] and abs(p - fs[i]) * 2 <= (fs[i + 1] - fs[i - 1]) / 2
                    and p - fs[i - 1] <= gap and fs[i + 1] - p <= gap and p not in fs]
            if near:
                fs[i] = min(near, key=lambda p: (abs(p - fs[i]), p))
        out += fs
    return sorted(set(out))


def changes(obs: list[Observation]) -> list[Change]:
    """The state changes between consecutive visible observations (module doc)."""
    seen = sorted((o for o in obs if o.key is not None), key=lambda o: o.frame)
    out = []
    for x, y in zip(seen, seen[1:]):
        if x.key == y.key:
            continue
        if x.key[0] == FREE:
            ev: tuple[str, ...] = ("contact",)
        elif y.key[0] == FREE:
            ev = ("separation",)
        else:
            ev = ("separation", "contact")        # one object let go, another taken
        out.append(Change(x.frame, y.frame, ev))
    return out


CONFIRM_OFFSETS = (1, 2)            # pictures either side of a lone observation asked to confirm it


def lone(obs: list[Observation]) -> list[Observation]:
    """The visible observations whose state neither visible neighbour shares, between two
    neighbours (module doc). The ends are left out: one observation there opens at most one
    bracket, and the states beside it are the recording's own start or end."""
    seen = sorted((o for o in obs if o.key is not None), key=lambda o: o.frame)
    return [y for x, y, z in zip(seen, seen[1:], seen[2:]) if y.key != x.key and y.key != z.key]


def confirm_frames(frame: int, obs: list[Observation], asked: set[int]) -> list[int]:
    """The pictures `CONFIRM_OFFSETS` either side of a lone observation at `frame`, strictly
    between its visible neighbours in `obs`, not yet asked: a short interaction seen once
    holds at least one of them whenever it spans two pictures or more."""
    vis = sorted(o.frame for o in obs if o.key is not None)
    lo = max((f for f in vis if f < frame), default=frame - max(CONFIRM_OFFSETS) - 1)
    hi = min((f for f in vis if f > frame), default=frame + max(CONFIRM_OFFSETS) + 1)
    return sorted(f for d in CONFIRM_OFFSETS for f in (frame - d, frame + d) if lo < f < hi and f not in asked)


def confirmed(o: Observation, near: list[Observation]) -> bool | None:
    """Whether the observations `near` a lone one confirm it: True when one of them is in its
    state, False when every visible one is in another, None when none is visible (undecided:
    it stands)."""
    keys = [x.key for x in near if x.key is not None]
    if not keys:
        return None
    return o.key in keys


def grid_window(a: int, b: int, n: int, fps: float, tiles: int, margin_s: float,
                cuts: tuple[int, ...] = ()) -> tuple[list[int], int]:
    """(the grid's frames, its stride: the largest gap between two tiles) for a bracket [a, b]
    (module doc). The bracket itself is shown as densely as the tiles allow (every frame when
    they do: the states say the event is there); each side reaches m = max(`margin_s`, that
    stride) further with at least one tile at its far end, so the window extends past the
    bracket by at least max(`margin_s`, the grid's stride)."""
    lo_clip, hi_clip = 0, n - 1
    for lo, hi in _segments(n, cuts):
        if lo <= b <= hi:
            lo_clip, hi_clip = lo, hi
    a = max(a, lo_clip)                     # a bracket across a cut: the event's side is b's scene
    m0 = max(1, int(math.ceil(float(margin_s) * float(fps) - 1e-9)))
    length = b - a + 1
    for s_core in range(1, max(2, length + 1)):
        core = list(range(a, b + 1, s_core))
        if core[-1] != b:
            core.append(b)
        m = max(m0, s_core)
        k = min(m, (int(tiles) - len(core)) // 2)
        if k >= 1:
            break
    k = max(1, k)
    left = sorted({a - round(j * m / k) for j in range(1, k + 1)} - {a})
    right = sorted({b + round(j * m / k) for j in range(1, k + 1)} - {b})
    frames = sorted({f for f in left + core + right if lo_clip <= f <= hi_clip})
    stride = max((y - x for x, y in zip(frames, frames[1:])), default=1)
    return frames, int(stride)


def refine_frames(ch: list[Change], width: int, seen: set[int]) -> list[int]:
    """Frames inside every bracket wider than `width`, evenly, so its parts are at most that
    wide; frames already asked are left out."""
    out = []
    for c in ch:
        w = c.b - c.a
        if w <= width:
            continue
        k = math.ceil(w / max(1, width)) - 1
        out += [f for f in (c.a + round(i * w / (k + 1)) for i in range(1, k + 1)) if f not in seen and c.a < f < c.b]
    return sorted(set(out))


def longest_gap(frames: list[int], n: int) -> int:
    """The longest run of frames between two observed ones (or an end and the nearest observed
    one), in frames: n when nothing was observed."""
    if not frames:
        return n
    fs = sorted(frames)
    return max([fs[0], n - 1 - fs[-1]] + [y - x for x, y in zip(fs, fs[1:])])
