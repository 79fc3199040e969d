"""Native libraries' log lines (MediaPipe's TF-Lite/absl/glog) kept off the terminal.

MediaPipe writes "INFO: Created TensorFlow Lite XNNPACK delegate" and absl "W0000 ..." lines
straight to file descriptor 2 from C++ threads, before any log level that Python can set takes
effect, so environment settings alone do not silence them. While native code runs, fd 2 points
at /dev/null; Python errors still propagate as exceptions and are reported after it is restored.
EGOLOC_NATIVE_LOGS=1 keeps the native lines (for debugging a detector).
"""
from __future__ import annotations

import contextlib
import os
import sys
import threading

_LOCK = threading.RLock()
_DEPTH = 0
_SAVED: int | None = None


def quiet_native_env() -> None:
    """Log levels for glog, TF-Lite and absl, set before the native library is first imported."""
    os.environ.setdefault("GLOG_minloglevel", "2")
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")
    try:
        from absl import logging as absl_logging

        absl_logging.set_verbosity(absl_logging.ERROR)
        absl_logging.set_stderrthreshold(absl_logging.ERROR)
    except Exception:  # absl is MediaPipe's dependency; without it there is nothing to quiet
        pass


@contextlib.contextmanager
def muted_stderr(enabled: bool = True):
    """Point fd 2 at /dev/null for the duration (re-entrant, thread-safe). Python's sys.stderr is
    flushed first, so nothing already printed is lost."""
    global _DEPTH, _SAVED
    if not enabled or os.environ.get("EGOLOC_NATIVE_LOGS"):
        yield
        return
    with _LOCK:
        if _DEPTH == 0:
            try:
                sys.stderr.flush()
                saved = os.dup(2)
                devnull = os.open(os.devnull, os.O_WRONLY)
                os.dup2(devnull, 2)
                os.close(devnull)
                _SAVED = saved
            except (OSError, ValueError):
                _SAVED = None
        _DEPTH += 1
    try:
        yield
    finally:
        with _LOCK:
            _DEPTH -= 1
            if _DEPTH == 0 and _SAVED is not None:
                os.dup2(_SAVED, 2)
                os.close(_SAVED)
                _SAVED = None
