"""Evaluation: the paper's metrics (Section IV-C), trials and Table-I-shaped tables.

    from egoloc.evaluate import evaluate
    metrics = evaluate("data/s30", "out/eval30", methods=["egoloc", "tpivot"], vlm="sim", trials=5)
"""
from __future__ import annotations

from .metrics import GAMMAS, VideoScore, score_video
from .run import EvalOptions, Variant, evaluate, make_variants, metrics_markdown, run_job

__all__ = ["GAMMAS", "EvalOptions", "Variant", "VideoScore", "evaluate", "make_variants", "metrics_markdown",
           "run_job", "score_video"]
