"""The motion stage of one clip, and what the judge sees of it."""
from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

from ..clip import Clip, load_clip


@dataclass
class Tracked:
    """A loaded clip with its hand track (and pseudo-depth, when the config asks for it)."""

    clip: Clip
    track: Any                   # egoloc.motion.Track
    mode: str                    # the speed mode the config asks for (egoloc.stages.config_mode)


def track_clip(clip_or_path: Clip | str | os.PathLike, cfg, track=None) -> Tracked:
    """Load the clip and track it (the cached motion stage) unless `track` is given."""
    from ..stages import config_mode, track_for

    clip = clip_or_path if isinstance(clip_or_path, Clip) else load_clip(clip_or_path)
    mode = config_mode(clip, cfg)
    if track is None:
        track = track_for(clip, cfg)
    if cfg.depth_model:   # the judge sees the pseudo-depth the track used (cached PNGs)
        from ..motion.pseudodepth import with_pseudo_depth

        clip = with_pseudo_depth(clip, cfg.depth_model)
    return Tracked(clip, track, mode)
