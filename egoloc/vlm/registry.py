"""`--vlm SPEC` -> a Backend, through the registry of backends (`BACKENDS`). A spec is
"NAME[:ARG]"; each entry builds its backend from ARG (a model, a deployment, a path, or
key=value options checked against its config dataclass). Backends are imported lazily so the
core needs neither torch nor a network client it does not use."""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from ..errors import InputError
from ..registry import Entry, Registry, config_fields, opt, parse_value
from .base import Backend


@dataclass(frozen=True)
class BackendEntry(Entry):
    """A VLM backend: `run(arg, spec, http) -> Backend`. `arg` describes what follows "NAME:"
    ("MODEL"; "" when it takes key=value options or nothing), `default_arg` fills it in when
    omitted; `http`: it talks HTTP and takes the base URL, timeout, temperature and detail
    options; `interactive`: it asks the person at the terminal (one worker, no progress bar);
    `preferred(env)`: the default backend when this says yes (the first registered that does),
    `fallback`: the default otherwise; `loads_model`: building it loads a model, so a batch keeps
    one per process and spec (the others are built per clip, from the environment of the time)."""

    arg: str = ""
    default_arg: str = ""
    http: bool = False
    interactive: bool = False
    preferred: Callable[[dict], bool] | None = None
    fallback: bool = False
    loads_model: bool = False
    endpoint: Callable[[dict, str | None], str] | None = None   # (env, base_url) -> URL shown in messages


BACKENDS: Registry[BackendEntry] = Registry("VLM backend", "--vlm", package=__package__)


def spec_help() -> str:
    """The spec forms of every registered backend ("openai[:MODEL], ..., sim[:tau=0.1,...]")."""
    out = []
    for e in BACKENDS:
        if e.arg:
            out.append(f"{e.name}[:{e.arg}]" if e.default_arg else f"{e.name}:{e.arg}")
        elif e.config is not None and config_fields(e.config):
            from ..registry import field_default

            kv = ",".join(f"{k}={field_default(e.config, k)}" for k in config_fields(e.config))
            out.append(f"{e.name}[:{kv}]")
        else:
            out.append(e.name)
    return ", ".join(out)


def backend_entry(spec: str | None) -> BackendEntry | None:
    """The entry a spec names (None: unknown)."""
    return BACKENDS.find(str(spec or "").strip().partition(":")[0].lower())


def config_options(spec: str, cls: type, text: str) -> dict:
    """"k=v,k=v" -> typed options of config dataclass `cls` (InputError naming the allowed keys)."""
    opts: dict = {}
    allowed = config_fields(cls)
    for part in filter(None, (p.strip() for p in text.split(","))):
        if "=" not in part:
            raise InputError(f"--vlm {spec}: option '{part}' must be key=value")
        k, v = (x.strip() for x in part.split("=", 1))
        if k not in allowed:
            raise InputError(f"--vlm {spec}: unknown option '{k}' (allowed: {', '.join(allowed)})")
        try:
            opts[k] = parse_value(cls, k, v)
        except ValueError:
            raise InputError(f"--vlm {spec}: option {k}={v!r} is not a valid "
                             f"{getattr(allowed[k].type, '__name__', allowed[k].type)}") from None
    return opts


def read_env_file(path: str | os.PathLike) -> dict[str, str]:
    """KEY=VALUE lines of a .env file the user named (comments, `export` and quotes allowed)."""
    p = Path(path)
    try:
        lines = p.read_text(encoding="utf-8").splitlines()
    except OSError as e:
        raise InputError(f"{p}: cannot read env file ({e.strerror or e})")
    out: dict[str, str] = {}
    for line in lines:
        line = line.strip()
        if not line or line.startswith("#") or "=" not in line:
            continue
        k, v = line.split("=", 1)
        k = k.strip()
        if k.startswith("export "):
            k = k[len("export "):].strip()
        v = v.strip()
        if len(v) >= 2 and v[0] == v[-1] and v[0] in "'\"":
            v = v[1:-1]
        elif " #" in v:
            v = v.split(" #", 1)[0].rstrip()
        if k:
            out[k] = v
    return out


def environment(env_file: str | os.PathLike | None = None) -> dict[str, str]:
    """The process environment, with a named .env file filling in what it does not set."""
    env = dict(read_env_file(env_file)) if env_file else {}
    env.update({k: v for k, v in os.environ.items()})
    return env


def default_vlm_spec(env_file: str | os.PathLike | None = None, *, base_url: str | None = None) -> str:
    """The first backend that says it is preferred in this environment (an API key is set), else
    the offline fallback. Given a base URL (`--base-url` without `--vlm`), the first backend that
    talks HTTP: the URL names an OpenAI-compatible server (a local one often needs no key)."""
    if base_url:
        e = next(e for e in BACKENDS if e.http)
        return f"{e.name}:{e.default_arg}" if e.default_arg else e.name
    env = environment(env_file)
    for e in BACKENDS:
        if e.preferred is not None and e.preferred(env):
            return f"{e.name}:{e.default_arg}" if e.default_arg else e.name
    return offline_vlm_spec()


def offline_vlm_spec() -> str:
    """The backend that needs neither a key nor a model (the demo's)."""
    return next(e.name for e in BACKENDS if e.fallback)


def make_backend(spec: str, *, base_url: str | None = None, timeout: float | None = None,
                 temperature: float | None = None, top_p: float | None = None, detail: str | None = None,
                 env_file: str | os.PathLike | None = None) -> Backend:
    """Build the backend a --vlm spec names. InputError (exit 2) on a bad spec or missing setup.
    HTTP options (base_url, timeout, temperature, top_p, detail, env_file) apply to the entries
    that talk HTTP."""
    spec = (spec or "").strip()
    name, _, arg = spec.partition(":")
    entry = BACKENDS.find(name.lower())
    if entry is None:
        raise InputError(f"--vlm {spec!r}: unknown VLM backend (use one of: {spec_help()})")
    http = dict(base_url=base_url, timeout=timeout, temperature=temperature, top_p=top_p, detail=detail,
                env=environment(env_file))
    backend = entry.run(arg or entry.default_arg, spec, http)
    backend.spec = spec
    return backend


def preflight(spec: str, *, base_url: str | None = None, probe: bool = True, **settings: Any) -> Backend:
    """Everything about the VLM setup that can be wrong, checked once before the first clip:
    the EGOLOC_VLM_* variables, the base URL (given to any backend), the spec and its options,
    the HTTP backends' `settings` (make_backend's timeout, temperature, ...), and (`probe`) that
    the backend's server answers at all. InputError (exit 2) otherwise."""
    from .endpoint import check_base_url
    from .retry import check_environment

    check_environment()
    if base_url is not None:
        check_base_url(base_url)
    backend = make_backend(spec, base_url=base_url, **settings)
    if probe:
        backend.check_endpoint()
    return backend


def _heuristic_options(spec: str, arg: str) -> dict:
    """key=value options passed through to HeuristicBackend (numbers parsed)."""
    opts: dict = {}
    for part in filter(None, (p.strip() for p in arg.split(","))):
        if "=" not in part:
            raise InputError(f"--vlm {spec}: option '{part}' must be key=value")
        k, v = (x.strip() for x in part.split("=", 1))
        for conv in (int, float):
            try:
                opts[k] = conv(v)
                break
            except ValueError:
                opts[k] = v
    try:
        import inspect

        from .heuristic import HeuristicBackend
        inspect.signature(HeuristicBackend).bind(**opts)
    except TypeError as e:
        raise InputError(f"--vlm {spec}: {e}") from None
    return opts


# ---- the built-in backends -------------------------------------------------------------------

def _openai(arg: str, spec: str, http: dict) -> Backend:
    from .openai_backend import OpenAIBackend

    return OpenAIBackend(arg, **http)


def _azure(arg: str, spec: str, http: dict) -> Backend:
    if not arg:
        raise InputError(f"--vlm {spec.partition(':')[0]}:DEPLOYMENT needs the deployment name")
    from .openai_backend import AzureBackend

    http.pop("base_url")
    return AzureBackend(arg, **http)


def _hf(arg: str, spec: str, http: dict) -> Backend:
    if not arg:
        raise InputError(f"--vlm {spec.partition(':')[0]}:PATH needs the path of a local model directory")
    from .hf import HFBackend

    return HFBackend(arg)


@dataclass
class SimConfig:
    """The simulated observer (egoloc.vlm.sim): answers from the truth with human-like noise."""

    tau: float = opt(0.1, "timing noise, seconds")
    lapse: float = opt(0.05, "probability of a random answer")
    seed: int = opt(0, "its random seed")


def _sim(arg: str, spec: str, http: dict) -> Backend:
    from .sim import SimBackend

    return SimBackend(**config_options(spec, SimConfig, arg))


def _human(arg: str, spec: str, http: dict) -> Backend:
    if arg:
        raise InputError(f"--vlm {spec}: takes no options")
    from .human import HumanBackend

    return HumanBackend()


def _heuristic(arg: str, spec: str, http: dict) -> Backend:
    from .heuristic import HeuristicBackend

    return HeuristicBackend(**_heuristic_options(spec, arg)) if arg else HeuristicBackend()


def _openai_url(env: dict, base_url: str | None) -> str:
    return base_url or env.get("OPENAI_BASE_URL") or "https://api.openai.com/v1"


def _azure_url(env: dict, base_url: str | None) -> str:
    return env.get("AZURE_OPENAI_ENDPOINT") or base_url or env.get("OPENAI_BASE_URL") or ""


BACKENDS.register(BackendEntry(
    name="openai", label="OpenAI or an OpenAI-compatible server (--base-url)", run=_openai, arg="MODEL",
    default_arg="gpt-4o", http=True, preferred=lambda env: bool(env.get("OPENAI_API_KEY")), endpoint=_openai_url))
BACKENDS.register(BackendEntry(
    name="azure", label="Azure OpenAI", run=_azure, arg="DEPLOYMENT", http=True, endpoint=_azure_url))
BACKENDS.register(BackendEntry(name="hf", label="a local Hugging Face model directory (hf extra)", run=_hf,
                               arg="PATH", loads_model=True))
BACKENDS.register(BackendEntry(name="heuristic", label="the offline judge (hand speed and depth, no model)",
                               run=_heuristic, fallback=True))
BACKENDS.register(BackendEntry(name="human", label="you answer each question in this terminal", run=_human,
                               interactive=True,
                               help="you answer each question in this terminal; each image it asks about is "
                                    "saved under the clip's output folder in human/ (also with --no-cache)"))
BACKENDS.register(BackendEntry(name="sim", label="the simulated observer (reads the truth: evaluation only)",
                               run=_sim, config=SimConfig))


def __getattr__(name: str) -> Any:
    if name == "SPECS":            # the spec forms, read when asked (a registered backend adds its own)
        return spec_help()
    raise AttributeError(name)
