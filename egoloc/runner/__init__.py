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
- **The same task function everywhere.** `run_job(ClipTask) -> ClipOutcome` is a plain top-level
  function of picklable dataclasses, run in-process, in a process pool (`--jobs N`) or as a Ray
  task (`--executor ray`); the outputs are the same files whichever ran it.
- **An unreachable VLM stops the batch, not each clip slowly.** The endpoint is checked once before
  the first clip; if it goes away mid-batch, after `STOP_AFTER_UNREACHABLE` clips in a row whose
  every VLM call failed to connect, no further clip starts: the rest are listed as "not_run" in
  summary.csv (no result.json), so `--skip-existing` resumes exactly them.
- **A VLM rate limit shared by the workers.** A token bucket (`RateLimiter`) per process; with N
  worker processes each gets rate/N, so the batch as a whole never exceeds the configured rate.

The package: `jobs` (one clip as a job, its config hash, `finished`), `executor` (in-process,
worker processes or Ray; the shared rate limit), `progress`, `outputs` (summary.csv, batch.log,
interactions.csv, folder names), `lock` and `batch` (`run_batch`).
"""
from .batch import BatchResult, is_batch, outcome_on_disk, plan, run_batch
from .executor import (RAY_CONNECT_TIMEOUT_S, RateLimiter, check_ray_address, execute, job_mapper, ray_address_of,
                       ray_mapper, ray_results, results)
from .jobs import (NOT_RUN, RESULT, RUN, STOP_AFTER_UNREACHABLE, ClipOutcome, ClipTask, config_hash, finished,
                   run_job, timecode, vlm_spec_of)
from .lock import BatchLock
from .options import BatchOptions, check_executor, check_http, check_ray
from .outputs import (BATCH_FILES, BATCH_SUFFIXES, INTERACTIONS, LOCK, LOG, REPORT, RESERVED_SUFFIX, SUMMARY,
                      SUMMARY_FIELDS, clip_folder_name, clip_names, comparable, read_summary, shown_name,
                      write_summary)
from .progress import ClipStages, Progress, done_line

__all__ = ["BatchOptions", "BatchResult", "is_batch", "outcome_on_disk", "plan", "run_batch", "RAY_CONNECT_TIMEOUT_S",
           "RateLimiter", "check_ray_address", "execute", "job_mapper", "results", "ray_address_of", "ray_mapper", "ray_results", "NOT_RUN",
           "RESULT", "RUN", "STOP_AFTER_UNREACHABLE", "ClipOutcome", "ClipTask", "config_hash", "finished",
           "run_job", "timecode", "vlm_spec_of", "BatchLock", "check_executor", "check_http", "check_ray", "BATCH_FILES", "BATCH_SUFFIXES", "INTERACTIONS", "LOCK",
           "LOG", "REPORT", "RESERVED_SUFFIX", "SUMMARY", "SUMMARY_FIELDS", "clip_folder_name", "clip_names",
           "comparable", "read_summary", "shown_name", "write_summary", "ClipStages", "Progress", "done_line"]
