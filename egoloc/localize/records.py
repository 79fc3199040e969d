"""The small typed records the localization stages pass on: one event's or one trial's result
(`EventResult`, `TrialResult`, one interaction) and every interaction's (`AllInteractions`), made
of result.json's own records (egoloc.result), so what a strategy returns is what is written."""
from __future__ import annotations

from dataclasses import dataclass

from ..result import BracketRecord, EventRecord, Interaction, Round, Trial

EVENTS = ("contact", "separation")


@dataclass
class EventResult:
    """One event (contact or separation) of one trial."""

    event: str
    frame: int | None
    rounds: list[Round]
    status: str = "ok"                     # "ok" | "empty" (nothing to search) | "error" (every call failed)
                                           # | "none" (the last answer: no tile, up to the clip's end)
    note: str | None = None


@dataclass
class TrialResult:
    trial: int
    seed: int
    contact: EventResult
    separation: EventResult

    @property
    def rounds(self) -> list[Round]:
        return self.contact.rounds + self.separation.rounds

    def record(self, clip) -> Trial:
        """The result.json `trials` entry (with the colour file of each frame: null for a video)."""
        return Trial(trial=self.trial, seed=self.seed, contact_frame=self.contact.frame,
                     separation_frame=self.separation.frame, contact_status=self.contact.status,
                     separation_status=self.separation.status,
                     notes=[n for n in (self.contact.note, self.separation.note) if n], rounds=list(self.rounds),
                     contact_file=clip.frame_name(self.contact.frame),
                     separation_file=clip.frame_name(self.separation.frame), layout=Trial.ONE)


@dataclass
class AllInteractions:
    """What a search of every interaction returns (a method's `run_all`), in result.json's own
    records: the interactions (by contact frame), each trial's frames, every event found, the
    brackets each hand was cut into, the hands searched, and whether the search gave up (too
    many failed VLM calls: the published algorithm)."""

    interactions: list[Interaction]
    trials: list[Trial]
    events: list[EventRecord]
    brackets: dict[str, list[BracketRecord]]
    hands: list[str | None]
    gave_up: bool = False
    coverage: dict | None = None           # where each hand's state was observed (DESIGN section 9)


def all_calls_failed(event: str, rounds: list[Round]) -> EventResult | None:
    """An event none of whose localizer calls gave a usable answer has no result (status
    "error"); None when some call answered."""
    if any(x.answer_ok for x in rounds):
        return None
    return EventResult(event, None, rounds, status="error",
                       note=f"{event}: every localizer call failed ({rounds[-1].error if rounds else ''})")


def final_result(event: str, rounds: list[Round], end: int) -> EventResult:
    """The event's result from its last round: an error when every call failed. A last answer of
    "-1" (no tile shows the event) on a grid that already ends at the last frame the event can be
    at says the event is not in the clip: no frame (status "none", a warning), not that last frame
    as if it had been seen."""
    failed = all_calls_failed(event, rounds)
    if failed is not None:
        return failed
    last = rounds[-1]
    if last.answer_none and last.grid_frames and last.grid_frames[-1] >= end - 1:
        last.outcome = (last.outcome + "; " if last.outcome else "") + "none of the tiles, up to the clip's end: not found"
        return EventResult(event, None, rounds, status="none",
                           note=f"{event}: not found (the answer was -1, none of the tiles, on a grid ending at "
                                f"frame {last.grid_frames[-1]}, the last frame it can be at)")
    return EventResult(event, last.estimate, rounds)
