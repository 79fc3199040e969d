"""`egoloc methods [NAME]`: every method, sampling, VLM backend and hand detector, and each
method's and sampling's options with their defaults: the one list `locate --set` and `evaluate
--set` take, printed once (the options of a config several methods share are listed once)."""
from __future__ import annotations

import argparse
import shutil
import textwrap


def register(sub) -> None:
    p = sub.add_parser("methods", help="list the methods, samplings, VLM backends, hand detectors and --set options",
                       description="Each method and sampling with its options (--set KEY=VALUE), defaults and "
                                   "meaning; the VLM backends (--vlm) and hand detectors (--hands). With NAME, "
                                   "only that method or sampling.")
    p.add_argument("name", nargs="?", metavar="NAME", help="one method or sampling (default: all)")
    p.set_defaults(func=run)


def _wrap(head: str, text: str, width: int, indent: int = 26) -> list[str]:
    """`  head   text...` with the text wrapped at `width` under column `indent` (argparse's look)."""
    pad, head = " " * indent, f"  {head}"
    body = textwrap.wrap(text or "-", max(20, width - indent)) or ["-"]
    if len(head) + 1 < indent:
        return [head.ljust(indent) + body[0]] + [pad + b for b in body[1:]]
    return [head] + [pad + b for b in body]


def _options(cls, width: int, skip: tuple[str, ...] = ()) -> list[str]:
    from ..registry import config_fields, field_default, field_help

    out = []
    for name in config_fields(cls):
        if name in skip:
            continue
        d = field_default(cls, name)
        out += _wrap(f"{name}={'none' if d is None else d}", field_help(cls, name), width)
    return out or ["  (no options of its own)"]


def listing(name: str | None = None, width: int = 100) -> str:
    """The text `egoloc methods` prints (also the reference in docs)."""
    from ..errors import InputError
    from ..localize.methods import METHODS, SAMPLINGS

    if name is not None and name not in METHODS and name not in SAMPLINGS:
        raise InputError(f"{name!r} is neither a method ({', '.join(METHODS.names())}) nor a sampling "
                         f"({', '.join(SAMPLINGS.names())})")
    lines = _methods_part([e for e in METHODS if name in (None, e.name)], width)
    lines += _samplings_part([e for e in SAMPLINGS if name in (None, e.name)], width, bool(lines))
    if name is None:
        lines += _shared_part(width)
    return "\n".join(x for x in lines if x is not None) + "\n"


def _methods_part(methods: list, width: int) -> list[str]:
    from ..localize.methods import METHODS

    if not methods:
        return []
    lines = ["Methods (--method; default %s):" % METHODS.names()[0]]
    for e in methods:
        lines += _wrap(e.name, e.help or e.label, width)
    seen: dict[type | None, list[str]] = {}
    for e in methods:
        seen.setdefault(e.config, []).append(e.name)
    for cls, names in seen.items():
        lines += ["", f"Options of {', '.join(names)} (--set KEY=VALUE):"]
        lines += _options(cls, width)
    return lines


def _samplings_part(samplings: list, width: int, after: bool) -> list:
    from ..localize.methods import METHODS, SAMPLINGS

    if not samplings:
        return []
    sampled = ", ".join(e.name for e in METHODS if e.sampled)
    lines = ["" if after else None, f"Samplings of {sampled} (--sampling; default {SAMPLINGS.names()[0]}):"]
    for e in samplings:
        lines += _wrap(e.name, e.help or e.label, width)
    for e in samplings:
        lines += ["", f"Options of sampling {e.name} (--set KEY=VALUE):"]
        lines += _options(e.config, width)
    return lines


def _shared_part(width: int) -> list[str]:
    """The options every method shares, the VLM backends and the hand detectors."""
    from ..hands import DETECTORS
    from ..localize.types import LocateConfig
    from ..vlm.registry import BACKENDS
    from ._config import _NOT_SETTABLE

    lines = ["", "Options of every method (--set KEY=VALUE, or their own flags):"]
    lines += _options(LocateConfig, width, skip=_NOT_SETTABLE)
    lines += ["", "VLM backends (--vlm SPEC):"]
    for e in BACKENDS:
        lines += _wrap(e.name, e.help or e.label, width)
    lines += ["", "Hand detectors (--hands SPEC):"]
    for e in DETECTORS:
        lines += _wrap(e.name, e.help or e.label, width)
    return lines


def run(args: argparse.Namespace) -> int:
    import sys

    sys.stdout.write(listing(args.name, width=min(100, shutil.get_terminal_size((100, 24)).columns)))
    return 0
