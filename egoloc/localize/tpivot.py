"""T-PIVOT (Wake et al. 2024, as adapted in the EgoLoc paper Sec. IV-A): iterative visual
prompting with uniform sampling over the whole video and the same universal prompt.

Per event: the window starts as the whole search range (contact: the clip; separation: the
frames after the found contact); each iteration shows N_adj^2 frames spread uniformly over the
window (both ends included), the VLM picks a tile, and the window is re-centred on the picked
frame with half its length (clamped inside the search range). After `tpivot_iterations`
iterations (default 4) the last picked frame is the answer. The loop stops early once the grid
already shows every frame of the window (another iteration could only repeat it).

An answer of "-1" (no tile fits) re-centres on the LAST tile (for both questions "-1" means the
event comes after every frame shown); a failed call keeps the window's centre. Neither
counts as a picked frame; if no iteration picked one, the event has no result ("error" when
calls failed, else "none": the estimate is the last window centre, recorded as such).
"""
from __future__ import annotations

from .. import sampling as S
from .session import Session
from .records import EventResult, Round, TrialResult


def windows_shrink(lo: int, hi: int, centre: int, bounds: tuple[int, int]) -> tuple[int, int]:
    """The next window: half the length (at least 1 frame), centred on `centre`, inside bounds."""
    length = max(1, (hi - lo) // 2)
    start = centre - length // 2
    start = max(bounds[0], min(start, bounds[1] - length))
    return start, start + length


def _localize_event(ss: Session, event: str, bounds: tuple[int, int], trial: int) -> EventResult:
    cfg = ss.cfg
    lo, hi = bounds
    if hi <= lo:
        return EventResult(event, None, [], status="empty", note=f"{event}: nothing to search in frames [{lo}, {hi})")
    k = cfg.n_adj * cfg.n_adj
    rounds: list[Round] = []
    picked: int | None = None
    for it in range(int(cfg.tpivot_iterations)):
        frames = S.uniform_frames(lo, hi, k)
        rnd = Round(event=event, round=it, grid_frames=frames, strategy={"window": [lo, hi]})
        ss.ask_tile(event, frames, trial, rnd)
        rounds.append(rnd)
        if rnd.answer_frame is not None:
            centre = picked = rnd.answer_frame
        elif rnd.answer_none:
            centre, rnd.estimate_source = frames[-1], "last tile: none"
        else:
            centre, rnd.estimate_source = (lo + hi - 1) // 2, "window centre: error"
        rnd.estimate = centre
        rnd.outcome = "re-centre and halve"
        if len(frames) >= hi - lo:          # every frame of the window was shown
            rnd.outcome = "window fully shown"
            break
        lo, hi = windows_shrink(lo, hi, centre, bounds)
    rounds[-1].outcome = "final"
    if picked is None:
        if not any(r.answer_ok for r in rounds):
            return EventResult(event, None, rounds, status="error", note=f"{event}: every call failed")
        return EventResult(event, rounds[-1].estimate, rounds, note=f"{event}: no tile picked; last window centre")
    return EventResult(event, rounds[-1].estimate if rounds[-1].answer_frame is not None else picked, rounds)


def run_trial(ss: Session, trial: int, seed: int) -> TrialResult:
    n = ss.num_frames
    contact = _localize_event(ss, "contact", (0, n), trial)
    if contact.frame is None:
        sep = EventResult("separation", None, [], status="empty", note="separation: no contact to search after")
    else:
        sep = _localize_event(ss, "separation", S.separation_segment(n, contact.frame), trial)
    return TrialResult(trial, seed, contact, sep)
