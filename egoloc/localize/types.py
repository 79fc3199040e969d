"""The user's config of a localization: `LocateConfig` (what the stages return: egoloc.localize.records)."""
from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any

from ..registry import opt
from .builtin import DEFAULT_METHOD, DEFAULT_SAMPLING
from ..vlm.prompts import VIEWS     # the camera: worn ("ego") or watching the person ("third")

INTERACTION_MODES = ("one", "all")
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

    method: str = opt(DEFAULT_METHOD, "the localization method (egoloc.localize.methods.METHODS)")
    vlm: str | None = opt(None, "backend spec; none: egoloc.vlm.default_vlm_spec()")
    sampling: str = opt(DEFAULT_SAMPLING, "EgoLoc's event localizer (methods whose entry is `sampled`)")
    object: str | None = opt(None, "names the target in the prompts (none: the universal prompt)")
    trials: int = opt(1, f"repeated trials, their estimates' lower median reported (1..{MAX_TRIALS})")
    seed: int = opt(0, f"trial k uses a seed derived from (seed, k) (0..{MAX_SEED})")
    tile_width: int | None = opt(None, "px per tile (none: the frame's width, within API bounds)")
    hands: str = opt("auto", "hand detector spec (egoloc.hands.DETECTORS)")
    mode: str | None = opt(None, "speed mode 3d, 2d or 3d-rgb (none: 3d with depth and intrinsics, else 2d)")
    depth_model: str | None = opt(None, "hf:DIR: Depth Anything pseudo-depth for RGB-only clips (implies 3d)")
    save_artifacts: bool = opt(True, "grids, frame images and speed.png beside result.json")
    interactions: str = opt("one", "one: the paper's task; all: every interaction of both hands")
    view: str = opt("ego", "ego: a worn camera; third: a camera watching the person (prompts only)")
    method_config: Any = opt(None, "the method's options (its entry's config dataclass)")
    sampling_config: Any = opt(None, "the sampling's options (none for methods that do not sample)")

    # Typed keywords for IDEs and type checkers; the defaults are the fields' own (read here from
    # each field). `**options`: the selected method's and sampling's options by name (n_adj=3).
    def __init__(self, *, method: str = method.default, vlm: str | None = vlm.default,
                 sampling: str = sampling.default, object: str | None = object.default,
                 trials: int = trials.default, seed: int = seed.default, tile_width: int | None = tile_width.default,
                 hands: str = hands.default, mode: str | None = mode.default,
                 depth_model: str | None = depth_model.default, save_artifacts: bool = save_artifacts.default,
                 interactions: str = interactions.default, view: str = view.default,
                 method_config: Any = None, sampling_config: Any = None,
                 **options: Any) -> None:
        given = dict(method=method, vlm=vlm, sampling=sampling, object=object, trials=trials, seed=seed,
                     tile_width=tile_width, hands=hands, mode=mode, depth_model=depth_model,
                     save_artifacts=save_artifacts, interactions=interactions, view=view, method_config=method_config,
                     sampling_config=sampling_config)
        self.__dict__.update(given)           # not through __setattr__: no rebuild per field
        self.__dict__["_unknown"] = {}
        self._build(options)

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
        from ..errors import ConfigError, InputError
        from .methods import METHODS, SAMPLINGS

        m = METHODS.find(self.method)
        if m is None:
            raise ConfigError("method", f"must be one of {', '.join(METHODS.names())} (got {self.method!r})")
        if SAMPLINGS.find(self.sampling) is None:
            raise ConfigError("sampling", f"must be one of {', '.join(SAMPLINGS.names())} (got {self.sampling!r})")
        if self._unknown:
            allowed = sorted(self.options())
            raise InputError(f"{', '.join(sorted(self._unknown))}: not an option of method {self.method}"
                             + (f" with sampling {self.sampling}" if m.sampled else "")
                             + f" (options: {', '.join(allowed) or 'none'})")
        if not 1 <= int(self.trials) <= MAX_TRIALS:
            raise ConfigError("trials", f"must be in 1..{MAX_TRIALS} (got {self.trials})")
        if not 0 <= int(self.seed) <= MAX_SEED:
            raise ConfigError("seed", f"must be in 0..{MAX_SEED} (got {self.seed})")
        if self.mode is not None and self.mode not in MODES:
            raise ConfigError("mode", f"must be 3d, 2d or 3d-rgb (got {self.mode!r})")
        if self.object is not None:
            o = str(self.object)
            if not o.strip() or len(o) > MAX_OBJECT_CHARS or any(ch in o for ch in "\n\r\t"):
                raise ConfigError("object", f"must be a short one-line phrase of 1..{MAX_OBJECT_CHARS} characters "
                                 f"(got {o[:40]!r})")
        if self.interactions not in INTERACTION_MODES:
            raise ConfigError("interactions", f"must be one or all (got {self.interactions!r})")
        if self.view not in VIEWS:
            raise ConfigError("view", f"must be {' or '.join(VIEWS)} (got {self.view!r})")
        if self.tile_width is not None and int(self.tile_width) < 16:
            raise ConfigError("tile_width", f"must be at least 16 px (got {self.tile_width})")
        for c in self._configs():
            c.validate()

    def check_resources(self) -> None:
        """`validate()`, then what the config names on disk: the hand detector's weights and the
        pseudo-depth model's folder (before any clip starts, not on the first one)."""
        self.validate()
        from ..motion.pseudodepth import check_options

        check_options(self.hands, self.depth_model)

    def question_budget(self) -> int | None:
        """At most how many VLM questions one clip asks (both events, every trial): the human
        backend's "question k of at most N". None for every interaction: how many events a clip
        holds is what the questions find out."""
        if self.finds_all:
            return None
        return 2 * int(self.entry.questions_per_event(self)) * int(self.trials)

    def to_dict(self) -> dict:
        """The flat record of this configuration (result.json provenance params, config hashes):
        the shared fields and the selected method's and sampling's options, nothing of any other
        method or sampling, so that adding an option to one entry leaves every other entry's
        records and hashes as they were. `sampling` itself is left out for a method that does not
        sample; the one-interaction task and the worn camera leave out their defaults."""
        d = {f.name: getattr(self, f.name) for f in fields(LocateConfig)
             if f.name not in ("method_config", "sampling_config")}
        from .methods import METHODS

        entry = METHODS.find(self.method)
        if entry is not None and not entry.sampled:
            del d["sampling"]
        d.update(self.options())
        if d["interactions"] == "one":   # the one-interaction task records (and hashes) exactly as before
            del d["interactions"]
        if d["view"] == "ego":           # likewise the worn camera
            del d["view"]
        return d
