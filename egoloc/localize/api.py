"""The Python API's entry point, `locate(clip, out_dir, cfg)`, kept where users import it from
(`from egoloc.localize import LocateConfig, locate`): the pipeline itself is
egoloc.pipeline.run_clip (track -> localize -> assemble -> write), which this module calls.
Trials, consensus and status rules: egoloc.pipeline.localize."""
from __future__ import annotations

import os
from pathlib import Path
from typing import Callable

from ..clip import Clip
from ..result import LocateResult
from .types import LocateConfig


def resolve_mode(clip: Clip, cfg: LocateConfig) -> str:
    """The speed mode `cfg` tracks `clip` in (egoloc.stages.speed_mode)."""
    from ..stages import config_mode

    return config_mode(clip, cfg)


def locate(clip_or_path: Clip | str | os.PathLike, out_dir: Path | str | None, cfg: LocateConfig | None = None,
           client=None, *, track=None, track_s: float | None = None,
           annotate: Callable[[LocateResult], None] | None = None) -> LocateResult:
    """Localize contact and separation in one clip: egoloc.pipeline.run_clip, which says how."""
    from ..pipeline import run_clip

    return run_clip(clip_or_path, cfg, out_dir, client=client, track=track, track_s=track_s, annotate=annotate)


def locate_clip(clip_or_path: Clip | str | os.PathLike, out_dir: Path | str | None, cfg: LocateConfig | None = None,
                client=None, *, track=None, track_s: float | None = None,
                annotate: Callable[[LocateResult], None] | None = None) -> dict:
    """`locate` with the result as the result.json dict."""
    return locate(clip_or_path, out_dir, cfg, client, track=track, track_s=track_s, annotate=annotate).to_dict()
