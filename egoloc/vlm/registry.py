"""`--vlm SPEC` -> a Backend. Backends are imported lazily so the core needs neither torch nor a
network client it does not use."""
from __future__ import annotations

import os
from pathlib import Path

from ..errors import InputError
from .base import Backend

SPECS = "openai[:MODEL], azure:DEPLOYMENT, hf:PATH, heuristic, human, sim[:tau=0.1,lapse=0.05,seed=0]"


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


def default_vlm_spec(env_file: str | os.PathLike | None = None) -> str:
    """openai:gpt-4o when an OpenAI key is configured, else the offline judge."""
    return "openai:gpt-4o" if environment(env_file).get("OPENAI_API_KEY") else "heuristic"


def _options(spec: str, text: str, allowed: dict[str, type]) -> dict:
    opts: dict = {}
    for part in filter(None, (p.strip() for p in text.split(","))):
        if "=" not in part:
            raise InputError(f"--vlm {spec}: option '{part}' must be key=value")
        k, v = (x.strip() for x in part.split("=", 1))
        if k not in allowed:
            raise InputError(f"--vlm {spec}: unknown option '{k}' (allowed: {', '.join(allowed)})")
        try:
            opts[k] = allowed[k](v)
        except ValueError:
            raise InputError(f"--vlm {spec}: option {k}={v!r} is not a valid {allowed[k].__name__}") from None
    return opts


def make_backend(spec: str, *, base_url: str | None = None, timeout: float | None = None,
                 temperature: float | None = None, top_p: float | None = None, detail: str | None = None,
                 env_file: str | os.PathLike | None = None) -> Backend:
    """Build the backend a --vlm spec names. InputError (exit 2) on a bad spec or missing setup.
    HTTP options (base_url, timeout, temperature, top_p, detail, env_file) apply to openai/azure."""
    spec = (spec or "").strip()
    name, _, arg = spec.partition(":")
    name = name.lower()
    http = dict(base_url=base_url, timeout=timeout, temperature=temperature, top_p=top_p, detail=detail,
                env=environment(env_file))
    backend: Backend
    if name == "openai":
        from .openai_backend import OpenAIBackend
        backend = OpenAIBackend(arg or "gpt-4o", **http)
    elif name == "azure":
        if not arg:
            raise InputError("--vlm azure:DEPLOYMENT needs the deployment name")
        from .openai_backend import AzureBackend
        http.pop("base_url")
        backend = AzureBackend(arg, **http)
    elif name == "hf":
        if not arg:
            raise InputError("--vlm hf:PATH needs the path of a local model directory")
        from .hf import HFBackend
        backend = HFBackend(arg)
    elif name == "sim":
        from .sim import SimBackend
        backend = SimBackend(**_options(spec, arg, {"tau": float, "lapse": float, "seed": int}))
    elif name == "human":
        if arg:
            raise InputError(f"--vlm {spec}: human takes no options")
        from .human import HumanBackend
        backend = HumanBackend()
    elif name == "heuristic":
        from .heuristic import HeuristicBackend
        backend = HeuristicBackend(**_heuristic_options(spec, arg)) if arg else HeuristicBackend()
    else:
        raise InputError(f"--vlm {spec!r}: unknown VLM backend (use one of: {SPECS})")
    backend.spec = spec
    return backend


def preflight(spec: str, *, base_url: str | None = None, probe: bool = True) -> Backend:
    """Everything about the VLM setup that can be wrong, checked once before the first clip:
    the EGOLOC_VLM_* variables, the base URL (given to any backend), the spec and its options,
    and (`probe`) that the backend's server answers at all. InputError (exit 2) otherwise."""
    from .endpoint import check_base_url
    from .retry import check_environment

    check_environment()
    if base_url is not None:
        check_base_url(base_url)
    backend = make_backend(spec, base_url=base_url)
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
        from .heuristic import HeuristicBackend
        import inspect
        inspect.signature(HeuristicBackend).bind(**opts)
    except TypeError as e:
        raise InputError(f"--vlm {spec}: {e}") from None
    return opts
