"""How a batch runs (`BatchOptions`) and the checks of those options against a config, made
before any clip starts: the command line, the Python API and evaluation share them."""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..errors import InputError
from .jobs import vlm_spec_of

EXECUTORS = ("local", "ray")


def check_executor(jobs: int, executor: str, ray_address: str | None = None,
                   clip_timeout: float | None = None) -> None:
    """--jobs, --executor, --ray-address and --clip-timeout, as `egoloc locate` and `egoloc
    evaluate` both take them."""
    if ray_address and executor != "ray":
        raise InputError("--ray-address needs --executor ray")
    if jobs < 1:
        raise InputError(f"--jobs must be at least 1 (got {jobs})")
    if executor not in EXECUTORS:
        raise InputError(f"--executor must be local or ray (got {executor!r})")
    if clip_timeout is not None:
        if not (clip_timeout > 0 and math.isfinite(clip_timeout)):
            raise InputError(f"--clip-timeout must be a positive number of seconds (got {clip_timeout:g})")
        if executor == "ray":
            raise InputError("--clip-timeout applies to the local executor, not --executor ray")


def check_http(spec: str, given: dict) -> None:
    """The HTTP backends' settings (`given`: the flag's name -> value) only with such a backend."""
    if not given:
        return
    from ..vlm.registry import BACKENDS, backend_entry

    e = backend_entry(spec)
    if e is not None and not e.http:
        flags = [f"--{k}" for k in given]
        over = " and ".join(f"{b.name}:" for b in BACKENDS if b.http)
        raise InputError(f"{'/'.join(flags)} {'applies' if len(flags) == 1 else 'apply'} to the {over} "
                         f"backends only (--vlm is {spec})")


def check_ray(executor: str, ray_address: str | None) -> None:
    """A cluster address that cannot be reached fails in seconds, not minutes."""
    from .executor import check_ray_address, ray_address_of

    if executor == "ray" and ray_address_of(ray_address):
        check_ray_address(ray_address_of(ray_address))


def interactive(cfg: Any) -> bool:
    """Whether the backend of `cfg` asks the person at this terminal."""
    from ..vlm.registry import backend_entry

    e = backend_entry(vlm_spec_of(cfg))
    return bool(e is not None and e.interactive)


@dataclass(frozen=True)
class BatchOptions:
    """How a batch runs (none of this changes a result, so none of it enters the config hash)."""

    jobs: int = 1
    executor: str = "local"                # "local" | "ray"
    ray_address: str | None = None
    skip_existing: bool = False
    report: bool = True
    segment_mp4: bool = False
    use_cache: bool = True
    base_url: str | None = None
    vlm_timeout: float | None = None
    vlm_temperature: float | None = None
    vlm_detail: str | None = None
    depth_dir: str | None = None
    intrinsics: str | None = None
    rate_limit: float | None = None        # VLM calls per second for the whole batch
    quiet: bool = False
    clip_timeout: float | None = None      # seconds a clip may run (worker processes; never --vlm human)

    def http(self) -> dict:
        """The HTTP backends' settings that are given (the flag's name -> value)."""
        given = {"timeout": self.vlm_timeout, "temperature": self.vlm_temperature, "detail": self.vlm_detail}
        return {k: v for k, v in given.items() if v is not None}

    def validate(self, cfg: Any) -> None:
        """InputError (exit 2) on options that cannot run with `cfg`; touches no network."""
        check_executor(self.jobs, self.executor, self.ray_address, self.clip_timeout)
        check_http(vlm_spec_of(cfg), self.http())
        if self.vlm_temperature is not None and not 0 <= self.vlm_temperature <= 2:
            raise InputError(f"--temperature must be between 0 and 2 (got {self.vlm_temperature:g})")
        if interactive(cfg) and (self.jobs > 1 or self.executor == "ray"):
            raise InputError(f"--vlm {cfg.vlm} reads answers from this terminal: use --jobs 1 and the local executor")
        if self.rate_limit is not None and not self.rate_limit > 0:
            raise InputError(f"--rate-limit must be positive (got {self.rate_limit})")
        if bool(self.depth_dir) != bool(self.intrinsics):
            raise InputError("--depth and --intrinsics go together (depth needs the camera intrinsics)")
        for p, what in ((self.depth_dir, "--depth"), (self.intrinsics, "--intrinsics")):
            if p and not Path(p).exists():
                raise InputError(f"{p}: no such file or directory ({what})")

    def warnings(self, cfg: Any) -> list[str]:
        """What these options will not do with `cfg` (said once, before the batch)."""
        if self.clip_timeout is not None and interactive(cfg):
            return [f"--clip-timeout does not apply to --vlm {cfg.vlm}: a person answers at their own pace"]
        return []

    def preflight(self, cfg: Any) -> None:
        """The VLM setup and the cluster fail before any clip starts: the backend's settings,
        base URL and spec (hf: only its directory), whether the server answers at all, and
        whether --ray-address accepts a connection."""
        from ..vlm import preflight

        check_ray(self.executor, self.ray_address)
        preflight(vlm_spec_of(cfg), base_url=self.base_url, **self.http())
