"""Compare two output trees of the same runs (e.g. made by benchmarks/reference_runs.sh with two
versions of the code): every result.json, metrics.json, evaluate job record (runs/**/*.json),
per_video.csv, summary.csv and interactions.csv, value by value and exactly (floats included).

Ignored: wall-clock fields (timings, seconds, latency) and the two trees' own locations (each
tree's root in any string is replaced by "<ROOT>" before comparing, so path fields compare as
paths relative to their tree). Every other difference is listed; exit status 1 when there is any.

    python benchmarks/compare_outputs.py /tmp/before /tmp/after
"""
from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path
from typing import Any

JSON_NAMES = ("result.json", "metrics.json")
CSV_NAMES = ("per_video.csv", "summary.csv", "interactions.csv")
#: keys (JSON) and columns (CSV) that hold wall-clock times
TIMING_KEYS = {"timings", "seconds", "latency_s", "seconds_per_video", "localize_seconds_per_video",
               "track_seconds_per_video", "track_s", "localize_s", "total_s", "wall_s", "elapsed_s",
               "time_s", "run_id", "started", "finished", "created"}


def files_of(root: Path) -> list[Path]:
    out = [p for n in JSON_NAMES + CSV_NAMES for p in root.rglob(n)]
    out += [p for p in root.rglob("*.json") if "runs" in p.relative_to(root).parts]
    return sorted({p.relative_to(root) for p in out if "cache" not in p.relative_to(root).parts[:1]})


def _norm(v: Any, root: str) -> Any:
    if isinstance(v, str):
        return v.replace(root, "<ROOT>")
    if isinstance(v, dict):
        return {k: _norm(x, root) for k, x in v.items() if k not in TIMING_KEYS}
    if isinstance(v, list):
        return [_norm(x, root) for x in v]
    return v


def diff(a: Any, b: Any, where: str, out: list[str]) -> None:
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b), key=str):
            if k not in a or k not in b:
                out.append(f"{where}.{k}: only in {'after' if k in b else 'before'}")
            else:
                diff(a[k], b[k], f"{where}.{k}", out)
    elif isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            out.append(f"{where}: {len(a)} vs {len(b)} items")
        for i, (x, y) in enumerate(zip(a, b)):
            diff(x, y, f"{where}[{i}]", out)
    elif type(a) is not type(b) or a != b:
        if not (isinstance(a, float) and isinstance(b, float) and a != a and b != b):   # NaN == NaN here
            out.append(f"{where}: {a!r} != {b!r}")


def load(path: Path, root: Path) -> Any:
    if path.suffix == ".json":
        return _norm(json.loads(path.read_text(encoding="utf-8")), str(root))
    with path.open(newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    return _norm(rows, str(root))


def compare(before: Path, after: Path, only: str | None = None) -> tuple[int, list[str]]:
    fa, fb = files_of(before), files_of(after)
    if only:
        fa, fb = ([p for p in f if p.as_posix().startswith(only)] for f in (fa, fb))
    out = [f"{p}: only in before" for p in sorted(set(fa) - set(fb))]
    out += [f"{p}: only in after" for p in sorted(set(fb) - set(fa))]
    both = sorted(set(fa) & set(fb))
    for rel in both:
        diff(load(before / rel, before), load(after / rel, after), str(rel), out)
    return len(both), out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("before", type=Path)
    ap.add_argument("after", type=Path)
    ap.add_argument("--only", metavar="SUBDIR", help="compare only the files under this path of both trees")
    a = ap.parse_args(argv)
    n, out = compare(a.before.resolve(), a.after.resolve(), a.only)
    for line in out[:200]:
        print(line)
    if len(out) > 200:
        print(f"... and {len(out) - 200} more")
    print(f"{n} files compared, {len(out)} differences")
    return 1 if out or not n else 0


if __name__ == "__main__":
    sys.exit(main())
