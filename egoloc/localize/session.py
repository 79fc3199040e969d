"""What every strategy (EgoLoc, T-PIVOT, Greedy) shares while localizing one clip: the frames,
the speed curve, the VLM client, the grid images it saves, and the count of questions asked.

Strategies only decide WHICH frames to show; showing them (one grid builder, one PNG encoder,
one VLM client with its prompt table and cache) happens here, identically for all of them.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .. import grid as G
from ..cache import atomic_write_bytes
from .types import LocateConfig, Round


FRAME_CACHE = 256   # decoded frames kept for re-use (a grid's neighbours are often shown again)


@dataclass
class Session:
    clip: Any                       # egoloc.clip.Clip
    track: Any                      # egoloc.motion.track.Track
    client: Any                     # egoloc.vlm.VLMClient (bound to this clip)
    cfg: LocateConfig
    out_dir: Path | None = None
    hand: str | None = None         # ask about one of the wearer's hands (None: whichever acts)
    speed_curve: np.ndarray | None = None   # that hand's speed (None: the track's)
    tile_calls: int = 0
    state_calls: int = 0
    _frames: dict[int, np.ndarray] = field(default_factory=dict)

    @property
    def speed(self) -> np.ndarray:
        if self.speed_curve is not None:
            return np.asarray(self.speed_curve, dtype=np.float64)
        return np.asarray(self.track.speed, dtype=np.float64)

    @property
    def num_frames(self) -> int:
        return int(self.clip.num_frames)

    @property
    def calls(self) -> int:
        return self.tile_calls + self.state_calls

    def images(self, frames: list[int]) -> list[np.ndarray]:
        """RGB frames, decoded in one sequential pass for the ones not seen yet (kept small:
        only frames that were shown)."""
        missing = [f for f in frames if f not in self._frames]
        if missing:
            self._frames.update(self.clip.read_frames(missing))
        out = [self._frames[f] for f in frames]
        while len(self._frames) > FRAME_CACHE:   # bounded for long recordings: oldest first
            self._frames.pop(next(iter(self._frames)))
        return out

    def _save(self, name: str, png: bytes) -> str | None:
        if self.out_dir is None or not self.cfg.save_artifacts:
            return None
        rel = f"grids/{name}.png"
        atomic_write_bytes(Path(self.out_dir) / rel, png)
        return rel

    def ask_tile(self, event: str, frames: list[int], trial: int, name: str, rnd: Round) -> None:
        """Show `frames` as one numbered grid and record the localizer's answer in `rnd`."""
        png = G.encode_png(G.build_grid(self.images(frames), tile_width=self.cfg.tile_width))
        rnd.grid_image = self._save(name, png)
        self.tile_calls += 1
        kw = {"hand": self.hand} if self.hand is not None else {}
        ans = self.client.choose_tile(event, png, list(frames), trial, **kw)
        rnd.answer_ok = bool(ans.ok)
        rnd.answer_none = bool(getattr(ans, "none", False))
        rnd.raw = ans.raw
        rnd.error = ans.error
        rnd.cached = bool(getattr(ans, "cached", False))
        if ans.ok and not rnd.answer_none and ans.tile is not None:
            rnd.answer_tile = int(ans.tile)
            rnd.answer_frame = int(ans.frame) if ans.frame is not None else int(frames[int(ans.tile) - 1])

    def ask_state(self, event: str, frame: int, trial: int) -> tuple[bool | None, str | None]:
        """The VLM discriminator on one frame: True = the state after `event` is visible, None =
        no usable answer."""
        png = G.encode_png(G.frame_image(self.images([frame])[0], self.cfg.tile_width))
        self.state_calls += 1
        kw = {"hand": self.hand} if self.hand is not None else {}
        ans = self.client.judge_state(event, png, int(frame), 0 if trial is None else trial, **kw)
        raw = ans.raw if ans.raw is not None else ans.error
        return (bool(ans.value) if ans.ok and ans.value is not None else None), raw

    def ask_pair(self, a: int, b: int, trial: int, name: str | None = None) -> tuple[str | None, dict]:
        """The state question on frames a < b side by side: "contact", "separation", "neither",
        or None (no usable answer); with the record of what was shown and answered."""
        png = G.encode_png(G.build_grid(self.images([a, b]), tile_width=self.cfg.tile_width))
        rel = self._save(name, png) if name else None
        self.state_calls += 1
        kw = {"hand": self.hand} if self.hand is not None else {}
        ans = self.client.judge_pair(png, int(a), int(b), trial, **kw)
        value = ans.value if ans.ok else None
        return value, {"frames": [int(a), int(b)], "image": rel, "answer": value, "raw": ans.raw,
                       "error": ans.error, "cached": bool(getattr(ans, "cached", False))}
