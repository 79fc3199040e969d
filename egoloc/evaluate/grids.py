"""Grid recall: did the grids a method showed hold the true frame? The one scoring of grids
against the truth, for a result's `grid_recall` and for evaluate's per-trial rows."""
from __future__ import annotations

from typing import Iterable, Mapping, Sequence

import numpy as np

from ..result import GridRecall, Round

#: a result's grid recall: exact, then within 1, 2 and 3 frames
RESULT_GAMMAS = (0, 1, 2, 3)


def grid_distance(frames: Iterable[int], truth: int) -> int:
    """Frames between the truth and the nearest frame the grid showed (0: it showed it)."""
    return int(min(abs(int(f) - int(truth)) for f in frames))


def grid_hits(grids: Iterable[tuple[str, Sequence[int]]], truth: Mapping[str, int | None],
              gammas: Sequence[int]) -> tuple[int, dict[int, int]]:
    """(grids shown of an event with a truth, {gamma: how many of them came within gamma})."""
    dists = [grid_distance(frames, truth[ev]) for ev, frames in grids
             if ev in truth and truth[ev] is not None and frames]
    return len(dists), {g: sum(d <= g for d in dists) for g in gammas}


def grid_recall(rounds: Iterable[Round], truth: Mapping[str, int]) -> GridRecall:
    """Mark every round's grid with whether it showed the true frame (reporting only: runs after
    localization) and summarise the recall over all of them."""
    rounds = list(rounds)
    dists: dict[str, list[int]] = {"contact": [], "separation": []}
    for r in rounds:
        tf = truth.get(r.event)
        if tf is None or not r.grid_frames:
            continue
        d = grid_distance(r.grid_frames, tf)
        r.grid_distance_to_truth, r.grid_contains_truth = d, d == 0
        dists.setdefault(r.event, []).append(d)
    alld = dists["contact"] + dists["separation"]
    out = GridRecall(grids=len(alld))
    for g in RESULT_GAMMAS:
        setattr(out, "exact" if g == 0 else f"within_{g}", float(np.mean([d <= g for d in alld])) if alld else None)
    out.contact = float(np.mean([d == 0 for d in dists["contact"]])) if dists["contact"] else None
    out.separation = float(np.mean([d == 0 for d in dists["separation"]])) if dists["separation"] else None
    # first-round grids: the sampling's own ceiling before any feedback
    first = [r.grid_contains_truth for r in rounds if r.round == 0 and r.grid_contains_truth is not None]
    out.first_round = float(np.mean(first)) if first else None
    return out
