"""The localization options of `locate` and `evaluate`: the named flags and the generic
`--set KEY=VALUE`, all read from the config dataclasses and the registries (defaults, choices,
types, help), so a new option or method needs no argparse line."""
from __future__ import annotations

import argparse
from typing import Any

from ..localize.methods import METHODS, SAMPLINGS
from ..localize.types import INTERACTION_MODES, MAX_SEED, MAX_TRIALS, MODES, LocateConfig
from ..registry import config_fields, field_default, parse_settings
from ..vlm.prompts import VIEWS
from ._args import bounded_int

#: LocateConfig fields that are not options (--set cannot change them)
_NOT_SETTABLE = ("method", "sampling", "method_config", "sampling_config", "vlm", "trials", "seed", "hands",
                 "interactions")


def _default(name: str, cls: type = LocateConfig) -> Any:
    return field_default(cls, name)


def _of(name: str) -> type:
    """The config dataclass that declares option `name` (first registered)."""
    for e in [*METHODS.entries(), *SAMPLINGS.entries()]:
        if name in config_fields(e.config):
            return e.config
    raise KeyError(name)


def set_help() -> str:
    return "an option of the method or its sampling (typed; repeatable; egoloc methods lists them)"


def grid_help() -> str:
    own = [e for e in SAMPLINGS if e.own_grid]
    d = _default("n_adj", _of("n_adj"))
    skip = "; ".join(f"sampling {e.name}{' (the default)' if e.name == _default('sampling') else ''} "
                     f"asks its own {e.grid_note or 'grids'}" for e in own)
    return f"grid of N x N frames (N_adj, 2..4; default {d})" + (f"; {skip}" if skip else "")


def add_method_args(p: argparse.ArgumentParser, *, evaluate: bool = False) -> Any:
    """The flags that map to LocateConfig fields and options, in two help groups (the method;
    the hand motion it reads). Option flags default to None (not given: the config's own default
    applies, shown in the help)."""
    from ..hands import detector_spec, hands_help

    m = p.add_argument_group("method (egoloc methods: every method, sampling and option)")
    if not evaluate:
        m.add_argument("--method", default=_default("method"), choices=METHODS.names(),
                       help=f"localization method (default {_default('method')})")
        m.add_argument("--interactions", default=_default("interactions"), choices=INTERACTION_MODES,
                       help="one: a contact and a separation (the paper's task; default); all: every "
                            "interaction of both hands, interactions.csv beside result.json")
        m.add_argument("--grid", type=int, default=None, metavar="N", help=grid_help())
        m.add_argument("--trials", type=bounded_int(1, MAX_TRIALS), default=_default("trials"), metavar="K",
                       help=f"repeated trials, their estimates' lower median reported (1..{MAX_TRIALS}, "
                            f"default {_default('trials')})")
        m.add_argument("--seed", type=bounded_int(0, MAX_SEED), default=_default("seed"), metavar="S",
                       help=f"trial k uses a seed derived from (S, k) (default {_default('seed')})")
        m.add_argument("--feedback-rounds", type=int, default=None, metavar="R",
                       help=f"re-localizations per event (default {_default('feedback_rounds', _of('feedback_rounds'))})")
    m.add_argument("--sampling", default=None if evaluate else _default("sampling"), choices=SAMPLINGS.names(),
                   help=f"EgoLoc's sampling and feedback (default {_default('sampling')})")
    m.add_argument("--view", default=None if evaluate else _default("view"), choices=VIEWS,
                   help="ego: a worn camera (default); third: a camera watching the person (the prompts' words)")
    m.add_argument("--object", default=_default("object"), metavar="TEXT",
                   help='name the target in the prompts, e.g. "the red mug" (default: the universal prompt)')
    m.add_argument("--n-key", type=int, default=None, metavar="N",
                   help=f"EgoLoc keyframes per sampling round N_key (default {_default('n_key', _of('n_key'))})")
    m.add_argument("--mu-vel", type=float, default=None, metavar="F",
                   help=f"speed discriminator: slowest fraction (default {_default('mu_vel', _of('mu_vel'))})")
    m.add_argument("--no-feedback", action="store_true", help="EgoLoc without closed-loop feedback (ablation)")
    m.add_argument("--no-vlm-discriminator", action="store_true", help="feedback without the VLM discriminator")
    m.add_argument("--no-speed-discriminator", action="store_true", help="feedback without the speed discriminator")
    if evaluate:
        m.add_argument("--tpivot-iterations", type=int, default=None, metavar="N",
                       help=f"T-PIVOT iterations (default {_default('tpivot_iterations', _of('tpivot_iterations'))})")
    m.add_argument("--set", dest="settings", action="append", default=[], metavar="KEY=VALUE", help=set_help())
    h = p.add_argument_group("hand motion")
    if not evaluate:
        h.add_argument("--hands", default=_default("hands"), type=detector_spec, metavar="SPEC",
                       help=hands_help(short=True))
        h.add_argument("--mode", default=_default("mode"), choices=MODES,
                       help="default: 3d with depth and intrinsics, else 2d; 3d-rgb: approximate m/s from "
                            "the hand's apparent size")
        h.add_argument("--depth-model", metavar="hf:DIR", default=_default("depth_model"),
                       help="Depth Anything pseudo-depth for RGB-only clips from a local directory (hf extra; "
                            "implies 3d)")
    else:
        h.add_argument("--hands", default=None, type=detector_spec, metavar="SPEC",
                       help="hand detector for every method (default: as locate); mediapipe measures the detector "
                            "users run on clips without masks")
    return h


def _flag_options(args: argparse.Namespace) -> dict[str, Any]:
    """The option flags the user gave, as options by name (in label order)."""
    out: dict[str, Any] = {}
    for flag, key in (("grid", "n_adj"), ("n_key", "n_key"), ("mu_vel", "mu_vel"), ("sampling", "sampling"),
                      ("feedback_rounds", "feedback_rounds"), ("tpivot_iterations", "tpivot_iterations")):
        v = getattr(args, flag, None)
        if v is not None:
            out[key] = v
    for flag, key in (("no_feedback", "feedback"), ("no_vlm_discriminator", "vlm_discriminator"),
                      ("no_speed_discriminator", "speed_discriminator")):
        if getattr(args, flag, False):
            out[key] = False
    return out


def _configs_for(methods: list[str], sampling: str | None) -> list[type]:
    """The config dataclasses whose options `--set` may name for these methods."""
    configs: list[type] = [LocateConfig]
    s = SAMPLINGS.get(sampling or _default("sampling"))
    for m in methods:
        e = METHODS.get(m)
        if e.config is not None:
            configs.append(e.config)
        if e.sampled and s.config is not None:
            configs.append(s.config)
    return configs


def _settings(args: argparse.Namespace, methods: list[str], sampling: str | None) -> dict[str, Any]:
    names = ", ".join(methods)
    return parse_settings(args.settings, _configs_for(methods, sampling), skip=_NOT_SETTABLE,
                          context=f" of {'method' if len(methods) == 1 else 'methods'} {names}")


def locate_config(args: argparse.Namespace) -> LocateConfig:
    """`egoloc locate`'s LocateConfig: the flags, then `--set` (checked against the method's
    and its sampling's configs)."""
    from ..errors import InputError

    options = _flag_options(args)
    options.pop("sampling", None)
    # the shared fields' flags, then --set (which may name a shared field too: `--set object=mug`)
    fields = dict(method=args.method, vlm=args.vlm, sampling=args.sampling, trials=args.trials, seed=args.seed,
                  hands=args.hands, mode=args.mode, object=args.object, depth_model=args.depth_model,
                  interactions=args.interactions, view=args.view, save_artifacts=not args.no_artifacts)
    fields.update(options)
    fields.update(_settings(args, [args.method], args.sampling))
    cfg = LocateConfig(**fields)
    if cfg.unknown_options():
        k = cfg.unknown_options()[0]
        raise InputError(f"{flag_of(k)}: not an option of method {args.method} "
                         f"(its options: {', '.join(sorted(cfg.options())) or 'none'})")
    validate(cfg, args.settings)
    return cfg


#: config fields whose flag is not --<field-name> (the others: --n-key for n_key, ... or --set)
_FLAGS = {"n_adj": "--grid", "feedback": "--no-feedback", "vlm_discriminator": "--no-vlm-discriminator",
          "speed_discriminator": "--no-speed-discriminator", "save_artifacts": "--no-artifacts"}
_OWN_FLAG = {"n_key", "mu_vel", "feedback_rounds", "tpivot_iterations", "object", "trials", "seed", "mode",
             "interactions", "method", "sampling", "hands", "depth_model", "vlm"}


def flag_of(field: str, settings: list[str] = ()) -> str:
    """The command-line flag that sets config field `field` (`--set field` for those without
    one, or when the user gave it with --set)."""
    if any(s.partition("=")[0].strip().replace("-", "_") == field for s in settings):
        return f"--set {field}"
    if field in _FLAGS:
        return _FLAGS[field]
    return f"--{field.replace('_', '-')}" if field in _OWN_FLAG else f"--set {field}"


def validate(cfg: LocateConfig, settings: list[str] = ()) -> None:
    """cfg.validate(), its errors naming the flag the user typed rather than the field (the
    Python API's wording)."""
    from ..errors import ConfigError, InputError

    try:
        cfg.validate()
    except ConfigError as e:
        raise InputError(f"{flag_of(e.field, settings)} {e.problem}") from None


def evaluate_params(args: argparse.Namespace, methods: list[str]) -> dict[str, Any]:
    """`egoloc evaluate`'s options for make_variants: the flags, then `--set`."""
    params = _flag_options(args)
    params.pop("n_adj", None)         # evaluate's --grid is a list: one variant per value (make_variants)
    if args.object is not None:
        params["object"] = args.object
    if args.hands is not None:
        params["hands"] = args.hands
    if args.view not in (None, "ego"):     # ego: nothing recorded, as before
        params["view"] = args.view
    params.update(_settings(args, [m for m in methods if m in METHODS], args.sampling))
    return params


def add_server_args(group, between=None) -> None:
    """--base-url and --timeout, as locate and evaluate both take them; `between(group)` adds
    the options listed between the two."""
    group.add_argument("--base-url", metavar="URL", default=None,
                       help="an OpenAI-compatible server (vLLM, Ollama, llama.cpp, LM Studio; without --vlm: "
                            "openai:gpt-4o there, no key needed)")
    if between is not None:
        between(group)
    group.add_argument("--timeout", type=float, default=None, metavar="SECONDS",
                       help="seconds to wait for each read of a VLM reply for openai:/azure: (default 60, or "
                            "$EGOLOC_VLM_TIMEOUT); a whole request gets twice that, or $EGOLOC_VLM_DEADLINE")


def server_spec(args: argparse.Namespace) -> None:
    """A server's URL and no --vlm: that server (OpenAI-compatible) is the backend."""
    if args.vlm is None and args.base_url:
        from ..vlm import default_vlm_spec

        args.vlm = default_vlm_spec(base_url=args.base_url)
