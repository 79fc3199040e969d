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


#: every EGOLOC_VLM_* variable: (default, integer, positive (> 0, else >= 0), maximum)
ENV_SETTINGS: dict[str, tuple[float, bool, bool, float]] = {
    "EGOLOC_VLM_RETRIES": (4, True, False, 100),
    "EGOLOC_VLM_BACKOFF": (1.0, False, False, 600.0),
    "EGOLOC_VLM_MAX_BACKOFF": (30.0, False, False, 3600.0),
    "EGOLOC_VLM_TIMEOUT": (60.0, False, True, 3600.0),
    "EGOLOC_VLM_DEADLINE": (0.0, False, False, 7200.0),        # 0: twice the timeout
    "EGOLOC_VLM_MAX_BYTES": (1_048_576, True, True, 1 << 30),
}


def env_number(name: str, default: float, *, minimum: float = 0.0, integer: bool = False, positive: bool = False,
               maximum: float | None = None, env: dict | None = None) -> float:
    """A finite number from the environment variable `name` (>= minimum, > 0 when `positive`,
    <= maximum), else `default`; a bad value is an InputError naming the variable."""
    import math
    import os

    from ..errors import InputError

    raw = (os.environ if env is None else env).get(name)
    if raw is None or not str(raw).strip():
        return default
    try:
        v = int(raw) if integer else float(raw)
    except ValueError:
        raise InputError(f"{name}={raw!r}: not a{'n integer' if integer else ' number'}") from None
    if not math.isfinite(v):
        raise InputError(f"{name}={raw!r}: not a finite number")
    if positive and not v > 0:
        raise InputError(f"{name}={raw!r}: must be more than 0")
    if v < minimum:
        raise InputError(f"{name}={raw!r}: must be at least {minimum:g}")
    if maximum is not None and v > maximum:
        raise InputError(f"{name}={raw!r}: must be at most {maximum:g}")
    return v


def env_setting(name: str, env: dict | None = None) -> float:
    default, integer, positive, maximum = ENV_SETTINGS[name]
    return env_number(name, default, integer=integer, positive=positive, maximum=maximum, env=env)


def check_environment(env: dict | None = None) -> None:
    """Every EGOLOC_VLM_* setting parses (InputError naming the first bad one), so a run fails
    before its first clip rather than on each."""
    for name in ENV_SETTINGS:
        env_setting(name, env)


def policy_from_env(max_retries: int | None = None, backoff_s: float | None = None,
                    max_backoff_s: float | None = None) -> RetryPolicy:
    """The retry policy, explicit arguments first, then EGOLOC_VLM_RETRIES / EGOLOC_VLM_BACKOFF /
    EGOLOC_VLM_MAX_BACKOFF, then the defaults (4 retries, 1 s doubling, 30 s cap)."""
    r = env_setting("EGOLOC_VLM_RETRIES") if max_retries is None else max_retries
    b = env_setting("EGOLOC_VLM_BACKOFF") if backoff_s is None else backoff_s
    c = env_setting("EGOLOC_VLM_MAX_BACKOFF") if max_backoff_s is None else max_backoff_s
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
