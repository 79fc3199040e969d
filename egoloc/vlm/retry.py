"""The one retry policy: bounded attempts, exponential backoff with jitter, Retry-After honoured
(capped). Backends only classify failures (TransientError / PermanentError); nothing else retries
(the openai client is built with max_retries=0)."""
from __future__ import annotations

import random
import threading
import time
from dataclasses import dataclass
from typing import Callable, Protocol, TypeVar

from .errors import PermanentError, TransientError

T = TypeVar("T")


@dataclass(frozen=True)
class RetryPolicy:
    max_retries: int = 4          # re-attempts after the first try; total attempts = max_retries + 1
    backoff_s: float = 1.0        # first wait; doubles each retry
    max_backoff_s: float = 30.0   # cap on any single wait, Retry-After included
    jitter: float = 0.25          # each wait is scaled by a random factor in [1 - jitter, 1 + jitter]

    def delay(self, retry: int, retry_after: float | None = None, rng: random.Random | None = None) -> float:
        """Seconds to wait before re-attempt number `retry` (0-based)."""
        base = min(self.max_backoff_s, self.backoff_s * (2.0 ** retry))
        r = (rng or random).uniform(1.0 - self.jitter, 1.0 + self.jitter)
        d = base * r
        if retry_after is not None and retry_after > 0:
            d = max(d, float(retry_after))
        return max(0.0, min(self.max_backoff_s, d))


def env_number(name: str, default: float, *, minimum: float = 0.0, integer: bool = False) -> float:
    """A non-negative number from the environment variable `name`, else `default`; a bad value
    is an InputError naming the variable."""
    import math
    import os

    from ..errors import InputError

    raw = os.environ.get(name)
    if raw is None or not raw.strip():
        return default
    try:
        v = int(raw) if integer else float(raw)
    except ValueError:
        raise InputError(f"{name}={raw!r}: not a{'n integer' if integer else ' number'}") from None
    if not math.isfinite(v) or v < minimum:
        raise InputError(f"{name}={raw!r}: must be at least {minimum:g}")
    return v


def policy_from_env(max_retries: int | None = None, backoff_s: float | None = None,
                    max_backoff_s: float | None = None) -> RetryPolicy:
    """The retry policy, explicit arguments first, then EGOLOC_VLM_RETRIES / EGOLOC_VLM_BACKOFF /
    EGOLOC_VLM_MAX_BACKOFF, then the defaults (4 retries, 1 s doubling, 30 s cap)."""
    d = RetryPolicy()
    r = env_number("EGOLOC_VLM_RETRIES", d.max_retries, integer=True) if max_retries is None else max_retries
    b = env_number("EGOLOC_VLM_BACKOFF", d.backoff_s) if backoff_s is None else backoff_s
    c = env_number("EGOLOC_VLM_MAX_BACKOFF", d.max_backoff_s) if max_backoff_s is None else max_backoff_s
    return RetryPolicy(max_retries=max(0, int(r)), backoff_s=float(b), max_backoff_s=float(c))


@dataclass
class Outcome:
    value: object = None
    error: str | None = None      # set when every attempt failed
    attempts: int = 0
    retries: int = 0


def call_with_retry(fn: Callable[[], T], policy: RetryPolicy, *, sleep: Callable[[float], None] = time.sleep,
                    rng: random.Random | None = None, before_attempt: Callable[[], None] | None = None) -> Outcome:
    """Run fn until it succeeds, raises PermanentError, or the attempts are used up. Never raises
    TransientError/PermanentError; other exceptions (InputError, bugs) propagate."""
    out = Outcome()
    for attempt in range(policy.max_retries + 1):
        if before_attempt is not None:
            before_attempt()
        out.attempts += 1
        try:
            out.value = fn()
            out.error = None
            return out
        except PermanentError as e:
            out.error = f"{type(e).__name__}: {e}"
            return out
        except TransientError as e:
            out.error = f"{type(e).__name__}: {e}"
            if attempt == policy.max_retries:
                break
            out.retries += 1
            sleep(policy.delay(attempt, e.retry_after, rng))
    out.error = f"gave up after {out.attempts} attempts; last: {out.error}"
    return out


class RateLimiter(Protocol):
    def acquire(self) -> None: ...


class MinIntervalLimiter:
    """At most `rate` backend calls per second from this process (thread-safe)."""

    def __init__(self, rate: float, clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep):
        if rate <= 0:
            raise ValueError("rate must be positive")
        self.interval = 1.0 / rate
        self._next = 0.0
        self._lock = threading.Lock()
        self._clock, self._sleep = clock, sleep

    def acquire(self) -> None:
        with self._lock:
            now = self._clock()
            wait = self._next - now
            self._next = max(now, self._next) + self.interval
        if wait > 0:
            self._sleep(wait)
