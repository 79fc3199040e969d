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


@dataclass
class Session:
    clip: Any                       # egoloc.clip.Clip
    track: Any                      # egoloc.motion.track.Track
    client: Any                     # egoloc.vlm.VLMClient (bound to this clip)
    cfg: LocateConfig
    out_dir: Path | None = None
    tile_calls: int = 0
    state_calls: int = 0
    _frames: dict[int, np.ndarray] = field(default_factory=dict)

    @property
    def speed(self) -> np.ndarray:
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
        return [self._frames[f] for f in frames]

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
        ans = self.client.choose_tile(event, png, list(frames), trial)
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
        ans = self.client.judge_state(event, png, int(frame), 0 if trial is None else trial)
        raw = ans.raw if ans.raw is not None else ans.error
        return (bool(ans.value) if ans.ok and ans.value is not None else None), raw
