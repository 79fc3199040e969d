"""The clip -> track -> VLM client wiring that `locate_clip`, the batch, `egoloc evaluate` and
`egoloc track` share, so each stage is built one way wherever it runs.

`speed_mode` is the one rule for the motion stage's mode: a method that fixes it (EgoLoc-2D:
"2d") wins, then an explicit `mode`, then pseudo-depth (an RGB-only clip tracked as RGB-D),
then the clip itself (depth and intrinsics: "3d", else "2d")."""
from __future__ import annotations

from typing import Any


def speed_mode(clip, mode: str | None = None, depth_model: str | None = None, method_mode: str | None = None) -> str:
    if method_mode:
        return method_mode
    if mode:
        return mode
    if depth_model:
        return "3d"
    return "3d" if clip.has_depth else "2d"


def config_mode(clip, cfg) -> str:
    """`speed_mode` for a LocateConfig."""
    return speed_mode(clip, cfg.mode, cfg.depth_model, cfg.entry.mode)


def track_for(clip, cfg, *, progress=None, use_cache: bool = True):
    """The motion stage for a LocateConfig: its detector, mode, pseudo-depth and hand(s)."""
    from .motion import compute_track

    kw: dict[str, Any] = {"hand": cfg.track_hand} if cfg.track_hand != "auto" else {}
    if progress is not None:
        kw["progress"] = progress
    if not use_cache:
        kw["use_cache"] = False
    return compute_track(clip, hands=cfg.hands, mode=config_mode(clip, cfg), depth_model=cfg.depth_model, **kw)


_BACKENDS: dict = {}


def backend_for(spec: str | None, *, base_url: str | None = None, shared: bool = False, **http):
    """The backend `spec` names (None: egoloc.vlm.default_vlm_spec()); `http`: timeout,
    temperature, detail of the HTTP backends (None = their default). `shared`: one backend per
    process and spec for a backend that loads a model (hf), so it is loaded once per batch, not
    once per clip. The others are cheap to build and read their key from the environment: built
    anew, a changed key (or a new server at a reused address) is never answered with an old one."""
    from .vlm import default_vlm_spec, make_backend
    from .vlm.registry import backend_entry

    spec = spec or default_vlm_spec()
    http = {k: v for k, v in http.items() if v is not None}
    if base_url is not None:
        http["base_url"] = base_url
    entry = backend_entry(spec)
    if not shared or entry is None or not entry.loads_model:
        return make_backend(spec, **http)
    key = (spec, tuple(sorted(http.items())))
    if key not in _BACKENDS:
        _BACKENDS[key] = make_backend(spec, **http)
    return _BACKENDS[key]


def client_for(spec: str | None, *, base_url: str | None = None, timeout: float | None = None,
               temperature: float | None = None, detail: str | None = None, use_cache: bool = True,
               rate_limiter=None, shared: bool = False):
    """A VLMClient (response cache, retries, accounting) over `backend_for(spec, ...)`."""
    from .vlm import VLMClient

    backend = backend_for(spec, base_url=base_url, shared=shared, timeout=timeout, temperature=temperature,
                          detail=detail)
    kw: dict[str, Any] = {}
    if not use_cache:
        kw["use_cache"] = False
    if rate_limiter is not None:
        kw["rate_limiter"] = rate_limiter
    return VLMClient(backend, **kw)
