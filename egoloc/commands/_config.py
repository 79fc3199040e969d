"""The localization options of `locate` and `evaluate`: the named flags and the generic
`--set KEY=VALUE`, all read from the config dataclasses and the registries (defaults, choices,
types, help), so a new option or method needs no argparse line."""
from __future__ import annotations

import argparse
from typing import Any

from ..localize.methods import METHODS, SAMPLINGS
from ..localize.types import INTERACTION_MODES, MAX_SEED, MAX_TRIALS, MODES, LocateConfig
from ..registry import config_fields, field_default, options_help, parse_settings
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
    parts = []
    for e in METHODS:
        parts.append(f"method {e.name}: {options_help(e.config) or 'no options'}")
    for e in SAMPLINGS:
        parts.append(f"sampling {e.name}: {options_help(e.config) or 'no options of its own'}")
    shared = options_help(LocateConfig, skip=_NOT_SETTABLE)
    return ("an option of the method or its sampling, typed (true/false, numbers, none), repeatable; "
            f"all methods: {shared}; " + "; ".join(parts))


def add_method_args(p: argparse.ArgumentParser, *, evaluate: bool = False) -> None:
    """The flags that map to LocateConfig fields and options. Option flags default to None
    (not given: the config's own default applies, shown in the help)."""
    from ..hands import detector_spec, hands_help

    if not evaluate:
        p.add_argument("--method", default=_default("method"), choices=METHODS.names(), help=METHODS.help())
        p.add_argument("--interactions", default=_default("interactions"), choices=INTERACTION_MODES,
                       help="one: a contact and a separation (the paper's task); all: every interaction of both "
                            "hands, interactions.csv beside result.json")
        p.add_argument("--grid", type=int, default=None, metavar="N",
                       help=f"grid of N x N frames (N_adj, 2..4; default {_default('n_adj', _of('n_adj'))})")
        p.add_argument("--trials", type=bounded_int(1, MAX_TRIALS), default=_default("trials"), metavar="K",
                       help=f"repeated trials, their estimates' lower median reported (1..{MAX_TRIALS})")
        p.add_argument("--seed", type=bounded_int(0, MAX_SEED), default=_default("seed"), metavar="S",
                       help="trial k uses a seed derived from (S, k)")
        p.add_argument("--hands", default=_default("hands"), type=detector_spec, metavar="SPEC", help=hands_help())
        p.add_argument("--mode", default=_default("mode"), choices=MODES,
                       help="default: 3d with depth and intrinsics, else 2d (a plain video); "
                            "3d-rgb: approximate m/s from the hand's apparent size (RGB only, no weights)")
        p.add_argument("--depth-model", metavar="hf:DIR", default=_default("depth_model"),
                       help="Depth Anything pseudo-depth for RGB-only clips from a local directory (hf extra; "
                            "implies 3d)")
        p.add_argument("--feedback-rounds", type=int, default=None, metavar="R",
                       help=f"re-localizations per event (default {_default('feedback_rounds', _of('feedback_rounds'))})")
    p.add_argument("--sampling", default=None if evaluate else _default("sampling"), choices=SAMPLINGS.names(),
                   help=f"EgoLoc's sampling/feedback (default {_default('sampling')}): {SAMPLINGS.help()}")
    p.add_argument("--view", default=None if evaluate else _default("view"), choices=VIEWS,
                   help="ego: the camera is worn (default); third: a camera watching the person -- the prompts "
                        "say \"the person's right hand\" (hands are still named from the person's side)")
    p.add_argument("--object", default=_default("object"), metavar="TEXT",
                   help='name the target in the prompts, e.g. "the red mug" (default: the universal prompt)')
    p.add_argument("--n-key", type=int, default=None, metavar="N",
                   help=f"EgoLoc keyframes per sampling round N_key (default {_default('n_key', _of('n_key'))})")
    p.add_argument("--mu-vel", type=float, default=None, metavar="F",
                   help=f"speed discriminator: slowest fraction (default {_default('mu_vel', _of('mu_vel'))})")
    p.add_argument("--no-feedback", action="store_true", help="EgoLoc without closed-loop feedback (ablation)")
    p.add_argument("--no-vlm-discriminator", action="store_true", help="feedback without the VLM discriminator")
    p.add_argument("--no-speed-discriminator", action="store_true", help="feedback without the speed discriminator")
    if evaluate:
        p.add_argument("--hands", default=None, type=detector_spec, metavar="SPEC",
                       help="hand detector for every method (default: as locate); mediapipe measures the detector "
                            "users run on clips without masks")
        p.add_argument("--tpivot-iterations", type=int, default=None,
                       help=f"T-PIVOT iterations (default {_default('tpivot_iterations', _of('tpivot_iterations'))})")
    p.add_argument("--set", dest="settings", action="append", default=[], metavar="KEY=VALUE", help=set_help())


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
        flags = {"n_adj": "--grid", "feedback": "--no-feedback", "vlm_discriminator": "--no-vlm-discriminator",
                 "speed_discriminator": "--no-speed-discriminator"}
        k = cfg.unknown_options()[0]
        raise InputError(f"{flags.get(k, '--' + k.replace('_', '-'))}: not an option of method {args.method} "
                         f"(its options: {', '.join(sorted(cfg.options())) or 'none'})")
    cfg.validate()
    return cfg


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
