"""`egoloc evaluate`: several methods over a set of annotated clips, K trials each, scored with the
paper's metrics (Section IV-C) and written as per_video.csv, metrics.json and metrics.md.

Why it is built this way:

- **Localization never sees the truth.** A job (`run_job`) runs `locate_clip` on one clip for one
  method variant and returns only what the method found; scoring against annotation.json happens
  afterwards, here, in the parent.
- **One job = one (clip, variant), all K trials.** `locate_clip` with `trials=K` gives trial k the
  VLM trial index k (which keys the response cache and the simulated observer's randomness) and
  seed `seed + k`, so trials differ the way the paper's 5 repeated trials do, and the clip is
  tracked once per variant. `run_job` is a top-level function of a picklable `EvalJob`, so an
  executor (a process pool or Ray) can map it.
- **Same backend and cache for every method.** Each job makes a fresh `VLMClient` for the same
  `--vlm` spec over the same response cache, so per-method call counts are separate and a rerun
  replays answers. A job's returned dict is also saved (`DIR/runs/<variant>/<clip>.json`, keyed by
  its config hash) so an interrupted evaluation resumes where it stopped.
- **A failed job is a failure, not a crash.** Its trials enter the metrics as missing estimates
  (SR failure, MAE = clip length) and it is listed under `failures`.

Per-trial VLM calls are counted from the trial's rounds (one localizer question per round, one
discriminator question where the round asked it). Times: `seconds_per_video` is the job's wall
time / K (tracking amortised over the trials, and zero-ish when the track was cached by an
earlier variant); `localize_seconds_per_video` (the table's column) is the strategy + VLM time of
one trial, which compares methods fairly; `track_seconds_per_video` is the motion stage per clip.
"""
from __future__ import annotations

import csv
import io
import math
import os
import statistics
import sys
import time
import traceback
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

from .. import __version__
from ..cache import atomic_write_json, atomic_write_text, key_hash, read_json
from ..clip import find_clips, load_annotation, load_clip
from ..errors import InputError
from ..inputs import read_text_input
from ..result import LocateResult, Trial
from . import events as E
from . import metrics as M
from ..localize.types import INTERACTION_MODES
from .grids import grid_hits

CSV_FIELDS = ("clip", "method", "trial", "num_frames", "fps", "contact_est", "contact_gt", "contact_err",
              "separation_est", "separation_gt", "separation_err", "SR@1", "SR@2", "SR@3", "MAE", "MoF", "IoU",
              "vlm_calls", "seconds", "grids", "grid_recall", "status", "error")
#: per_video.csv of `--interactions all`: a "clip" row per (clip, method, trial), then one row per
#: true interaction ("truth") and per predicted interaction that matched none ("prediction")
CSV_FIELDS_ALL = ("clip", "method", "trial", "kind", "hand", "contact_gt", "contact_est", "contact_err",
                  "separation_gt", "separation_est", "separation_err", "pred_hand", "tIoU", "num_frames", "fps",
                  "true_interactions", "predicted_interactions", "event_F1@1", "event_F1@2", "event_F1@3",
                  "vlm_calls", "seconds", "status", "error")



# ---- variants and jobs -----------------------------------------------------------------------

@dataclass(frozen=True)
class Variant:
    """One row of the table: a method and the LocateConfig fields that differ from the defaults."""

    key: str                      # metrics.json key ("egoloc", or "egoloc (N_adj=3)" when ambiguous)
    label: str                    # table label ("EgoLoc (N_adj=2)")
    method: str
    params: dict = field(default_factory=dict)


@dataclass(frozen=True)
class EvalJob:
    """Everything a worker needs to localize one clip with one variant (picklable)."""

    clip_path: str
    variant: str                  # Variant.key
    cfg: dict                     # LocateConfig fields
    run_file: str | None = None   # where the job's outcome is saved (resumption)
    cache_dir: str | None = None  # EGOLOC_CACHE for workers in other processes
    base_url: str | None = None   # an OpenAI-compatible server (--base-url)
    vlm_timeout: float | None = None   # HTTP backends' seconds per read (--timeout; None: the default)


#: how an option appears in a row's label and key (others: "name=value")
_NOTES = {"n_key": lambda v: f"N_key={v}", "mu_vel": lambda v: f"mu_vel={float(v):g}",
          "sampling": lambda v: f"{v} sampling", "feedback": lambda v: None if v else "no feedback",
          "vlm_discriminator": lambda v: None if v else "no VLM discriminator",
          "speed_discriminator": lambda v: None if v else "no speed discriminator",
          "object": lambda v: None}
_TABLE_III = [([], {}), (["speed discriminator only"], {"vlm_discriminator": False}),
              (["VLM discriminator only"], {"speed_discriminator": False}),
              (["no feedback"], {"feedback": False})]


def _note(key: str, value: Any) -> str | None:
    f = _NOTES.get(key)
    return f(value) if f else f"{key}={value}"


def _applies(key: str, method, sampling: str | None) -> bool:
    """Whether option `key` is one of `method`'s (its config, its sampling's when it samples)."""
    from ..localize.methods import SAMPLINGS
    from ..registry import config_fields

    if key == "sampling":
        return method.sampled
    if key in config_fields(method.config):
        return True
    if method.sampled:
        s = SAMPLINGS.find(sampling) if sampling else None
        return s is not None and key in config_fields(s.config)
    return False


#: the grid note of a sampled method searching every interaction: its own questions, not the sampling's
SEARCH_NOTE = "per-frame state search"


def make_variants(methods: Sequence[str], grids: Sequence[int] = (2,), params: dict | None = None, *,
                  discriminator_table: bool = False, interactions: str = "one") -> list[Variant]:
    """The table's rows: each method at each N_adj (a method without N_adj, or whose sampling has
    its own grid, has one row, labelled with what that grid shows), with
    `params` (LocateConfig options by name) given to every method they are an option of: shared
    fields to all, EgoLoc's feedback switches to EgoLoc's variants only, and so on. Each option
    that differs from the defaults is named in the row's label.

    `discriminator_table` gives every method with a VLM discriminator the four rows of the
    paper's Table III: both discriminators, speed only, VLM only, and no feedback.

    `interactions="all"`: a sampled method with an every-interaction search (EgoLoc) asks that
    search's questions, not its sampling's grids, and is labelled so (SEARCH_NOTE)."""
    from ..localize.methods import METHODS, SAMPLINGS
    from ..localize.types import LocateConfig
    from ..registry import config_fields

    if not methods:
        raise InputError("--methods is empty")
    for m in methods:
        if m not in METHODS:
            raise InputError(f"unknown method '{m}' (choose from {', '.join(METHODS.names())})")
    if len(set(methods)) != len(methods):
        raise InputError(f"--methods lists a method twice ({','.join(methods)})")
    grids = list(grids) or [2]
    for g in grids:
        if not 2 <= int(g) <= 4:
            raise InputError(f"--grid (N_adj) must be 2, 3 or 4 (got {g})")
    if len(set(grids)) != len(grids):
        raise InputError(f"--grid lists a value twice ({grids})")
    params = dict(params or {})
    shared = set(config_fields(LocateConfig)) - {"method", "method_config", "sampling_config"}
    sampling = params.get("sampling")
    unused = [k for k in params if k not in shared and
              not any(_applies(k, METHODS.get(m), sampling or LocateConfig.sampling) for m in methods)]
    if unused:
        raise InputError(f"{', '.join(unused)}: not an option of any of the methods {', '.join(methods)}")
    if discriminator_table and any(params.get(k) is False for k in ("feedback", "vlm_discriminator",
                                                                       "speed_discriminator")):
        raise InputError("--discriminator-table makes its own feedback rows; drop --no-feedback and "
                         "--no-*-discriminator")
    out: list[Variant] = []
    for m in methods:
        entry = METHODS.get(m)
        s_name = sampling or LocateConfig.sampling
        has_grid = "n_adj" in config_fields(entry.config)
        table = discriminator_table and "vlm_discriminator" in config_fields(entry.config)
        samp = SAMPLINGS.get(s_name) if entry.sampled else None
        search = interactions == "all" and entry.sampled and entry.run_all is not None
        own_grid = bool(samp and samp.own_grid) or search   # N_adj does not apply: one row, its own grid named
        for g in (grids if has_grid and not own_grid else grids[:1]):
            for sw_notes, sw in (_TABLE_III if table else [([], {})]):
                p: dict[str, Any] = {k: v for k, v in params.items()
                                     if k in shared and k != "sampling" and k not in sw}
                if has_grid:
                    p["n_adj"] = int(g)
                given = {k: v for k, v in params.items()
                         if (k not in shared or k == "sampling") and _applies(k, entry, s_name)}
                p.update(given)
                p.update(sw)
                notes = [n for k, v in given.items() if (n := _note(k, v))] + sw_notes
                if search:
                    grid_notes = [SEARCH_NOTE]
                elif own_grid:
                    grid_notes = [samp.grid_note] if samp.grid_note else []
                else:
                    grid_notes = [f"N_adj={g}"] if has_grid else []
                row_notes = grid_notes + notes
                key = m if len(grids) == 1 or not has_grid or own_grid else f"{m} (N_adj={g})"
                if notes:
                    key = f"{key} ({', '.join(notes)})"
                label = entry.label + (f" ({', '.join(row_notes)})" if row_notes else "")
                out.append(Variant(key, label, m, p))
    return out


def _locate_config(cfg: dict):
    from ..localize import LocateConfig

    return LocateConfig(**cfg)


def run_job(job: EvalJob) -> dict:
    """Localize one clip with one variant (all trials). Returns estimates, grids and costs only,
    never scores: the truth is not read here. Errors are returned, not raised."""
    if job.cache_dir:
        os.environ["EGOLOC_CACHE"] = job.cache_dir
    t0 = time.perf_counter()
    out: dict[str, Any] = {"clip_path": job.clip_path, "variant": job.variant, "cfg": job.cfg,
                           "config_hash": job_hash(job.cfg, job.base_url), "egoloc_version": __version__}
    try:
        from ..pipeline import run_clip
        from ..stages import client_for
        from ..vlm.human import IMAGE_FOLDER

        cfg = _locate_config(job.cfg)
        client = client_for(cfg.vlm, base_url=job.base_url, timeout=job.vlm_timeout)
        if job.run_file and client.backend.person:   # a person: the images beside the job's record
            client.backend.use_folder(Path(job.run_file).parent / IMAGE_FOLDER / Path(job.run_file).stem)
        res = run_clip(job.clip_path, cfg, client=client)
        out.update(job_record(res, client))
    except InputError as e:
        out.update(status="error", error=f"InputError: {e}", trials=[], vlm_calls=0)
    except Exception as e:  # a bug upstream: recorded as a failure of this job
        out.update(status="error", error=f"{type(e).__name__}: {e}", trials=[], vlm_calls=0,
                   traceback=traceback.format_exc(limit=8))
    out["seconds"] = time.perf_counter() - t0
    if job.run_file and out["status"] != "error":
        atomic_write_json(job.run_file, out)
    return out


def job_hash(cfg: dict, base_url: str | None = None) -> str:
    """What a job's outcome depends on: its config, and the server when one is named (a hash
    without it stays valid)."""
    return key_hash(cfg if base_url is None else {"cfg": cfg, "base_url": base_url})


def job_record(res: LocateResult, client) -> dict:
    """What scoring needs of one result (a job's outcome, saved for resumption): status, costs,
    and per trial the estimates, grids and questions."""
    out: dict[str, Any] = dict(
        status=res.status, error=None, simulated=bool(res.simulated), hand=res.hand,
        vlm=client.describe(), vlm_calls=int(res.vlm_calls or client.stats.questions),
        stats=client.stats.to_dict(), num_frames=res.num_frames, fps=res.fps,
        timings=res.timings.to_dict() if res.timings is not None else {},
        trials=[trial_record(t) for t in res.trials])
    if not out["trials"] or (res.interactions is not None and not any(t.interactions is not None for t in res.trials)):
        # a result without per-trial records (or with interactions only at the top): its final
        # estimate is trial 0
        out["trials"] = [{"contact_frame": res.contact_frame, "separation_frame": res.separation_frame,
                          "calls": None, "grids": [],
                          **({"interactions": [i.to_dict() for i in res.interactions]}
                             if res.interactions is not None else {})}]
    return out


@dataclass
class JobTrial:
    """One trial of a job's outcome as scoring reads it (`trial_record` writes it)."""

    contact_frame: int | None = None
    separation_frame: int | None = None
    calls: float | None = None                 # None: not recorded (a result without per-trial records)
    grids: list[tuple[str | None, list[int]]] = field(default_factory=list)   # (event, frames) per grid shown
    cost: dict[str, float] = field(default_factory=dict)          # USD per priced model
    image_tokens: dict[str, int] = field(default_factory=dict)
    interactions: list[E.Segment] | None = None                  # every interaction (a search of them all)

    @classmethod
    def from_dict(cls, d: dict) -> "JobTrial":
        v = {f.name: d.get(f.name) for f in fields(cls)}
        inters = v["interactions"]
        return cls(v["contact_frame"], v["separation_frame"], v["calls"],
                   [(g.get("event"), g["frames"]) for g in v["grids"] or []], v["cost"] or {}, v["image_tokens"] or {},
                   [E.Segment.of(it) for it in inters if isinstance(it, dict)] if isinstance(inters, list) else None)

    def segments(self, hand: str | None = None) -> list[E.Segment]:
        """The predicted interactions: its `interactions` when it has them, else its one
        contact/separation pair as one interaction of `hand` (None: hand-less) -- none when both
        frames are missing."""
        if self.interactions is not None:
            return [s for s in self.interactions if s.contact_frame is not None or s.separation_frame is not None]
        c, s = E.int_or_none(self.contact_frame), E.int_or_none(self.separation_frame)
        return [] if c is None and s is None else [E.Segment(hand if hand in ("right", "left") else None, c, s)]


@dataclass
class JobOutcome:
    """A job's outcome as scoring reads it: `run_job`'s dict (and its run file), typed once."""

    status: str = "ok"
    error: str | None = None
    traceback: str | None = None
    simulated: bool = False
    hand: str | None = None
    vlm_calls: float = 0
    seconds: float = 0.0
    timings: dict[str, float] = field(default_factory=dict)
    trials: list[JobTrial] = field(default_factory=list)

    @classmethod
    def from_dict(cls, d: dict) -> "JobOutcome":
        v = {f.name: d.get(f.name) for f in fields(cls)}
        return cls(v["status"] or "ok", v["error"], v["traceback"], bool(v["simulated"]), v["hand"],
                   v["vlm_calls"] or 0, float(v["seconds"] or 0.0), v["timings"] or {},
                   [JobTrial.from_dict(t) for t in v["trials"] or []])

    def trial(self, k: int) -> JobTrial | None:
        return self.trials[k] if k < len(self.trials) else None

    def trial_calls(self, tr: JobTrial | None) -> float | int | None:
        """The questions of one of its trials: recorded, else the job's spread over its trials."""
        if tr is None:
            return 0
        return tr.calls if tr.calls is not None else self.vlm_calls / max(1, len(self.trials))

    def trial_status(self, tr: JobTrial | None) -> str:
        return self.status if tr is not None else ("error" if self.error else "missing")


def trial_record(t: Trial) -> dict:
    """What scoring needs of one trial: the estimates, each grid shown (event + frames) and the
    questions asked (a localizer question per round, a discriminator question where asked; with
    every interaction none: the job's recorded VLM calls count)."""
    from ..vlm.accounting import images_cost

    sizes = [sz for r in t.rounds for sz in (r.image_size, r.state_image_size) if sz]
    cost = images_cost(sizes)["models"]
    # every interaction: the rounds do not hold the state questions (and a grid's verdict there is
    # the states' agreement, not a question), so the client's count of the job stands for it
    calls = t.questions if t.interactions is None else None
    rec = {"contact_frame": t.contact_frame, "separation_frame": t.separation_frame, "calls": calls,
           "grids": [{"event": r.event, "frames": [int(f) for f in r.grid_frames]} for r in t.rounds if r.grid_frames],
           "cost": {m: v["usd"] for m, v in cost.items()},
           "image_tokens": {m: v["image_tokens"] for m, v in cost.items()}}
    if t.interactions is not None:
        rec["interactions"] = [{"hand": it.hand, "contact_frame": it.contact_frame,
                                "separation_frame": it.separation_frame} for it in t.interactions]
    return rec


# ---- scoring ---------------------------------------------------------------------------------

@dataclass
class ClipTruth:
    path: str
    name: str
    num_frames: int
    fps: float
    contact: int | None              # the first interaction's (None: the clip holds none)
    separation: int | None
    interactions: tuple = ()         # every true interaction (egoloc.clip.Interaction)


def load_truths(data: str | Path | Sequence[str | Path], interactions: str = "one") -> list[ClipTruth]:
    """DATA = a folder of clips, a clip, a list file (one path per line, '#' comments, relative to
    the list file), or several of them. Every clip needs annotation.json: evaluation needs truth.
    `interactions="one"` scores the first interaction only, so it needs clips that hold one."""
    if interactions not in INTERACTION_MODES:
        raise InputError(f"--interactions must be one of {', '.join(INTERACTION_MODES)} (got {interactions!r})")
    items = [data] if isinstance(data, (str, Path)) else list(data)
    if not items:
        raise InputError("no DATA given")
    paths: list[Path] = []
    for it in items:
        p = Path(it)
        if not p.exists():
            raise InputError(f"{p}: no such file or directory")
        if p.is_file() and p.suffix.lower() in (".txt", ".lst", ".list"):
            for i, line in enumerate(read_text_input(p).splitlines(), start=1):
                line = line.split("#")[0].strip()
                if not line:
                    continue
                q = Path(line) if Path(line).is_absolute() else p.parent / line
                if not q.exists():
                    raise InputError(f"{p}:{i}: {q}: no such clip")
                paths.append(q)
        else:
            paths.extend(find_clips([p]))
    if not paths:
        raise InputError(f"{items[0]}: no clips")
    out, seen = [], set()
    for p in paths:
        if p.resolve() in seen:
            continue
        seen.add(p.resolve())
        clip = load_clip(p)
        ann = load_annotation(clip)
        if ann is None:
            where = p / "annotation.json" if p.is_dir() else p.with_name(p.stem + ".annotation.json")
            raise InputError(f"{p}: no ground truth ({where} is missing); evaluation needs annotated clips")
        if interactions == "one" and ann.contact_frame is None:
            raise InputError(f"{p}: the annotation holds no interaction; score such clips with --interactions all")
        out.append(ClipTruth(str(p), clip.name, clip.num_frames, float(clip.fps),
                             ann.contact_frame, ann.separation_frame, ann.all_interactions()))
    names = [t.name for t in out]
    dup = next((n for n in names if names.count(n) > 1), None)
    if dup:
        raise InputError(f"two clips are both named '{dup}' (clip names must be unique within DATA)")
    return out


def score_trial(truth: ClipTruth, trial: JobTrial | None, gammas: Sequence[int] = M.GAMMAS,
                recall_gamma: int = 3) -> dict:
    """One CSV row's numbers: the paper's metrics plus grid recall for one (clip, trial)."""
    c = trial.contact_frame if trial else None
    s = trial.separation_frame if trial else None
    sc = M.score_video(c, s, truth.contact, truth.separation, truth.num_frames, truth.fps, gammas)
    grids = trial.grids if trial else []
    n, hits = grid_hits(grids, {"contact": truth.contact, "separation": truth.separation}, gammas)
    row = sc.flat()
    row.update(contact_est=c, separation_est=s, contact_err=sc.err_contact, separation_err=sc.err_separation,
               grids=n, grid_hits={g: hits[g] for g in gammas}, recall_gamma=recall_gamma)
    return row


def _pooled_recall(rows: list[dict], gamma: int) -> float:
    """Grid recall of a trial: the fraction of all grids shown (over all videos and both events)
    that contained a frame within gamma of the truth; NaN when no grid was shown."""
    n = sum(r["grids"] for r in rows)
    return sum(r["grid_hits"].get(gamma, 0) for r in rows) / n if n else float("nan")


# ---- the evaluation --------------------------------------------------------------------------

def _compared_methods() -> tuple[str, ...]:
    from ..localize.methods import compared_methods

    return tuple(compared_methods())


@dataclass
class EvalOptions:
    """How to evaluate; the methods' own options are LocateConfig fields in `params` (given to
    each method they are an option of, make_variants)."""

    methods: Sequence[str] = field(default_factory=_compared_methods)
    vlm: str | None = None
    trials: int = 5
    seed: int = 0
    grids: Sequence[int] = (2,)
    params: dict = field(default_factory=dict)   # LocateConfig options by name (--set, --n-key, --no-feedback ...)
    discriminator_table: bool = False
    recall_gamma: int = 3
    resume: bool = True
    jobs: int = 1
    base_url: str | None = None                  # an OpenAI-compatible server for every job
    executor: str = "local"                      # where the jobs run: "local" (jobs > 1: worker processes) or "ray"
    ray_address: str | None = None
    quiet: bool = False                          # Ray's workers' logs not forwarded
    vlm_timeout: float | None = None             # HTTP backends' seconds per read (None: their default)
    interactions: str = "one"                    # "one": the paper's task; "all": every interaction (docs/formats.md §8)


def evaluate(data: str | Path | Sequence[str | Path], out: str | Path, methods: Sequence[str] | None = None,
             vlm: str | None = None, trials: int | None = None, *, options: EvalOptions | None = None,
             progress: Callable[[str], None] | None = None,
             mapper: Callable[[Callable[[EvalJob], dict], list[EvalJob]], Iterable[dict]] | None = None) -> dict:
    """Evaluate methods on annotated clips; writes OUT/per_video.csv, OUT/metrics.json, OUT/metrics.md
    and returns the metrics.json dict. `mapper(fn, jobs)` may run the jobs elsewhere (default: egoloc.runner.executor's, as
    `options` say)."""
    opt = replace(options or EvalOptions(), **{k: v for k, v in
                                               (("methods", methods), ("vlm", vlm), ("trials", trials)) if v is not None})
    if int(opt.trials) < 1:
        raise InputError(f"--trials must be at least 1 (got {opt.trials})")
    if opt.recall_gamma < 0:
        raise InputError(f"--recall-gamma must be >= 0 (got {opt.recall_gamma})")
    say = progress or (lambda msg: print(msg, file=sys.stderr, flush=True))
    spec = opt.vlm
    if spec is None:
        from ..vlm import default_vlm_spec
        spec = default_vlm_spec(base_url=opt.base_url)
    variants = make_variants(opt.methods, opt.grids, opt.params, discriminator_table=opt.discriminator_table,
                             interactions=opt.interactions)
    # Fail on a bad spec or config before any work: the backend and every LocateConfig are built once here.
    from ..vlm import preflight
    backend = preflight(spec, base_url=opt.base_url, timeout=opt.vlm_timeout)   # a bad --timeout fails here, not in every job
    for v in variants:
        cfg = _locate_config(_cfg_dict(v, spec, opt))
        if hasattr(cfg, "validate"):
            cfg.validate()
    truths = load_truths(data, opt.interactions)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    jobs, cached = [], {}
    # variant-major: concurrent workers then hold different clips, and a clip's cached track is
    # already there when its next variant runs
    for v in variants:
        for t in truths:
            cfg = _cfg_dict(v, spec, opt)
            run_file = out / "runs" / _slug(v.key) / f"{t.name}.json"
            if opt.resume and run_file.exists():
                try:
                    prev = read_json(run_file)
                    if prev.get("config_hash") == job_hash(cfg, opt.base_url) and prev.get("clip_path") == t.path:
                        cached[(t.name, v.key)] = JobOutcome.from_dict(prev)
                        continue
                except (OSError, ValueError):
                    pass
            jobs.append(EvalJob(t.path, v.key, cfg, str(run_file), os.environ.get("EGOLOC_CACHE"), opt.base_url,
                                opt.vlm_timeout))
    say(f"evaluate: {len(truths)} clips x {len(variants)} methods x {opt.trials} trials, vlm {spec}"
        f"{' (SIMULATED observer)' if backend.simulated else ''}; {len(jobs)} jobs to run, {len(cached)} resumed")
    by_path = {t.path: t for t in truths}
    outcomes: dict[tuple[str, str], JobOutcome] = dict(cached)
    if mapper is None:   # the batch's executor: in order, worker processes or Ray tasks
        from ..runner.executor import job_mapper

        mapper = job_mapper(opt.executor, int(opt.jobs), opt.ray_address, opt.quiet)
    for i, raw in enumerate(mapper(run_job, jobs), start=1):
        t = by_path[raw["clip_path"]]
        res = outcomes[(t.name, raw["variant"])] = JobOutcome.from_dict(raw)
        tr0 = res.trial(0) or JobTrial()
        truth = (lambda words: "") if backend.person else (lambda words: f" ({words})")   # a person: none shown
        msg = res.error or (
            f"c={tr0.contact_frame}{truth(f'gt {t.contact}')} s={tr0.separation_frame}{truth(f'gt {t.separation}')}"
            if opt.interactions == "one" else
            f"{len(tr0.segments())} interactions found{truth(f'{len(t.interactions)} true')}") + f", {res.vlm_calls} calls"
        say(f"[{i}/{len(jobs)}] {t.name} {raw['variant']}: {msg} ({res.seconds:.1f}s)")
    report = _aggregate(truths, variants, outcomes, opt, spec, backend)
    _write(out, report, truths, variants, outcomes, opt)
    return report["metrics"]


def _cfg_dict(v: Variant, spec: str, opt: EvalOptions) -> dict:
    cfg = {"method": v.method, "vlm": spec, "trials": int(opt.trials), "seed": int(opt.seed),
           "save_artifacts": False, **v.params}
    if opt.interactions != "one":   # a localizer that finds every interaction
        cfg["interactions"] = opt.interactions
    return cfg


def _slug(s: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in s).strip("_")



def _job_result(outcomes: dict, clip: str, key: str, failures: list[dict]) -> JobOutcome:
    """One (clip, method) job's result for scoring; a failed or missing job is recorded in
    `failures` and scores as an error result with no trials."""
    res = outcomes.get((clip, key)) or JobOutcome(status="error", error="not run")
    if res.error:
        failures.append({"clip": clip, "method": key, "error": res.error,
                         **({"traceback": res.traceback} if res.traceback else {})})
    return res

def _aggregate(truths, variants, outcomes, opt: EvalOptions, spec: str, backend) -> dict:
    """Score every (variant, clip, trial) and summarize each variant: one loop for both tasks,
    the scoring of one trial and the summary of a variant being the task's (`_OneScores`: the
    paper's metrics; `_AllScores`: every interaction's, docs/formats.md §8)."""
    K = int(opt.trials)
    rows: list[dict] = []
    methods: dict[str, dict] = {}
    failures: list[dict] = []
    simulated = bool(backend.simulated)
    scores = _OneScores if opt.interactions == "one" else _AllScores
    for v in variants:
        acc = scores(opt, truths, v)
        secs = []
        for t in truths:
            res = _job_result(outcomes, t.name, v.key, failures)
            simulated = simulated or res.simulated
            secs.append(res.seconds / K)
            for k in range(K):
                tr = res.trial(k)
                rows.extend(acc.add(t, k, res, tr, res.trial_calls(tr)))
        agg = acc.summary(sum(secs) / len(secs), outcomes)
        agg.update(label=v.label, method=v.method, params=v.params,
                   failures=sum(1 for f in failures if f["method"] == v.key),
                   per_trial=[{k: acc.trial_means[i][k] for k in acc.PER_TRIAL} for i in range(K)])
        methods[v.key] = agg
    metrics = {"videos": len(truths), "trials": K, "vlm": spec, "simulated": simulated, **scores.header(opt, truths),
               "methods": methods, "failures": failures, "definitions": scores.DEFINITIONS,
               "provenance": {"egoloc_version": __version__, "backend": getattr(backend, "name", spec),
                              "model": getattr(backend, "model", "")}}
    return {"metrics": metrics, "rows": rows}


class _OneScores:
    """One variant's scores on the paper's task: per trial, a row per clip and the mean over clips."""

    PER_TRIAL = ("SR@1", "SR@2", "SR@3", "MAE", "MoF", "IoU")
    DEFINITIONS = {
        "SR@g": "both contact and separation estimates per video; success if |est-gt| <= g frames; "
                "missing = failure",
        "MAE": "frames, mean of |est-gt| over both estimates; a missing estimate counts num_frames",
        "MoF": "fraction of frames with the right stage: pre f<Tc, in Tc<=f<Ts, post f>=Ts",
        "IoU": "IoU of the in-contact frame sets [Tc, Ts)",
        "grid_recall": "fraction of grids shown (all videos, both events) containing a frame within "
                       "recall_gamma of the event's truth",
        "aggregation": "per video -> mean over videos per trial -> mean and population std over trials"}

    def __init__(self, opt: EvalOptions, truths, v: Variant):
        self.opt, self.truths, self.v, self.K = opt, truths, v, int(opt.trials)
        self.per_trial_rows: list[list[dict]] = [[] for _ in range(self.K)]
        self.calls: list[list[float]] = [[] for _ in range(self.K)]
        self.costs: list[dict] = []           # per (video, trial): questions, image tokens, USD per model
        self.trial_means: list[dict] = []

    @staticmethod
    def header(opt: EvalOptions, truths) -> dict:
        return {"gammas": list(M.GAMMAS), "recall_gamma": opt.recall_gamma, "seed": opt.seed}

    def add(self, t, k: int, res: JobOutcome, tr: JobTrial | None, c) -> list[dict]:
        row = score_trial(t, tr, recall_gamma=self.opt.recall_gamma)
        row.update(clip=t.name, method=self.v.key, trial=k, num_frames=t.num_frames, fps=t.fps,
                   contact_gt=t.contact, separation_gt=t.separation, vlm_calls=c,
                   seconds=res.seconds / self.K, status=res.trial_status(tr), error=res.error)
        self.per_trial_rows[k].append(row)
        self.calls[k].append(float(c or 0))
        if tr is not None:
            self.costs.append({"questions": float(c or 0), "usd": tr.cost, "image_tokens": tr.image_tokens})
        return [row]

    def summary(self, spv: float, outcomes: dict) -> dict:
        K, v = self.K, self.v
        for k in range(K):
            rows = self.per_trial_rows[k]
            keys = [key for key in rows[0] if key.startswith(("SR", "MAE", "MoF", "IoU", "missing"))]
            m = M.mean_over_videos([{key: r[key] for key in keys} for r in rows])
            m["vlm_calls_per_video"] = float(sum(self.calls[k]) / len(self.calls[k]))
            for g in M.GAMMAS:
                m[f"grid_recall@{g}"] = _pooled_recall(rows, g)
            m["grid_recall"] = _pooled_recall(rows, self.opt.recall_gamma)
            m["grids_per_video"] = sum(r["grids"] for r in rows) / len(rows)
            self.trial_means.append(m)
        agg = {k: ms.to_dict() for k, ms in M.mean_std_over_trials(self.trial_means).items()}
        agg["seconds_per_video"] = {"mean": spv, "std": None}   # one timing per job (all K trials)
        for key, tkey in (("localize_seconds_per_video", "localize_s"), ("track_seconds_per_video", "track_s")):
            vals = [float((outcomes[(t.name, v.key)].timings if (t.name, v.key) in outcomes else {}).get(tkey)
                          or 0.0) for t in self.truths]
            agg[key] = {"mean": sum(vals) / len(vals) / (K if tkey == "localize_s" else 1), "std": None}
        agg["cost_per_video"] = _cost_summary(self.costs)
        return agg


class _AllScores:
    """One variant's scores on every interaction: counts pooled over the clips of a trial, then
    mean and std over trials."""

    PER_TRIAL = ("event_F1@1", "event_F1@2", "event_F1@3", "MAE", "F1@tIoU0.5")
    DEFINITIONS = {
        "event_P/R/F1@g": "per event type, predicted events matched one-to-one to true events of a "
                          "compatible hand by optimal assignment on |frame difference|, pairs within g "
                          "frames only; contacts and separations pooled over the clips of a trial",
        "MAE": "frames, mean |difference| of the events paired by the assignment with no tolerance",
        "F1@tIoUx": "predicted [contact, separation) segments matched one-to-one to true ones of a "
                    "compatible hand with temporal IoU >= x",
        "hands": "a prediction without a hand may match either hand; per-hand figures count a true "
                 "event for its hand, an unmatched hand-less prediction for the nearest true event's",
        "empty": "P = R = F1 = 1 with no true and no predicted events; else a zero denominator gives 0",
        "vlm_calls_per_interaction": "VLM calls of a trial / true interactions",
        "vlm_calls_per_interaction_median": "the median over recordings (with a true interaction) "
                                            "of a recording's VLM calls / its true interactions",
        "vlm_calls_per_minute": "VLM calls of a trial / minutes of video",
        "aggregation": "counts pooled over clips per trial -> mean and population std over trials"}

    def __init__(self, opt: EvalOptions, truths, v: Variant):
        self.truths, self.v, self.K = truths, v, int(opt.trials)
        self.scores: list[list[E.ClipInteractionScore]] = [[] for _ in range(self.K)]
        self.calls = [0.0] * self.K
        self.per_rec: list[list[float]] = [[] for _ in range(self.K)]   # calls / true interactions, per recording
        self.trial_means: list[dict] = []

    @staticmethod
    def minutes(truths) -> float:
        return sum(t.num_frames / t.fps for t in truths) / 60.0

    @classmethod
    def header(cls, opt: EvalOptions, truths) -> dict:
        return {"interactions": "all", "true_interactions": sum(len(t.interactions) for t in truths),
                "minutes": cls.minutes(truths), "gammas": list(E.GAMMAS), "tious": list(E.TIOUS), "seed": opt.seed}

    def add(self, t, k: int, res: JobOutcome, tr: JobTrial | None, c) -> list[dict]:
        true = [E.Segment(i.hand, i.contact_frame, i.separation_frame) for i in t.interactions]
        sc = E.score_clip(tr.segments(res.hand) if tr is not None else [], true, t.num_frames)
        self.scores[k].append(sc)
        self.calls[k] += float(c or 0)
        if sc.n_true:
            self.per_rec[k].append(float(c or 0) / sc.n_true)
        base = {"clip": t.name, "method": self.v.key, "trial": k, "num_frames": t.num_frames, "fps": t.fps}
        clip_m = E.summarize([sc], calls=float(c or 0), minutes=t.num_frames / t.fps / 60.0, buckets=())
        row = {**base, "kind": "clip", "true_interactions": sc.n_true, "predicted_interactions": sc.n_pred,
               **{f"event_F1@{g}": clip_m[f"event_F1@{g}"] for g in E.GAMMAS},
               "vlm_calls": c, "seconds": res.seconds / self.K, "status": res.trial_status(tr), "error": res.error}
        return [row, *({**base, **r} for r in sc.rows)]

    def summary(self, spv: float, outcomes: dict) -> dict:
        K, minutes = self.K, self.minutes(self.truths)
        buckets = set().union(*(s.buckets() for sk in self.scores for s in sk))
        self.trial_means = [E.summarize(self.scores[k], calls=self.calls[k], minutes=minutes, buckets=buckets)
                            for k in range(K)]
        for k in range(K):
            self.trial_means[k]["vlm_calls_per_video"] = self.calls[k] / len(self.truths)
            self.trial_means[k]["vlm_calls_per_interaction_median"] = (
                float(statistics.median(self.per_rec[k])) if self.per_rec[k] else math.nan)
        flat = {k: ms.to_dict() for k, ms in M.mean_std_over_trials(self.trial_means).items()}
        agg: dict[str, Any] = {k: val for k, val in flat.items() if "/" not in k}
        agg["per_hand"] = {h: {k.split("/", 1)[1]: val for k, val in flat.items() if k.startswith(h + "/")}
                           for h in E.HAND_BUCKETS if h in buckets}
        agg["seconds_per_video"] = {"mean": spv, "std": None}
        return agg


def metrics_markdown_all(metrics: dict, title: str | None = None) -> str:
    """The several-interaction table: one row per method and hand (overall first)."""
    sim = metrics.get("simulated")
    head = title or "EgoLoc evaluation, every interaction"
    lines = [f"## {head}" + (" — SIMULATED observer" if sim else ""), ""]
    lines.append(f"{metrics['videos']} videos ({metrics['true_interactions']} interactions, "
                 f"{metrics['minutes']:.2f} min), {metrics['trials']} trials, VLM `{metrics['vlm']}`"
                 + (" (**SIMULATED observer**: answers come from the annotation, not a model)" if sim else "")
                 + ". Event P/R/F1 at γ frames, interaction F1 at temporal IoU; mean±std over trials.")
    lines.append("")
    cols = ["event_P@1", "event_R@1", "event_F1@1", "event_F1@2", "event_F1@3", "MAE",
            "F1@tIoU0.3", "F1@tIoU0.5", "F1@tIoU0.7"]
    lines.append("| Approach | Hand | P@1 ↑ | R@1 ↑ | F1@1 ↑ | F1@2 ↑ | F1@3 ↑ | MAE ↓ | F1@tIoU.3 ↑ | F1@tIoU.5 ↑ | "
                 "F1@tIoU.7 ↑ | calls/interaction | median per recording | calls/min |")
    lines.append("|---|---|" + "---|" * (len(cols) + 3))
    for key, m in metrics["methods"].items():
        blocks = [("all", m)] + list((m.get("per_hand") or {}).items())
        for hand, b in blocks:
            cells = [_fmt(b.get(c), 2 if c == "MAE" else 3) for c in cols]
            extra = ([_fmt(m.get("vlm_calls_per_interaction"), 1), _fmt(m.get("vlm_calls_per_interaction_median"), 1),
                      _fmt(m.get("vlm_calls_per_minute"), 1)] if hand == "all" else ["", "", ""])
            lines.append("| " + " | ".join([m.get("label", key) if hand == "all" else "", hand, *cells, *extra]) + " |")
    if metrics.get("failures"):
        lines += ["", f"{len(metrics['failures'])} failed job(s): "
                  + "; ".join(f"{f['clip']} {f['method']}: {f['error']}" for f in metrics["failures"][:5])]
    return "\n".join(lines) + "\n"


def _cost_summary(costs: list[dict]) -> dict:
    """Questions (median and mean over every video and trial), image tokens and estimated USD per
    video for each priced model (egoloc.vlm.accounting: the provider's counting rule for the
    image sizes sent)."""
    from ..vlm.accounting import COST_MODELS, PRICES_AS_OF

    q = [c["questions"] for c in costs]
    out: dict[str, Any] = {"videos_x_trials": len(costs),
                           "questions_median": float(statistics.median(q)) if q else None,
                           "questions_mean": float(statistics.fmean(q)) if q else None, "prices_as_of": PRICES_AS_OF}
    for m in COST_MODELS:
        tok = [float(c["image_tokens"].get(m, 0)) for c in costs]
        usd = [float(c["usd"].get(m, 0.0)) for c in costs]
        out[m] = {"image_tokens_mean": float(statistics.fmean(tok)) if tok else None,
                  "usd_mean": float(statistics.fmean(usd)) if usd else None}
    return out


def cost_markdown(metrics: dict) -> str:
    """The cost table: questions per video (median, mean), image tokens and USD per video."""
    lines = ["| Approach | questions/video (median) | mean | gpt-4o image tokens | gpt-4o USD | "
             "gpt-4o-mini image tokens | gpt-4o-mini USD |", "|---|---|---|---|---|---|---|"]
    for key, m in metrics["methods"].items():
        c = m.get("cost_per_video") or {}
        if c.get("questions_median") is None:
            continue
        a, b = c.get("gpt-4o") or {}, c.get("gpt-4o-mini") or {}
        lines.append(f"| {m.get('label', key)} | {c['questions_median']:.1f} | {c['questions_mean']:.2f} | "
                     f"{a.get('image_tokens_mean') or 0:.0f} | {a.get('usd_mean') or 0:.4f} | "
                     f"{b.get('image_tokens_mean') or 0:.0f} | {b.get('usd_mean') or 0:.4f} |")
    if len(lines) == 2:
        return ""
    from ..vlm.accounting import PRICES_AS_OF

    return ("\n### Cost per video (estimated for the image sizes sent; prices: " + PRICES_AS_OF + ")\n\n"
            + "\n".join(lines) + "\n")


def _fmt(ms: dict | None, digits: int = 3) -> str:
    if not ms or ms.get("mean") is None or (isinstance(ms["mean"], float) and math.isnan(ms["mean"])):
        return "n/a"
    return f"{ms['mean']:.{digits}f}±{ms['std']:.{digits}f}"


def metrics_markdown(metrics: dict, title: str | None = None) -> str:
    """A table shaped like the paper's Table I, plus calls, grid recall and seconds per video."""
    sim = metrics.get("simulated")
    head = title or "EgoLoc evaluation"
    lines = [f"## {head}" + (" — SIMULATED observer" if sim else ""), ""]
    lines.append(f"{metrics['videos']} videos, {metrics['trials']} trials, VLM `{metrics['vlm']}`"
                 + (" (**SIMULATED observer**: answers come from the annotation, not a model)" if sim else "")
                 + f". Mean±std over trials; grid recall at γ={metrics['recall_gamma']}.")
    lines.append("")
    g = metrics["recall_gamma"]
    lines.append(f"| Approach | SR(γ=1) ↑ | SR(γ=2) ↑ | SR(γ=3) ↑ | MAE ↓ | MoF ↑ | IoU ↑ | VLM calls/video | "
                 f"Grid recall (γ={g}) | localize s/video |")
    lines.append("|---|---|---|---|---|---|---|---|---|---|")
    for key, m in metrics["methods"].items():
        lines.append("| " + " | ".join([
            m.get("label", key), _fmt(m.get("SR@1")), _fmt(m.get("SR@2")), _fmt(m.get("SR@3")),
            _fmt(m.get("MAE"), 2), _fmt(m.get("MoF")), _fmt(m.get("IoU")), _fmt(m.get("vlm_calls_per_video"), 1),
            _fmt(m.get("grid_recall")), f"{(m.get('localize_seconds_per_video') or m['seconds_per_video'])['mean']:.2f}"])
            + " |")
    cost = cost_markdown(metrics)
    if cost:
        lines.append(cost)
    if metrics.get("failures"):
        lines += ["", f"{len(metrics['failures'])} failed job(s): "
                  + "; ".join(f"{f['clip']} {f['method']}: {f['error']}" for f in metrics["failures"][:5])]
    return "\n".join(lines) + "\n"


def _write(out: Path, report: dict, truths, variants, outcomes, opt) -> None:
    every = opt.interactions == "all"
    fields = CSV_FIELDS_ALL if every else CSV_FIELDS
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(fields), extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in report["rows"]:
        row = dict(r)
        if not every:
            row["grid_recall"] = (r["grid_hits"].get(opt.recall_gamma, 0) / r["grids"]) if r["grids"] else ""
        for k in ("MAE", "MoF", "IoU", "seconds", "grid_recall", "tIoU", "event_F1@1", "event_F1@2", "event_F1@3"):
            if isinstance(row.get(k), float):
                row[k] = f"{row[k]:.4f}"
        w.writerow({k: ("" if row.get(k) is None else row.get(k)) for k in fields})
    atomic_write_text(out / "per_video.csv", buf.getvalue())
    atomic_write_json(out / "metrics.json", report["metrics"])
    atomic_write_text(out / "metrics.md", render_markdown(report["metrics"]))


def render_markdown(metrics: dict) -> str:
    """metrics.md of either mode."""
    return (metrics_markdown_all if metrics.get("interactions") == "all" else metrics_markdown)(metrics)
