"""The localization methods and EgoLoc's samplings, each a registry entry with its own config.

A method's `run(ss, trial, seed) -> TrialResult` finds one contact and separation per trial;
`run_all(ss, cfg) -> dict` (optional) finds every interaction (`interactions="all"`, or always
when `scope == "all"`). A sampling's `run(ss, event, seg, bounds, trial, rng) -> EventResult`
localizes one event for the methods whose entry says `sampled`. `questions_per_event(cfg)` is
at most how many VLM questions one event asks (the human backend's "question k of at most N").

Options of one method or sampling live in its config dataclass; `LocateConfig` holds only what
every method shares and reads the selected entries' options by name (`cfg.n_key`).
A new method or sampling is one module in this package calling `METHODS.register` or
`SAMPLINGS.register` (docs/extending.md).
"""
from __future__ import annotations

import math

from dataclasses import dataclass
from typing import Any, Callable

from ..errors import ConfigError
from ..registry import Entry, Registry, lazy, opt

METHODS: Registry["Method"] = Registry("method", "--method", package=__package__)
SAMPLINGS: Registry["Sampling"] = Registry("sampling", "--sampling", package=__package__)


@dataclass(frozen=True)
class Method(Entry):
    run_all: Callable[..., dict] | None = None    # every interaction (None: one per clip only)
    scope: str = "one"             # "one": one interaction even with interactions="all"; "either"; "all"
    mode: str | None = None        # a speed mode this method always uses ("2d"), else the clip's
    sampled: bool = False          # its event localizer is the selected sampling's
    compare: int | None = None     # its place in `egoloc evaluate`'s default comparison (None: not in it)
    plot_style: tuple[str, str] | None = None   # (colour, marker) in evaluate.plot (None: by sampling)
    plot_label: Callable[[str, dict], str] | None = None   # (label, params) -> its label there
    questions_per_event: Callable[[Any], int] = lambda cfg: 1

    def finds_all(self, interactions: str) -> bool:
        return self.scope == "all" or (self.scope == "either" and interactions == "all")


@dataclass(frozen=True)
class Sampling(Entry):
    own_grid: bool = False         # its own grid size (N_adj does not apply) at the smallest legible tile
    grid_note: str = ""            # what its grids show, for table labels when own_grid ("3x3 grids")
    plot_style: tuple[str, str, str, str] = ("#1b57b5", "o", "#7fa6e0", "h")   # colour, marker; 2D's
    questions_per_event: Callable[[Any], int] = lambda cfg: 1


# ---- configs ---------------------------------------------------------------------------------

def _check(ok: bool, field: str, problem: str) -> None:
    if not ok:
        raise ConfigError(field, problem)


def _check_grid(n_adj: int) -> None:
    _check(2 <= int(n_adj) <= 4, "n_adj", f"must be 2, 3 or 4 (N_adj, the grid's side; got {n_adj})")


def _check_anchor_edge(value: str) -> None:
    a = str(value)
    ok = a in ("none", "clip")
    if a.startswith("rel:"):
        try:
            f = float(a[4:])
            ok = math.isfinite(f) and f >= 0
        except ValueError:
            ok = False
    _check(ok, "anchor_edge", f"must be none, clip or rel:F with F a finite number >= 0 (got {a!r})")


@dataclass
class EgoLocConfig:
    """EgoLoc's keyframes, grid and closed-loop feedback (paper Sec. III-C..E, defaults Sec. IV-B)."""

    n_adj: int = opt(2, "grid is N_adj x N_adj (2..4)")
    n_key: int = opt(4, "keyframes per sampling round")
    mu_vel: float = opt(0.3, "speed discriminator: the slowest fraction of the clip")
    feedback: bool = opt(True, "closed-loop feedback")
    vlm_discriminator: bool = opt(True, "feedback asks the VLM whether the state after the event is visible")
    speed_discriminator: bool = opt(True, "feedback checks the estimate is among the slowest frames")
    feedback_rounds: int = opt(1, "re-localizations allowed per event")
    skip_contact_valley: bool = opt(True, "separation keyframes start after the contact's slow valley")
    edge_shift: bool = opt(False, "not in the paper: a yes at tile 1 looks earlier")
    trim_rest: bool = opt(True, "keyframes only between the hand's first and last movement")
    max_calls_per_event: int = opt(4, "VLM questions per event (adaptive sampling, every-interaction search)")
    anchor_edge: str = opt("clip", "fast, adaptive: anchor -> edge of its slow run: none, clip or rel:F")
    edge_gap_s: float = opt(0.0, "fast, adaptive: non-slow seconds a slow run may skip over")

    def validate(self) -> None:
        _check_anchor_edge(self.anchor_edge)
        _check_grid(self.n_adj)
        _check(int(self.n_key) >= 1, "n_key", f"must be at least 1 (N_key; got {self.n_key})")
        _check(0 < float(self.mu_vel) <= 1, "mu_vel", f"must be in (0, 1] (got {self.mu_vel})")
        _check(int(self.feedback_rounds) >= 0, "feedback_rounds", f"must be >= 0 (got {self.feedback_rounds})")
        _check(int(self.max_calls_per_event) >= 1, "max_calls_per_event",
               f"must be >= 1 (got {self.max_calls_per_event})")


@dataclass
class TPivotConfig:
    n_adj: int = opt(2, "grid is N_adj x N_adj (2..4)")
    tpivot_iterations: int = opt(4, "re-centre-and-halve iterations per event")

    def validate(self) -> None:
        _check_grid(self.n_adj)
        _check(int(self.tpivot_iterations) >= 1, "tpivot_iterations", f"must be >= 1 (got {self.tpivot_iterations})")


@dataclass
class GreedyConfig:
    greedy_max_tiles: int = opt(36, "the whole clip, subsampled to at most this many tiles")

    def validate(self) -> None:
        _check(int(self.greedy_max_tiles) >= 2, "greedy_max_tiles", f"must be >= 2 (got {self.greedy_max_tiles})")


@dataclass
class FastConfig:
    fast_calls_per_event: int = opt(2, "questions per event")
    fast_tiebreak: bool = opt(True, "one more question only when the two answers disagree")
    fast_doubt_s: float = opt(0.2, "a refinement answer this far (s) outside the bracket is doubt")
    fast_pad_interval_s: float = opt(0.1, "frames before the bracket only when pictures are this far apart (s)")
    fast_recheck_s: float = opt(0.2, "closer pictures: the tile before a bracket this long (s) is re-shown; "
                                     "read as after -> one more look (0: off)")

    def validate(self) -> None:
        _check(int(self.fast_calls_per_event) >= 1, "fast_calls_per_event",
               f"must be >= 1 (got {self.fast_calls_per_event})")
        _check(float(self.fast_doubt_s) >= 0, "fast_doubt_s", f"must be >= 0 seconds (got {self.fast_doubt_s})")
        _check(float(self.fast_recheck_s) >= 0, "fast_recheck_s", f"must be >= 0 seconds (got {self.fast_recheck_s})")
        _check(float(self.fast_pad_interval_s) >= 0, "fast_pad_interval_s",
               f"must be >= 0 seconds (got {self.fast_pad_interval_s})")


@dataclass
class AdaptiveConfig:
    grid_span_s: float = opt(0.4, "a first grid spans about this long (fps-scaled stride)")
    keyframe_gap_s: float = opt(0.0, "keyframes at least this far apart (0: the N slowest)")
    refine: bool = opt(True, "a strided answer is refined with consecutive frames")
    boundary_feedback: bool = opt(True, "tile 1 -> look earlier, -1 -> look later")
    adaptive_speed_check: bool = opt(False, "the speed discriminator on an accepted estimate")

    def validate(self) -> None:
        pass


@dataclass
class PaperConfig:
    """The paper's sampling and feedback as written: EgoLoc's own options only."""

    def validate(self) -> None:
        pass


# ---- question budgets --------------------------------------------------------------------------

def _sampled_budget(cfg) -> int:
    return SAMPLINGS.get(cfg.sampling).questions_per_event(cfg)


def _paper_budget(cfg) -> int:
    rounds = 1 + (int(cfg.feedback_rounds) if cfg.feedback else 0)
    return rounds + (rounds - 1 if cfg.vlm_discriminator else 0)


# ---- run functions: named, imported on use (the strategies import this module's registries) ------

_egoloc_trial = lazy(".egoloc:run_trial", __package__)
_tpivot_trial = lazy(".tpivot:run_trial", __package__)
_greedy_trial = lazy(".greedy:run_trial", __package__)
_every_interaction = lazy(".interactions:run_all", __package__)
_published = lazy(".interactions:run_published", __package__)
_fast_event = lazy(".fast:localize_event", __package__)
_adaptive_event = lazy(".egoloc:_localize_event_adaptive", __package__)
_paper_event = lazy(".egoloc:_localize_event", __package__)


DEFAULT_METHOD = METHODS.register(Method(
    name="egoloc", label="EgoLoc", run=_egoloc_trial, config=EgoLocConfig, run_all=_every_interaction,
    scope="either", sampled=True, questions_per_event=_sampled_budget, compare=0,
    help="keyframes from the hand speed, grids of neighbouring frames, closed-loop feedback")).name
METHODS.register(Method(
    name="egoloc-2d", label="EgoLoc-2D", run=_egoloc_trial, config=EgoLocConfig, run_all=_every_interaction,
    scope="either", mode="2d", sampled=True, questions_per_event=_sampled_budget, compare=3,
    help="EgoLoc on the 2D image-plane speed, depth unused"))
METHODS.register(Method(
    name="tpivot", label="T-PIVOT", run=_tpivot_trial, config=TPivotConfig,
    questions_per_event=lambda cfg: int(cfg.tpivot_iterations), compare=1, plot_style=("#1f7a3a", "^"),
    plot_label=lambda label, p: f"{label} ({p.get('tpivot_iterations') or TPivotConfig.tpivot_iterations} it.)",
    help="baseline: uniform grids over a window re-centred and halved each iteration"))
METHODS.register(Method(
    name="greedy", label="Greedy VLM", run=_greedy_trial, config=GreedyConfig, compare=2,
    plot_style=("#7a1f6e", "D"), plot_label=lambda label, p: f"{label} (whole clip, up to "
                                                             f"{p.get('greedy_max_tiles', GreedyConfig.greedy_max_tiles)} tiles)",
    help="baseline: one grid of the whole clip per event"))
METHODS.register(Method(
    name="egoloc-long-published", label="EgoLoc long (published)", run=None, config=EgoLocConfig,
    run_all=_published, scope="all", questions_per_event=_paper_budget,
    help="the published long-video algorithm (every interaction, right hand)"))

DEFAULT_SAMPLING = SAMPLINGS.register(Sampling(
    name="fast", label="Fast (2-3 questions per event)", run=_fast_event, config=FastConfig, own_grid=True,
    grid_note="3x3 grids",
    plot_style=("#b3261e", "*", "#e8837c", "P"),
    questions_per_event=lambda cfg: (int(cfg.fast_calls_per_event) + (1 if cfg.fast_tiebreak else 0))
    if cfg.feedback else 1,
    help="2 questions per event on 3x3 grids, a third only when they disagree (docs/sampling.md)")).name
SAMPLINGS.register(Sampling(
    name="adaptive", label="Adaptive (fps-scaled grids)", run=_adaptive_event, config=AdaptiveConfig,
    questions_per_event=lambda cfg: int(cfg.max_calls_per_event) if cfg.feedback else 1,
    help="fps-scaled 2x2 grids, refinement, boundary feedback"))
SAMPLINGS.register(Sampling(
    name="paper", label="Paper (Sec. III-D/E)", run=_paper_event, config=PaperConfig, questions_per_event=_paper_budget,
    plot_style=("#555555", "s", "#aaaaaa", "s"),
    help="the paper's Sec. III-D/E as written"))


def compared_methods() -> list[str]:
    """`egoloc evaluate`'s default methods, in table order."""
    ms = sorted((m for m in METHODS if m.compare is not None), key=lambda m: m.compare)
    return [m.name for m in ms]
