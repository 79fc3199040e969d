"""`run_clip`: one clip in, a `LocateResult` out (and, given a folder, result.json with the
images beside it: docs/formats.md)."""
from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Callable

from ..clip import Clip
from ..localize.types import LocateConfig
from ..result import LocateResult
from .assemble import Clock, assemble
from .localize import localize_clip
from .track import track_clip
from .write import write_frames, write_result, write_speed_plot


def run_clip(clip: Clip | str | os.PathLike, cfg: LocateConfig | None = None, out_dir: Path | str | None = None, *,
             client=None, track=None, track_s: float | None = None,
             annotate: Callable[[LocateResult], None] | None = None) -> LocateResult:
    """Localize contact and separation in one clip (track -> localize -> assemble -> write);
    given `out_dir`, write the result there atomically as result.json with grids/, frames/ and
    speed.png beside it.

    `client` (an egoloc.vlm.VLMClient) may be shared across clips (batches): the calls, tokens
    and cost reported are this clip's share. `track` skips the (cached) motion stage; `track_s`
    is then the seconds the caller spent making it (timings, the report). `annotate` is called
    on the finished result before anything is written: evaluation's way to record the clip's
    truth beside it (egoloc.evaluate.truth.annotator); the method never sees it."""
    cfg = cfg or LocateConfig()
    cfg.validate()
    t0 = time.perf_counter()
    out = Path(out_dir) if out_dir is not None else None
    tracked = track_clip(clip, cfg, track)
    t0 -= float(track_s or 0.0)   # the caller's tracking time counts in track_s and total_s
    t_track = time.perf_counter() - t0
    if client is None:
        from ..stages import client_for

        client = client_for(cfg.vlm)
    loc = localize_clip(tracked, cfg, client, out)
    clock = Clock(t_track, time.perf_counter() - t0 - t_track)
    saved = out is not None and cfg.save_artifacts
    frames = write_frames(tracked.clip, out, {"contact": loc.contact, "separation": loc.separation},
                          loc.found_all) if saved else {}
    res = assemble(tracked, loc, cfg, client, clock, frames, saved)
    res.timings.total_s = round(time.perf_counter() - t0, 4)
    if annotate is not None:   # evaluation's truth, recorded once everything above is decided
        annotate(res)
    if out is not None:
        if saved:
            write_speed_plot(res, out)
        res.timings.total_s = round(time.perf_counter() - t0, 4)   # the plot included
        write_result(res, out, loc.found_all is not None)
    return res

