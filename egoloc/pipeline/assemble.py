"""The assemble stage: a clip's track and what the method found, as one `LocateResult`."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import __version__
from ..localize.confidence import capped
from ..result import Calls, LocateResult, Provenance, Timings, VLMCost
from .localize import Localized, client_stats, stats_diff
from .track import Tracked


@dataclass
class Clock:
    """The stage times of one clip (seconds): tracking (the caller's included) and localizing."""

    track_s: float
    localize_s: float


def _curve(values) -> list:
    return [None if not np.isfinite(v) else float(v) for v in values]


def assemble(t: Tracked, loc: Localized, cfg, client, clock: Clock, frame_images: dict[str, str],
             saved: bool) -> LocateResult:
    """The result record (total_s is set by the caller, last); `saved`: artifacts go beside it."""
    from ..vlm.accounting import images_cost

    clip, track, ss = t.clip, t.track, loc.session
    stats = stats_diff(client_stats(client), loc.stats_before)
    c, s = loc.contact, loc.separation
    res = LocateResult(
        clip=clip.name, clip_path=str(clip.path) if getattr(clip, "path", None) else None,
        method=cfg.method, vlm=loc.spec, simulated=bool(getattr(client, "simulated", False)), status=loc.status,
        contact_frame=c, separation_frame=s,
        # the colour file of each reported frame (image folders; null for a video)
        contact_file=clip.frame_name(c), separation_file=clip.frame_name(s),
        contact_time_s=clip.time_of(c),        # presentation timestamps (docs/formats.md §3)
        separation_time_s=clip.time_of(s),
        fps=float(clip.fps), num_frames=int(clip.num_frames), vlm_calls=ss.calls,
        prompt_tokens=stats.get("prompt_tokens"), completion_tokens=stats.get("completion_tokens"),
        trials=loc.found_all.trials if loc.found_all is not None else [tr.record(clip) for tr in loc.trials],
        provenance=_provenance(t, loc, cfg),
        mode=t.mode, calls=Calls(ss.tile_calls, ss.state_calls, ss.calls),
        vlm_stats=stats, cost_usd=stats.get("cost_usd"),
        cost=VLMCost.from_dict(images_cost(ss.image_sizes), "cost"),   # every question's image, whichever method asked
        latency_s=stats.get("latency_s"),
        timings=Timings(round(clock.track_s, 4), round(clock.localize_s, 4), None),
        speed=_curve(np.asarray(track.speed, dtype=np.float64)), speed_unit=track.speed_unit,
        frame_images=frame_images, speed_plot="speed.png" if frame_images or saved else None,
        warnings=loc.warnings, error=loc.error)
    if loc.caution is not None:
        res.extra["confidence_cap"] = loc.caution
    cuts = sorted({int(k) for k in getattr(track, "cuts", None) or [] if 0 < int(k) < int(clip.num_frames)})
    if cuts:   # where a new scene starts (egoloc.motion.cuts): the report's timeline and plots mark them
        res.cuts = [{"frame": k, "time_s": clip.time_of(k)} for k in cuts]
    if loc.found_all is not None:
        _every_interaction(res, loc, track)
    return res


def _provenance(t: Tracked, loc: Localized, cfg) -> Provenance:
    from ..vlm.prompts import prompt_hash

    track = t.track
    return Provenance(
        egoloc_version=__version__, method=cfg.method, vlm=loc.describe, mode=t.mode,
        params={**cfg.to_dict(), "vlm": loc.spec, "mode": t.mode},
        seed=cfg.seed, trial_seeds=[tr.seed for tr in loc.trials],
        consensus="lower median of the trials' estimates",
        prompts={"object": cfg.object, "hash": prompt_hash(cfg.object, cfg.view),
                 **({"view": cfg.view} if cfg.view != "ego" else {})},   # absent: ego
        distinct_pictures=loc.session.num_frames,
        track={"mode": track.mode, "speed_unit": track.speed_unit, "params": getattr(track, "params", {}),
               "hand": (getattr(track, "diagnostics", None) or {}).get("hand")})


def _every_interaction(res: LocateResult, loc: Localized, track) -> None:
    """The search of every interaction's records, each confidence under the result's cap."""
    from ..localize.interactions import hand_curves

    found, caution = loc.found_all, loc.caution
    if caution is not None:
        for it in found.interactions:
            it.confidence, it.contact_confidence, it.separation_confidence = (
                capped(v, caution) for v in (it.confidence, it.contact_confidence, it.separation_confidence))
        for ev in (*found.events, *(e for it in found.interactions for e in it.events.values())):
            ev.confidence = capped(ev.confidence, caution)
    res.interactions = found.interactions
    res.events = found.events
    res.brackets = found.brackets
    res.hands = found.hands
    res.coverage = found.coverage
    res.hand_speed = {h: _curve(sp) for h, sp, _ in hand_curves(track)}
