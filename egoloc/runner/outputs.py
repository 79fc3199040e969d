"""A batch's own files at the top of DIR: summary.csv, batch.log, interactions.csv, and the
clip folder names beside them (docs/formats.md "Batch files")."""
from __future__ import annotations

import csv
import io
import json
import os
import time
import unicodedata
from pathlib import Path
from typing import TYPE_CHECKING, Iterable, Sequence

from ..cache import atomic_write_text
from ..errors import InputError, displayable

if TYPE_CHECKING:
    from .jobs import ClipOutcome

SUMMARY = "summary.csv"
LOG = "batch.log"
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
