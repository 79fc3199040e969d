"""The built-in methods and samplings, registered with the functions that run them.

This module imports the strategies (egoloc, tpivot, greedy, fast, interactions); they import the
registries of egoloc.localize.methods, never this module, so there is no import cycle.
"""
from __future__ import annotations

from . import egoloc, fast, greedy, interactions, tpivot
from .methods import (METHODS, SAMPLINGS, AdaptiveConfig, EgoLocConfig, FastConfig, GreedyConfig, Method,
                      PaperConfig, Sampling, TPivotConfig)


# ---- question budgets --------------------------------------------------------------------------

def _sampled_budget(cfg) -> int:
    return SAMPLINGS.get(cfg.sampling).questions_per_event(cfg)


def _paper_budget(cfg) -> int:
    rounds = 1 + (int(cfg.feedback_rounds) if cfg.feedback else 0)
    return rounds + (rounds - 1 if cfg.vlm_discriminator else 0)


DEFAULT_METHOD = METHODS.register(Method(
    name="egoloc", label="EgoLoc", run=egoloc.run_trial, config=EgoLocConfig, run_all=interactions.run_all,
    scope="either", sampled=True, questions_per_event=_sampled_budget, compare=0,
    help="keyframes from the hand speed, grids of neighbouring frames, closed-loop feedback")).name
METHODS.register(Method(
    name="egoloc-2d", label="EgoLoc-2D", run=egoloc.run_trial, config=EgoLocConfig, run_all=interactions.run_all,
    scope="either", mode="2d", sampled=True, questions_per_event=_sampled_budget, compare=3,
    help="EgoLoc on the 2D image-plane speed, depth unused"))
METHODS.register(Method(
    name="tpivot", label="T-PIVOT", run=tpivot.run_trial, config=TPivotConfig,
    questions_per_event=lambda cfg: int(cfg.tpivot_iterations), compare=1, plot_style=("#1f7a3a", "^"),
    plot_label=lambda label, p: f"{label} ({p.get('tpivot_iterations') or TPivotConfig.tpivot_iterations} it.)",
    help="baseline: uniform grids over a window re-centred and halved each iteration"))
METHODS.register(Method(
    name="greedy", label="Greedy VLM", run=greedy.run_trial, config=GreedyConfig, compare=2,
    plot_style=("#7a1f6e", "D"), plot_label=lambda label, p: f"{label} (whole clip, up to "
                                                             f"{p.get('greedy_max_tiles', GreedyConfig.greedy_max_tiles)} tiles)",
    help="baseline: one grid of the whole clip per event"))
METHODS.register(Method(
    name="egoloc-long-published", label="EgoLoc long (published)", run=None, config=EgoLocConfig,
    run_all=interactions.run_published, scope="all", questions_per_event=_paper_budget,
    help="the published long-video algorithm (every interaction, right hand)"))

DEFAULT_SAMPLING = SAMPLINGS.register(Sampling(
    name="fast", label="Fast (2-3 questions per event)", run=fast.localize_event, config=FastConfig, own_grid=True,
    grid_note="3x3 grids",
    plot_style=("#b3261e", "*", "#e8837c", "P"),
    questions_per_event=lambda cfg: (int(cfg.fast_calls_per_event) + (1 if cfg.fast_tiebreak else 0))
    if cfg.feedback else 1,
    help="2 questions per event on 3x3 grids, a third only when they disagree (docs/sampling.md)")).name
SAMPLINGS.register(Sampling(
    name="adaptive", label="Adaptive (fps-scaled grids)", run=egoloc._localize_event_adaptive, config=AdaptiveConfig,
    questions_per_event=lambda cfg: int(cfg.max_calls_per_event) if cfg.feedback else 1,
    help="fps-scaled 2x2 grids, refinement, boundary feedback"))
SAMPLINGS.register(Sampling(
    name="paper", label="Paper (Sec. III-D/E)", run=egoloc._localize_event, config=PaperConfig, questions_per_event=_paper_budget,
    plot_style=("#555555", "s", "#aaaaaa", "s"),
    help="the paper's Sec. III-D/E as written"))
