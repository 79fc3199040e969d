"""How a signal (Ctrl-C, SIGTERM) stops a run: at once, but never inside an import.

An exception raised while a module is being imported can be caught by a C extension's own
import code (numpy's `import_array` prints it as a traceback and turns it into an ImportError):
the Ctrl-C would then become a failed clip instead of a stop. So a signal that lands inside an
import is sent again a moment later, and takes effect when the import is done.
"""
from __future__ import annotations

import os
import signal
import sys
import threading
from typing import Iterable

from .errors import Interrupted

AGAIN_S = 0.05                 # how soon a signal that landed inside an import is sent again


def in_import(frame) -> bool:
    """Whether `frame` (a signal handler's) runs inside an import."""
    while frame is not None:
        if frame.f_code.co_filename.startswith("<frozen importlib"):
            return True
        frame = frame.f_back
    return False


def again_later(signum: int) -> None:
    """Send `signum` to this process again in AGAIN_S (only to it: not its process group)."""
    t = threading.Timer(AGAIN_S, os.kill, (os.getpid(), signum))
    t.daemon = True
    t.start()


def raise_interrupted(signum, frame) -> None:
    """The command line's handler for SIGINT and SIGTERM: `Interrupted` (a KeyboardInterrupt, so
    every path that handles Ctrl-C handles it), once no import is in progress."""
    if in_import(frame):
        again_later(signum)
        return
    raise Interrupted(signum)


def resend_lost(hook=None):
    """A `sys.unraisablehook` for runs with `raise_interrupted`: an `Interrupted` raised inside a
    finalizer (a weakref callback, a __del__, the garbage collector) cannot stop anything -- Python
    prints it as a traceback and drops it -- so it is sent again (`again_later`), like one that
    landed inside an import; any other unraisable exception goes to `hook` (default: Python's)."""
    hook = hook or sys.__unraisablehook__

    def resend(u) -> None:
        if isinstance(u.exc_value, Interrupted):
            again_later(u.exc_value.signum)
            return
        hook(u)
    return resend


class signals_held:
    """The signals (default SIGINT and SIGTERM) wait until the block ends, then take effect (main
    thread only). Used while a batch's summary is rewritten after a stop (a second Ctrl-C cannot
    cut it short) and while worker processes are started (they inherit the blocked mask, so a
    Ctrl-C in their first moments, before they ignore it, prints no traceback). The handlers are
    deferred as well as the mask blocked: a signal that another thread (a native library's)
    takes is recorded, not raised half-way through the block."""

    def __init__(self, signals: Iterable[int] = (signal.SIGINT, signal.SIGTERM)):
        self.signals = set(signals)

    def __enter__(self):
        self.held = threading.current_thread() is threading.main_thread()
        self.got: list[int] = []
        self.handlers: dict = {}
        self.mask = None
        if not self.held:
            return self
        for s in self.signals:
            self.handlers[s] = signal.signal(s, lambda n, f: self.got.append(n))
        if hasattr(signal, "pthread_sigmask"):
            self.mask = signal.pthread_sigmask(signal.SIG_BLOCK, self.signals)
        return self

    def __exit__(self, *exc):
        if not self.held:
            return False
        if self.mask is not None:
            signal.pthread_sigmask(signal.SIG_SETMASK, self.mask)   # a pending one arrives: recorded
        for s, h in self.handlers.items():
            signal.signal(s, h if h is not None else signal.SIG_DFL)
        for s in dict.fromkeys(self.got):         # each one that came, once, to its own handler
            signal.raise_signal(s)
        return False


def hold_until_exit(signals: Iterable[int] = (signal.SIGINT, signal.SIGTERM)) -> None:
    """Ignore `signals` for the rest of the process (main thread only): the run is over, so a
    Ctrl-C now has nothing to stop. Ignored, not only blocked: a process-directed signal goes to
    any thread that does not block it (OpenCV's, MediaPipe's), and Python's teardown resets the
    handlers it installed to the default (a kill) but leaves an ignored signal ignored."""
    if threading.current_thread() is threading.main_thread():
        for s in signals:
            signal.signal(s, signal.SIG_IGN)
        if hasattr(signal, "pthread_sigmask"):
            signal.pthread_sigmask(signal.SIG_BLOCK, set(signals))
