"""benchmarks/paired_bootstrap.py (the paired interval over clips of two evaluate outputs) and
benchmarks/event_records.py (per-event records of many trials)."""
import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from paired_bootstrap import paired_bootstrap  # noqa: E402

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "paired_bootstrap.py"
COLS = ["clip", "method", "trial", "SR@1", "SR@3", "vlm_calls", "status"]


def _write(folder: Path, rows: list[tuple]) -> Path:
    folder.mkdir(parents=True)
    with open(folder / "per_video.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(COLS)
        w.writerows(rows)
    return folder


def test_interval_is_paired_and_contains_the_mean():
    rng = np.random.default_rng(1)
    base = rng.random(30)
    # B is A minus 0.1 on every clip: paired, the difference has no spread at all
    mean, lo, hi = paired_bootstrap(base, base - 0.1)
    assert abs(mean - 0.1) < 1e-12 and abs(lo - 0.1) < 1e-12 and abs(hi - 0.1) < 1e-12
    d = rng.normal(0.05, 0.2, 30)
    mean, lo, hi = paired_bootstrap(base + d, base)
    assert lo < mean < hi and abs(mean - d.mean()) < 1e-12
    assert hi - lo < 4 * d.std() / np.sqrt(30) * 1.96 and hi - lo > d.std() / np.sqrt(30)


def test_the_script_reads_two_outputs_and_reports(tmp_path):
    a = _write(tmp_path / "a", [(f"c{c}", "egoloc", t, 1.0, 1.0 if c else 0.5, 4, "ok")
                                for c in range(3) for t in range(2)])
    b = _write(tmp_path / "b", [(f"c{c}", m, t, 0.5, 0.5, 7, "ok") for c in range(4) for t in range(2)
                                for m in ("egoloc (adaptive sampling)", "egoloc-2d (adaptive sampling)")])
    out = subprocess.run([sys.executable, str(SCRIPT), f"{a}:egoloc", f"{b}:egoloc-2d"], capture_output=True,
                         text=True, check=True).stdout
    assert "SR@3 0.833" in out and "median 4, mean 4.00" in out and "median 7" in out
    # per clip: c0 0.5 - 0.5 = 0, c1 and c2 1.0 - 0.5 = 0.5 -> mean +0.333; c3 only in B
    assert "A - B SR@3: +0.333" in out and "over 3 clips" in out and "left out: c3" in out
    assert "b:egoloc-2d (adaptive sampling)" in out
    r = subprocess.run([sys.executable, str(SCRIPT), str(tmp_path / "none"), str(b)], capture_output=True, text=True)
    assert r.returncode == 2 and "not found" in r.stderr and "Traceback" not in r.stderr
    r = subprocess.run([sys.executable, str(SCRIPT), str(a), f"{b}:tpivot"], capture_output=True, text=True)
    assert r.returncode == 2 and "no variant of method 'tpivot'" in r.stderr


def test_event_records_keep_every_grid_and_match_evaluates_trials(tmp_path):
    from egoloc.synth import render_clip
    from event_records import main

    render_clip(tmp_path / "d" / "synth_0000", seed=7, fps=5.0, size=(160, 120))
    assert main([str(tmp_path / "d"), str(tmp_path / "r3.jsonl"), "--trials", "3"]) == 0
    assert main([str(tmp_path / "d"), str(tmp_path / "r1.jsonl"), "--trials", "1"]) == 0
    rows = [json.loads(line) for line in open(tmp_path / "r3.jsonl")]
    assert [(r["trial"], r["event"]) for r in rows] == [(t, e) for t in range(3) for e in ("contact", "separation")]
    for r in rows:
        assert r["error"] == r["estimate"] - r["truth"]
        assert 2 <= r["questions"] <= 3 and r["questions"] == len(r["rounds"]) + sum(
            x["state"] is not None for x in r["rounds"])
        assert all(1 <= len(x["frames"]) <= 9 for x in r["rounds"])
    # trial k has evaluate's seed for trial k: the first trial does not depend on how many follow
    assert [json.loads(line) for line in open(tmp_path / "r1.jsonl")] == rows[:2]
    assert main([str(tmp_path / "none"), str(tmp_path / "x.jsonl")]) == 2
