"""Greedy VLM (the paper's second baseline, Sec. IV-A): "without any sampling operation, it
directly uses the holistic image sequence to construct the grid image", then one call for the
contact and one for the separation, both on that same whole-clip grid.

A clip longer than `greedy_max_tiles` (default 36, a 6x6 grid) is subsampled uniformly to that
many frames (first and last frame included): more tiles would shrink each one below what the
API's 768 px short side can show legibly. No answer ("-1" or a failed call) leaves the event
without a result; the separation is taken as answered even when it is not after the contact
(the baseline has no such constraint; the metrics score it as it is).
"""
from __future__ import annotations

from .. import sampling as S
from .session import Session
from .records import EventResult, Round, TrialResult


def greedy_frames(num_frames: int, max_tiles: int) -> list[int]:
    """The whole clip, or `max_tiles` frames spread uniformly over it."""
    return S.uniform_frames(0, num_frames, min(num_frames, int(max_tiles)))


def _ask(ss: Session, event: str, frames: list[int], trial: int) -> EventResult:
    rnd = Round(event=event, round=0, grid_frames=frames,
                strategy={"subsampled": len(frames) < ss.num_frames})
    ss.ask_tile(event, frames, trial, rnd)
    rnd.estimate, rnd.outcome = rnd.answer_frame, "final"
    if rnd.answer_frame is not None:
        return EventResult(event, rnd.answer_frame, [rnd])
    if rnd.answer_ok:
        return EventResult(event, None, [rnd], status="none", note=f"{event}: the model chose no tile")
    return EventResult(event, None, [rnd], status="error", note=f"{event}: the call failed ({rnd.error})")


def run_trial(ss: Session, trial: int, seed: int) -> TrialResult:
    frames = greedy_frames(ss.num_frames, ss.cfg.greedy_max_tiles)
    if not frames:
        empty = EventResult("contact", None, [], status="empty", note="empty clip")
        return TrialResult(trial, seed, empty, EventResult("separation", None, [], status="empty"))
    return TrialResult(trial, seed, _ask(ss, "contact", frames, trial), _ask(ss, "separation", frames, trial))
