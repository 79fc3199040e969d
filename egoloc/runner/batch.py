"""`run_batch`: many clips into DIR, each a job (egoloc.runner.jobs) run by the executor, with
summary.csv, batch.log, interactions.csv and the report kept current as clips finish."""
from __future__ import annotations

import os
import sys
import time
import uuid
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Sequence

from ..cache import cache_root, read_json
from ..errors import InputError, displayable
from ..interrupts import signals_held
from ..pool import ItemTimeout, WorkerLost
from ..result import LocateResult, read_result
from .executor import execute
from .jobs import (NOT_RUN, RESULT, RUN, STOP_AFTER_UNREACHABLE, ClipOutcome, ClipTask, _fail, _outcome_from_result,
                   config_hash, run_job, vlm_spec_of)
from .lock import BatchLock
from .options import BatchOptions, interactive
from .outputs import REPORT, _log, clip_names, shown_name, write_summary
from .progress import Progress


# ---- many clips ------------------------------------------------------------------------------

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


def is_batch(inputs: Sequence[str], paths: Sequence[Path]) -> bool:
    """Several clips, a folder of clips or a glob: the per-clip layout. One clip: DIR/result.json."""
    if len(inputs) != 1 or len(paths) != 1:
        return True
    s = str(inputs[0])
    return any(ch in s for ch in "*?[") or Path(s).resolve() != paths[0].resolve()



def plan(inputs: Sequence[str], out: Path, cfg: Any, opts: BatchOptions, run_id: str) -> tuple[list[ClipTask], bool]:
    """Expand the inputs into tasks (bad arguments raise InputError before any work starts)."""
    from ..clip import find_clips

    opts.validate(cfg)
    # the default backend depends on the environment (a key set or not): resolve it once, here,
    # so that it enters the config hash and every worker uses the driver's choice
    cfg = replace(cfg, vlm=vlm_spec_of(cfg))
    paths = find_clips(inputs)
    single = not is_batch(inputs, paths)
    if opts.depth_dir and len(paths) != 1:
        raise InputError("--depth and --intrinsics apply to one video; give one CLIP (or use clip directories)")
    if single:  # one clip: its bad input is the user's error (one line, exit 2), not a failed batch item
        from ..clip import load_clip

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
    return _Batch(tasks, single, out, cfg, opts, run_id, progress, outcomes, logged).run()


class _Batch:
    """One locked batch run: the executor's callbacks, and the batch files they keep current.
    `outcomes` and `logged` are the caller's, so a stop part-way leaves them for `_rebuild_summary`."""

    def __init__(self, tasks: list[ClipTask], single: bool, out: Path, cfg: Any, opts: BatchOptions, run_id: str,
                 progress: Progress | None, outcomes: list, logged: set[int]):
        self.tasks, self.single, self.out, self.cfg, self.opts, self.run_id = tasks, single, out, cfg, opts, run_id
        self.outcomes, self.logged = outcomes, logged
        self.started = self.t0 = time.monotonic()
        # the human backend asks its questions on this terminal: plain lines, no bar to redraw over them
        self.interactive = interactive(cfg)
        self.progress = progress or Progress(len(tasks), quiet=opts.quiet, bar=False if self.interactive else None)
        self.streak, self.stopped = 0, None
        self.found_all = bool(getattr(cfg, "finds_all", False))
        self.inter_rows: dict[int, LocateResult] = {}   # clip index -> its result's interactions (interactions.csv)
        self.timeout_s = None if self.interactive else opts.clip_timeout   # a person answers at their own pace

    def run(self) -> BatchResult:
        opts, cfg = self.opts, self.cfg
        self.progress.say(f"egoloc: {len(self.tasks)} clip{'s' if len(self.tasks) != 1 else ''} -> {self.out} "
                          f"(method {getattr(cfg, 'method', '?')}, vlm {vlm_spec_of(cfg)}"
                          f"{' at ' + _endpoint_of(cfg, opts) if opts.base_url else ''}, executor {opts.executor}, "
                          f"jobs {opts.jobs}, run {self.run_id})")
        inline = opts.executor == "local" and (opts.jobs <= 1 or len(self.tasks) <= 1) and self.timeout_s is None
        if not inline:   # workers never write to the terminal (their native libraries' lines included)
            self.tasks = [replace(t, quiet=True) for t in self.tasks]
            if opts.executor == "local":
                n = min(opts.jobs, len(self.tasks))
                self.progress.note(f"starting {n} worker process{'es' if n != 1 else ''}")
        self.t0 = time.monotonic()
        try:   # a stop part-way: run_batch rebuilds the summary from disk
            execute(self.inline if inline else run_job, self.tasks, self.on_done, executor=opts.executor,
                    jobs=opts.jobs, ray_address=opts.ray_address, quiet=opts.quiet, on_error=self.on_error,
                    adjust=self.share, stop=lambda: self.stopped is not None, timeout_s=self.timeout_s,
                    on_lost=self.on_lost,
                    on_stage=lambda i, msg: self.progress.stage(self.tasks[i].name, msg, line=False))
        finally:
            self.progress.close()
        if self.stopped is not None:
            self._not_run()
        final = [o for o in self.outcomes if o is not None]
        if self.single and final and final[0].input_error:
            # one clip given: bad input found while working is the same one-line error, exit 2, as one
            # found before (load_clip in plan) -- and as `egoloc track` gives for the same clip
            raise InputError(final[0].message)
        if not self.single:
            write_summary(self.out, final)
            if opts.report:
                self._report()
        return BatchResult(out=self.out, outcomes=final, run_id=self.run_id, single=self.single,
                           stopped=self.stopped, wall_s=time.monotonic() - self.started)

    def inline(self, t: ClipTask) -> ClipOutcome:
        self.progress.stage(t.name, "starting", line=False)
        return run_job(t, self.progress.for_clip(t.name))

    def on_done(self, i: int, o: ClipOutcome) -> None:
        self.outcomes[i] = o
        self.streak = self.streak + 1 if o.unreachable else 0
        if self.streak >= STOP_AFTER_UNREACHABLE and self.stopped is None:
            self.stopped = (f"stopped: {self.streak} clips in a row could not reach the VLM endpoint "
                            f"({_endpoint_of(self.cfg, self.opts)}); rerun with --skip-existing to resume")
        self.progress.clip_done(o)
        _log(self.out, self.run_id, o)
        self.logged.add(i)
        if not self.single:
            write_summary(self.out, [x for x in self.outcomes if x is not None])
            if self.found_all:
                self._interactions_csv(i, o)

    def _interactions_csv(self, i: int, o: ClipOutcome) -> None:
        from ..localize.outputs import write_interactions_csv

        try:
            inter = read_result(Path(self.tasks[i].out_dir) / RESULT).interactions or []
        except InputError:   # no result (a failed clip) or not one: no rows
            inter = []
        self.inter_rows[i] = LocateResult(clip=o.clip, interactions=inter)
        write_interactions_csv(self.out / "interactions.csv", [self.inter_rows[k] for k in sorted(self.inter_rows)])

    def on_error(self, i: int, e: BaseException) -> ClipOutcome:
        """The worker could not report: the parent records the failure in the clip's folder."""
        t = self.tasks[i]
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
            return _fail(t, chash, why, time.monotonic() - self.t0)
        except OSError:   # the output folder went away: the summary still says what happened
            return ClipOutcome(clip=t.name, status="error", action="error", message=why, run_id=self.run_id)

    def on_lost(self, i: int, how: str) -> None:
        msg = (f"egoloc: warning: {shown_name(self.tasks[i].name)}: its worker process was lost ({how}); "
               "running the clip again")
        if self.opts.quiet:       # a warning, not progress: --quiet keeps it
            print(msg, file=sys.stderr, flush=True)
        else:
            self.progress.say(msg)

    def share(self, items: list[ClipTask], concurrency: int) -> list[ClipTask]:
        """Each concurrently running worker gets its share of the batch's VLM rate."""
        rate = self.opts.rate_limit / concurrency if self.opts.rate_limit else None
        return [replace(t, rate_per_s=rate) for t in items]

    def _not_run(self) -> None:
        print(f"egoloc: {self.stopped}", file=sys.stderr, flush=True)
        for i, t in enumerate(self.tasks):
            if self.outcomes[i] is None:   # never started: nothing written, so --skip-existing runs it
                self.outcomes[i] = ClipOutcome(clip=t.name, status=NOT_RUN, action=NOT_RUN,
                                               message=f"not run ({self.stopped})",
                                               method=getattr(self.cfg, "method", None),
                                               vlm=vlm_spec_of(self.cfg), run_id=self.run_id)
                _log(self.out, self.run_id, self.outcomes[i])

    def _report(self) -> None:
        from ..report.html import write_batch_report

        entries, links = [], {}
        for t, o in zip(self.tasks, self.outcomes):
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
        write_batch_report(entries, self.out, links, wall_s=time.monotonic() - self.started)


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



def _endpoint_of(cfg: Any, opts: BatchOptions) -> str:
    """The VLM endpoint of a batch, without credentials (for messages)."""
    from ..vlm.endpoint import safe_url

    from ..vlm.registry import backend_entry

    e = backend_entry(vlm_spec_of(cfg))
    url = e.endpoint(dict(os.environ), opts.base_url) if e is not None and e.endpoint is not None else \
        (opts.base_url or os.environ.get("OPENAI_BASE_URL") or "")
    return safe_url(url) or vlm_spec_of(cfg)
