"""A pool of spawned worker processes that stop when asked (`pool_results`): the batch's
`--jobs N` and `egoloc evaluate --jobs N` run their items on it; a worker's item reports its
stages to the parent through `worker_stages()`.

Why it is its own module: it knows nothing of clips or results, so both the batch and evaluation
use it without one importing the other (the layers of tests/test_imports.py).
"""
from __future__ import annotations

import os
import signal
import sys
import time
from typing import Any, Callable, Iterator, Sequence

from .interrupts import again_later, in_import, signals_held

_IN_TASK = False
_SLOTS: tuple | None = None    # (pids, start times) shared with the parent: who runs which item since when
_STAGES = None                 # a worker's queue of (item, stage) to the parent (pool_results' on_stage)
_ITEM: int | None = None       # the item this worker runs now
STOP_GRACE_S = 5.0             # a stopped worker unwinds within this, else it is killed
LOST_RETRIES = 1               # an item whose worker process died is run again this many times
POLL_S = 0.5                   # how often the parent looks for items past their time limit


class _NoStages:
    """Stage progress nobody shows (a worker process without a channel to the parent: Ray)."""

    def stage(self, msg: str) -> None:
        pass

    def __call__(self, stage: str, i: int, n: int) -> None:
        pass


STAGE_EVERY_S = 0.5    # a worker sends per-frame counts at most this often


class _SentStages:
    """Stage progress of a clip run in a worker process: sent to the parent (pool_results'
    `on_stage`), which alone writes to the terminal, so lines of parallel workers never
    interleave; per-frame counts at most every STAGE_EVERY_S."""

    def __init__(self, queue, index: int):
        self.queue, self.index, self._last = queue, index, 0.0

    def _send(self, msg: str) -> None:
        try:
            self.queue.put_nowait((self.index, msg))
        except Exception:   # progress is a courtesy: a closed channel never fails the clip
            pass

    def stage(self, msg: str) -> None:
        self._send(msg)

    def __call__(self, stage: str, i: int, n: int) -> None:
        now = time.monotonic()
        if i >= n or now - self._last >= STAGE_EVERY_S:
            self._last = now
            self._send(f"{stage} {i}/{n}")


def worker_stages():
    """The stage reporter of the item this worker process runs (what reaches `pool_results`'
    `on_stage`), or one that shows nothing (not in a worker, or no channel: Ray)."""
    return _SentStages(_STAGES, _ITEM) if _STAGES is not None and _ITEM is not None else _NoStages()


class _WorkerStop(BaseException):
    """Raised in a worker's task by SIGTERM: unwinds it (atomic writes remove their temporaries)."""


class WorkerLost(RuntimeError):
    """The worker process running an item died (killed, out of memory, a crash in a native library)
    on every try: only that item fails."""


class ItemTimeout(RuntimeError):
    """An item ran past its time limit (`--clip-timeout`): its worker was stopped."""


def _worker_init(parent_pid: int | None = None, slots: tuple | None = None, stages=None) -> None:
    global _SLOTS, _STAGES
    _SLOTS = slots
    _STAGES = stages
    if stages is not None:
        stages.cancel_join_thread()   # exiting never waits on stage lines the parent has not read
    # several clips at once share the cores: each clip's track pass runs in one thread
    # (motion/stream.py), so the workers do not oversubscribe them
    os.environ.setdefault("EGOLOC_TRACK_THREADS", "1")
    # Ctrl-C reaches the terminal's whole process group: the parent alone decides, and stops the
    # workers with SIGTERM (so a worker never records a half-done clip as failed)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _worker_sigterm)
    if hasattr(signal, "pthread_sigmask"):     # started with SIGINT held (pool_results): ignored now
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    if parent_pid is not None:
        _stop_with_parent(parent_pid)


def _stop_with_parent(parent_pid: int) -> None:
    """Linux: the kernel sends this worker SIGTERM when the batch process dies, even by SIGKILL
    or the OOM killer, which cannot stop its workers themselves. Without it an orphaned worker
    would finish its clip (paying for questions) and then wait for a next task forever."""
    if not sys.platform.startswith("linux"):
        return
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)   # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return
    if os.getppid() != parent_pid:      # the parent died before the request took effect
        os._exit(128 + signal.SIGTERM)


def _worker_sigterm(signum, frame) -> None:
    if _IN_TASK and in_import(frame):    # unwound there, the stop could become the clip's ImportError
        again_later(signum)
        return
    if _IN_TASK:
        # once: a second SIGTERM (the pool sends its own when it sees a worker go) must not
        # interrupt the unwinding, or an atomic write could leave its temporary behind
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        raise _WorkerStop()
    os._exit(128 + signum)      # idle: nothing to unwind


def _worker_call(fn: Callable[[Any], Any], item: Any, index: int | None = None) -> Any:
    global _IN_TASK, _ITEM
    _ITEM = index
    if index is not None:
        worker_stages().stage("starting")
    if _SLOTS is not None and index is not None:   # the parent knows which process runs this item
        _SLOTS[1][index] = time.monotonic()
        _SLOTS[0][index] = os.getpid()
    _IN_TASK = True
    try:
        return fn(item)
    except _WorkerStop:
        pass
    finally:
        _IN_TASK = False
    os._exit(128 + signal.SIGTERM)   # stopped: never take the next task


def _stopped_by_pool(code: int | None) -> bool:
    """A worker's exit code when the pool (or the parent) stopped it with SIGTERM."""
    return code in (-signal.SIGTERM, 128 + signal.SIGTERM)


def _how_it_died(code: int | None) -> str:
    if code is None:
        return "it vanished"
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit status {code}"


def pool_results(fn: Callable[[Any], Any], items: Sequence[Any], workers: int,
                 stop: Callable[[], bool] | None = None, timeout_s: float | None = None,
                 on_lost: Callable[[int, str], None] | None = None,
                 on_stage: Callable[[int, str], None] | None = None,
                 ) -> Iterator[tuple[int, Any, BaseException | None]]:
    """Yield (index, fn(item), None) -- or (index, None, exception) -- as `workers` spawned
    processes finish the items. If the caller stops early (Ctrl-C, SIGTERM, any exception), the
    queued items are cancelled and the workers are stopped at once: SIGTERM (each unwinds its
    task; what it wrote atomically is whole, what it had not finished is absent), then SIGKILL
    after STOP_GRACE_S. No worker outlives the call, so an interrupted batch pays for no more
    VLM calls; if the caller's process itself dies, the kernel stops them (Linux). Spawned, not
    forked: MediaPipe, Open3D and BLAS threads do not survive fork.

    A worker that dies (SIGKILL, the OOM killer, a segfault) breaks the pool; the pool is
    rebuilt and only the item that worker was running counts the loss: it runs again (at most
    LOST_RETRIES times, reported through `on_lost(index, how)`), then becomes a `WorkerLost`
    error; the items the broken pool took down with it simply run again. With `timeout_s`, an
    item running longer has its worker stopped and becomes an `ItemTimeout` error. With
    `on_stage`, what an item's worker reports as it goes (batch stages) reaches
    `on_stage(index, msg)` in the caller's thread."""
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    items = list(items)
    ctx = mp.get_context("spawn")
    pids = ctx.RawArray("q", max(1, len(items)))
    since = ctx.RawArray("d", max(1, len(items)))
    losses = [0] * len(items)
    todo = list(range(len(items)))
    stages = ctx.Queue() if on_stage is not None else None
    poll = POLL_S if (timeout_s or stages is not None) else None
    while todo:
        with signals_held({signal.SIGINT}):   # the workers start with Ctrl-C held, until they ignore it
            ex = ProcessPoolExecutor(max_workers=max(1, min(workers, len(todo))), mp_context=ctx,
                                     initializer=_worker_init, initargs=(os.getpid(), (pids, since), stages))
        procs: dict = {}
        for i in todo:
            pids[i] = 0
        whole = False
        broken: list[int] = []
        late: dict[int, float] = {}        # item -> when its worker was told to stop (past its limit)
        cancelled = False
        try:
            with signals_held({signal.SIGINT}):   # submit starts the worker processes
                futs = {ex.submit(_worker_call, fn, items[i], i): i for i in todo}
            procs.update(getattr(ex, "_processes", None) or {})
            todo = []
            pending = set(futs)
            while pending:
                done, pending = wait(pending, timeout=poll, return_when=FIRST_COMPLETED)
                procs.update(getattr(ex, "_processes", None) or {})
                if stages is not None:
                    _drain(stages, on_stage)
                for f in done:
                    i = futs[f]
                    if f.cancelled():      # not started when stop() asked for no more
                        continue
                    err = f.exception()
                    if i in late:
                        err = ItemTimeout(f"ran longer than {timeout_s:g} s (--clip-timeout); stopped")
                    elif isinstance(err, BrokenProcessPool):
                        broken.append(i)   # decided once the pool is down: whose worker died
                        continue
                    yield i, None if err is not None else f.result(), err
                    if stop is not None and stop() and not cancelled:
                        cancelled = True
                        for other in futs:
                            other.cancel()     # those not started yet; running ones finish and are reported
                if timeout_s:
                    _stop_late(futs, pending, pids, since, timeout_s, late)
            whole = True
        finally:
            if whole:
                ex.shutdown(wait=True)
            else:
                _stop_pool(ex)
        if not broken:
            continue
        for p in procs.values():
            p.join(STOP_GRACE_S)
        dead = {pid: p.exitcode for pid, p in procs.items() if not _stopped_by_pool(p.exitcode)}
        started = [i for i in broken if pids[i]]
        guilty = [i for i in started if pids[i] in dead]
        if not guilty and not late:        # the dead worker held none of them: each started one pays
            guilty = started
        for i in broken:
            if i not in guilty:
                todo.append(i)             # taken down with the pool: runs again, nothing counted
                continue
            losses[i] += 1
            how = _how_it_died(dead.get(pids[i]))
            if losses[i] > LOST_RETRIES:
                yield i, None, WorkerLost(f"its worker process was lost {losses[i]} times ({how})")
                continue
            if on_lost is not None:
                on_lost(i, how)
            todo.append(i)
        if stop is not None and stop():
            todo = []                      # asked to start nothing more: those are not run
        todo.sort()


def _drain(stages, on_stage: Callable[[int, str], None]) -> None:
    import queue

    while True:
        try:
            i, msg = stages.get_nowait()
        except (queue.Empty, OSError, EOFError, ValueError):
            return
        on_stage(i, msg)


def _stop_late(futs: dict, pending: set, pids, since, timeout_s: float, late: dict[int, float]) -> None:
    """Stop the worker of each running item past `timeout_s`: SIGTERM (it unwinds), then SIGKILL
    after STOP_GRACE_S. The pool breaks when it goes; pool_results reports the item."""
    now = time.monotonic()
    for f in pending:
        i = futs[f]
        pid = pids[i]
        if not pid:
            continue
        if i not in late and now - since[i] > timeout_s:
            late[i] = now
            _signal(pid, signal.SIGTERM)
        elif i in late and now - late[i] > STOP_GRACE_S:
            _signal(pid, signal.SIGKILL)


def _signal(pid: int, sig: int) -> None:
    try:
        os.kill(pid, sig)
    except (ProcessLookupError, PermissionError):
        pass


def _stop_pool(ex) -> None:
    procs = list((getattr(ex, "_processes", None) or {}).values())
    ex.shutdown(wait=False, cancel_futures=True)
    for p in procs:
        try:
            p.terminate()
        except (OSError, ValueError):
            pass
    deadline = time.monotonic() + STOP_GRACE_S
    for p in procs:
        p.join(max(0.0, deadline - time.monotonic()))
        if p.is_alive():
            p.kill()
            p.join(1.0)
