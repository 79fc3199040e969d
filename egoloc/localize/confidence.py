"""How sure a localization is, per event and per interaction, in [0, 1], from its own record only.

One definition for every consumer (the review queue, reports, the localizer of every
interaction). It reads what the localizer recorded -- never the truth -- and combines five signals:

- **agreement** (weight 0.5): the fraction of trials whose estimate of the event lies within
  `tol` frames of the reported (consensus) frame; a trial without an estimate disagrees. Left out
  when there is only one trial (nothing to agree with).
- **resolution** (weight 0.25): the fraction of trials whose last grid for the event showed
  consecutive frames -- or consecutive distinct pictures (the round's `stride` is 1) where
  frames repeat -- or whose last answer left a single frame possible (the round says
  `"exact": true`), so the answer was chosen picture by picture, not between strided tiles.
- **discriminators** (weight 0.25): the fraction of the feedback verdicts asked about the event
  (VLM discriminator, speed discriminator, over all rounds of all trials) that confirmed the
  localizer's answer. Left out when none was asked.
- **kinematics** (weight 0.25): how well the estimate agrees with the hand's own speed, which
  the search placed its first grid by -- the edge of the slow run the hand decelerates into
  (contact) or holds still in before it moves off (separation), the first round's
  `edge_anchor`: 1 within `tol` frames, else `tol` / distance, averaged over the trials. The
  answers and the speed are independent evidence, so their disagreement marks an event to
  review even when every answer is certain (the offline judge). Left out when no round
  recorded an `edge_anchor` (T-PIVOT, Greedy, the paper's sampling).
- **failures** (a factor): the fraction of trials whose event search ended "ok" (not "error" or
  "empty"), times the fraction of the event's localizer rounds that got an answer without an error.

confidence = failures x (weighted mean of the signals present). A missing frame has confidence 0.
An interaction's confidence is the lower of its contact and separation; a clip's is the lowest
of its interactions (the least certain event decides where the clip goes in a review queue), 0
when the clip failed (status "error" / "no_hand") and 0.5 for an "ok" clip without any interaction
(nothing to judge). The record is a typed result (`LocateResult`: one interaction, its top-level
frames and `trials`) or one of its `interactions` (`Interaction`: the same fields, its own
`trials`); an interaction that carries only a recorded `confidence` (no trials) keeps that number.

**The offline judge without depth.** The judge (`--vlm heuristic`) is not a VLM; on a clip
without depth its geometry cannot see contact and its answers are close to chance (README,
"Backends"); the same holds on a clip with depth tracked in 2d (`--mode 2d`, EgoLoc-2D), where
the judge reads only the hand's kinematics. Such a result says so in its first warning (`JUDGE_RGB_CAUTION`) and records
`"confidence_cap": {"value": JUDGE_RGB_CAP, "reason": ...}`; every confidence of it, recorded or
computed here, is at most that value.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

from ..result import Interaction, LocateResult, as_int

EVENTS = ("contact", "separation")
WEIGHTS = {"agreement": 0.5, "resolution": 0.25, "discriminators": 0.25, "kinematics": 0.25}
DEFAULT_TOL = 3   # frames: the paper's loosest success tolerance (SR@3)

#: the highest confidence of the offline judge's answers on a clip without depth
JUDGE_RGB_CAP = 0.1
JUDGE_RGB_CAUTION = (
    "the offline judge is not a VLM: on video without depth its answers are close to chance, and its "
    f"confidence is capped at {JUDGE_RGB_CAP}. For a real answer use --vlm openai:MODEL with OPENAI_API_KEY, "
    "--base-url URL for a local OpenAI-compatible server (Ollama, vLLM), or --vlm hf:DIR (docs/local_vlms.md)")


def without_caution(message: str | None) -> str:
    """A clip's joined warnings ("; ") without JUDGE_RGB_CAUTION, which the terminal says once per run."""
    return "; ".join(m for m in (message or "").split("; ") if m and m != JUDGE_RGB_CAUTION)


def judge_caution(backend: str | None, depth_seen: bool) -> dict | None:
    """The result's `confidence_cap` when the offline judge answers without depth to see, else None.
    `depth_seen`: the clip has depth (recorded or pseudo) and was tracked in 3d; in any other mode
    the judge reads only the hand's kinematics (egoloc.vlm.heuristic)."""
    from ..vlm.registry import offline_vlm_spec   # the offline judge: the backend that needs no key or model

    if depth_seen or backend != offline_vlm_spec():
        return None
    return {"value": JUDGE_RGB_CAP, "reason": JUDGE_RGB_CAUTION}


def capped(value: Any, cap: dict | None) -> Any:
    """A confidence under a result's `confidence_cap` (None and non-numbers unchanged)."""
    if cap is None or not isinstance(value, (int, float)) or isinstance(value, bool):
        return value
    limit = cap.get("value") if isinstance(cap, dict) else None
    return min(float(value), float(limit)) if isinstance(limit, (int, float)) else value


@dataclass(frozen=True)
class EventConfidence:
    """One event's confidence and the signals it came from (None = not measurable)."""

    event: str
    frame: int | None
    confidence: float
    agreement: float | None = None
    resolution: float | None = None
    discriminators: float | None = None
    kinematics: float | None = None
    failures: float = 1.0
    trials: int = 0

    def to_dict(self) -> dict:
        return {k: getattr(self, k) for k in ("event", "frame", "confidence", "agreement", "resolution",
                                              "discriminators", "kinematics", "failures", "trials")}


@dataclass(frozen=True)
class InteractionConfidence:
    confidence: float
    events: dict[str, EventConfidence] = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {"confidence": self.confidence, "events": {k: v.to_dict() for k, v in self.events.items()}}


@dataclass(frozen=True)
class ClipConfidence:
    confidence: float
    interactions: list[InteractionConfidence] = field(default_factory=list)

    def to_dict(self) -> dict:
        return {"confidence": self.confidence, "interactions": [i.to_dict() for i in self.interactions]}


def _consecutive(frames: list) -> bool:
    fs = [f for f in (as_int(x) for x in frames) if f is not None]
    return len(fs) >= 1 and all(b - a == 1 for a, b in zip(fs, fs[1:]))


def event_confidence(record: Interaction | LocateResult, event: str, tol: int = DEFAULT_TOL) -> EventConfidence:
    """Confidence of one event ("contact" or "separation") of a result or one of its interactions."""
    frame = as_int(getattr(record, f"{event}_frame"))
    trials = record.trials
    if frame is None:
        return EventConfidence(event, None, 0.0, failures=0.0, trials=len(trials))
    if not trials:
        rec = record.confidence if isinstance(record, Interaction) else record.extra.get("confidence")
        c = float(rec) if isinstance(rec, (int, float)) and not isinstance(rec, bool) else 0.5
        return EventConfidence(event, frame, max(0.0, min(1.0, c)))
    est = [as_int(getattr(t, f"{event}_frame")) for t in trials]
    agreement = (sum(e is not None and abs(e - frame) <= tol for e in est) / len(est)) if len(est) > 1 else None
    finals, verdicts, asked, answered, ok_trials, kin = [], [], 0, 0, 0, []
    for t, e in zip(trials, est):
        rounds = [r for r in t.rounds if r.event == event]
        anchor = rounds[0].edge_anchor if rounds else None
        if anchor is not None:
            dist = abs(e - anchor) if e is not None else None
            kin.append(0.0 if dist is None else 1.0 if dist <= tol else tol / dist)
        if rounds and rounds[-1].grid_frames:
            last = rounds[-1]
            finals.append(_consecutive(last.grid_frames) or last.exact or last.stride == 1)
        for r in rounds:
            if r.grid_frames:
                asked += 1
                answered += bool(r.answer_ok) and not r.error
            verdicts += [v for v in (r.vlm_verdict, r.speed_verdict) if isinstance(v, bool)]
        ok_trials += (getattr(t, f"{event}_status") or "ok") == "ok"
    resolution = sum(finals) / len(finals) if finals else None
    discriminators = sum(verdicts) / len(verdicts) if verdicts else None
    failures = (ok_trials / len(trials)) * (answered / asked if asked else 1.0)
    kinematics = sum(kin) / len(kin) if kin else None
    signals = {"agreement": agreement, "resolution": resolution, "discriminators": discriminators,
               "kinematics": kinematics}
    present = {k: v for k, v in signals.items() if v is not None}
    if present:
        wsum = sum(WEIGHTS[k] for k in present)
        base = sum(WEIGHTS[k] * v for k, v in present.items()) / wsum
    else:
        base = 0.5
    return EventConfidence(event, frame, round(max(0.0, min(1.0, failures * base)), 4), agreement, resolution,
                           discriminators, None if kinematics is None else round(kinematics, 4),
                           round(failures, 4), len(trials))


def interaction_confidence(record: Interaction | LocateResult, tol: int = DEFAULT_TOL) -> InteractionConfidence:
    events = {e: event_confidence(record, e, tol) for e in EVENTS}
    return InteractionConfidence(min(ev.confidence for ev in events.values()), events)


def clip_confidence(result: LocateResult, tol: int = DEFAULT_TOL) -> ClipConfidence:
    """Per interaction and per clip; a result with an `interactions` list is judged by its entries."""
    status = result.status or "ok"
    cap = result.confidence_cap
    if result.interactions is not None and not result.interactions:
        return ClipConfidence(capped(0.5, cap) if status == "ok" else 0.0, [])
    records = result.interactions if result.interactions is not None else [result]
    per = [interaction_confidence(r, tol) for r in records]
    if cap is not None:
        per = [InteractionConfidence(capped(p.confidence, cap),
                                     {k: replace(ev, confidence=capped(ev.confidence, cap)) for k, ev in p.events.items()})
               for p in per]
    c = min(p.confidence for p in per)
    if status in ("error", "no_hand"):
        c = 0.0
    return ClipConfidence(c, per)
