"""The localize stage: the VLM client bound to the clip, the method run (trials or every
interaction), the consensus and the status rules (docs/formats.md).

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

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..localize.confidence import judge_caution
from ..localize.records import AllInteractions, TrialResult
from ..localize.session import Session
from ..localize.trials import lower_median, trial_seed
from .track import Tracked

_STATS_KEYS = ("questions", "calls", "cache_hits", "failures", "retries", "reasks", "prompt_tokens",
               "completion_tokens", "latency_s", "cost_usd", "connection_failures")

#: `--interactions one` on a recording longer than this suggests `--interactions all`
LONG_CLIP_S = 20.0


@dataclass
class Localized:
    """What the method found in one clip, before it is assembled into a result."""

    session: Session
    status: str
    spec: str                                  # the backend spec the result names
    describe: dict                             # the backend's own description (provenance)
    stats_before: dict                         # the shared client's counters before this clip
    trials: list[TrialResult] = field(default_factory=list)
    found_all: AllInteractions | None = None   # every interaction (a search of them all)
    contact: int | None = None
    separation: int | None = None
    warnings: list[str] = field(default_factory=list)
    caution: dict | None = None                # the offline judge's confidence cap (localize.confidence)
    error: str | None = None                   # the track's own error (nothing found could be trusted)


def client_stats(client) -> dict:
    """The counters of a VLM client this clip's share is computed from."""
    try:
        d = client.stats.to_dict()
    except AttributeError:
        return {}
    return {k: d.get(k) for k in _STATS_KEYS if k in d}


def localize_clip(t: Tracked, cfg, client, out: Path | None) -> Localized:
    """Bind `client` to the clip, run the selected method and decide the status."""
    from ..vlm.base import ClipContext

    client.bind(ClipContext(t.clip, t.track, out_dir=out, questions=cfg.question_budget(), view=cfg.view))
    before = client_stats(client)
    describe = client.describe() if hasattr(client, "describe") else {}
    spec = cfg.vlm or describe.get("spec") or describe.get("backend") or "?"
    loc = Localized(Session(t.clip, t.track, client, cfg, out), "ok", spec, describe, before,
                    warnings=list(getattr(t.clip, "warnings", [])))
    # the offline judge without depth to see (none, or tracked in 2d): said first, every confidence capped
    depth_seen = bool(getattr(t.clip, "has_depth", False)) and getattr(t.track, "mode", t.mode) == "3d"
    loc.caution = judge_caution(describe.get("backend"), depth_seen)
    if loc.caution is not None:
        loc.warnings.insert(0, loc.caution["reason"])
    _run_method(t, cfg, loc)
    _decide(loc)
    return loc


def _run_method(t: Tracked, cfg, loc: Localized) -> None:
    track = t.track
    hand = bool(np.asarray(track.hand_detected).any()) and getattr(track, "status", "ok") != "no_hand"
    loc.error = getattr(track, "error", None)
    if loc.error:            # e.g. depth in the wrong units: nothing found from this track could be trusted
        loc.status = "error"
        loc.warnings.append(loc.error)
    elif not hand:
        loc.status = "no_hand"
        loc.warnings.append("no hand was detected in any frame: nothing was asked")
    elif cfg.finds_all:
        loc.found_all = cfg.entry.run_all(loc.session, cfg)
    else:
        hint = long_clip_hint(t.clip, track)
        if hint:
            loc.warnings.append(hint)
        if not np.isfinite(np.asarray(track.speed, dtype=np.float64)).any():
            loc.warnings.append(f"no hand speed is known (track status {getattr(track, 'status', '?')}): "
                                "keyframes are drawn uniformly and the speed discriminator says no")
        run = cfg.entry.run
        for k in range(int(cfg.trials)):
            loc.trials.append(loc.session.to_clip_frames(run(loc.session, k, trial_seed(cfg.seed, k))))


def _decide(loc: Localized) -> None:
    """The consensus of the trials (or the first interaction found) and the status rules."""
    loc.contact = lower_median([t.contact.frame for t in loc.trials])
    loc.separation = lower_median([t.separation.frame for t in loc.trials])
    found = loc.found_all
    if found is not None:
        inter = found.interactions
        loc.contact = inter[0].contact_frame if inter else None
        loc.separation = inter[0].separation_frame if inter else None
        if not inter:
            failed = [e for e in found.events if e.status == "error"]
            loc.status = "error" if failed or found.gave_up else "no_contact"
        if found.gave_up:
            loc.warnings.append(f"gave up after {loc.session.calls} questions: too many failed VLM calls")
    elif loc.status == "ok":
        if loc.contact is None:
            loc.status = "error" if any(t.contact.status == "error" for t in loc.trials) else "no_contact"
        elif loc.separation is None:
            loc.status = "error" if any(t.separation.status == "error" for t in loc.trials) else "no_separation"
    for t in loc.trials:
        for ev in (t.contact, t.separation):
            if ev.note and ev.status != "ok":
                loc.warnings.append(f"trial {t.trial}: {ev.note}")


def long_clip_hint(clip, track) -> str | None:
    """A warning when a one-interaction run is given a recording that looks like it holds several:
    longer than LONG_CLIP_S, or with more slow valleys between movements than one reach, carry and
    withdrawal make (four or more, spread over more than 6 s)."""
    from ..localize.candidates import valleys

    fps = float(clip.fps) or 1.0
    dur = float(clip.num_frames) / fps
    v = [(a + b) / 2 / fps for a, b in valleys(np.asarray(track.speed, dtype=np.float64), fps) if b - a >= 0.3 * fps]
    if dur > LONG_CLIP_S or (len(v) >= 4 and v[-1] - v[0] > 6.0):
        why = f"{dur:.0f} s long" if dur > LONG_CLIP_S else f"{len(v)} slow valleys far apart"
        return (f"this recording is {why}: --interactions one finds a single contact and separation; "
                "use --interactions all to find every interaction")
    return None


def stats_diff(after: dict, before: dict) -> dict:
    """This clip's share of a shared client's counters."""
    out: dict[str, Any] = {}
    for k, v in after.items():
        b = before.get(k)
        if isinstance(v, (int, float)) and isinstance(b, (int, float)):
            out[k] = round(v - b, 6) if isinstance(v, float) else v - b
        else:
            out[k] = v
    return out
