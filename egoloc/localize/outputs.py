"""interactions.csv: one row per interaction found (`--interactions all`), frames and times in seconds.

One file per output folder: a single clip's `OUT/interactions.csv`, or a batch's, with every
clip's rows (the `clip` column says whose). Rewritten atomically, so a reader never sees half a file.
"""
from __future__ import annotations

import csv
import io
from pathlib import Path
from typing import Iterable

from ..cache import atomic_write_text
from ..result import LocateResult

FIELDS = ("clip", "interaction", "hand", "status", "contact_frame", "separation_frame", "contact_time_s",
          "separation_time_s", "confidence", "contact_confidence", "separation_confidence")


def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return f"{v:.3f}" if not v.is_integer() or abs(v) < 1e6 else str(int(v))
    return str(v)


def interaction_rows(result: LocateResult) -> list[dict]:
    """The CSV rows of one result (none when it lists no interactions)."""
    rows = []
    for k, it in enumerate(result.interactions or []):
        row = {"clip": str(result.clip if result.clip is not None else ""), "interaction": str(k),
               "hand": it.hand or "", "status": _cell(it.status),
               "contact_frame": _cell(it.contact_frame), "separation_frame": _cell(it.separation_frame)}
        for f in ("contact_time_s", "separation_time_s"):
            row[f] = "" if getattr(it, f) is None else f"{float(getattr(it, f)):.3f}"
        for f in ("confidence", "contact_confidence", "separation_confidence"):
            row[f] = "" if getattr(it, f) is None else f"{float(getattr(it, f)):.4f}"
        rows.append(row)
    return rows


def write_interactions_csv(path: str | Path, results: Iterable[LocateResult]) -> Path:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(FIELDS), lineterminator="\n")
    w.writeheader()
    for r in results:
        for row in interaction_rows(r):
            w.writerow(row)
    atomic_write_text(Path(path), buf.getvalue())
    return Path(path)


def read_interactions_csv(path: str | Path) -> list[dict]:
    with open(path, newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))
