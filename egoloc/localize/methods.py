"""The localization methods and EgoLoc's samplings: their registries, entries and configs.

A method's `run(ss, trial, seed) -> TrialResult` finds one contact and separation per trial;
`run_all(ss, cfg) -> AllInteractions` (optional) finds every interaction (`interactions="all"`,
or always when `scope == "all"`). A sampling's `run(ss, event, seg, bounds, trial, rng) ->
EventResult` localizes one event for the methods whose entry says `sampled` (the records:
egoloc.localize.records). `questions_per_event(cfg)` is at most how many VLM questions one event
asks (the human backend's "question k of at most N").

Options of one method or sampling live in its config dataclass; `LocateConfig` holds only what
every method shares and reads the selected entries' options by name (`cfg.n_key`).
A new method or sampling is one module in this package calling `METHODS.register` or
`SAMPLINGS.register` (docs/extending.md); the built-in ones are registered in
egoloc.localize.builtin, which imports their functions (this module imports none of them).
"""
from __future__ import annotations

import math

from dataclasses import dataclass
from typing import Any, Callable

from ..errors import ConfigError
from ..registry import Entry, Registry, opt

METHODS: Registry["Method"] = Registry("method", "--method", package=__package__)
SAMPLINGS: Registry["Sampling"] = Registry("sampling", "--sampling", package=__package__)


@dataclass(frozen=True)
class Method(Entry):
    run_all: Callable[..., Any] | None = None     # every interaction -> AllInteractions (None: one per clip only)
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

CROP_MODES = ("auto", "on", "off")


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
    crop: str = opt("auto", "tiles cropped around the tracked hand: auto (every-interaction search only), on, off")
    max_gap_s: float = opt(1.0, "every interaction: each hand's state is asked at least this often (s)")

    def validate(self) -> None:
        _check_anchor_edge(self.anchor_edge)
        _check(str(self.crop) in CROP_MODES, "crop", f"must be {', '.join(CROP_MODES)} (got {self.crop!r})")
        _check_grid(self.n_adj)
        _check(int(self.n_key) >= 1, "n_key", f"must be at least 1 (N_key; got {self.n_key})")
        _check(0 < float(self.mu_vel) <= 1, "mu_vel", f"must be in (0, 1] (got {self.mu_vel})")
        _check(int(self.feedback_rounds) >= 0, "feedback_rounds", f"must be >= 0 (got {self.feedback_rounds})")
        _check(int(self.max_calls_per_event) >= 1, "max_calls_per_event",
               f"must be >= 1 (got {self.max_calls_per_event})")
        _check(math.isfinite(float(self.max_gap_s)) and 0 < float(self.max_gap_s) <= 60, "max_gap_s",
               f"must be in (0, 60] seconds (got {self.max_gap_s})")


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


def compared_methods() -> list[str]:
    """`egoloc evaluate`'s default methods, in table order."""
    ms = sorted((m for m in METHODS if m.compare is not None), key=lambda m: m.compare)
    return [m.name for m in ms]
