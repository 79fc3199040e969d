"""One clip as a job of the runner: `ClipTask` in, `ClipOutcome` out, through
egoloc.pipeline.run_clip; its config hash, and whether a folder already holds it finished."""
from __future__ import annotations

import math
import os
import socket
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

from .. import __version__
from .._native import muted_stderr
from ..cache import atomic_write_json, key_hash, read_json
from ..errors import InputError, MissingDependency, displayable, is_missing_package, missing_dependency
from ..pool import worker_stages
from ..result import LocateResult, Provenance, Timings, read_result
from .executor import RateLimiter

RESULT = "result.json"
RUN = "run.json"
STOP_AFTER_UNREACHABLE = 3     # clips in a row whose every VLM call failed to connect: stop the batch
NOT_RUN = "not_run"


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
    from ..vlm import default_vlm_spec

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


def run_job(task: ClipTask, progress=None) -> ClipOutcome:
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
            from ..clip import load_clip
            from ..report.segment import write_segment_mp4

            clip = load_clip(task.clip_path, depth_dir=task.depth_dir, intrinsics=task.intrinsics)
            write_segment_mp4(clip, result.contact_frame, result.separation_frame, out / "segment.mp4")
        if task.report and not (out / "report.html").exists():
            from ..report.html import write_clip_report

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
            from ..report.html import write_clip_report

            write_clip_report(result, out)
        except Exception:  # the report of a failed clip is a courtesy
            pass
    o = _outcome_from_result(task.name, result, "error", {"seconds": secs, "run_id": task.run_id})
    o.message = message
    return o


def _locate(task: ClipTask, out: Path, prog=None) -> tuple[LocateResult, dict]:
    from ..clip import load_clip
    from ..evaluate.truth import annotator
    from ..pipeline import run_clip
    from ..stages import client_for, config_mode, track_for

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
        from ..report.segment import write_segment_mp4

        seg = write_segment_mp4(clip, result.contact_frame, result.separation_frame, out / "segment.mp4")
    if task.report:
        from ..report.html import write_clip_report

        write_clip_report(result, out, seg.name if seg is not None else None)
    return result, stats
