"""The small typed records passed between the localization stages, and the user's config."""
from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any

from ..result import Round, Trial

from ..vlm.prompts import VIEWS     # the camera: worn ("ego") or watching the person ("third")
from .methods import DEFAULT_METHOD, DEFAULT_SAMPLING

INTERACTION_MODES = ("one", "all")
EVENTS = ("contact", "separation")
MAX_OBJECT_CHARS = 100
MODES = ("3d", "2d", "3d-rgb")
MAX_TRIALS = 1000           # repeated trials of one clip (the paper evaluates 3)
MAX_SEED = 2**32 - 1        # NumPy seeds are non-negative; trial k's seed derives from (seed, k)


@dataclass(init=False)
class LocateConfig:
    """Everything that changes what `locate_clip` finds (recorded in result.json provenance).

    The fields here are the ones every method shares; a method's own options (EgoLoc's N_adj,
    N_key, mu_vel, feedback ...; T-PIVOT's iterations) live in its config dataclass
    (`method_config`, egoloc.localize.methods) and those of EgoLoc's sampling in
    `sampling_config`. Both are given by name: ``LocateConfig(method="tpivot", n_adj=3)``, and
    read by name: ``cfg.n_adj``. A name that is no option of the selected method or sampling is
    an InputError at `validate()`.

    Defaults are the paper's (Sec. IV-B) -- N_adj=2, N_key=4, mu_vel=30 %, one feedback round --
    except `sampling="fast"` (two 3x3 grids per event, a third only when their answers disagree;
    docs/sampling.md)."""

    method: str = DEFAULT_METHOD
    vlm: str | None = None                 # backend spec; None = egoloc.vlm.default_vlm_spec()
    sampling: str = DEFAULT_SAMPLING       # EgoLoc's event localizer (methods whose entry is `sampled`)
    object: str | None = None              # names the target in the prompts (None: the universal prompt)
    trials: int = 1
    seed: int = 0
    tile_width: int | None = None          # px per tile (None: the frame's width, within API bounds)
    hands: str = "auto"                    # hand detector spec (egoloc.hands.DETECTORS)
    mode: str | None = None                # None: the rule of egoloc.stages.speed_mode
    depth_model: str | None = None         # "hf:DIR": Depth Anything pseudo-depth for RGB-only clips (-> 3d)
    save_artifacts: bool = True
    interactions: str = "one"              # "one": the paper's task; "all": every interaction of both hands
    view: str = "ego"                      # "ego": a worn camera; "third": a camera watching the person (prompts only)
    method_config: Any = None              # the method's options (its entry's config dataclass)
    sampling_config: Any = None            # the sampling's options (None for methods that do not sample)

    def __init__(self, **kw: Any) -> None:
        own = {f.name: f for f in fields(LocateConfig)}
        for name, f in own.items():
            object.__setattr__(self, name, kw.pop(name) if name in kw else f.default)
        self.__dict__["_unknown"] = {}
        self._build(kw)

    def _build(self, options: dict) -> None:
        """Make method_config and sampling_config of the selected entries: the given instance
        when it has the entry's type, else a new one carrying over the fields it shares, then
        `options` applied on top."""
        from .methods import METHODS, SAMPLINGS

        m = METHODS.find(self.method)
        s = SAMPLINGS.find(self.sampling) if m is not None and m.sampled else None
        left = dict(options)
        for attr, entry in (("method_config", m), ("sampling_config", s)):
            old = self.__dict__.get(attr)
            cls = entry.config if entry is not None else None
            if cls is None:
                object.__setattr__(self, attr, None)
                continue
            names = {f.name for f in fields(cls)}
            base = {} if old is None else {k: v for k, v in asdict(old).items() if k in names}
            base.update({k: left.pop(k) for k in list(left) if k in names})
            object.__setattr__(self, attr, cls(**base))
        self.__dict__["_unknown"].update(left)

    def _configs(self) -> list:
        d = self.__dict__
        return [c for c in (d.get("method_config"), d.get("sampling_config")) if c is not None]

    def __getattr__(self, name: str) -> Any:
        if name.startswith("_"):
            raise AttributeError(name)
        for c in self._configs():
            if name in c.__dataclass_fields__:
                return getattr(c, name)
        raise AttributeError(f"{name!r} is not an option of method {self.__dict__.get('method')!r}"
                             + (f" with sampling {self.__dict__.get('sampling')!r}"
                                if self.__dict__.get("sampling_config") is not None else ""))

    def __setattr__(self, name: str, value: Any) -> None:
        if name in LocateConfig.__dataclass_fields__:
            object.__setattr__(self, name, value)
            if name in ("method", "sampling"):
                self._build({})
            return
        for c in self._configs():
            if name in c.__dataclass_fields__:
                setattr(c, name, value)
                return
        raise AttributeError(f"{name!r} is not an option of method {self.method!r}")

    def unknown_options(self) -> list[str]:
        """Names given that are no option of the selected method or sampling (validate() refuses them)."""
        return sorted(self.__dict__["_unknown"])

    def options(self) -> dict:
        """The selected method's and sampling's options by name."""
        out: dict = {}
        for c in self._configs():
            out.update(asdict(c))
        return out

    @property
    def entry(self):
        """The method's registry entry (egoloc.localize.methods.METHODS)."""
        from .methods import METHODS

        return METHODS.get(self.method)

    @property
    def finds_all(self) -> bool:
        """Whether this configuration looks for every interaction: the method's scope ("all":
        always; "either": with interactions="all"). Methods of scope "one" find one even then
        (scored as one interaction)."""
        return self.entry.finds_all(self.interactions)

    @property
    def track_hand(self) -> str:
        """The hand(s) the motion stage follows for this configuration."""
        return "both" if self.finds_all else "auto"   # the published method reads the right hand's curve

    def validate(self) -> None:
        from ..errors import InputError
        from .methods import METHODS, SAMPLINGS

        m = METHODS.get(self.method)
        SAMPLINGS.get(self.sampling)
        if self._unknown:
            allowed = sorted(self.options())
            raise InputError(f"{', '.join(sorted(self._unknown))}: not an option of method {self.method}"
                             + (f" with sampling {self.sampling}" if m.sampled else "")
                             + f" (options: {', '.join(allowed) or 'none'})")
        if not 1 <= int(self.trials) <= MAX_TRIALS:
            raise InputError(f"--trials must be in 1..{MAX_TRIALS} (got {self.trials})")
        if not 0 <= int(self.seed) <= MAX_SEED:
            raise InputError(f"--seed must be in 0..{MAX_SEED} (got {self.seed})")
        if self.mode is not None and self.mode not in MODES:
            raise InputError(f"--mode must be 3d, 2d or 3d-rgb (got {self.mode!r})")
        if self.object is not None:
            o = str(self.object)
            if not o.strip() or len(o) > MAX_OBJECT_CHARS or any(ch in o for ch in "\n\r\t"):
                raise InputError(f"--object must be a short one-line phrase of 1..{MAX_OBJECT_CHARS} characters "
                                 f"(got {o[:40]!r})")
        if self.interactions not in INTERACTION_MODES:
            raise InputError(f"--interactions must be one or all (got {self.interactions!r})")
        if self.view not in VIEWS:
            raise InputError(f"--view must be {' or '.join(VIEWS)} (got {self.view!r})")
        if self.tile_width is not None and int(self.tile_width) < 16:
            raise InputError(f"tile width must be at least 16 px (got {self.tile_width})")
        for c in self._configs():
            c.validate()

    def question_budget(self) -> int:
        """About how many VLM questions one clip costs at most (both events, every trial): the
        human backend's "question k of about N"."""
        return 2 * int(self.entry.questions_per_event(self)) * int(self.trials)

    def to_dict(self) -> dict:
        """The flat record of every option (result.json provenance params, config hashes): the
        shared fields, the selected entries' options, and every other registered option at its
        default, so that records of different methods have the same keys."""
        from .methods import METHODS, SAMPLINGS

        d = {f.name: getattr(self, f.name) for f in fields(LocateConfig)
             if f.name not in ("method_config", "sampling_config")}
        for e in [*METHODS.entries(), *SAMPLINGS.entries()]:
            if e.config is not None:
                for k, v in asdict(e.config()).items():
                    d.setdefault(k, v)
        d.update(self.options())
        if d["interactions"] == "one":   # the one-interaction task records (and hashes) exactly as before
            del d["interactions"]
        if d["view"] == "ego":           # likewise the worn camera
            del d["view"]
        return d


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
