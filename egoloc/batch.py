"""Run the localizer over many clips: per-clip folders, a summary, resumption, concurrency, Ray.

Why it is built this way:

- **Resumable at any kill.** Each clip folder gets `run.json` (the config hash, written *before*
  the work starts) and `result.json` (written atomically *last*, by `locate_clip`). A clip counts
  as finished only when both exist and the hash matches, so a `kill -9` at any moment leaves each
  clip either finished or to be redone, never half-finished and mistaken for done. Work already
  paid for is not lost either: the VLM response cache and the stage caches are atomic, so a redone
  clip replays its answers instead of paying for them again.
- **One bad clip never stops a batch.** Its failure is recorded (status "error" and the message in
  `result.json` and `summary.csv`) and the batch goes on; the exit status says that something failed.
- **The same task function everywhere.** `run_clip(ClipTask) -> ClipOutcome` is a plain top-level
  function of picklable dataclasses, run in-process, in a process pool (`--jobs N`) or as a Ray
  task (`--executor ray`); the outputs are the same files whichever ran it.
- **A VLM rate limit shared by the workers.** A token bucket (`RateLimiter`) per process; with N
  worker processes each gets rate/N, so the batch as a whole never exceeds the configured rate.
"""
from __future__ import annotations

import csv
import io
import os
import socket
import sys
import threading
import time
import uuid
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Sequence

from . import __version__
from .cache import atomic_write_json, atomic_write_text, cache_root, key_hash, read_json
from .errors import InputError

RESULT = "result.json"
RUN = "run.json"
SUMMARY = "summary.csv"
LOG = "batch.log"
SUMMARY_FIELDS = ("clip", "status", "frames", "seconds", "calls", "cost", "contact_frame", "separation_frame",
                  "contact_time_s", "separation_time_s", "action", "message")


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
    use_cache: bool = True
    skip_existing: bool = False
    report: bool = True
    segment_mp4: bool = False
    rate_per_s: float | None = None        # this worker's share of the VLM rate limit
    cache_dir: str | None = None           # EGOLOC_CACHE the workers must use (shared disk on a cluster)
    quiet: bool = True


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

    def row(self) -> dict:
        return {"clip": self.clip, "status": self.status, "frames": _s(self.frames),
                "seconds": "" if self.seconds is None else f"{self.seconds:.3f}",
                "calls": _s(self.calls), "cost": "" if self.cost is None else f"{self.cost:.6f}",
                "contact_frame": _s(self.contact_frame), "separation_frame": _s(self.separation_frame),
                "contact_time_s": _t(self.contact_time_s), "separation_time_s": _t(self.separation_time_s),
                "action": self.action, "message": self.message}

    def report_entry(self) -> dict:
        """The keys the batch HTML report reads (result.json's names)."""
        return {"clip": self.clip, "status": self.status, "num_frames": self.frames, "fps": self.fps,
                "contact_frame": self.contact_frame, "separation_frame": self.separation_frame,
                "vlm_calls": self.calls, "cost_usd": self.cost, "simulated": self.simulated,
                "method": self.method, "vlm": self.vlm,
                "error": (self.message or None) if self.status == "error" else None,
                "warnings": [self.message] if self.message and self.status != "error" else [],
                "timings": {"total_s": self.seconds} if self.seconds is not None else None}


def _s(v: Any) -> str:
    return "" if v is None else str(v)


def _t(v: float | None) -> str:
    """Seconds with millisecond precision (what a frame time needs); empty when unknown."""
    return "" if v is None else f"{v:.3f}"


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
    return key_hash({"v": __version__, "cfg": _cfg_dict(task.cfg), "base_url": task.base_url,
                     "clip": _input_identity(Path(task.clip_path)), "aux": extra}, n=20)


def finished(out_dir: Path, chash: str) -> dict | None:
    """The result.json of a finished clip computed under `chash`, else None. An error result is
    not finished (the input may have been fixed since)."""
    res, run = out_dir / RESULT, out_dir / RUN
    if not (res.exists() and run.exists()):
        return None
    try:
        stamp, result = read_json(run), read_json(res)
    except (OSError, ValueError):
        return None
    if stamp.get("config_hash") != chash or result.get("status") == "error":
        return None
    return result


# ---- one clip --------------------------------------------------------------------------------

_BACKENDS: dict = {}
_LIMITER: dict = {}


def _backend(spec: str, base_url: str | None):
    """One backend per process and spec: a local model (hf) is loaded once, not once per clip."""
    from .vlm import make_backend

    key = (spec, base_url)
    if key not in _BACKENDS:
        _BACKENDS[key] = make_backend(spec, base_url=base_url) if base_url else make_backend(spec)
    return _BACKENDS[key]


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


def _outcome_from_result(name: str, result: dict, action: str, stamp: dict | None = None) -> ClipOutcome:
    from .report import fields as F

    stamp = stamp or {}
    stats = stamp.get("vlm_stats") or {}
    cost = F.cost(result)
    if cost is None and isinstance(stats.get("cost_usd"), (int, float)):
        cost = float(stats["cost_usd"])
    secs = stamp.get("seconds")
    return ClipOutcome(
        clip=name, status=str(result.get("status") or "error"), action=action,
        message=str(result.get("error") or "; ".join(F.warnings(result))), frames=result.get("num_frames"), fps=result.get("fps"),
        seconds=float(secs) if isinstance(secs, (int, float)) else F.seconds(result),
        calls=result.get("vlm_calls"), cost=cost, contact_frame=result.get("contact_frame"),
        separation_frame=result.get("separation_frame"), contact_time_s=_num(result.get("contact_time_s")),
        separation_time_s=_num(result.get("separation_time_s")), simulated=bool(result.get("simulated")),
        method=result.get("method"), vlm=result.get("vlm"), run_id=stamp.get("run_id"))


def _error_result(task: ClipTask, message: str) -> dict:
    cfg = task.cfg
    return {"clip": task.name, "method": getattr(cfg, "method", None), "vlm": getattr(cfg, "vlm", None),
            "simulated": False, "status": "error", "error": message,
            "contact_frame": None, "separation_frame": None, "contact_time_s": None, "separation_time_s": None,
            "fps": None, "num_frames": None, "vlm_calls": 0, "prompt_tokens": None, "completion_tokens": None,
            "trials": [], "clip_path": task.clip_path,
            "provenance": {"egoloc_version": __version__, "params": _cfg_dict(cfg), "seed": getattr(cfg, "seed", None)}}


def run_clip(task: ClipTask) -> ClipOutcome:
    """Localize one clip into task.out_dir, or skip it when already finished under the same
    config; never raises for a bad clip (the failure becomes an "error" outcome)."""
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
        result, stats = _locate(task, out)
    except InputError as e:
        return _fail(task, chash, str(e), time.perf_counter() - t0)
    except Exception as e:  # a bug on one clip must not kill a thousand-clip batch
        msg = " ".join(f"{type(e).__name__}: {e}".split())
        return _fail(task, chash, f"internal error: {msg}", time.perf_counter() - t0)
    secs = time.perf_counter() - t0
    stamp = {"config_hash": chash, "run_id": task.run_id, "state": "done", "seconds": round(secs, 3),
             "clip_path": task.clip_path, "egoloc_version": __version__, "vlm_stats": stats,
             "worker": {"host": socket.gethostname(), "pid": os.getpid()}}
    atomic_write_json(out / RUN, stamp)
    return _outcome_from_result(task.name, result, "computed", stamp)


def _complete_extras(task: ClipTask, out: Path, result: dict) -> None:
    """A kill between result.json and the report (or segment) leaves a finished clip without
    them: make them from the result, without recomputing anything."""
    try:
        if task.segment_mp4 and not (out / "segment.mp4").exists():
            from .clip import load_clip
            from .report.segment import write_segment_mp4

            clip = load_clip(task.clip_path, depth_dir=task.depth_dir, intrinsics=task.intrinsics)
            write_segment_mp4(clip, result.get("contact_frame"), result.get("separation_frame"), out / "segment.mp4")
        if task.report and not (out / "report.html").exists():
            from .report.html import write_clip_report

            shown = {**result, "segment_mp4": "segment.mp4"} if (out / "segment.mp4").exists() else result
            write_clip_report(shown, out)
    except InputError:  # the input moved away since: the finished result still stands
        pass


def _fail(task: ClipTask, chash: str, message: str, secs: float) -> ClipOutcome:
    out = Path(task.out_dir)
    result = _error_result(task, message)
    atomic_write_json(out / RESULT, result)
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


class StageProgress:
    """Per-stage progress of one clip on stderr ("clip: track 40/92"), at most one line a second
    per stage, so a 10,000-frame clip shows it is alive without flooding a log."""

    def __init__(self, name: str, quiet: bool, stream=None, every_s: float = 1.0):
        self.name, self.quiet, self.every_s = name, quiet, every_s
        self.stream = stream or sys.stderr
        self._last: dict[str, float] = {}

    def stage(self, msg: str) -> None:
        if not self.quiet:
            print(f"  {self.name}: {msg}", file=self.stream, flush=True)

    def __call__(self, stage: str, i: int, n: int) -> None:
        now = time.perf_counter()
        if self.quiet or (i < n and now - self._last.get(stage, 0.0) < self.every_s):
            return
        self._last[stage] = now
        print(f"  {self.name}: {stage} {i}/{n}", file=self.stream, flush=True)


class _MutedNativeStderr:
    """In quiet mode, native libraries (MediaPipe's TFLite/absl) still write log lines straight
    to file descriptor 2; point it at /dev/null while they run. Python errors still propagate as
    exceptions and are reported after fd 2 is restored."""

    def __init__(self, enabled: bool):
        self.enabled = enabled
        self._saved: int | None = None

    def __enter__(self):
        if self.enabled:
            try:
                sys.stderr.flush()
                self._saved = os.dup(2)
                devnull = os.open(os.devnull, os.O_WRONLY)
                os.dup2(devnull, 2)
                os.close(devnull)
            except OSError:
                self._saved = None
        return self

    def __exit__(self, *exc):
        if self._saved is not None:
            os.dup2(self._saved, 2)
            os.close(self._saved)
        return False


def _locate(task: ClipTask, out: Path) -> tuple[dict, dict]:
    from .clip import load_clip
    from .localize import locate_clip, resolve_mode
    from .motion import compute_track
    from .vlm import VLMClient

    prog = StageProgress(task.name, task.quiet)
    clip = load_clip(task.clip_path, depth_dir=task.depth_dir, intrinsics=task.intrinsics)
    spec = vlm_spec_of(task.cfg)
    cfg = task.cfg if getattr(task.cfg, "vlm", None) else replace(task.cfg, vlm=spec)
    cfg.validate()
    mode = resolve_mode(clip, cfg)
    # the motion stage here (rather than inside locate_clip) only to show its progress;
    # tests/test_batch.py checks that the result is the same either way
    prog.stage(f"track ({mode}, {clip.num_frames} frames, {clip.width}x{clip.height})")
    with _MutedNativeStderr(task.quiet):
        track = compute_track(clip, hands=cfg.hands, mode=mode, progress=prog,
                              depth_model=getattr(cfg, "depth_model", None),
                              **({"hand": cfg.track_hand} if cfg.track_hand != "auto" else {}))
    prog.stage(f"localize ({cfg.method}, {spec})")
    client = VLMClient(_backend(spec, task.base_url), use_cache=task.use_cache,
                       rate_limiter=_limiter(task.rate_per_s))
    result = locate_clip(clip, out, cfg, client=client, track=track)
    stats = client.stats.to_dict() if hasattr(client, "stats") else {}
    shown = result
    if task.segment_mp4:
        from .report.segment import write_segment_mp4

        seg = write_segment_mp4(clip, result.get("contact_frame"), result.get("separation_frame"), out / "segment.mp4")
        if seg is not None:
            shown = {**result, "segment_mp4": seg.name}
    if task.report:
        from .report.html import write_clip_report

        write_clip_report(shown, out)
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
    depth_dir: str | None = None
    intrinsics: str | None = None
    rate_limit: float | None = None        # VLM calls per second for the whole batch
    quiet: bool = False


@dataclass
class BatchResult:
    out: Path
    outcomes: list[ClipOutcome]
    run_id: str
    single: bool = False

    @property
    def failed(self) -> list[ClipOutcome]:
        return [o for o in self.outcomes if o.status == "error"]

    @property
    def exit_status(self) -> int:
        """0 when every clip ran (whatever it found), 1 when some clip failed."""
        return 1 if self.failed else 0


class Progress:
    """Progress lines on stderr (one per clip start and end, and stage messages when sequential).
    Quiet mode prints nothing. Thread-safe."""

    def __init__(self, total: int, quiet: bool = False, stream=None):
        self.total, self.quiet = total, quiet
        self.stream = stream or sys.stderr
        self.done = 0
        self._lock = threading.Lock()
        self._t0 = time.perf_counter()

    def say(self, msg: str) -> None:
        if self.quiet:
            return
        with self._lock:
            print(msg, file=self.stream, flush=True)

    def _bar(self) -> str:
        w = 20
        k = int(w * self.done / max(self.total, 1))
        return "[" + "#" * k + "." * (w - k) + f"] {self.done}/{self.total}"

    def clip_done(self, o: ClipOutcome) -> None:
        with self._lock:
            self.done += 1
        found = f"contact={_s(o.contact_frame) or '-'} separation={_s(o.separation_frame) or '-'}"
        tail = f" {o.message}" if o.message else ""
        self.say(f"{self._bar()} {o.clip}: {o.action} {o.status} {found}"
                 f" ({(o.seconds or 0):.1f}s, {time.perf_counter() - self._t0:.0f}s elapsed){tail}")


def clip_names(paths: Sequence[Path]) -> list[str]:
    """Output folder names: the clip name (docs/formats.md); a name two inputs share is prefixed
    with its parent folder (GoPro and phone files repeat names across folders)."""
    base = [p.name if p.is_dir() else p.stem for p in paths]
    counts: dict[str, int] = {}
    for b in base:
        counts[b] = counts.get(b, 0) + 1
    names = [f"{p.resolve().parent.name}_{b}" if counts[b] > 1 else b for p, b in zip(paths, base)]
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
    atomic_write_text(path, buf.getvalue())
    return path


def read_summary(path: Path) -> list[dict]:
    with open(path, newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def _log(out: Path, run_id: str, o: ClipOutcome) -> None:
    """batch.log: one line per clip per run (appended; the proof of what each run computed)."""
    line = f"{time.strftime('%Y-%m-%dT%H:%M:%S')} run={run_id} clip={o.clip} action={o.action} status={o.status}\n"
    with open(out / LOG, "a", encoding="utf-8") as f:
        f.write(line)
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
                      use_cache=opts.use_cache, skip_existing=opts.skip_existing, report=opts.report,
                      segment_mp4=opts.segment_mp4, rate_per_s=rate, cache_dir=cache_dir, quiet=opts.quiet)
             for p, n in zip(paths, names)]
    return tasks, single


def run_batch(inputs: Sequence[str], out: str | Path, cfg: Any, opts: BatchOptions = BatchOptions(),
              progress: Progress | None = None) -> BatchResult:
    """Run every clip of `inputs` into `out`; return the outcomes (in input order)."""
    out = Path(out)
    run_id = time.strftime("%Y%m%dT%H%M%S") + "-" + uuid.uuid4().hex[:8]
    tasks, single = plan(inputs, out, cfg, opts, run_id)
    out.mkdir(parents=True, exist_ok=True)
    progress = progress or Progress(len(tasks), quiet=opts.quiet)
    progress.say(f"egoloc: {len(tasks)} clip{'s' if len(tasks) != 1 else ''} -> {out} "
                 f"(method {getattr(cfg, 'method', '?')}, vlm {vlm_spec_of(cfg)}, executor {opts.executor}, "
                 f"jobs {opts.jobs}, run {run_id})")
    outcomes: list[ClipOutcome | None] = [None] * len(tasks)
    found_all = bool(getattr(cfg, "finds_all", False))
    inter_rows: dict[int, dict] = {}       # clip index -> its result's interactions (interactions.csv)

    def on_done(i: int, o: ClipOutcome) -> None:
        outcomes[i] = o
        progress.clip_done(o)
        if not single:
            _log(out, run_id, o)
            write_summary(out, [x for x in outcomes if x is not None])
            if found_all:
                from .localize.outputs import write_interactions_csv

                try:
                    r = read_json(Path(tasks[i].out_dir) / RESULT)
                    inter_rows[i] = {"clip": o.clip, "interactions": r.get("interactions") or []}
                except (OSError, ValueError):
                    inter_rows[i] = {"clip": o.clip, "interactions": []}
                write_interactions_csv(out / "interactions.csv", [inter_rows[k] for k in sorted(inter_rows)])
        else:
            _log(out, run_id, o)

    def on_error(i: int, e: BaseException) -> ClipOutcome:
        return ClipOutcome(clip=tasks[i].name, status="error", action="error",
                           message=" ".join(f"worker failed: {type(e).__name__}: {e}".split()))

    def share(items: list[ClipTask], concurrency: int) -> list[ClipTask]:
        # each concurrently running worker gets its share of the batch's VLM rate
        rate = opts.rate_limit / concurrency if opts.rate_limit else None
        return [replace(t, rate_per_s=rate) for t in items]

    inline = opts.executor == "local" and (opts.jobs <= 1 or len(tasks) <= 1)

    def fn_inline(t: ClipTask) -> ClipOutcome:
        progress.say(f"{progress._bar()} {t.name}: running")
        return run_clip(t)

    execute(fn_inline if inline else run_clip, tasks, on_done, executor=opts.executor, jobs=opts.jobs,
            ray_address=opts.ray_address, quiet=opts.quiet, on_error=on_error, adjust=share)
    final = [o for o in outcomes if o is not None]
    if not single:
        write_summary(out, final)
        if opts.report:
            from .report.html import write_batch_report

            entries = []
            for t, o in zip(tasks, outcomes):
                if o is None:
                    continue
                e = o.report_entry()
                try:  # the contact frame's image, for the index's thumbnail
                    fi = read_json(Path(t.out_dir) / RESULT).get("frame_images") or {}
                    e["frame_images"] = {k: str(Path(t.out_dir) / v) for k, v in fi.items() if isinstance(v, str)}
                except (OSError, ValueError):
                    pass
                e["report"] = f"{t.name}/report.html" if (Path(t.out_dir) / "report.html").exists() else None
                entries.append(e)
            write_batch_report(entries, out)
    return BatchResult(out=out, outcomes=final, run_id=run_id, single=single)


def execute(fn: Callable[[Any], Any], items: Sequence[Any], on_done: Callable[[int, Any], None], *,
            executor: str = "local", jobs: int = 1, ray_address: str | None = None, quiet: bool = False,
            on_error: Callable[[int, BaseException], Any] | None = None,
            adjust: Callable[[list, int], list] | None = None) -> None:
    """Run `fn(item)` for every item -- in this process, in `jobs` spawned worker processes, or as
    Ray tasks -- and call `on_done(i, value)` in the caller's thread as each one finishes (so the
    caller can rewrite its summary files without locks). `fn` and the items must be picklable
    (a top-level function of dataclasses). A worker that dies becomes `on_error(i, exc)`.
    `adjust(items, concurrency)` may rewrite the items once the concurrency is known (rate-limit
    shares). Evaluation and batches share this one executor."""
    items = list(items)
    fail = on_error or (lambda i, e: (_ for _ in ()).throw(e))
    if executor == "ray":
        _execute_ray(fn, items, on_done, jobs=jobs, ray_address=ray_address, quiet=quiet, on_error=fail,
                     adjust=adjust)
        return
    if executor != "local":
        raise InputError(f"--executor must be local or ray (got {executor!r})")
    if adjust is not None:
        items = adjust(items, max(1, min(jobs, len(items))))
    if jobs <= 1 or len(items) <= 1:
        for i, it in enumerate(items):
            on_done(i, fn(it))
        return
    # spawned, not forked: MediaPipe, Open3D and BLAS threads do not survive fork well
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    with ProcessPoolExecutor(max_workers=min(jobs, len(items)), mp_context=mp.get_context("spawn")) as ex:
        futs = {ex.submit(fn, it): i for i, it in enumerate(items)}
        for f in as_completed(futs):
            i = futs[f]
            try:
                v = f.result()
            except Exception as e:  # a worker died (out of memory, a segfault in a native library)
                v = fail(i, e)
            on_done(i, v)


def _execute_ray(fn, items: list, on_done, *, jobs: int, ray_address: str | None, quiet: bool, on_error,
                 adjust) -> None:
    for i, v in ray_results(fn, items, jobs=jobs, ray_address=ray_address, quiet=quiet, on_error=on_error,
                            adjust=adjust):
        on_done(i, v)


def ray_results(fn, items: Sequence[Any], *, jobs: int = 1, ray_address: str | None = None, quiet: bool = False,
                on_error: Callable[[int, BaseException], Any] | None = None,
                adjust: Callable[[list, int], list] | None = None) -> Iterator[tuple[int, Any]]:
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
        address = ray_address or os.environ.get("RAY_ADDRESS")   # Ray's own convention
        if address:
            ray.init(address=address, **kw)
        else:
            # address="local": always a new private instance, never a cluster that an earlier
            # `ray start` left recorded in /tmp/ray (naming a cluster is what --ray-address is for)
            ray.init(address="local", num_cpus=max(2, jobs), include_dashboard=False, **kw)
        started = True
    try:
        remote = ray.remote(num_cpus=1, max_retries=2)(fn)
        limit = jobs if jobs > 1 else max(1, int(ray.cluster_resources().get("CPU", 1)))
        if adjust is not None:
            items = adjust(items, limit)
        pending: dict = {}
        queue = list(enumerate(items))
        while queue or pending:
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
