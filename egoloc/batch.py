"""Run the localizer over many clips: per-clip folders, a summary, resumption, concurrency, Ray.

Why it is built this way:

- **Resumable at any kill.** Each clip folder gets `run.json` (the config hash, written *before*
  the work starts) and `result.json` (written atomically *last*, by `egoloc.pipeline.run_clip`). A clip counts
  as finished only when both exist and the hash matches, so a `kill -9` at any moment leaves each
  clip either finished or to be redone, never half-finished and mistaken for done. Work already
  paid for is not lost either: the VLM response cache and the stage caches are atomic, so a redone
  clip replays its answers instead of paying for them again.
- **One bad clip never stops a batch.** Its failure is recorded (status "error" and the message in
  `result.json` and `summary.csv`) and the batch goes on; the exit status says that something failed.
- **The same task function everywhere.** `run_clip(ClipTask) -> ClipOutcome` is a plain top-level
  function of picklable dataclasses, run in-process, in a process pool (`--jobs N`) or as a Ray
  task (`--executor ray`); the outputs are the same files whichever ran it.
- **An unreachable VLM stops the batch, not each clip slowly.** The endpoint is checked once before
  the first clip; if it goes away mid-batch, after `STOP_AFTER_UNREACHABLE` clips in a row whose
  every VLM call failed to connect, no further clip starts: the rest are listed as "not_run" in
  summary.csv (no result.json), so `--skip-existing` resumes exactly them.
- **A VLM rate limit shared by the workers.** A token bucket (`RateLimiter`) per process; with N
  worker processes each gets rate/N, so the batch as a whole never exceeds the configured rate.
"""
from __future__ import annotations

import csv
import io
import json
import math
import os
import socket
import sys
import threading
import time
import unicodedata
import uuid
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Sequence

from . import __version__
from .cache import atomic_write_json, atomic_write_text, cache_root, key_hash, read_json
from ._native import muted_stderr
from .errors import InputError, MissingDependency, displayable, is_missing_package, missing_dependency
from .interrupts import signals_held
from .pool import ItemTimeout, WorkerLost, pool_results, worker_stages
from .result import LocateResult, Provenance, Timings, read_result

RESULT = "result.json"
RUN = "run.json"
SUMMARY = "summary.csv"
LOG = "batch.log"
STOP_AFTER_UNREACHABLE = 3     # clips in a row whose every VLM call failed to connect: stop the batch
NOT_RUN = "not_run"
RAY_CONNECT_TIMEOUT_S = 5.0    # --ray-address must accept a TCP connection within this
REPORT = "report.html"
INTERACTIONS = "interactions.csv"
LOCK = "batch.lock"            # held by the batch writing to DIR (BatchLock)
# What a batch writes (or may write) at the top of DIR beside the clip folders. A clip folder
# never takes one of these names, nor any name ending like a batch file (so a batch file added
# later is covered too): `clip_folder_name` gives such a clip another, stable folder.
BATCH_FILES = frozenset({SUMMARY, LOG, REPORT, INTERACTIONS, LOCK})
BATCH_SUFFIXES = frozenset({".csv", ".html", ".htm", ".log", ".json", ".jsonl", ".txt", ".md", ".lock"})
RESERVED_SUFFIX = ".clip"
#: summary.csv's columns, each described in docs/formats.md ("Batch files"); new ones go last,
#: so a script that reads them by position keeps working
SUMMARY_FIELDS = ("clip", "status", "frames", "seconds", "calls", "cost", "contact_frame", "separation_frame",
                  "contact_time_s", "separation_time_s", "action", "message", "image_tokens_gpt4o", "usd_gpt4o_est",
                  "usd_gpt4o_mini_est", "contact_timecode", "separation_timecode")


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


# ---- tasks and outcomes ----------------------------------------------------------------------

@dataclass(frozen=True)
class ClipTask:
    """Everything one worker needs to localize one clip (picklable, for processes and Ray)."""

    clip_path: str
    name: str
    out_dir: str
    cfg: Any                               # egoloc.localize.LocateConfig
    run_id: str
    depth_dir: str | None = None
    intrinsics: str | None = None
    base_url: str | None = None
    vlm_timeout: float | None = None       # HTTP backends (openai:, azure:); None = the backend's default
    vlm_temperature: float | None = None
    vlm_detail: str | None = None
    use_cache: bool = True
    skip_existing: bool = False
    report: bool = True
    segment_mp4: bool = False
    rate_per_s: float | None = None        # this worker's share of the VLM rate limit
    cache_dir: str | None = None           # EGOLOC_CACHE the workers must use (shared disk on a cluster)
    quiet: bool = True
    single: bool = False                   # the only clip given: its bad input is the user's error (exit 2)


@dataclass
class ClipOutcome:
    """One clip's row of summary.csv, plus what the batch report links to."""

    clip: str
    status: str
    action: str                            # "computed" | "skipped" | "error"
    message: str = ""
    frames: int | None = None
    fps: float | None = None
    seconds: float | None = None
    calls: int | None = None
    cost: float | None = None
    contact_frame: int | None = None
    separation_frame: int | None = None
    contact_time_s: float | None = None      # the frames' presentation times (result.json)
    separation_time_s: float | None = None
    simulated: bool = False
    method: str | None = None
    vlm: str | None = None
    run_id: str | None = None
    unreachable: bool = False              # every VLM call of this clip failed to reach the server
    input_error: bool = False              # failed on bad input (the message is the one-line error)
    estimate: dict | None = None           # result.json "cost": what the questions cost per model

    def row(self) -> dict:
        models = (self.estimate or {}).get("models") or {}
        a, b = models.get("gpt-4o") or {}, models.get("gpt-4o-mini") or {}
        return {"clip": self.clip, "status": self.status, "frames": _s(self.frames),
                "seconds": "" if self.seconds is None else f"{self.seconds:.3f}",
                "calls": _s(self.calls), "cost": "" if self.cost is None else f"{self.cost:.6f}",
                "contact_frame": _s(self.contact_frame), "separation_frame": _s(self.separation_frame),
                "contact_time_s": _t(self.contact_time_s), "separation_time_s": _t(self.separation_time_s),
                "contact_timecode": timecode(self.contact_time_s),
                "separation_timecode": timecode(self.separation_time_s),
                "action": self.action, "message": self.message,
                "image_tokens_gpt4o": _s(a.get("image_tokens")),
                "usd_gpt4o_est": "" if a.get("usd") is None else f"{a['usd']:.6f}",
                "usd_gpt4o_mini_est": "" if b.get("usd") is None else f"{b['usd']:.6f}"}

    def report_entry(self) -> LocateResult:
        """The batch HTML report's row: this outcome as a (partial) result."""
        return LocateResult(clip=self.clip, status=self.status, num_frames=self.frames, fps=self.fps,
                            contact_frame=self.contact_frame, separation_frame=self.separation_frame,
                            vlm_calls=self.calls, cost_usd=self.cost, simulated=self.simulated,
                            method=self.method, vlm=self.vlm,
                            error=(self.message or None) if self.status == "error" else None,
                            warnings=[self.message] if self.message and self.status != "error" else [],
                            timings=Timings(total_s=self.seconds) if self.seconds is not None else None)


def _s(v: Any) -> str:
    return "" if v is None else str(v)


def _t(v: float | None) -> str:
    """Seconds with millisecond precision (what a frame time needs); empty when unknown."""
    return "" if v is None else f"{v:.3f}"


def timecode(v: float | None) -> str:
    """A presentation time as `HH:MM:SS.mmm` (PySceneDetect's and video editors' form), rounded
    to the millisecond like the `_time_s` columns; empty when unknown."""
    if v is None or not math.isfinite(v) or v < 0:
        return ""
    ms = int(round(v * 1000))
    h, rem = divmod(ms, 3_600_000)
    m, rem = divmod(rem, 60_000)
    return f"{h:02d}:{m:02d}:{rem // 1000:02d}.{rem % 1000:03d}"


def _num(v: Any) -> float | None:
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else None


# ---- config hash -----------------------------------------------------------------------------

def _cfg_dict(cfg: Any) -> dict:
    try:
        d = cfg.to_dict() if callable(getattr(cfg, "to_dict", None)) else asdict(cfg)
    except TypeError:
        d = dict(vars(cfg))
    return {k: v for k, v in d.items() if not callable(v) and not k.startswith("_")}


def _input_identity(path: Path) -> list:
    """A cheap identity of a clip's files (names and sizes): changes when the input is replaced,
    survives a copy to another disk (paths and mtimes do not enter it)."""
    if path.is_file():
        return [path.name, path.stat().st_size]
    out: list = [path.name]
    for root, dirs, files in os.walk(path):
        dirs.sort()
        rel = os.path.relpath(root, path)
        for f in sorted(files):
            if f.startswith("."):
                continue
            try:
                out.append([rel, f, os.stat(os.path.join(root, f)).st_size])
            except OSError:
                out.append([rel, f, None])
    return out


def config_hash(task: ClipTask) -> str:
    """What a result depends on: the localizer config, the backend, the inputs, the version.
    Not what only changes how it runs (jobs, executor, quiet, report, cache use)."""
    extra = {}
    for p in (task.depth_dir, task.intrinsics):
        if p:
            extra[p] = _input_identity(Path(p)) if Path(p).exists() else None
    d = {"v": __version__, "cfg": _cfg_dict(task.cfg), "base_url": task.base_url,
         "clip": _input_identity(Path(task.clip_path)), "aux": extra}
    for k in ("vlm_temperature", "vlm_detail"):   # only when set: a hash without them stays valid
        if getattr(task, k) is not None:
            d[k] = getattr(task, k)
    return key_hash(d, n=20)


def finished(out_dir: Path, chash: str) -> LocateResult | None:
    """The result of a finished clip computed under `chash`, else None. An error result is
    not finished (the input may have been fixed since)."""
    res, run = out_dir / RESULT, out_dir / RUN
    if not (res.exists() and run.exists()):
        return None
    try:
        stamp, result = read_json(run), read_result(res)
    except (OSError, ValueError, InputError):   # not ours (or not a result): redo the clip
        return None
    if not isinstance(stamp, dict):
        return None
    if stamp.get("config_hash") != chash or result.status == "error":
        return None
    return result


# ---- one clip --------------------------------------------------------------------------------

_LIMITER: dict = {}


def _limiter(rate: float | None) -> RateLimiter | None:
    if not rate:
        return None
    if rate not in _LIMITER:  # burst 1: steady pacing, so N workers never exceed N x rate in any second
        _LIMITER[rate] = RateLimiter(rate, burst=1)
    return _LIMITER[rate]


def vlm_spec_of(cfg: Any) -> str:
    spec = getattr(cfg, "vlm", None)
    if spec:
        return str(spec)
    from .vlm import default_vlm_spec

    return default_vlm_spec()


def _outcome_from_result(name: str, result: LocateResult, action: str, stamp: dict | None = None) -> ClipOutcome:
    stamp = stamp or {}
    stats = stamp.get("vlm_stats") or {}
    cost = result.usd
    if cost is None and isinstance(stats.get("cost_usd"), (int, float)):
        cost = float(stats["cost_usd"])
    secs = stamp.get("seconds")
    calls = stats.get("calls")
    unreachable = isinstance(calls, int) and calls > 0 and (stats.get("connection_failures") or 0) >= calls
    return ClipOutcome(
        clip=name, status=str(result.status or "error"), action=action,
        message=str(result.error or "; ".join(str(w) for w in result.warnings)), frames=result.num_frames,
        fps=result.fps, seconds=float(secs) if isinstance(secs, (int, float)) else result.total_s,
        calls=result.vlm_calls, cost=cost, contact_frame=result.contact_frame,
        separation_frame=result.separation_frame, contact_time_s=_num(result.contact_time_s),
        separation_time_s=_num(result.separation_time_s), simulated=bool(result.simulated),
        method=result.method, vlm=result.vlm, run_id=stamp.get("run_id"), unreachable=unreachable,
        estimate=result.cost.to_dict() if result.cost is not None else None)


def _error_result(task: ClipTask, message: str) -> LocateResult:
    cfg = task.cfg
    return LocateResult.failed(
        clip=task.name, method=getattr(cfg, "method", None), vlm=getattr(cfg, "vlm", None), error=message,
        clip_path=task.clip_path,
        provenance=Provenance(egoloc_version=__version__, params=_cfg_dict(cfg), seed=getattr(cfg, "seed", None),
                              layout=("egoloc_version", "params", "seed")))


def run_clip(task: ClipTask, progress=None) -> ClipOutcome:
    """Localize one clip into task.out_dir, or skip it when already finished under the same
    config; never raises for a bad clip (the failure becomes an "error" outcome). `progress`
    (in-process runs only): a stage reporter, `.stage(msg)` and `(stage, i, n)`."""
    if task.cache_dir:
        os.environ["EGOLOC_CACHE"] = task.cache_dir
    out = Path(task.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    try:
        chash = config_hash(task)
    except OSError as e:
        chash = "unreadable"
        return _fail(task, chash, f"{task.clip_path}: {e.strerror or e}", 0.0)
    if task.skip_existing:
        done = finished(out, chash)
        if done is not None:
            try:
                stamp = read_json(out / RUN)
            except (OSError, ValueError):
                stamp = {}
            stamp = stamp if isinstance(stamp, dict) else {}
            _complete_extras(task, out, done)
            return _outcome_from_result(task.name, done, "skipped", stamp)
    # Invalidate first, then stamp, then work: result.json appears only when the work is whole.
    for stale in (out / RESULT,):
        try:
            stale.unlink()
        except FileNotFoundError:
            pass
    t0 = time.perf_counter()
    atomic_write_json(out / RUN, {"config_hash": chash, "run_id": task.run_id, "state": "running",
                                  "clip_path": task.clip_path, "egoloc_version": __version__})
    try:
        result, stats = _locate(task, out, progress)
    except MissingDependency:  # the installation, not this clip: every clip would fail alike
        raise
    except ImportError as e:
        if is_missing_package(e):
            raise missing_dependency(e) from None
        msg = " ".join(f"{type(e).__name__}: {e}".split())
        return _fail(task, chash, f"internal error: {msg}", time.perf_counter() - t0)
    except InputError as e:
        if task.single:   # the user's error, reported as such by run_batch: no error result left behind
            _discard(out)
            return ClipOutcome(clip=task.name, status="error", action="error", message=str(e), input_error=True,
                               seconds=time.perf_counter() - t0, run_id=task.run_id)
        o = _fail(task, chash, str(e), time.perf_counter() - t0)
        o.input_error = True
        return o
    except Exception as e:  # a bug on one clip must not kill a thousand-clip batch
        msg = " ".join(f"{type(e).__name__}: {e}".split())
        return _fail(task, chash, f"internal error: {msg}", time.perf_counter() - t0)
    secs = time.perf_counter() - t0
    stamp = {"config_hash": chash, "run_id": task.run_id, "state": "done", "seconds": round(secs, 3),
             "clip_path": task.clip_path, "egoloc_version": __version__, "vlm_stats": stats,
             "worker": {"host": socket.gethostname(), "pid": os.getpid()}}
    atomic_write_json(out / RUN, stamp)
    return _outcome_from_result(task.name, result, "computed", stamp)


def _discard(out: Path) -> None:
    """Remove the stamp of a clip that failed on its input (result.json is already gone), so its
    folder holds no result-like file to mistake for an outcome."""
    for name in (RUN, RESULT):
        try:
            (out / name).unlink()
        except FileNotFoundError:
            pass


def _complete_extras(task: ClipTask, out: Path, result: LocateResult) -> None:
    """A kill between result.json and the report (or segment) leaves a finished clip without
    them: make them from the result, without recomputing anything."""
    try:
        if task.segment_mp4 and not (out / "segment.mp4").exists():
            from .clip import load_clip
            from .report.segment import write_segment_mp4

            clip = load_clip(task.clip_path, depth_dir=task.depth_dir, intrinsics=task.intrinsics)
            write_segment_mp4(clip, result.contact_frame, result.separation_frame, out / "segment.mp4")
        if task.report and not (out / "report.html").exists():
            from .report.html import write_clip_report

            write_clip_report(result, out, "segment.mp4" if (out / "segment.mp4").exists() else None)
    except InputError:  # the input moved away since: the finished result still stands
        pass


def _fail(task: ClipTask, chash: str, message: str, secs: float) -> ClipOutcome:
    out = Path(task.out_dir)
    message = displayable(message)     # an exception's text may hold a file name that is not UTF-8
    result = _error_result(task, message)
    atomic_write_json(out / RESULT, result.to_dict())
    atomic_write_json(out / RUN, {"config_hash": chash, "run_id": task.run_id, "state": "error",
                                  "seconds": round(secs, 3), "clip_path": task.clip_path, "error": message})
    if task.report:
        try:
            from .report.html import write_clip_report

            write_clip_report(result, out)
        except Exception:  # the report of a failed clip is a courtesy
            pass
    o = _outcome_from_result(task.name, result, "error", {"seconds": secs, "run_id": task.run_id})
    o.message = message
    return o


def _locate(task: ClipTask, out: Path, prog=None) -> tuple[LocateResult, dict]:
    from .clip import load_clip
    from .evaluate.truth import annotator
    from .pipeline import run_clip
    from .stages import client_for, config_mode, track_for

    prog = prog or worker_stages()
    clip = load_clip(task.clip_path, depth_dir=task.depth_dir, intrinsics=task.intrinsics)
    spec = vlm_spec_of(task.cfg)
    cfg = task.cfg if getattr(task.cfg, "vlm", None) else replace(task.cfg, vlm=spec)
    cfg.validate()
    mode = config_mode(clip, cfg)
    # the motion stage here (rather than inside run_clip) only to show its progress;
    # tests/test_batch.py checks that the result is the same either way
    prog.stage(f"track ({mode}, {clip.num_frames} frames, {clip.width}x{clip.height})")
    t_track = time.perf_counter()
    with muted_stderr(task.quiet):
        track = track_for(clip, cfg, progress=prog)
    t_track = time.perf_counter() - t_track
    prog.stage(f"localize ({cfg.method}, {spec})")
    client = client_for(spec, base_url=task.base_url, timeout=task.vlm_timeout, temperature=task.vlm_temperature,
                        detail=task.vlm_detail, use_cache=task.use_cache, rate_limiter=_limiter(task.rate_per_s),
                        shared=True)
    result = run_clip(clip, cfg, out, client=client, track=track, track_s=t_track, annotate=annotator(clip))
    stats = client.stats.to_dict() if hasattr(client, "stats") else {}
    seg = None
    if task.segment_mp4:
        from .report.segment import write_segment_mp4

        seg = write_segment_mp4(clip, result.contact_frame, result.separation_frame, out / "segment.mp4")
    if task.report:
        from .report.html import write_clip_report

        write_clip_report(result, out, seg.name if seg is not None else None)
    return result, stats


# ---- many clips ------------------------------------------------------------------------------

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


@dataclass
class BatchResult:
    out: Path
    outcomes: list[ClipOutcome]
    run_id: str
    single: bool = False

    stopped: str | None = None             # why the batch stopped early (its remaining clips: not_run)
    wall_s: float | None = None            # the batch's duration (its clips' seconds overlap with --jobs N)

    @property
    def clip_s(self) -> float:
        """The clips' own seconds, summed (summary.csv's `seconds`)."""
        return sum(o.seconds or 0.0 for o in self.outcomes)

    @property
    def failed(self) -> list[ClipOutcome]:
        return [o for o in self.outcomes if o.status in ("error", NOT_RUN)]

    @property
    def exit_status(self) -> int:
        """0 when every clip ran (whatever it found), 1 when some clip failed or was not run."""
        return 1 if self.failed else 0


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
            from .localize.confidence import without_caution   # said once, after the batch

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


def clip_folder_name(name: str) -> str:
    """The output folder of a clip called `name` (docs/inputs.md): the name itself, except that
    control characters become "_", and a name a batch file has or could have (summary.csv,
    report.html, anything.csv, ...; compared ignoring case, for case-insensitive disks) or a name
    of dots only gets ".clip" appended. Stable: the same name always gives the same folder."""
    safe = "".join("_" if unicodedata.category(ch) == "Cc" else ch for ch in name) or "_"
    low = safe.casefold()
    if (low in {f.casefold() for f in BATCH_FILES} or os.path.splitext(low)[1] in BATCH_SUFFIXES
            or set(safe) <= {"."}):
        safe += RESERVED_SUFFIX
    return safe


def shown_name(name: str) -> str:
    """A clip name for one-line records (batch.log, progress): quoted with escapes when it holds
    spaces, quotes, '=' or control characters, so one clip is always one line and one field."""
    if name and not any(ch.isspace() or ch in "\"'=\\" or unicodedata.category(ch) == "Cc" for ch in name):
        return name
    return json.dumps(name, ensure_ascii=False)


def clip_names(paths: Sequence[Path]) -> list[str]:
    """Output folder names: the clip name (docs/formats.md, made safe by `clip_folder_name`); a name
    two inputs share is prefixed with its parent folder (GoPro and phone files repeat names across
    folders)."""
    base = [clip_folder_name(displayable(p.name if p.is_dir() else p.stem)) for p in paths]
    counts: dict[str, int] = {}
    for b in base:
        counts[b] = counts.get(b, 0) + 1
    names = [clip_folder_name(displayable(f"{p.resolve().parent.name}_{b}")) if counts[b] > 1 else b
             for p, b in zip(paths, base)]
    seen: dict[str, Path] = {}
    for p, n in zip(paths, names):
        if n in seen:
            raise InputError(f"{p}: two inputs map to the same output folder '{n}' (also {seen[n]}); rename one")
        seen[n] = p
    return names


def is_batch(inputs: Sequence[str], paths: Sequence[Path]) -> bool:
    """Several clips, a folder of clips or a glob: the per-clip layout. One clip: DIR/result.json."""
    if len(inputs) != 1 or len(paths) != 1:
        return True
    s = str(inputs[0])
    return any(ch in s for ch in "*?[") or Path(s).resolve() != paths[0].resolve()


def write_summary(out: Path, outcomes: Iterable[ClipOutcome]) -> Path:
    """summary.csv, rewritten atomically (a reader never sees half a file)."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(SUMMARY_FIELDS), lineterminator="\n")
    w.writeheader()
    for o in outcomes:
        w.writerow(o.row())
    path = out / SUMMARY
    atomic_write_text(path, displayable(buf.getvalue()))
    return path


def read_summary(path: Path) -> list[dict]:
    with open(path, newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def _log(out: Path, run_id: str, o: ClipOutcome) -> None:
    """batch.log: one line per clip per run (appended; the proof of what each run computed)."""
    line = (f"{time.strftime('%Y-%m-%dT%H:%M:%S')} run={run_id} clip={shown_name(o.clip)} action={o.action} "
            f"status={o.status}\n")
    with open(out / LOG, "a", encoding="utf-8") as f:
        f.write(displayable(line))
        f.flush()


def plan(inputs: Sequence[str], out: Path, cfg: Any, opts: BatchOptions, run_id: str) -> tuple[list[ClipTask], bool]:
    """Expand the inputs into tasks (bad arguments raise InputError before any work starts)."""
    from .clip import find_clips

    if opts.jobs < 1:
        raise InputError(f"--jobs must be at least 1 (got {opts.jobs})")
    if opts.executor not in ("local", "ray"):
        raise InputError(f"--executor must be local or ray (got {opts.executor!r})")
    if bool(opts.depth_dir) != bool(opts.intrinsics):
        raise InputError("--depth and --intrinsics go together (depth needs the camera intrinsics)")
    for p, what in ((opts.depth_dir, "--depth"), (opts.intrinsics, "--intrinsics")):
        if p and not Path(p).exists():
            raise InputError(f"{p}: no such file or directory ({what})")
    # the default backend depends on the environment (a key set or not): resolve it once, here,
    # so that it enters the config hash and every worker uses the driver's choice
    cfg = replace(cfg, vlm=vlm_spec_of(cfg))
    paths = find_clips(inputs)
    single = not is_batch(inputs, paths)
    if opts.depth_dir and len(paths) != 1:
        raise InputError("--depth and --intrinsics apply to one video; give one CLIP (or use clip directories)")
    if single:  # one clip: its bad input is the user's error (one line, exit 2), not a failed batch item
        from .clip import load_clip

        load_clip(paths[0], depth_dir=opts.depth_dir, intrinsics=opts.intrinsics)
    names = clip_names(paths)
    rate = opts.rate_limit / opts.jobs if opts.rate_limit else None   # execute() refines the share
    cache_dir = str(cache_root().resolve())
    tasks = [ClipTask(clip_path=str(p.resolve()), name=n, out_dir=str(out if single else out / n), cfg=cfg,
                      run_id=run_id, depth_dir=opts.depth_dir, intrinsics=opts.intrinsics, base_url=opts.base_url,
                      vlm_timeout=opts.vlm_timeout, vlm_temperature=opts.vlm_temperature, vlm_detail=opts.vlm_detail,
                      use_cache=opts.use_cache, skip_existing=opts.skip_existing, report=opts.report,
                      segment_mp4=opts.segment_mp4, rate_per_s=rate, cache_dir=cache_dir, quiet=opts.quiet,
                      single=single)
             for p, n in zip(paths, names)]
    return tasks, single


def run_batch(inputs: Sequence[str], out: str | Path, cfg: Any, opts: BatchOptions = BatchOptions(),
              progress: Progress | None = None) -> BatchResult:
    """Run every clip of `inputs` into `out`; return the outcomes (in input order). One batch at
    a time writes to `out` (`BatchLock`). However the batch ends -- finished, Ctrl-C, SIGTERM, an
    error -- summary.csv ends listing every clip whose outcome is on disk (`_rebuild_summary`)."""
    out = Path(out)
    run_id = time.strftime("%Y%m%dT%H%M%S") + "-" + uuid.uuid4().hex[:8]
    tasks, single = plan(inputs, out, cfg, opts, run_id)
    out.mkdir(parents=True, exist_ok=True)
    lock = BatchLock(out, run_id)
    outcomes: list[ClipOutcome | None] = [None] * len(tasks)
    logged: set[int] = set()           # clips whose batch.log line is written
    whole = False
    try:
        with signals_held():          # a Ctrl-C now cannot leave a lock that no one releases
            lock.acquire()
        res = _run_locked(tasks, single, out, cfg, opts, run_id, progress, outcomes, logged)
        whole = True
        return res
    finally:
        # however it stopped (Ctrl-C, SIGTERM, an error; even before a clip started or while the
        # progress line was being cleared), what is on disk is the truth; a second Ctrl-C waits
        with signals_held():
            if lock.held and not single and not whole:
                _rebuild_summary(out, tasks, outcomes, logged, run_id)
            lock.release()


def _run_locked(tasks: list[ClipTask], single: bool, out: Path, cfg: Any, opts: BatchOptions, run_id: str,
                progress: Progress | None, outcomes: list, logged: set[int]) -> BatchResult:
    started = time.monotonic()
    # the human backend asks its questions on this terminal: plain lines, no bar to redraw over them
    interactive = _interactive(cfg)
    progress = progress or Progress(len(tasks), quiet=opts.quiet,
                                    bar=False if interactive else None)
    progress.say(f"egoloc: {len(tasks)} clip{'s' if len(tasks) != 1 else ''} -> {out} "
                 f"(method {getattr(cfg, 'method', '?')}, vlm {vlm_spec_of(cfg)}"
                 f"{' at ' + _endpoint_of(cfg, opts) if opts.base_url else ''}, executor {opts.executor}, "
                 f"jobs {opts.jobs}, run {run_id})")
    streak, stopped = [0], [None]
    found_all = bool(getattr(cfg, "finds_all", False))
    inter_rows: dict[int, dict] = {}       # clip index -> its result's interactions (interactions.csv)
    timeout_s = None if interactive else opts.clip_timeout    # a person answers at their own pace

    def on_done(i: int, o: ClipOutcome) -> None:
        outcomes[i] = o
        streak[0] = streak[0] + 1 if o.unreachable else 0
        if streak[0] >= STOP_AFTER_UNREACHABLE and stopped[0] is None:
            stopped[0] = (f"stopped: {streak[0]} clips in a row could not reach the VLM endpoint "
                          f"({_endpoint_of(cfg, opts)}); rerun with --skip-existing to resume")
        progress.clip_done(o)
        _log(out, run_id, o)
        logged.add(i)
        if not single:
            write_summary(out, [x for x in outcomes if x is not None])
            if found_all:
                from .localize.outputs import write_interactions_csv

                try:
                    inter = read_result(Path(tasks[i].out_dir) / RESULT).interactions or []
                except InputError:   # no result (a failed clip) or not one: no rows
                    inter = []
                inter_rows[i] = LocateResult(clip=o.clip, interactions=inter)
                write_interactions_csv(out / "interactions.csv", [inter_rows[k] for k in sorted(inter_rows)])

    def on_error(i: int, e: BaseException) -> ClipOutcome:
        # the worker could not report: the parent records the failure in the clip's folder
        t = tasks[i]
        if isinstance(e, ItemTimeout):
            why = f"timed out: {e}"
        elif isinstance(e, WorkerLost):
            why = f"worker failed: {e}"
        else:
            why = f"worker failed: {type(e).__name__}: {e}"
        why = displayable(" ".join(why.split()))
        try:
            chash = config_hash(t)
        except OSError:
            chash = "unreadable"
        try:
            return _fail(t, chash, why, time.monotonic() - t0)
        except OSError:   # the output folder went away: the summary still says what happened
            return ClipOutcome(clip=t.name, status="error", action="error", message=why, run_id=run_id)

    def on_lost(i: int, how: str) -> None:
        msg = (f"egoloc: warning: {shown_name(tasks[i].name)}: its worker process was lost ({how}); "
               "running the clip again")
        if opts.quiet:       # a warning, not progress: --quiet keeps it
            print(msg, file=sys.stderr, flush=True)
        else:
            progress.say(msg)

    def share(items: list[ClipTask], concurrency: int) -> list[ClipTask]:
        # each concurrently running worker gets its share of the batch's VLM rate
        rate = opts.rate_limit / concurrency if opts.rate_limit else None
        return [replace(t, rate_per_s=rate) for t in items]

    inline = opts.executor == "local" and (opts.jobs <= 1 or len(tasks) <= 1) and timeout_s is None
    if not inline:   # workers never write to the terminal (their native libraries' lines included)
        tasks = [replace(t, quiet=True) for t in tasks]
        if opts.executor == "local":
            n = min(opts.jobs, len(tasks))
            progress.note(f"starting {n} worker process{'es' if n != 1 else ''}")

    def fn_inline(t: ClipTask) -> ClipOutcome:
        progress.stage(t.name, "starting", line=False)
        return run_clip(t, progress.for_clip(t.name))

    t0 = time.monotonic()
    try:   # a stop part-way: run_batch rebuilds the summary from disk
        execute(fn_inline if inline else run_clip, tasks, on_done, executor=opts.executor, jobs=opts.jobs,
                ray_address=opts.ray_address, quiet=opts.quiet, on_error=on_error, adjust=share,
                stop=lambda: stopped[0] is not None, timeout_s=timeout_s, on_lost=on_lost,
                on_stage=lambda i, msg: progress.stage(tasks[i].name, msg, line=False))
    finally:
        progress.close()
    if stopped[0] is not None:
        print(f"egoloc: {stopped[0]}", file=sys.stderr, flush=True)
        for i, t in enumerate(tasks):
            if outcomes[i] is None:   # never started: nothing written, so --skip-existing runs it
                outcomes[i] = ClipOutcome(clip=t.name, status=NOT_RUN, action=NOT_RUN,
                                          message=f"not run ({stopped[0]})", method=getattr(cfg, "method", None),
                                          vlm=vlm_spec_of(cfg), run_id=run_id)
                _log(out, run_id, outcomes[i])
    final = [o for o in outcomes if o is not None]
    if single and final and final[0].input_error:
        # one clip given: bad input found while working is the same one-line error, exit 2, as one
        # found before (load_clip in plan) -- and as `egoloc track` gives for the same clip
        raise InputError(final[0].message)
    if not single:
        write_summary(out, final)
        if opts.report:
            from .report.html import write_batch_report

            entries, links = [], {}
            for t, o in zip(tasks, outcomes):
                if o is None:
                    continue
                e = o.report_entry()
                try:  # the contact frame's image, for the index's thumbnail
                    fi = read_result(Path(t.out_dir) / RESULT).frame_images
                    # absolute: the report joins a relative path to OUT/<clip> again (any --out, relative too)
                    e.frame_images = {k: str((Path(t.out_dir) / v).resolve()) for k, v in fi.items() if isinstance(v, str)}
                except InputError:   # no result (not run) or not one: no thumbnail
                    pass
                links[o.clip] = f"{t.name}/{REPORT}" if (Path(t.out_dir) / REPORT).exists() else None
                entries.append(e)
            write_batch_report(entries, out, links, wall_s=time.monotonic() - started)
    return BatchResult(out=out, outcomes=final, run_id=run_id, single=single, stopped=stopped[0],
                       wall_s=time.monotonic() - started)


def outcome_on_disk(task: ClipTask, run_id: str) -> ClipOutcome | None:
    """A clip's outcome as its folder records it: a result this run wrote (any status), or a
    finished result computed under the same config by an earlier run ("skipped": kept as done).
    None when the folder holds neither (never started, stopped half-way, or stale)."""
    out = Path(task.out_dir)
    try:
        stamp = read_json(out / RUN)
        result = read_result(out / RESULT)
    except (OSError, ValueError, InputError):
        return None
    if not isinstance(stamp, dict):
        return None
    if stamp.get("run_id") == run_id:
        return _outcome_from_result(task.name, result, "error" if result.status == "error" else "computed", stamp)
    try:
        chash = config_hash(task)
    except OSError:
        return None
    if stamp.get("config_hash") == chash and result.status != "error":
        return _outcome_from_result(task.name, result, "skipped", stamp)
    return None


def _rebuild_summary(out: Path, tasks: list[ClipTask], outcomes: list, logged: set[int], run_id: str) -> None:
    """summary.csv (and batch.log) after a stop: every clip's outcome, known here or found on disk,
    so a clip that finished in the moment of a Ctrl-C -- its result.json whole, its report never
    received -- is listed too. Written even when no clip finished (the header alone)."""
    try:
        for i, t in enumerate(tasks):
            if outcomes[i] is None:
                outcomes[i] = outcome_on_disk(t, run_id)
            if outcomes[i] is not None and i not in logged and outcomes[i].action != "skipped":
                _log(out, run_id, outcomes[i])
                logged.add(i)
        write_summary(out, [o for o in outcomes if o is not None])
    except OSError:    # the output folder itself is gone: nothing to write into
        pass


class BatchLock:
    """DIR/batch.lock: one batch at a time writes to an output folder. The file (created whole, by
    a hard link of a written file, so it is never seen half-written) holds the pid and the host
    of the batch that owns it. A second batch is refused (InputError: exit status 2); a lock
    whose process is gone (same host, pid not running: a batch killed with SIGKILL) is taken
    over with a warning. A lock from another host is never guessed about: the message says how
    to remove it."""

    def __init__(self, out: Path, run_id: str):
        self.path, self.run_id = Path(out) / LOCK, run_id
        self.held = False

    def _mine(self) -> dict:
        return {"pid": os.getpid(), "host": socket.gethostname(), "run_id": self.run_id,
                "started": time.strftime("%Y-%m-%dT%H:%M:%S"), "egoloc_version": __version__}

    def acquire(self) -> None:
        tmp = self.path.with_name(f".{LOCK}.{uuid.uuid4().hex[:12]}.tmp")
        tmp.write_text(json.dumps(self._mine()) + "\n", encoding="utf-8")
        try:
            for _ in range(20):
                try:
                    os.link(tmp, self.path)
                    self.held = True
                    return
                except FileExistsError:
                    pass
                except OSError:          # a file system without hard links: exclusive create
                    try:
                        fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
                    except FileExistsError:
                        pass
                    else:
                        with os.fdopen(fd, "w", encoding="utf-8") as f:
                            f.write(tmp.read_text(encoding="utf-8"))
                        self.held = True
                        return
                self._take_over_if_stale()
            raise InputError(f"{self.path}: cannot take the batch lock (it keeps changing)")
        finally:
            tmp.unlink(missing_ok=True)

    def _holder(self) -> dict | None:
        try:
            d = read_json(self.path)
        except FileNotFoundError:
            return None
        except (OSError, ValueError):
            return {}
        return d if isinstance(d, dict) else {}

    def _take_over_if_stale(self) -> None:
        holder = self._holder()
        if holder is None:               # released meanwhile: try again
            return
        pid, host = holder.get("pid"), holder.get("host")
        if not isinstance(pid, int) or isinstance(pid, bool):
            why = "it names no process"
        elif host != socket.gethostname():
            raise InputError(f"{self.path.parent}: another batch (pid {pid} on host {host}) is writing to this "
                             f"folder; wait for it, use another --out, or delete {self.path} if no batch runs there")
        elif _alive(pid):
            raise InputError(f"{self.path.parent}: another batch (pid {pid}, started {holder.get('started', '?')}) "
                             "is writing to this folder; wait for it to end or use another --out")
        else:
            why = f"pid {pid} on host {host} is no longer running"
        aside = self.path.with_name(f".{LOCK}.{uuid.uuid4().hex[:12]}.stale")
        try:
            os.rename(self.path, aside)
        except FileNotFoundError:
            return
        try:
            moved = read_json(aside)
        except (OSError, ValueError):
            moved = {}
        if moved != holder and moved:    # a live batch's lock, taken in between: put it back
            try:
                os.link(aside, self.path)
            except OSError:
                pass
            aside.unlink(missing_ok=True)
            return
        aside.unlink(missing_ok=True)
        print(f"egoloc: warning: {self.path}: taking over a stale batch lock ({why})", file=sys.stderr, flush=True)

    def release(self) -> None:
        if not self.held:
            return
        self.held = False
        holder = self._holder()
        if holder and holder.get("run_id") == self.run_id and holder.get("pid") == os.getpid():
            self.path.unlink(missing_ok=True)


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:          # another user's process: running
        return True
    except OSError:
        return True
    if sys.platform.startswith("linux"):   # a zombie (dead, not yet reaped) is not running
        try:
            with open(f"/proc/{pid}/stat", "rb") as f:
                return f.read().rsplit(b")", 1)[-1].split()[0] != b"Z"
        except (OSError, IndexError):
            pass
    return True


def _interactive(cfg: Any) -> bool:
    """Whether the batch's backend asks the person at this terminal."""
    from .vlm.registry import backend_entry

    e = backend_entry(vlm_spec_of(cfg))
    return bool(e is not None and e.interactive)


def _endpoint_of(cfg: Any, opts: BatchOptions) -> str:
    """The VLM endpoint of a batch, without credentials (for messages)."""
    from .vlm.endpoint import safe_url

    from .vlm.registry import backend_entry

    e = backend_entry(vlm_spec_of(cfg))
    url = e.endpoint(dict(os.environ), opts.base_url) if e is not None and e.endpoint is not None else \
        (opts.base_url or os.environ.get("OPENAI_BASE_URL") or "")
    return safe_url(url) or vlm_spec_of(cfg)


def execute(fn: Callable[[Any], Any], items: Sequence[Any], on_done: Callable[[int, Any], None], *,
            executor: str = "local", jobs: int = 1, ray_address: str | None = None, quiet: bool = False,
            on_error: Callable[[int, BaseException], Any] | None = None,
            adjust: Callable[[list, int], list] | None = None, stop: Callable[[], bool] | None = None,
            timeout_s: float | None = None, on_lost: Callable[[int, str], None] | None = None,
            on_stage: Callable[[int, str], None] | None = None) -> None:
    """Run `fn(item)` for every item -- in this process, in `jobs` spawned worker processes, or as
    Ray tasks -- and call `on_done(i, value)` in the caller's thread as each one finishes (so the
    caller can rewrite its summary files without locks). `fn` and the items must be picklable
    (a top-level function of dataclasses). A worker that dies is rebuilt and its item run once
    more (`on_lost(i, how)`); an item that still fails, or runs past `timeout_s` (worker processes
    only: with a time limit even one job runs in a worker), becomes `on_error(i, exc)`.
    `adjust(items, concurrency)` may rewrite the items once the concurrency is known (rate-limit
    shares). Once `stop()` is true no further item starts (items already running finish and are
    reported). `on_stage(i, msg)`: what a worker process's item reports as it goes (`fn` reads
    its reporter with `worker_stages()`). Evaluation and batches share this one executor."""
    stop = stop or (lambda: False)
    items = list(items)
    fail = on_error or (lambda i, e: (_ for _ in ()).throw(e))
    if executor == "ray":
        if timeout_s is not None:
            raise InputError("--clip-timeout applies to the local executor, not --executor ray")
        _execute_ray(fn, items, on_done, jobs=jobs, ray_address=ray_address, quiet=quiet, on_error=fail,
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
            on_done(i, fn(it))
        return
    results = pool_results(fn, items, min(jobs, len(items)), stop=stop, timeout_s=timeout_s, on_lost=on_lost,
                           on_stage=on_stage)
    try:
        for i, v, err in results:
            # err: a worker died twice (out of memory, a segfault in a native library), ran past
            # its time limit, or fn raised
            if isinstance(err, MissingDependency):   # every other clip would fail alike: stop the batch now
                raise err
            on_done(i, fail(i, err) if err is not None else v)
    finally:
        results.close()        # now, not when the traceback lets go of it: the workers stop at once


def _execute_ray(fn, items: list, on_done, *, jobs: int, ray_address: str | None, quiet: bool, on_error,
                 adjust, stop=None) -> None:
    for i, v in ray_results(fn, items, jobs=jobs, ray_address=ray_address, quiet=quiet, on_error=on_error,
                            adjust=adjust, stop=stop):
        on_done(i, v)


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


def ray_mapper(jobs: int = 1, ray_address: str | None = None, quiet: bool = False):
    """A `mapper(fn, jobs)` for `egoloc.evaluate.evaluate(..., mapper=...)`: the evaluation's
    (clip, method) jobs as Ray tasks, results yielded as they finish."""
    def mapper(fn, items):
        for _, v in ray_results(fn, list(items), jobs=jobs, ray_address=ray_address, quiet=quiet):
            yield v
    return mapper


TIMING_KEYS = frozenset({"timings", "latency_s", "run_id"})
CACHE_KEYS = frozenset({"vlm_stats", "cached", "cost_usd"})


def comparable(result: dict, strict: bool = True) -> dict:
    """A result without what legitimately differs between two runs of the same inputs, for
    checking that two runs found the same thing. `strict`: drop only wall-clock timings (two
    runs from empty caches must agree on everything else); otherwise also how each answer was
    obtained (asked or replayed from the response cache, and so its cost)."""
    drop = TIMING_KEYS if strict else TIMING_KEYS | CACHE_KEYS

    def strip(o):
        if isinstance(o, dict):
            return {k: strip(v) for k, v in o.items() if k not in drop}
        if isinstance(o, list):
            return [strip(v) for v in o]
        return o

    return strip(result)
