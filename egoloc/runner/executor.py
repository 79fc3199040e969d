"""Where a runner's jobs run: in this process, in a pool of worker processes, or as Ray tasks;
and the VLM rate limit the workers share."""
from __future__ import annotations

import os
import socket
import threading
import time
from typing import Any, Callable, Iterator, Sequence

from ..errors import InputError, MissingDependency
from ..pool import pool_results

RAY_CONNECT_TIMEOUT_S = 5.0    # --ray-address must accept a TCP connection within this


# ---- rate limit ------------------------------------------------------------------------------

class RateLimiter:
    """A thread-safe token bucket: at most `rate` acquisitions per second on average, bursts of
    up to `burst`. `acquire()` blocks until a token is free and returns the seconds it waited."""

    def __init__(self, rate: float, burst: float | None = None, clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep):
        if not rate > 0:
            raise InputError(f"--rate-limit must be positive (got {rate})")
        self.rate = float(rate)
        self.burst = float(burst if burst is not None else max(1.0, rate))
        self._tokens = self.burst
        self._clock, self._sleep = clock, sleep
        self._t = clock()
        self._lock = threading.Lock()

    def acquire(self, tokens: float = 1.0) -> float:
        waited = 0.0
        while True:
            with self._lock:
                now = self._clock()
                self._tokens = min(self.burst, self._tokens + (now - self._t) * self.rate)
                self._t = now
                if self._tokens >= tokens:
                    self._tokens -= tokens
                    return waited
                need = (tokens - self._tokens) / self.rate
            self._sleep(need)
            waited += need

    # context-manager form, for callers that prefer `with limiter:`
    def __enter__(self):
        self.acquire()
        return self

    def __exit__(self, *exc):
        return False



def execute(fn: Callable[[Any], Any], items: Sequence[Any], on_done: Callable[[int, Any], None],
            **how: Any) -> None:
    """`results(fn, items, **how)`, with `on_done(i, value)` called in the caller's thread as each
    item finishes (so the caller can rewrite its summary files without locks)."""
    found = results(fn, items, **how)
    try:
        for i, v in found:
            on_done(i, v)
    finally:
        found.close()          # now, not when the traceback lets go of it: the workers stop at once


def _raise(i: int, e: BaseException):
    raise e


def results(fn: Callable[[Any], Any], items: Sequence[Any], *, executor: str = "local", jobs: int = 1,
            ray_address: str | None = None, quiet: bool = False,
            on_error: Callable[[int, BaseException], Any] | None = None,
            adjust: Callable[[list, int], list] | None = None, stop: Callable[[], bool] | None = None,
            timeout_s: float | None = None, on_lost: Callable[[int, str], None] | None = None,
            on_stage: Callable[[int, str], None] | None = None) -> Iterator[tuple[int, Any]]:
    """Run `fn(item)` for every item -- in this process, in `jobs` spawned worker processes, or as
    Ray tasks -- yielding (index, value) as each one finishes. `fn` and the items must be
    picklable (a top-level function of dataclasses). A worker that dies is rebuilt and its item
    run once more (`on_lost(i, how)`); an item that still fails, or runs past `timeout_s` (worker
    processes only: with a time limit even one job runs in a worker), becomes `on_error(i, exc)`
    (default: raised). `adjust(items, concurrency)` may rewrite the items once the concurrency is
    known (rate-limit shares). Once `stop()` is true no further item starts (items already
    running finish and are reported). `on_stage(i, msg)`: what a worker process's item reports as
    it goes (`fn` reads its reporter with `worker_stages()`). Evaluation and batches share this
    one executor."""
    stop = stop or (lambda: False)
    items = list(items)
    fail = on_error or _raise
    if executor == "ray":
        if timeout_s is not None:
            raise InputError("--clip-timeout applies to the local executor, not --executor ray")
        yield from ray_results(fn, items, jobs=jobs, ray_address=ray_address, quiet=quiet, on_error=fail,
                               adjust=adjust, stop=stop)
        return
    if executor != "local":
        raise InputError(f"--executor must be local or ray (got {executor!r})")
    if adjust is not None:
        items = adjust(items, max(1, min(jobs, len(items))))
    if (jobs <= 1 or len(items) <= 1) and timeout_s is None:
        for i, it in enumerate(items):
            if stop():
                return
            yield i, fn(it)
        return
    pool = pool_results(fn, items, min(jobs, len(items)), stop=stop, timeout_s=timeout_s, on_lost=on_lost,
                        on_stage=on_stage)
    try:
        for i, v, err in pool:
            # err: a worker died twice (out of memory, a segfault in a native library), ran past
            # its time limit, or fn raised
            if isinstance(err, MissingDependency):   # every other clip would fail alike: stop the batch now
                raise err
            yield i, (fail(i, err) if err is not None else v)
    finally:
        pool.close()


def ray_results(fn, items: Sequence[Any], *, jobs: int = 1, ray_address: str | None = None, quiet: bool = False,
                on_error: Callable[[int, BaseException], Any] | None = None,
                adjust: Callable[[list, int], list] | None = None,
                stop: Callable[[], bool] | None = None) -> Iterator[tuple[int, Any]]:
    """Yield (index, fn(item)) as Ray tasks finish, on a local instance (max(2, jobs) CPUs, no
    dashboard, shut down after) or the cluster at `ray_address` (default: $RAY_ADDRESS). At most
    `jobs` tasks in flight (with jobs 1: the cluster's CPU count). Workers write their outputs
    themselves, so output folders and EGOLOC_CACHE must be on a filesystem every node sees
    (docs/cluster.md)."""
    try:
        import ray
    except ImportError:
        raise InputError("--executor ray needs Ray: pip install 'egoloc[ray]'")
    items = list(items)
    if not items:
        return
    started = False
    if not ray.is_initialized():
        kw = dict(log_to_driver=not quiet, configure_logging=True, logging_level="ERROR")
        address = ray_address_of(ray_address)
        if address:
            check_ray_address(address)
            ray.init(address=address, **kw)
        else:
            # address="local": always a new private instance, never a cluster that an earlier
            # `ray start` left recorded in /tmp/ray (naming a cluster is what --ray-address is for)
            ray.init(address="local", num_cpus=max(2, jobs), include_dashboard=False, **kw)
        started = True
    try:
        # a task holds one CPU: its clip's track pass runs in one thread (motion/stream.py)
        threads = os.environ.get("EGOLOC_TRACK_THREADS", "1")
        remote = ray.remote(num_cpus=1, max_retries=2,
                            runtime_env={"env_vars": {"EGOLOC_TRACK_THREADS": threads}})(fn)
        limit = jobs if jobs > 1 else max(1, int(ray.cluster_resources().get("CPU", 1)))
        if adjust is not None:
            items = adjust(items, limit)
        pending: dict = {}
        queue = list(enumerate(items))
        while queue or pending:
            if stop is not None and stop():
                queue.clear()            # nothing new starts; tasks in flight finish
                if not pending:
                    break
            while queue and len(pending) < limit:
                i, it = queue.pop(0)
                pending[remote.remote(it)] = i
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                i = pending.pop(ref)
                try:
                    v = ray.get(ref)
                except Exception as e:  # the task raised, or its worker/node died after retries
                    if on_error is None:
                        raise
                    v = on_error(i, e)
                yield i, v
    finally:
        if started:
            ray.shutdown()


def ray_address_of(ray_address: str | None) -> str | None:
    """The cluster to join: --ray-address, else $RAY_ADDRESS (Ray's own convention), else None."""
    return ray_address or os.environ.get("RAY_ADDRESS") or None


def check_ray_address(address: str, timeout_s: float = RAY_CONNECT_TIMEOUT_S) -> None:
    """InputError unless `address` (host:port, or ray://host:port) accepts a TCP connection within
    `timeout_s`: Ray itself waits minutes, silently, for a cluster that is not there. "auto" and
    "local" are Ray's own lookups and pass through."""
    from urllib.parse import urlsplit

    a = address.strip()
    if a in ("auto", "local"):
        return
    try:
        parts = urlsplit(a if "://" in a else f"ray://{a}")
        host, port = parts.hostname, parts.port
    except ValueError as e:
        raise InputError(f"--ray-address {address!r}: not HOST:PORT ({e})") from None
    if not host or not port:
        raise InputError(f"--ray-address {address!r}: give HOST:PORT (or ray://HOST:PORT), or auto")
    try:
        socket.create_connection((host, port), timeout=timeout_s).close()
    except OSError as e:
        why = "timed out" if isinstance(e, socket.timeout) else (e.strerror or type(e).__name__)
        raise InputError(f"--ray-address {address}: cannot reach {host}:{port} within {timeout_s:g} s ({why})") \
            from None


def job_mapper(executor: str = "local", jobs: int = 1, ray_address: str | None = None, quiet: bool = False):
    """A `mapper(fn, items)` for `egoloc.evaluate.evaluate(..., mapper=...)`: `results` of the
    evaluation's (clip, method) jobs, values yielded as they finish."""
    def mapper(fn, items):
        for _, v in results(fn, list(items), executor=executor, jobs=jobs, ray_address=ray_address, quiet=quiet):
            yield v
    return mapper


def ray_mapper(jobs: int = 1, ray_address: str | None = None, quiet: bool = False):
    """`job_mapper` on Ray (on a cluster: docs/cluster.md)."""
    return job_mapper("ray", jobs, ray_address, quiet)
