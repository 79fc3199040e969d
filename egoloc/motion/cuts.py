"""Scene cuts: recordings joined from pieces (GoPro chapters, edited footage) change the whole
picture from one frame to the next. Ego-motion cannot be chained across such a frame and a hand
position on each side belongs to a different scene, so the motion stage restarts its chain at a
cut and never computes a speed across it.

A cut is found from the pictures alone: the distance between consecutive frames' colour
histograms (hue-saturation and brightness of a small copy), against an adaptive threshold, a
multiple of the recent distances' 90th percentile with an absolute floor. Camera motion and hands
moving change the histogram a little and steadily; a cut changes most of it at once (on the three
real demo clips joined into one, 0.54-0.55 at the joins against at most 0.13 elsewhere).
"""
from __future__ import annotations

from collections import deque
from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True)
class CutConfig:
    enabled: bool = True
    size: tuple[int, int] = (64, 36)   # the small copy that histograms are taken of
    floor: float = 0.3                 # histogram distance (0..1) a cut exceeds in any case
    ratio: float = 3.0                 # ... and this multiple of the recent 90th percentile
    window: int = 60                   # recent distances considered (frames)
    min_gap: int = 5                   # frames between two cuts

    def to_dict(self) -> dict:
        d = asdict(self)
        d["size"] = list(self.size)
        return d


class CutDetector:
    """Streaming: `add(picture)` per frame, in order -> True when this frame starts a new scene.
    `picture` is RGB (or one-channel, e.g. depth scaled to 8 bits); None checks nothing."""

    def __init__(self, cfg: CutConfig = CutConfig()):
        self.cfg = cfg
        self._prev: np.ndarray | None = None
        self._recent: deque[float] = deque(maxlen=cfg.window)
        self.cuts: list[int] = []
        self.scores: list[float | None] = []
        self._n = 0

    def _hist(self, img: np.ndarray) -> np.ndarray:
        import cv2

        s = cv2.resize(img, self.cfg.size, interpolation=cv2.INTER_AREA)
        if s.ndim == 3:
            hsv = cv2.cvtColor(s, cv2.COLOR_RGB2HSV)
            hs = cv2.calcHist([hsv], [0, 1], None, [16, 8], [0, 180, 0, 256]).ravel()
            v = cv2.calcHist([hsv], [2], None, [16], [0, 256]).ravel()
        else:
            hs = np.zeros(0, np.float32)
            v = cv2.calcHist([s], [0], None, [16], [0, 256]).ravel()
        parts = [p / max(p.sum(), 1.0) for p in (hs, v) if p.size]
        return np.concatenate(parts) / len(parts)

    def add(self, picture: np.ndarray | None) -> bool:
        i = self._n
        self._n += 1
        if picture is None or not self.cfg.enabled:
            self.scores.append(None)
            return False
        h = self._hist(picture)
        prev, self._prev = self._prev, h
        if prev is None or prev.shape != h.shape:
            self.scores.append(None)
            return False
        d = 0.5 * float(np.abs(h - prev).sum())      # total variation distance, 0..1
        self.scores.append(round(d, 4))
        recent = np.percentile(self._recent, 90) if len(self._recent) >= 5 else 0.0
        cut = d > max(self.cfg.floor, self.cfg.ratio * recent) and (not self.cuts or i - self.cuts[-1] >= self.cfg.min_gap)
        if cut:
            self.cuts.append(i)
            self._recent.clear()                       # the new scene sets its own level
        else:
            self._recent.append(d)
        return cut

    def diagnostics(self) -> dict:
        return {"cuts": list(self.cuts), "config": self.cfg.to_dict()}


def segments(n: int, cuts) -> list[tuple[int, int]]:
    """[start, stop) of each scene of an n-frame clip cut before the given frames."""
    bounds = [0, *sorted(int(c) for c in cuts if 0 < int(c) < n), n]
    return [(a, b) for a, b in zip(bounds[:-1], bounds[1:]) if b > a]


def depth_picture(depth: np.ndarray | None) -> np.ndarray | None:
    """A depth map as an 8-bit picture for the cut check when no colour is decoded."""
    if depth is None:
        return None
    d = np.nan_to_num(depth, nan=0.0)
    return np.clip(d * (255.0 / 5.0), 0, 255).astype(np.uint8)   # 0..5 m


class RestartingMotion:
    """An ego-motion chain (EgoMotion or PlanarMotion) that starts afresh at each cut.

    `make()` builds a fresh chain; `restart()` is called on the first frame of a new scene. The
    new scene's first frame takes the pose of the last frame before the cut (the true relation
    between the scenes is unknown); poses within a scene are chained as usual."""

    def __init__(self, make):
        self._make = make
        self.current = make()
        self._done: list = []          # (first frame, chain, base pose) of finished scenes
        self._first = 0
        self._base = None
        self._count = 0

    def restart(self) -> None:
        self._done.append((self._first, self.current, self._base))
        last = self._pose(self.current, self._base, -1)
        self.current, self._first, self._base = self._make(), self._count, last

    @staticmethod
    def _pose(chain, base, k):
        p = chain.poses[k]
        return p if base is None else base @ p

    def add(self, *args, **kw):
        self._count += 1
        return self.current.add(*args, **kw)

    def repeat(self, *args, **kw):
        self._count += 1
        return self.current.repeat(*args, **kw)

    @property
    def poses(self) -> list[np.ndarray]:
        out = []
        for _, chain, base in [*self._done, (self._first, self.current, self._base)]:
            out.extend(p if base is None else base @ p for p in chain.poses)
        return out

    def diagnostics(self) -> dict:
        scenes = [*self._done, (self._first, self.current, self._base)]
        if len(scenes) == 1:
            return self.current.diagnostics()
        diags = [(first, chain.diagnostics(), len(chain.poses)) for first, chain, _ in scenes]
        out: dict = {}
        for key, val in diags[0][1].items():
            if key == "reference" and isinstance(val, list):
                out[key] = [None if r is None else first + r for first, d, _ in diags for r in d[key]]
            elif key.endswith("_frames") and isinstance(val, list):
                out[key] = [first + i for first, d, _ in diags for i in d[key]]
            elif isinstance(val, list) and len(val) == diags[0][2]:
                out[key] = [x for _, d, _ in diags for x in d[key]]
            elif key == "counts" and isinstance(val, dict):
                counts: dict = {}
                for _, d, _ in diags:
                    for k, v in d[key].items():
                        counts[k] = counts.get(k, 0) + v
                out[key] = counts
            else:
                out[key] = val
        out["scene_starts"] = [first for first, _, _ in diags]
        return out
