"""A batch's progress on stderr: a bar on a terminal, plain lines elsewhere."""
from __future__ import annotations

import io
import os
import sys
import threading
import time

from .jobs import NOT_RUN, ClipOutcome, _s
from .outputs import shown_name


def _is_terminal(stream) -> bool:
    try:
        return bool(stream.isatty()) and os.environ.get("TERM") != "dumb"
    except (AttributeError, ValueError):
        return False


def _hms(secs: float) -> str:
    secs = int(round(max(0.0, secs)))
    h, rem = divmod(secs, 3600)
    m, s = divmod(rem, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


class Progress:
    """A batch's progress on stderr. On a terminal: one tqdm bar for the whole batch (clips done,
    rate, ETA; the status counts and each running clip's stage beside it, worker processes'
    included; failed clips printed above it). Elsewhere (a log file, a pipe): one plain line per
    finished clip with its status, elapsed time and ETA, plus, for a single clip, a line when each
    stage starts; never a carriage return. Only the parent process writes, so parallel workers
    never interleave. Quiet: nothing. Thread-safe."""

    def __init__(self, total: int, quiet: bool = False, stream=None, bar: bool | None = None,
                 every_s: float = 30.0):
        self.total, self.quiet = total, quiet
        self.stream = stream or sys.stderr
        self.bar = (not quiet) and (_is_terminal(self.stream) if bar is None else bar)
        self.every_s = every_s
        self.done = 0
        self.counts: dict[str, int] = {}
        self._lock = threading.RLock()
        self._t0 = time.perf_counter()
        self._last = 0.0
        self._stages: dict[str, str] = {}     # running clip -> its stage, in start order
        self._finished: set[str] = set()       # a worker's last stage may arrive after its outcome
        self._note = ""                        # beside the bar until a clip reports a stage
        self._tq = None
        if self.bar:
            try:
                from tqdm import tqdm
            except ImportError:
                self.bar = False
            else:
                try:
                    cols = os.get_terminal_size(self.stream.fileno()).columns
                except (AttributeError, ValueError, OSError, io.UnsupportedOperation):
                    cols = 0
                size = dict(dynamic_ncols=True) if cols > 0 else dict(ncols=100, nrows=50)   # a pty of unknown size
                self._tq = tqdm(total=total, file=self.stream, unit="clip", desc="egoloc", smoothing=0.05,
                                leave=True, **size)

    def say(self, msg: str) -> None:
        if self.quiet:
            return
        with self._lock:
            if self._tq is not None:
                self._tq.write(msg, file=self.stream)
            else:
                print(msg, file=self.stream, flush=True)

    def _postfix(self) -> None:
        if self._tq is None:
            return
        counts = " ".join(f"{k} {v}" for k, v in sorted(self.counts.items()))
        running = [f"{n}: {m}" for n, m in self._stages.items()] or ([self._note] if self._note else [])
        self._tq.set_postfix_str(" | ".join(x for x in (counts, *running) if x), refresh=True)

    def note(self, msg: str) -> None:
        """What the batch does before any clip reports (worker processes starting): beside the
        bar only."""
        with self._lock:
            self._note = msg
            self._postfix()

    def for_clip(self, name: str) -> "ClipStages":
        return ClipStages(self, name)

    def stage(self, name: str, msg: str, line: bool = True) -> None:
        """The running clip's stage: beside the bar, or (one clip, not a terminal) a plain line
        when the stage starts and at most every `every_s` while it runs."""
        if self.quiet:
            return
        with self._lock:
            if name in self._finished:
                return
            self._stages[name] = msg
            if self._tq is not None:
                self._postfix()
                return
            now = time.perf_counter()
            if self.total == 1 and (line or now - self._last >= self.every_s):
                self._last = now
                print(f"  {name}: {msg}", file=self.stream, flush=True)

    def eta_s(self) -> float | None:
        if not self.done:
            return None
        return (time.perf_counter() - self._t0) / self.done * (self.total - self.done)

    def clip_done(self, o: ClipOutcome) -> None:
        with self._lock:
            self.done += 1
            self.counts[o.status] = self.counts.get(o.status, 0) + 1
            self._stages.pop(o.clip, None)
            self._finished.add(o.clip)
            if self.quiet:
                return
            from ..localize.confidence import without_caution   # said once, after the batch

            line = done_line(o, without_caution(o.message))
            if self._tq is not None:
                if o.status == "error":
                    self._tq.write(f"egoloc: {line}", file=self.stream)
                self._tq.update(1)
                self._postfix()
                return
            elapsed = time.perf_counter() - self._t0
            eta = self.eta_s()
            when = f"elapsed {_hms(elapsed)}" + (f", ETA {_hms(eta)}" if eta is not None and self.done < self.total else "")
            print(f"[{self.done}/{self.total}] {line} [{when}]", file=self.stream, flush=True)

    def close(self, done: bool = False) -> None:
        """End the display; `done`: the work finished without clip outcomes (`egoloc track`)."""
        with self._lock:
            if self._tq is not None:
                if done:
                    self._tq.update(self.total - self._tq.n)
                self._tq.close()
                self._tq = None


def done_line(o: ClipOutcome, message: str | None = None) -> str:
    """`clip: computed ok contact=3 separation=9 (0.5s)`; a failed clip: `clip: error (0.5s):
    why` (no frames to show, and its action is its status). `message` replaces the outcome's."""
    secs = f"({(o.seconds or 0):.1f}s)"
    message = o.message if message is None else message
    if o.status in ("error", NOT_RUN):
        return f"{shown_name(o.clip)}: {o.status} {secs}" + (f": {message}" if message else "")
    found = f"contact={_s(o.contact_frame) or '-'} separation={_s(o.separation_frame) or '-'}"
    return f"{shown_name(o.clip)}: {o.action} {o.status} {found} {secs}" + (f" {message}" if message else "")


class ClipStages:
    """What one in-process clip reports: `.stage(msg)` when a stage starts, `(stage, i, n)` as
    it goes (the signature compute_track calls)."""

    def __init__(self, progress: Progress, name: str):
        self.progress, self.name = progress, name

    def stage(self, msg: str) -> None:
        self.progress.stage(self.name, msg)

    def __call__(self, stage: str, i: int, n: int) -> None:
        self.progress.stage(self.name, f"{stage} {i}/{n}", line=False)
