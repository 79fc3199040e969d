"""The three real RGB-only demo clips (../shared/data/egoloc-demo) end to end: the real hand
detector, real video decoding, the 2D path, with the offline judge and with a person answering
on standard input; results, summary and reports for each. Skipped where the clips are absent."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from egoloc.runner import RESULT, SUMMARY, read_summary
from egoloc.cache import read_json

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def shared_cache(tmp_path_factory) -> Path:
    """One cache for both tests: the (MediaPipe) hand tracks are computed once."""
    return tmp_path_factory.mktemp("real-cache")


def _locate(clips, out: Path, vlm: str, cache: Path, stdin: str | None = None) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "egoloc", "locate", *map(str, clips), "--out", str(out), "--vlm", vlm]
    env = dict(os.environ, PYTHONPATH=str(ROOT), EGOLOC_CACHE=str(cache))
    return subprocess.run(cmd, input=stdin, capture_output=True, text=True, timeout=300, env=env)


def _check_outputs(out: Path, names: list[str], vlm: str) -> list[dict]:
    rows = {r["clip"]: r for r in read_summary(out / SUMMARY)}
    assert sorted(rows) == names
    results = []
    for n in names:
        res = read_json(out / n / RESULT)
        assert res["vlm"] == vlm and res["simulated"] is False and res["mode"] == "2d"
        assert res["num_frames"] > 30 and res["fps"] == pytest.approx(30.0)
        assert res["status"] != "error", res.get("warnings")
        assert rows[n]["status"] == res["status"]
        page = (out / n / "report.html").read_text()
        assert page.count("data:image/") >= 3     # speed plot, found frames, grids (PNG or JPEG)
        assert "SIMULATED" not in page
        results.append(res)
    assert "video1/report.html" in (out / "report.html").read_text()
    return results


def test_real_clips_with_a_person_answering_on_stdin(demo_clips, tmp_path, shared_cache):
    names = [p.stem for p in demo_clips]
    assert names == ["video1", "video2", "video3"]
    # "2" for every grid, "y" for every check (a re-ask after a mismatch eats the next line)
    out = tmp_path / "human"
    p = _locate(demo_clips, out, "human", shared_cache, stdin="2\ny\n" * 60)
    assert p.returncode == 0, p.stderr[-3000:]
    assert "[egoloc human]" in p.stderr and "image:" in p.stderr
    assert "video3: computed" in p.stderr                       # progress went to stderr
    for res in _check_outputs(out, names, "human"):
        first = res["trials"][0]["rounds"][0]
        assert first["event"] == "contact" and first["raw"] == "2" and first["answer_tile"] == 2
        assert first["answer_frame"] == first["grid_frames"][1]
        assert res["contact_frame"] is not None
        assert list((out / res["clip"] / "human").glob("*.png"))   # the images a person looked at
    assert "question 1 of at most" in p.stderr and "W0000" not in p.stderr and "XNNPACK" not in p.stderr


def test_real_clips_with_the_offline_judge(demo_clips, tmp_path, shared_cache):
    names = [p.stem for p in demo_clips]
    out = tmp_path / "heuristic"
    p = _locate(demo_clips, out, "heuristic", shared_cache)
    assert p.returncode == 0, p.stderr[-3000:]
    for res in _check_outputs(out, names, "heuristic"):
        assert res["status"] == "ok" and res["contact_frame"] < res["separation_frame"]
        assert res["vlm_calls"] >= 2
    assert "3 clips, 0 failed" in p.stdout
