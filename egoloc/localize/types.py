"""The small typed records passed between the localization stages, and the user's config."""
from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

METHODS = ("egoloc", "egoloc-2d", "tpivot", "greedy", "egoloc-long-published")
INTERACTION_MODES = ("one", "all")
EVENTS = ("contact", "separation")
SAMPLINGS = ("adaptive", "paper", "fast")
MAX_OBJECT_CHARS = 100


@dataclass
class LocateConfig:
    """Everything that changes what `locate_clip` finds (recorded in result.json provenance).

    Defaults are the paper's (Sec. IV-B) -- N_adj=2, N_key=4, mu_vel=30 %, one feedback round --
    except `sampling="fast"` (two 3x3 grids per event, a third only when their answers disagree;
    egoloc.localize.fast: it asks about half the questions of "adaptive" at equal or better
    accuracy on the synthetic sets, docs/sampling.md). `sampling="adaptive"` is the fps-scaled
    grid with refinement and boundary feedback, `sampling="paper"` the paper's sampling and
    feedback as written (egoloc.localize.egoloc); fields of the other samplings are then ignored
    (still recorded)."""

    method: str = "egoloc"                 # "egoloc" | "egoloc-2d" | "tpivot" | "greedy"
    vlm: str | None = None                 # backend spec; None = egoloc.vlm.default_vlm_spec()
    n_adj: int = 2                         # grid is n_adj x n_adj (2..4)
    n_key: int = 4                         # keyframes per sampling round
    mu_vel: float = 0.3                    # speed discriminator: slowest fraction of the clip
    feedback: bool = True                  # closed-loop feedback on/off (--no-feedback)
    vlm_discriminator: bool = True
    speed_discriminator: bool = True
    feedback_rounds: int = 1               # re-localizations allowed per event
    skip_contact_valley: bool = True       # separation keyframes start after the contact's slow valley
    edge_shift: bool = False               # opt-in, not in the paper: "yes" at tile 1 -> look earlier
    trim_rest: bool = True                 # keyframes only between the hand's first and last movement
    sampling: str = "fast"                 # "fast" (egoloc.localize.fast) | "adaptive" | "paper" (localize.egoloc)
    grid_span_s: float = 0.4               # adaptive: a first grid spans about this long (stride = fps-scaled)
    anchor_edge: str = "clip"              # adaptive: anchor -> edge of its slow run: "none" | "clip" | "rel:F"
    edge_gap_s: float = 0.0                # adaptive: non-slow frames (s) a slow run may skip over
    keyframe_gap_s: float = 0.0            # adaptive: keyframes at least this far apart (0: the N slowest)
    refine: bool = True                    # adaptive: a strided answer is refined with consecutive frames
    boundary_feedback: bool = True         # adaptive: tile 1 -> look earlier, -1 -> look later
    adaptive_speed_check: bool = False     # adaptive: the speed discriminator on an accepted estimate
    max_calls_per_event: int = 4           # adaptive: VLM questions per event (T-PIVOT: 4)
    fast_calls_per_event: int = 2          # fast: questions per event (egoloc.localize.fast)
    fast_tiebreak: bool = True             # fast: one more question only when the two answers disagree
    fast_doubt_s: float = 0.2              # fast: a refinement answer this far (s) outside the bracket is doubt
    fast_pad_interval_s: float = 0.1       # fast: frames before the bracket only when pictures are this far apart
    object: str | None = None              # names the target in the prompts (None: the universal prompt)
    trials: int = 1
    seed: int = 0
    tpivot_iterations: int = 4
    greedy_max_tiles: int = 36             # Greedy VLM: the whole clip, subsampled to this many tiles
    tile_width: int | None = None          # px per tile (None: the frame's width, within API bounds)
    hands: str = "auto"
    mode: str | None = None                # None: "3d" when depth+intrinsics, else "2d"; egoloc-2d: "2d"
    depth_model: str | None = None         # "hf:DIR": Depth Anything pseudo-depth for RGB-only clips (-> 3d)
    save_artifacts: bool = True
    interactions: str = "one"              # "one": the paper's task; "all": every interaction of both hands

    @property
    def finds_all(self) -> bool:
        """Whether this configuration looks for every interaction: EgoLoc and EgoLoc-2D with
        interactions="all", and the published long-video method always. T-PIVOT and Greedy VLM
        have no multi-interaction form; with "all" they still find one (scored as one interaction)."""
        return (self.interactions == "all" and self.method in ("egoloc", "egoloc-2d")) \
            or self.method == "egoloc-long-published"

    @property
    def track_hand(self) -> str:
        """The hand(s) the motion stage follows for this configuration."""
        return "both" if self.finds_all else "auto"   # the published method reads the right hand's curve

    def validate(self) -> None:
        from ..errors import InputError

        if self.method not in METHODS:
            raise InputError(f"--method must be one of {', '.join(METHODS)} (got {self.method!r})")
        if not 2 <= int(self.n_adj) <= 4:
            raise InputError(f"--grid (N_adj) must be 2, 3 or 4 (got {self.n_adj})")
        if int(self.n_key) < 1:
            raise InputError(f"N_key must be at least 1 (got {self.n_key})")
        if not 0 < float(self.mu_vel) <= 1:
            raise InputError(f"mu_vel must be in (0, 1] (got {self.mu_vel})")
        if int(self.trials) < 1:
            raise InputError(f"--trials must be at least 1 (got {self.trials})")
        if int(self.feedback_rounds) < 0:
            raise InputError(f"feedback_rounds must be >= 0 (got {self.feedback_rounds})")
        if int(self.tpivot_iterations) < 1:
            raise InputError(f"tpivot_iterations must be >= 1 (got {self.tpivot_iterations})")
        if int(self.greedy_max_tiles) < 2:
            raise InputError(f"greedy_max_tiles must be >= 2 (got {self.greedy_max_tiles})")
        if self.mode not in (None, "3d", "2d", "3d-rgb"):
            raise InputError(f"--mode must be 3d, 2d or 3d-rgb (got {self.mode!r})")
        if self.sampling not in SAMPLINGS:
            raise InputError(f"--sampling must be one of {', '.join(SAMPLINGS)} (got {self.sampling!r})")
        if int(self.max_calls_per_event) < 1:
            raise InputError(f"max_calls_per_event must be >= 1 (got {self.max_calls_per_event})")
        if int(self.fast_calls_per_event) < 1:
            raise InputError(f"fast_calls_per_event must be >= 1 (got {self.fast_calls_per_event})")
        if not float(self.fast_doubt_s) >= 0:
            raise InputError(f"fast_doubt_s must be >= 0 seconds (got {self.fast_doubt_s})")
        if not float(self.fast_pad_interval_s) >= 0:
            raise InputError(f"fast_pad_interval_s must be >= 0 seconds (got {self.fast_pad_interval_s})")
        if self.object is not None:
            o = str(self.object)
            if not o.strip() or len(o) > MAX_OBJECT_CHARS or any(ch in o for ch in "\n\r\t"):
                raise InputError(f"--object must be a short one-line phrase of 1..{MAX_OBJECT_CHARS} characters "
                                 f"(got {o[:40]!r})")
        if self.interactions not in INTERACTION_MODES:
            raise InputError(f"--interactions must be one or all (got {self.interactions!r})")
        if self.tile_width is not None and int(self.tile_width) < 16:
            raise InputError(f"tile width must be at least 16 px (got {self.tile_width})")

    def question_budget(self) -> int:
        """About how many VLM questions one clip costs at most (both events, every trial): the
        human backend's "question k of about N"."""
        if self.method == "greedy":
            per_event = 1
        elif self.method == "tpivot":
            per_event = int(self.tpivot_iterations)
        elif self.sampling == "adaptive":
            per_event = int(self.max_calls_per_event) if self.feedback else 1
        elif self.sampling == "fast":
            per_event = (int(self.fast_calls_per_event) + (1 if self.fast_tiebreak else 0)) if self.feedback else 1
        else:
            rounds = 1 + (int(self.feedback_rounds) if self.feedback else 0)
            per_event = rounds + (rounds - 1 if self.vlm_discriminator else 0)
        return 2 * per_event * int(self.trials)

    def to_dict(self) -> dict:
        d = asdict(self)
        if d["interactions"] == "one":   # the one-interaction task records (and hashes) exactly as before
            del d["interactions"]
        return d


@dataclass
class Round:
    """One localizer call and what followed it (one row of result.json trials[].rounds)."""

    event: str
    round: int
    grid_frames: list[int]
    strategy: dict[str, Any] = field(default_factory=dict)   # keyframes/anchor (egoloc), window (tpivot) ...
    grid_image: str | None = None          # path relative to the output folder
    answer_ok: bool = False
    answer_tile: int | None = None         # 1-based; None when none/failed
    answer_frame: int | None = None
    answer_none: bool = False              # the model said no tile fits (-1)
    raw: str | None = None
    error: str | None = None
    cached: bool = False
    estimate: int | None = None            # the frame this round proposes
    estimate_source: str = "answer"        # "answer" | "anchor: none" | "anchor: error" | ...
    vlm_verdict: bool | None = None        # discriminator: True = the state after the event is visible
    vlm_raw: str | None = None
    speed: float | None = None
    speed_verdict: bool | None = None      # within the slowest mu_vel of the clip
    accepted: bool | None = None           # None: not checked (feedback off or last round)
    outcome: str = ""
    image_size: list[int] | None = None       # [w, h] of the grid image sent (cost accounting)
    state_image_size: list[int] | None = None  # [w, h] of the discriminator's frame, when asked
    grid_contains_truth: bool | None = None   # filled AFTER localization, for reporting only
    grid_distance_to_truth: int | None = None

    def to_dict(self) -> dict:
        d = asdict(self)
        strat = d.pop("strategy")
        return {**{k: d[k] for k in ("event", "round")}, **strat, **{k: v for k, v in d.items() if k not in ("event", "round")}}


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

    def to_dict(self) -> dict:
        return {"trial": self.trial, "seed": self.seed,
                "contact_frame": self.contact.frame, "separation_frame": self.separation.frame,
                "contact_status": self.contact.status, "separation_status": self.separation.status,
                "notes": [n for n in (self.contact.note, self.separation.note) if n],
                "rounds": [r.to_dict() for r in self.rounds]}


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
