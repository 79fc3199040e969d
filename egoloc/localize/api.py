"""`locate_clip`: one clip in, result.json (docs/formats.md) out, plus the images beside it.

Trials and consensus: trial t draws its anchors from a Generator seeded with
SeedSequence([seed, t]) and asks the VLM with trial index t (the response cache keeps trials
apart). The reported frame of each event is the LOWER MEDIAN of the trials' estimates that
exist (with an even count the smaller of the two middle values), so it is always a frame some
trial actually found; with one trial it is that trial's frame. Because every EgoLoc trial's
separation is after its own contact, the lower median of the separations is after the lower
median of the contacts.

Status: "no_hand" when the track has no hand in any frame (nothing is asked), "error" when the
VLM calls of the contact stage all failed (or separation ones, with no separation), "no_contact"
/ "no_separation" when a stage has nothing to report, else "ok".
"""
from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Callable

import numpy as np

from .. import __version__
from ..cache import atomic_write_bytes, atomic_write_json
from ..clip import Clip, load_clip
from ..result import Calls, LocateResult, Provenance, Timings, VLMCost
from .confidence import capped, judge_caution
from .session import Session
from .trials import lower_median, trial_seed
from .records import AllInteractions, TrialResult
from .types import LocateConfig

_STATS_KEYS = ("questions", "calls", "cache_hits", "failures", "retries", "reasks", "prompt_tokens",
               "completion_tokens", "latency_s", "cost_usd", "connection_failures")


def resolve_mode(clip: Clip, cfg: LocateConfig) -> str:
    """The speed mode `cfg` tracks `clip` in (egoloc.stages.speed_mode)."""
    from ..stages import config_mode

    return config_mode(clip, cfg)


def make_client(cfg: LocateConfig):
    from ..stages import client_for

    return client_for(cfg.vlm)


def _stats(client) -> dict:
    try:
        d = client.stats.to_dict()
    except AttributeError:
        return {}
    return {k: d.get(k) for k in _STATS_KEYS if k in d}


def _diff(after: dict, before: dict) -> dict:
    out = {}
    for k, v in after.items():
        b = before.get(k)
        if isinstance(v, (int, float)) and isinstance(b, (int, float)):
            out[k] = round(v - b, 6) if isinstance(v, float) else v - b
        else:
            out[k] = v
    return out


def locate_clip(clip_or_path: Clip | str | os.PathLike, out_dir: Path | str | None, cfg: LocateConfig | None = None,
                client=None, *, track=None, track_s: float | None = None,
                annotate: Callable[[LocateResult], None] | None = None) -> dict:
    """`locate` with the result as the result.json dict."""
    return locate(clip_or_path, out_dir, cfg, client, track=track, track_s=track_s, annotate=annotate).to_dict()


def locate(clip_or_path: Clip | str | os.PathLike, out_dir: Path | str | None, cfg: LocateConfig | None = None,
           client=None, *, track=None, track_s: float | None = None,
           annotate: Callable[[LocateResult], None] | None = None) -> LocateResult:
    """Localize contact and separation in one clip; returns the result and, when `out_dir` is
    given, writes it there atomically as result.json with grids/, frames/ and speed.png beside it.

    `client` (an egoloc.vlm.VLMClient) may be shared across clips (batches): the calls, tokens
    and cost reported here are this clip's share. `track` skips the (cached) motion stage;
    `track_s` is then the seconds the caller spent making it (timings, the report). `annotate`
    is called on the finished result before anything is written: evaluation's way to record the
    clip's truth beside it (egoloc.evaluate.truth.annotator); the method never sees it."""
    cfg = cfg or LocateConfig()
    cfg.validate()
    t0 = time.perf_counter()
    clip = clip_or_path if isinstance(clip_or_path, Clip) else load_clip(clip_or_path)
    out = Path(out_dir) if out_dir is not None else None
    mode = resolve_mode(clip, cfg)
    if track is None:
        from ..stages import track_for

        track = track_for(clip, cfg)
    if cfg.depth_model:   # the judge sees the pseudo-depth the track used (cached PNGs)
        from ..motion.pseudodepth import with_pseudo_depth

        clip = with_pseudo_depth(clip, cfg.depth_model)
    t0 -= float(track_s or 0.0)   # the caller's tracking time counts in track_s and total_s
    t_track = time.perf_counter() - t0
    if client is None:
        client = make_client(cfg)
    from ..vlm.base import ClipContext

    client.bind(ClipContext(clip, track, out_dir=out, questions=cfg.question_budget(), view=cfg.view))
    before = _stats(client)
    describe = client.describe() if hasattr(client, "describe") else {}
    spec = cfg.vlm or describe.get("spec") or describe.get("backend") or "?"
    warnings: list[str] = list(getattr(clip, "warnings", []))
    # the offline judge without depth to see (none, or tracked in 2d): said first, every confidence capped
    depth_seen = bool(getattr(clip, "has_depth", False)) and getattr(track, "mode", mode) == "3d"
    caution = judge_caution(describe.get("backend"), depth_seen)
    if caution is not None:
        warnings.insert(0, caution["reason"])

    ss = Session(clip, track, client, cfg, out)
    trials: list[TrialResult] = []
    found_all: AllInteractions | None = None
    hand = bool(np.asarray(track.hand_detected).any()) and getattr(track, "status", "ok") != "no_hand"
    track_error = getattr(track, "error", None)
    if track_error:          # e.g. depth in the wrong units: nothing found from this track could be trusted
        status = "error"
        warnings.append(track_error)
    elif not hand:
        status = "no_hand"
        warnings.append("no hand was detected in any frame: nothing was asked")
    elif cfg.finds_all:
        found_all = cfg.entry.run_all(ss, cfg)
        status = "ok"
    else:
        hint = long_clip_hint(clip, track)
        if hint:
            warnings.append(hint)
        if not np.isfinite(np.asarray(track.speed, dtype=np.float64)).any():
            warnings.append(f"no hand speed is known (track status {getattr(track, 'status', '?')}): "
                            "keyframes are drawn uniformly and the speed discriminator says no")
        run = cfg.entry.run
        for t in range(int(cfg.trials)):
            trials.append(ss.to_clip_frames(run(ss, t, trial_seed(cfg.seed, t))))
        status = "ok"
    t_loc = time.perf_counter() - t0 - t_track

    contact = lower_median([t.contact.frame for t in trials])
    separation = lower_median([t.separation.frame for t in trials])
    if found_all is not None:
        inter = found_all.interactions
        contact = inter[0].contact_frame if inter else None
        separation = inter[0].separation_frame if inter else None
        if not inter:
            failed = [e for e in found_all.events if e.status == "error"]
            status = "error" if failed or found_all.gave_up else "no_contact"
        if found_all.gave_up:
            warnings.append(f"gave up after {ss.calls} questions: too many failed VLM calls")
    elif status == "ok":
        if contact is None:
            status = "error" if any(t.contact.status == "error" for t in trials) else "no_contact"
        elif separation is None:
            status = "error" if any(t.separation.status == "error" for t in trials) else "no_separation"
    for t in trials:
        for ev in (t.contact, t.separation):
            if ev.note and ev.status != "ok":
                warnings.append(f"trial {t.trial}: {ev.note}")

    found = {"contact": contact, "separation": separation}
    frame_images: dict[str, str] = {}
    speed = np.asarray(track.speed, dtype=np.float64)
    if out is not None and cfg.save_artifacts:
        from .. import grid as G

        # each found frame and the frame before it: the pair a reader checks the event against
        shown: dict[str, int] = {}
        for ev, f in found.items():
            if f is not None:
                shown[ev] = f
                if f > 0:
                    shown[f"{ev}_before"] = f - 1
        if found_all is not None:
            _event_images(clip, out, found_all)
        if shown:
            imgs = clip.read_frames(sorted(set(shown.values())))
            for key, f in shown.items():
                rel = f"frames/{key}_{f:06d}.png"
                atomic_write_bytes(out / rel, G.encode_png(imgs[f]))
                frame_images[key] = rel

    stats = _diff(_stats(client), before)
    from ..vlm.accounting import images_cost
    from ..vlm.prompts import prompt_hash

    cost = images_cost(ss.image_sizes)        # every question's image, whichever method asked it
    res = LocateResult(
        clip=clip.name, clip_path=str(clip.path) if getattr(clip, "path", None) else None,
        method=cfg.method, vlm=spec, simulated=bool(getattr(client, "simulated", False)), status=status,
        contact_frame=contact, separation_frame=separation,
        # the colour file of each reported frame (image folders; null for a video)
        contact_file=clip.frame_name(contact), separation_file=clip.frame_name(separation),
        contact_time_s=clip.time_of(contact),        # presentation timestamps (docs/formats.md §3)
        separation_time_s=clip.time_of(separation),
        fps=float(clip.fps), num_frames=int(clip.num_frames), vlm_calls=ss.calls,
        prompt_tokens=stats.get("prompt_tokens"), completion_tokens=stats.get("completion_tokens"),
        trials=found_all.trials if found_all is not None else [t.record(clip) for t in trials],
        provenance=Provenance(
            egoloc_version=__version__, method=cfg.method, vlm=describe, mode=mode,
            params={**cfg.to_dict(), "vlm": spec, "mode": mode},
            seed=cfg.seed, trial_seeds=[t.seed for t in trials],
            consensus="lower median of the trials' estimates",
            prompts={"object": cfg.object, "hash": prompt_hash(cfg.object, cfg.view),
                     **({"view": cfg.view} if cfg.view != "ego" else {})},   # absent: ego
            distinct_pictures=ss.num_frames,
            track={"mode": track.mode, "speed_unit": track.speed_unit, "params": getattr(track, "params", {}),
                   "hand": (getattr(track, "diagnostics", None) or {}).get("hand")}),
        mode=mode, calls=Calls(ss.tile_calls, ss.state_calls, ss.calls),
        vlm_stats=stats, cost_usd=stats.get("cost_usd"), cost=VLMCost.from_dict(cost, "cost"),
        latency_s=stats.get("latency_s"),
        timings=Timings(round(t_track, 4), round(t_loc, 4), round(time.perf_counter() - t0, 4)),
        speed=[None if not np.isfinite(v) else float(v) for v in speed], speed_unit=track.speed_unit,
        frame_images=frame_images,
        speed_plot="speed.png" if frame_images or (out is not None and cfg.save_artifacts) else None,
        warnings=warnings, error=track_error)
    if caution is not None:
        res.extra["confidence_cap"] = caution
    cuts = sorted({int(c) for c in getattr(track, "cuts", None) or [] if 0 < int(c) < int(clip.num_frames)})
    if cuts:   # where a new scene starts (egoloc.motion.cuts): the report's timeline and plots mark them
        res.cuts = [{"frame": c, "time_s": clip.time_of(c)} for c in cuts]
    if found_all is not None:
        if caution is not None:     # every confidence recorded of it, under the result's cap
            for it in found_all.interactions:
                it.confidence, it.contact_confidence, it.separation_confidence = (
                    capped(v, caution) for v in (it.confidence, it.contact_confidence, it.separation_confidence))
            for ev in (*found_all.events, *(e for it in found_all.interactions for e in it.events.values())):
                ev.confidence = capped(ev.confidence, caution)
        res.interactions = found_all.interactions
        res.events = found_all.events
        res.brackets = found_all.brackets
        res.hands = found_all.hands
        res.coverage = found_all.coverage
        res.hand_speed = {h: [None if not np.isfinite(v) else float(v) for v in sp]
                          for h, sp, _ in _hand_speeds(track)}
    if annotate is not None:   # evaluation's truth, recorded once everything above is decided
        annotate(res)
    if out is not None:
        if cfg.save_artifacts:
            from ..report.plot import speed_curve, speed_plot_png

            png = speed_plot_png(res, *speed_curve(res))
            if png is not None:
                atomic_write_bytes(out / "speed.png", png)
        res.timings.total_s = round(time.perf_counter() - t0, 4)   # the plot included
        if found_all is not None:
            from .outputs import write_interactions_csv

            write_interactions_csv(out / "interactions.csv", [res])
        atomic_write_json(out / "result.json", res.to_dict())
    return res


def _hand_speeds(track):
    from .interactions import hand_curves

    return hand_curves(track)


def _event_images(clip: Clip, out: Path, found: AllInteractions) -> None:
    """frames/<hand>_<event>_<frame>.png for every event found (the report shows them)."""
    from .. import grid as G

    frames = sorted({e.frame for e in found.events if e.frame is not None})
    for chunk in range(0, len(frames), 64):       # bounded memory on long recordings
        imgs = clip.read_frames(frames[chunk:chunk + 64])
        for e in found.events:
            if e.frame in imgs:
                rel = f"frames/{e.hand or 'hand'}_{e.event}_{e.frame:06d}.png"
                atomic_write_bytes(out / rel, G.encode_png(imgs[e.frame]))
                e.image = rel
    for it in found.interactions:
        for ev in it.events.values():
            match = next((e for e in found.events if e.hand == ev.hand and e.event == ev.event
                          and e.frame == ev.frame), None)
            if match and match.image:
                ev.image = match.image


#: `--interactions one` on a recording longer than this suggests `--interactions all`
LONG_CLIP_S = 20.0


def long_clip_hint(clip: Clip, track) -> str | None:
    """A warning when a one-interaction run is given a recording that looks like it holds several:
    longer than LONG_CLIP_S, or with more slow valleys between movements than one reach, carry and
    withdrawal make (four or more, spread over more than 6 s)."""
    from .candidates import valleys

    fps = float(clip.fps) or 1.0
    dur = float(clip.num_frames) / fps
    v = [(a + b) / 2 / fps for a, b in valleys(np.asarray(track.speed, dtype=np.float64), fps) if b - a >= 0.3 * fps]
    if dur > LONG_CLIP_S or (len(v) >= 4 and v[-1] - v[0] > 6.0):
        why = f"{dur:.0f} s long" if dur > LONG_CLIP_S else f"{len(v)} slow valleys far apart"
        return (f"this recording is {why}: --interactions one finds a single contact and separation; "
                "use --interactions all to find every interaction")
    return None
