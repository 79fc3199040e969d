"""Paired comparison of two `egoloc evaluate` outputs on the same clips: SR@1 / SR@3, questions
per video (median; mean) of each, and a paired bootstrap 95 % interval over clips of A minus B.

Why over clips: trials of one clip share its picture content and its speed curve, so they are not
independent; resampling whole clips (each clip's mean over its trials, both methods on the same
resampled clips) keeps that dependence inside the interval.

    python benchmarks/paired_bootstrap.py OUT_FAST:egoloc OUT_ADAPTIVE:egoloc [--metric SR@3]

Each side is an evaluate output folder (its per_video.csv) and the method to read (default
egoloc; the row key "egoloc (fast sampling)" counts as egoloc when it is the only such variant).
Clips missing from either side, or with a failed row, are reported and left out. Exit status 2
on unreadable input.
"""
from __future__ import annotations

import argparse
import csv
import statistics
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np


def read_side(spec: str) -> tuple[str, dict[str, list[dict]]]:
    """`DIR[:method]` -> (label, rows of that method per clip)."""
    folder, _, method = spec.partition(":")
    method = method or "egoloc"
    path = Path(folder) / "per_video.csv"
    if not path.is_file():
        raise SystemExit(f"paired_bootstrap: {path} not found")
    with open(path, newline="") as fh:
        every = list(csv.DictReader(fh))
    # the method column holds the variant's key: the method's name, with its options after it
    # when evaluate was given some ("egoloc (fast sampling)"); an exact key wins
    keys = {r["method"] for r in every}
    match = [method] if method in keys else sorted(k for k in keys if k.split(" (")[0] == method)
    if len(match) != 1:
        found = ", ".join(sorted(keys)) or "none"
        raise SystemExit(f"paired_bootstrap: {'no' if not match else 'more than one'} variant of method "
                         f"{method!r} in {path} (there: {found})")
    rows: dict[str, list[dict]] = defaultdict(list)
    for r in every:
        if r["method"] == match[0]:
            rows[r["clip"]].append(r)
    return f"{folder}:{match[0]}", rows


def _num(r: dict, key: str) -> float:
    v = r.get(key, "")
    return float(v) if v not in ("", None) else float("nan")


def summary(rows: dict[str, list[dict]], clips: list[str]) -> dict:
    """Mean SR@1 / SR@3 over every (clip, trial) row; questions per video median and mean."""
    flat = [r for c in clips for r in rows[c]]
    q = [_num(r, "vlm_calls") for r in flat]
    return {"videos_x_trials": len(flat), "SR@1": statistics.fmean(_num(r, "SR@1") for r in flat),
            "SR@3": statistics.fmean(_num(r, "SR@3") for r in flat),
            "questions_median": statistics.median(q), "questions_mean": statistics.fmean(q)}


def paired_bootstrap(a: np.ndarray, b: np.ndarray, reps: int = 10000, seed: int = 0,
                     level: float = 0.95) -> tuple[float, float, float]:
    """Mean of a - b over clips and the percentile interval of that mean when clips are drawn
    with replacement (the same draw for both: paired)."""
    d = np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64)
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, d.size, size=(int(reps), d.size))
    means = d[idx].mean(axis=1)
    lo, hi = np.quantile(means, [(1 - level) / 2, 1 - (1 - level) / 2])
    return float(d.mean()), float(lo), float(hi)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("a", help="DIR[:method], the first side (A)")
    ap.add_argument("b", help="DIR[:method], the second side (B)")
    ap.add_argument("--metric", default="SR@3", help="per-video column compared (default SR@3)")
    ap.add_argument("--reps", type=int, default=10000)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    try:
        la, ra = read_side(args.a)
        lb, rb = read_side(args.b)
    except SystemExit as e:
        print(e, file=sys.stderr)
        return 2
    bad = {c for rows in (ra, rb) for c, rs in rows.items() if any(r.get("status", "ok") != "ok" for r in rs)}
    clips = sorted((set(ra) & set(rb)) - bad)
    left = sorted((set(ra) ^ set(rb)) | bad)
    if not clips:
        print("paired_bootstrap: no clip in common", file=sys.stderr)
        return 2
    try:
        per_a = np.array([statistics.fmean(_num(r, args.metric) for r in ra[c]) for c in clips])
        per_b = np.array([statistics.fmean(_num(r, args.metric) for r in rb[c]) for c in clips])
    except KeyError:
        print(f"paired_bootstrap: no column {args.metric!r}", file=sys.stderr)
        return 2
    for label, rows in ((la, ra), (lb, rb)):
        s = summary(rows, clips)
        print(f"{label}: SR@1 {s['SR@1']:.3f} / SR@3 {s['SR@3']:.3f}, questions per video median "
              f"{s['questions_median']:g}, mean {s['questions_mean']:.2f} ({s['videos_x_trials']} videos x trials)")
    mean, lo, hi = paired_bootstrap(per_a, per_b, args.reps, args.seed)
    print(f"A - B {args.metric}: {mean:+.3f}, paired bootstrap 95 % interval over {len(clips)} clips "
          f"[{lo:+.3f}, {hi:+.3f}] ({args.reps} draws, seed {args.seed})")
    if left:
        print(f"left out: {', '.join(left)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
