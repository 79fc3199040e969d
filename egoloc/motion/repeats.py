"""Repeated frames: a video converted to a higher frame rate by duplicating frames (the real demo
clip video3.mp4 shows each picture for about 6 frames) has a hand that "stops" on every repeat
and jumps on every new picture. A zero speed there is a lie that the sampler would read as
"slow", so a repeated frame's hand position is treated as unknown and interpolated between the
frame whose picture it repeats and the next new picture (motion/speed.py `fill_repeats`).

A frame repeats the previous one when both of these hold (cheap: a 64-px-wide grey copy and a
strided view of the full frame):
- no 8x8 block of the 64-px-wide grey copy changed by more than `block_max` grey levels on
  average: a moving hand, however small, changes its block; compression noise on a repeated
  frame does not (measured on video3: repeats <= 0.25, new pictures >= 8; video1/2 >= 4.3);
- at least `near_frac` of the (every 4th row and column) full-resolution pixels are within
  `near_levels` of the previous frame in every channel: a repeat re-encoded by H.264 keeps
  most pixels exactly (video3: >= 0.90), while a new picture from a noisy sensor does not
  (synthetic renders: <= 0.27 even with a still scene; video1/2 <= 0.68).
A run of more than `max_run` repeats is a still scene, not a frame-rate conversion: it keeps its
measured (zero) motion.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True)
class RepeatConfig:
    enabled: bool = True
    width: int = 64              # grey copy width (the height keeps the aspect, a multiple of block)
    block: int = 8
    block_max: float = 1.0       # grey levels, mean absolute difference within any block
    stride: int = 4              # full-resolution pixels compared: every 4th row and column
    near_levels: int = 2
    near_frac: float = 0.75
    max_run: int = 12            # longer runs of near-identical frames are a still scene

    def to_dict(self) -> dict:
        return asdict(self)


class RepeatDetector:
    """Streaming: `add(rgb)` per frame, in order -> True when the frame repeats the previous one."""

    def __init__(self, cfg: RepeatConfig = RepeatConfig()):
        self.cfg = cfg
        self._prev: tuple[np.ndarray, np.ndarray] | None = None
        self.flags: list[bool] = []
        self.block_max: list[float | None] = []
        self.near: list[float | None] = []

    def _small(self, rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        import cv2

        c = self.cfg
        h, w = rgb.shape[:2]
        sw = max(c.block, min(c.width, w) // c.block * c.block)
        sh = max(c.block, int(round(sw * h / w / c.block)) * c.block)
        # every stride-th pixel (nearest-neighbour resize: a SIMD copy, cheaper than numpy striding)
        s = cv2.resize(rgb, ((w + c.stride - 1) // c.stride, (h + c.stride - 1) // c.stride),
                       interpolation=cv2.INTER_NEAREST) if c.stride > 1 else rgb
        src = s if s.shape[1] >= 2 * sw else rgb   # area-average the strided copy when it is big enough
        g = cv2.resize(src, (sw, sh), interpolation=cv2.INTER_AREA)
        g = cv2.cvtColor(g, cv2.COLOR_RGB2GRAY) if g.ndim == 3 else g
        return g, s

    def add(self, rgb: np.ndarray | None) -> bool:
        import cv2

        c = self.cfg
        if rgb is None or not c.enabled:
            self._prev = None
            self.flags.append(False)
            self.block_max.append(None)
            self.near.append(None)
            return False
        cur = self._small(rgb)
        rep, bm, nf = False, None, None
        if self._prev is not None and self._prev[0].shape == cur[0].shape:
            g0, s0 = self._prev
            g1, s1 = cur
            hb, wb = g1.shape[0] // c.block, g1.shape[1] // c.block
            d = cv2.absdiff(g1, g0).astype(np.float32)
            bm = float(cv2.resize(d, (wb, hb), interpolation=cv2.INTER_AREA).max())   # block means
            if bm <= c.block_max:
                d = cv2.absdiff(s1, s0)
                if d.ndim == 3:
                    d = d.max(axis=2)
                nf = float(np.count_nonzero(d <= c.near_levels) / d.size)
                rep = nf >= c.near_frac
        # a repeat is compared with the picture it repeats, not with itself
        if not rep:
            self._prev = cur
        self.flags.append(rep)
        self.block_max.append(None if bm is None else round(bm, 3))
        self.near.append(None if nf is None else round(nf, 3))
        return rep

    def repeated(self) -> np.ndarray:
        """(N,) bool: the frame repeats an earlier picture, within a run of at most max_run."""
        f = np.array(self.flags, dtype=bool)
        out = f.copy()
        i, n = 0, len(f)
        while i < n:
            if f[i]:
                j = i
                while j < n and f[j]:
                    j += 1
                if j - i > self.cfg.max_run:
                    out[i:j] = False
                i = j
            else:
                i += 1
        return out

    def diagnostics(self) -> dict:
        rep = self.repeated()
        return {"checked": any(b is not None for b in self.block_max) or len(self.flags) <= 1,
                "count": int(rep.sum()), "still_runs_kept": int((np.array(self.flags, bool) & ~rep).sum()),
                "config": self.cfg.to_dict()}


def distinct_pictures(num_frames: int, repeated_frames) -> list[int]:
    """The frames that show a new picture, in order: every frame that is not flagged as a repeat
    (`Track.diagnostics["repeated_frames"]`). Each stands for its run of repeats and is that
    run's first frame, so a grid built from these never shows one picture twice."""
    rep = {int(i) for i in (repeated_frames or ()) if 0 <= int(i) < num_frames}
    out = [f for f in range(int(num_frames)) if f not in rep]
    return out or list(range(min(1, int(num_frames))))
