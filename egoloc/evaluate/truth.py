"""The ground truth a result records for its reader (`ground_truth`, `grid_recall`), attached
always after the method has decided. The annotation itself is read by `clip.load_annotation`,
called only by evaluation and the simulated observer (tests/test_imports.py keeps it so)."""
from __future__ import annotations

from typing import Callable

from ..clip import Annotation, load_annotation
from ..result import GroundTruth, LocateResult, TrialInteraction
from .grids import grid_recall

NOTE = "read after localization, for reporting only"


def attach_truth(result: LocateResult, ann: Annotation | None) -> None:
    """Record the annotation in a finished result, with the grid recall of its rounds."""
    if ann is None:
        return
    truth = {k: v for k, v in (("contact", ann.contact_frame), ("separation", ann.separation_frame))
             if v is not None}
    if truth:
        # a result of every interaction has no one true frame per event: its grids are not scored
        result.grid_recall = grid_recall(result.rounds if result.interactions is None else [], truth)
        result.ground_truth = GroundTruth(contact_frame=truth["contact"], separation_frame=truth["separation"],
                                          note=NOTE)
    if result.interactions is not None and ann.all_interactions():
        gt = result.ground_truth or GroundTruth(note=NOTE, layout=("interactions", "note"))
        gt.interactions = [TrialInteraction(i.hand, i.contact_frame, i.separation_frame)
                           for i in ann.all_interactions()]
        result.ground_truth = gt


def annotator(clip) -> Callable[[LocateResult], None] | None:
    """`locate_clip(annotate=...)` for a clip: records its truth once the method has decided
    (None when the clip has no annotation)."""
    ann = load_annotation(clip)   # None when it has none; an invalid one is an InputError
    if ann is None:
        return None
    return lambda result: attach_truth(result, ann)
