"""Extension points as registries: localization methods, samplings, hand detectors, VLM backends and
dataset adapters are each one `Registry` of named entries, and the CLI, evaluate and the docs
read their choices, help and defaults from it (docs/extending.md).

An entry carries its name, a label, a config dataclass (defaults, `validate()`) and the function
that runs or builds it. A registry is filled by the modules of its package: the first lookup
imports every module of that package, so a new entry is one new module that calls `register`
at import time (or any code, e.g. a test, calling it before use).

`parse_settings` turns `--set key=value` pairs into typed values checked against config
dataclasses, so every config field is reachable from the command line without an argparse line.
"""
from __future__ import annotations

import dataclasses
import importlib
import pkgutil
import threading
import typing
from dataclasses import dataclass
from typing import Any, Callable, Generic, Iterator, TypeVar

from .errors import InputError


@dataclass(frozen=True)
class Entry:
    """One registered implementation. `config` is a dataclass whose fields are this entry's
    options (None: it has none); `run` runs or builds it (its signature is the extension
    point's, see the registry's docstring)."""

    name: str
    label: str
    run: Callable[..., Any]
    config: type | None = None
    help: str = ""


E = TypeVar("E", bound=Entry)


class Registry(Generic[E]):
    """Named entries of one extension point. `what` names it in messages ("method"); `flag` is
    the command-line option that picks an entry ("--method")."""

    def __init__(self, what: str, flag: str, package: str | None = None, doc: str = "") -> None:
        self.what, self.flag, self.package, self.doc = what, flag, package, doc
        self._entries: dict[str, E] = {}
        self._loaded = package is None
        self._lock = threading.RLock()

    def register(self, entry: E, *, replace: bool = False) -> E:
        """Add `entry`; a second entry of the same name is refused unless `replace`."""
        with self._lock:
            if entry.name in self._entries and not replace and self._entries[entry.name] is not entry:
                raise ValueError(f"{self.what} {entry.name!r} is already registered")
            if entry.config is not None and not dataclasses.is_dataclass(entry.config):
                raise TypeError(f"{self.what} {entry.name!r}: config must be a dataclass")
            self._entries[entry.name] = entry
        return entry

    def unregister(self, name: str) -> None:
        with self._lock:
            self._entries.pop(name, None)

    def _load(self) -> None:
        """Import every module of the package once: each registers its own entries."""
        if self._loaded:
            return
        with self._lock:
            if self._loaded:
                return
            self._loaded = True
            pkg = importlib.import_module(self.package)
            for m in pkgutil.iter_modules(pkg.__path__):
                if not m.name.startswith("_"):
                    importlib.import_module(f"{self.package}.{m.name}")

    def names(self) -> list[str]:
        self._load()
        return list(self._entries)

    def entries(self) -> list[E]:
        self._load()
        return list(self._entries.values())

    def __contains__(self, name: object) -> bool:
        self._load()
        return name in self._entries

    def __iter__(self) -> Iterator[E]:
        return iter(self.entries())

    def find(self, name: str) -> E | None:
        self._load()
        return self._entries.get(name)

    def get(self, name: str) -> E:
        """The entry called `name`; InputError (exit 2) naming the choices otherwise."""
        e = self.find(name)
        if e is None:
            raise InputError(f"{self.flag} must be one of {', '.join(self.names())} (got {name!r})")
        return e

    def help(self) -> str:
        """ "name: what it is" for each entry (argparse help, docs)."""
        return "; ".join(f"{e.name}: {e.help or e.label}" for e in self.entries())


# ---- config dataclasses ----------------------------------------------------------------------

def config_fields(cls: type | None) -> dict[str, dataclasses.Field]:
    """The init fields of a config dataclass by name (none for None)."""
    if cls is None:
        return {}
    return {f.name: f for f in dataclasses.fields(cls) if f.init}


def field_default(cls: type, name: str) -> Any:
    """A config field's default (argparse defaults are read from here, never repeated)."""
    f = config_fields(cls)[name]
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    raise KeyError(f"{cls.__name__}.{name} has no default")


def field_help(cls: type, name: str) -> str:
    return str(config_fields(cls)[name].metadata.get("help", ""))


def _hint(cls: type, name: str) -> Any:
    return typing.get_type_hints(cls)[name]


def _type_name(tp: Any) -> str:
    args = [a for a in typing.get_args(tp) if a is not type(None)]
    if args and len(args) < len(typing.get_args(tp)):
        return f"{_type_name(args[0])} or none"
    return getattr(tp, "__name__", str(tp))


def parse_value(cls: type, name: str, text: str) -> Any:
    """`text` as the type of `cls.name` (bool: true/false/1/0/yes/no/on/off; Optional: none/null).
    ValueError with a short reason when it does not parse."""
    tp = _hint(cls, name)
    args = typing.get_args(tp)
    optional = type(None) in args
    if optional:
        if text.strip().lower() in ("none", "null", ""):
            return None
        tp = next(a for a in args if a is not type(None))
    t = text.strip()
    if tp is bool:
        low = t.lower()
        if low in ("true", "1", "yes", "on"):
            return True
        if low in ("false", "0", "no", "off"):
            return False
        raise ValueError("expected true or false")
    if tp is int:
        return int(t)
    if tp is float:
        v = float(t)
        if v != v or v in (float("inf"), float("-inf")):
            raise ValueError("expected a finite number")
        return v
    if tp is str:
        return text
    raise ValueError(f"cannot be set from the command line ({_type_name(tp)})")


def parse_settings(pairs: list[str] | None, configs: list[type], *, flag: str = "--set",
                   context: str = "", skip: tuple[str, ...] = ()) -> dict[str, Any]:
    """`key=value` strings -> {key: typed value}, each key a field of one of `configs` (the
    selected method's and sampling's, and the shared one). InputError on an unknown key or a bad
    value, naming the allowed keys; `skip` names fields that are not settable this way."""
    out: dict[str, Any] = {}
    for pair in pairs or []:
        key, sep, text = pair.partition("=")
        key = key.strip().replace("-", "_")
        if not sep or not key:
            raise InputError(f"{flag} expects key=value (got {pair!r})")
        owner = next((c for c in configs if key in config_fields(c)), None) if key not in skip else None
        if owner is None:
            known = sorted({k for c in configs for k in config_fields(c)} - set(skip))
            raise InputError(f"{flag} {key}: unknown option{context} (options: {', '.join(known)})")
        try:
            out[key] = parse_value(owner, key, text)
        except ValueError as e:
            raise InputError(f"{flag} {key}={text}: {e} ({_type_name(_hint(owner, key))})") from None
    return out


def opt(default: Any, help: str = "") -> Any:
    """A config field with its help text (`egoloc methods` lists it)."""
    return dataclasses.field(default=default, metadata={"help": help})
