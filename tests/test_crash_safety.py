"""Crash safety: an `egoloc locate` batch (a subprocess, the real openai
client against a local server) is killed with SIGKILL at random moments, several times, and then
allowed to finish. After every kill each file it writes -- the VLM response cache, the track
cache, result.json, run.json, summary.csv, grids, reports -- is whole (parses) or absent; the only
debris allowed is the hidden temporary of an atomic write cut short (never read by anything).
The finished batch equals an uninterrupted run, and at most the answers in flight at a kill
(one per kill) are asked twice."""
from __future__ import annotations

import csv
import json
import os
import random
import re
import signal
import subprocess
import time
from pathlib import Path

import pytest

from egoloc_command import EGOLOC
from _fault_server import FaultServer
from batch_helpers import tiny_clip
from egoloc.runner import comparable, read_summary
from egoloc.cache import read_json

SECRET = "sk-test-SECRET-123"
KILLS = 3
JOBS = 1
TEMP = re.compile(r"^\..+\.[A-Za-z0-9_]{6,}\.(tmp|mp4)$")     # atomic_write's / segment.py's temporaries


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    """Tiny colour + masks clips (2D tracks, which are bit-reproducible run to run; a 3D track
    recomputed in another process is not -- speeds differ by up to ~2e-3 m/s on the rendered
    clips, which can move an answer -- so 3D clips would test the motion stage, not crash safety)."""
    root = tmp_path_factory.mktemp("crash-clips")
    for i in range(6):
        tiny_clip(root / f"t{i}", 40 + i)
    return root


def cmd(data: Path, out: Path, url: str) -> list[str]:
    return [*EGOLOC, "locate", str(data), "--out", str(out), "--vlm", "openai:gpt-4o", "--base-url", url,
            "--skip-existing", "--jobs", str(JOBS), "--quiet", "--trials", "2"]


def environ(cache: Path) -> dict:
    return dict(os.environ, OPENAI_API_KEY=SECRET, EGOLOC_CACHE=str(cache), EGOLOC_VLM_TIMEOUT="5",
                EGOLOC_VLM_RETRIES="1", EGOLOC_VLM_BACKOFF="0.01", EGOLOC_VLM_MAX_BACKOFF="0.05")


def check_whole(roots: list[Path]) -> tuple[int, list[str]]:
    """Assert every file under roots is whole; return (files checked, leftover temporaries)."""
    import cv2

    n, debris = 0, []
    for root in roots:
        if not root.exists():
            continue
        for p in root.rglob("*"):
            if not p.is_file():
                continue
            if TEMP.match(p.name):
                debris.append(str(p.relative_to(root)))
                continue
            n += 1
            data = p.read_bytes()
            if p.suffix == ".json":
                json.loads(data)                              # raises on a torn file
            elif p.suffix == ".csv":
                rows = list(csv.DictReader(data.decode().splitlines()))
                assert data.endswith(b"\n") and all(None not in r and None not in r.values() for r in rows), p
            elif p.suffix == ".png":
                assert cv2.imread(str(p)) is not None, p
            elif p.suffix == ".html":
                assert data.rstrip().endswith(b"</html>"), p
            elif p.name == "batch.log":
                assert data == b"" or data.endswith(b"\n"), p      # whole lines only
    return n, debris


def same(result: dict) -> dict:
    """What two runs of the same questions must agree on (not timings, cost, tokens, cache use)."""
    r = comparable(result, strict=False)
    for k in ("prompt_tokens", "completion_tokens"):
        r.pop(k, None)
    r.get("provenance", {}).get("vlm", {}).pop("endpoint", None)
    return r


def test_repeated_sigkill_then_finish_equals_an_uninterrupted_run(data, tmp_path):
    names = sorted(p.name for p in data.iterdir())
    # the reference: one uninterrupted run with its own cache
    ref = tmp_path / "ref"
    with FaultServer("ok") as s:
        p = subprocess.run(cmd(data, ref, s.url), env=environ(tmp_path / "cache-ref"), capture_output=True,
                           text=True, timeout=240)
        ref_keys = [r["key"] for r in s.posts()]
        ref_requests = len(ref_keys)
    assert p.returncode == 0, p.stderr[-3000:]
    assert ref_requests >= 2 * len(names)

    out, cache = tmp_path / "out", tmp_path / "cache"
    rng = random.Random(8)
    kills, files_checked, debris = 0, 0, set()
    with FaultServer("ok", latency_s=0.05) as s:
        for _ in range(KILLS):
            proc = subprocess.Popen(cmd(data, out, s.url), env=environ(cache), start_new_session=True,
                                    stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
            # a random point of the work: after 1-6 more answers, plus up to 0.3 s
            target = len(s.posts()) + rng.randint(1, 6)
            deadline = time.time() + 120
            while proc.poll() is None and len(s.posts()) < target and time.time() < deadline:
                time.sleep(0.01)
            time.sleep(rng.uniform(0.0, 0.3))
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
                kills += 1
            proc.wait()
            proc.stderr.close()
            n, d = check_whole([out, cache])
            files_checked += n
            debris.update(d)
        before_final = len(s.posts())
        p = subprocess.run(cmd(data, out, s.url), env=environ(cache), capture_output=True, text=True, timeout=240)
        keys = [r["key"] for r in s.posts()]
    assert p.returncode == 0, p.stderr[-3000:]
    assert kills >= 2, "the batch finished before it could be killed: make it longer"
    assert before_final > 0                       # the kills did land while answers were being paid for
    n, d = check_whole([out, cache])
    files_checked += n
    debris.update(d)
    # nothing the batch reads is torn; the only debris is hidden temporaries of cut writes
    assert all(TEMP.match(Path(x).name) for x in debris)

    rows = read_summary(out / "summary.csv")
    assert [r["clip"] for r in rows] == names and all(r["status"] == "ok" for r in rows)
    ref_rows = read_summary(ref / "summary.csv")
    for a, b in zip(rows, ref_rows):
        assert (a["status"], a["contact_frame"], a["separation_frame"]) == \
               (b["status"], b["contact_frame"], b["separation_frame"]), a["clip"]
    for n_ in names:
        assert same(read_json(out / n_ / "result.json")) == same(read_json(ref / n_ / "result.json")), n_
    # paid answers: each question was asked once, except those in flight at a kill (<= JOBS per kill)
    # (tests/test_batch.py kills a two-worker batch; here one worker makes the bound exact)
    # (the same image and prompt in two trials is two questions in both runs)
    asked_twice = (len(keys) - len(set(keys))) - (ref_requests - len(set(ref_keys)))
    assert 0 <= asked_twice <= JOBS * kills, (asked_twice, kills)
    assert set(keys) == set(ref_keys)
    print(f"\ncrash safety: {kills} SIGKILLs, {files_checked} file checks, {len(debris)} leftover temporaries, "
          f"{asked_twice} answers asked twice (in flight at a kill), {len(keys)} requests vs {ref_requests} uninterrupted")
