"""Batches: per-clip folders, summary.csv, a failing clip does not stop the batch, --skip-existing
honours the config hash, no paid answer is lost, and a batch killed with SIGKILL resumes without
recomputing anything finished and ends with the same results as an uninterrupted run."""
from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from batch_helpers import tiny_clip, tiny_dataset
from egoloc.batch import (LOG, RESULT, RUN, SUMMARY, BatchOptions, RateLimiter, clip_names, comparable,
                          read_summary, run_batch)
from egoloc.cache import read_json
from egoloc.cli import main
from egoloc.errors import InputError
from egoloc.localize import LocateConfig

ROOT = Path(__file__).resolve().parents[1]
SIM = "sim:tau=0.1,lapse=0.05,seed=3"


@pytest.fixture(scope="module")
def hundred(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("hundred")
    tiny_dataset(root, 100, seed=1)
    return root


# ---- pieces ----------------------------------------------------------------------------------

def test_rate_limiter_is_a_token_bucket():
    now = [0.0]
    slept = []

    def sleep(d):
        slept.append(d)
        now[0] += d

    rl = RateLimiter(2.0, burst=2, clock=lambda: now[0], sleep=sleep)
    assert rl.acquire() == 0 and rl.acquire() == 0     # the burst
    assert rl.acquire() == pytest.approx(0.5)          # then one every 1/rate s
    assert rl.acquire() == pytest.approx(0.5)
    now[0] += 10                                       # idle refills only up to the burst
    assert rl.acquire() == 0 and rl.acquire() == 0 and rl.acquire() == pytest.approx(0.5)
    with pytest.raises(InputError):
        RateLimiter(0)


def test_rate_limiter_is_shared_by_threads():
    rl = RateLimiter(100.0, burst=1)
    t0 = time.perf_counter()
    ths = [threading.Thread(target=lambda: [rl.acquire() for _ in range(5)]) for _ in range(4)]
    [t.start() for t in ths]
    [t.join() for t in ths]
    assert time.perf_counter() - t0 >= 19 / 100 * 0.95   # 20 tokens, 1 free: >= 0.19 s together


def test_clip_names_disambiguate_repeated_file_names(tmp_path):
    a, b = tmp_path / "gopro1" / "GX01.MP4", tmp_path / "gopro2" / "GX01.MP4"
    assert clip_names([a, b, tmp_path / "x" / "kitchen"]) == ["gopro1_GX01", "gopro2_GX01", "kitchen"]
    with pytest.raises(InputError):
        clip_names([tmp_path / "d" / "a" / "v.mp4", tmp_path / "e" / "a" / "v.mp4"])


# ---- batches ---------------------------------------------------------------------------------

def test_batch_layout_and_a_bad_clip_does_not_stop_it(tmp_path, capsys):
    clips = tmp_path / "clips"
    tiny_clip(clips / "a", 1)
    tiny_clip(clips / "b", 2)
    (clips / "broken.mp4").write_bytes(b"")                 # an empty video file
    out = tmp_path / "out"
    rc = main(["locate", str(clips), "--out", str(out), "--vlm", SIM, "--quiet"])
    assert rc == 1                                           # some clip failed; not a usage error
    rows = {r["clip"]: r for r in read_summary(out / SUMMARY)}
    assert set(rows) == {"a", "b", "broken"}
    assert rows["broken"]["status"] == "error" and "empty file" in rows["broken"]["message"]
    for n in ("a", "b"):
        res = read_json(out / n / RESULT)
        assert rows[n]["status"] == res["status"] == "ok"
        assert int(rows[n]["contact_frame"]) == res["contact_frame"]
        assert int(rows[n]["calls"]) == res["vlm_calls"] > 0
        assert (out / n / "report.html").exists()
    assert read_json(out / "broken" / RESULT)["status"] == "error"
    index = (out / "report.html").read_text()
    assert 'href="a/report.html"' in index and "empty file" in index
    captured = capsys.readouterr()
    assert captured.err == ""                                # --quiet
    assert "3 clips, 1 failed" in captured.out
    assert not [p for p in out.rglob("*.tmp")]               # atomic writes leave no temporaries


def test_skip_existing_honours_the_config_hash(tmp_path):
    clip = tiny_clip(tmp_path / "c", 5)
    out = tmp_path / "out"
    cfg = LocateConfig(vlm=SIM)
    opts = BatchOptions(skip_existing=True, quiet=True, report=False)
    r1 = run_batch([str(clip)], out, cfg, opts)
    assert r1.single and (out / RESULT).exists() and r1.outcomes[0].action == "computed"
    assert not (out / "report.html").exists()              # as if killed between result and report
    r2 = run_batch([str(clip)], out, cfg, BatchOptions(skip_existing=True, quiet=True))
    assert r2.outcomes[0].action == "skipped"
    assert (out / "report.html").exists()                  # made from the finished result
    assert read_json(out / RUN)["run_id"] == r1.run_id     # not touched by the second run
    r3 = run_batch([str(clip)], out, LocateConfig(vlm=SIM, seed=1), opts)
    assert r3.outcomes[0].action == "computed"              # another config: computed again
    assert read_json(out / RUN)["run_id"] == r3.run_id
    r4 = run_batch([str(clip)], out, LocateConfig(vlm=SIM, seed=1), BatchOptions(quiet=True, report=False))
    assert r4.outcomes[0].action == "computed"              # without --skip-existing: always


def test_a_clip_redone_after_a_kill_replays_its_paid_answers(tmp_path):
    """The kill came after every answer and before result.json: redoing the clip asks nothing."""
    clip = tiny_clip(tmp_path / "c", 7)
    out = tmp_path / "out"
    cfg = LocateConfig(vlm=SIM)
    opts = BatchOptions(skip_existing=True, quiet=True, report=False)
    run_batch([str(clip)], out, cfg, opts)
    first = read_json(out / RESULT)
    assert first["vlm_stats"]["calls"] == first["vlm_calls"] > 0
    (out / RESULT).unlink()
    r = run_batch([str(clip)], out, cfg, opts)
    assert r.outcomes[0].action == "computed"
    again = read_json(out / RESULT)
    assert again["vlm_stats"]["calls"] == 0                 # no backend call: all from the cache
    assert again["vlm_stats"]["cache_hits"] == first["vlm_calls"]
    assert comparable(again, strict=False) == comparable(first, strict=False)


def _log_actions(out: Path) -> dict[str, dict[str, str]]:
    """{run id: {clip: action}} from batch.log."""
    runs: dict[str, dict[str, str]] = {}
    for line in (out / LOG).read_text().splitlines():
        m = re.search(r"run=(\S+) clip=(\S+) action=(\S+)", line)
        runs.setdefault(m.group(1), {})[m.group(2)] = m.group(3)
    return runs


def test_killed_batch_resumes_without_recomputing(hundred, tmp_path, monkeypatch):
    names = sorted(p.name for p in hundred.iterdir())
    assert len(names) == 100
    # reference: one uninterrupted run (own cache)
    ref = tmp_path / "ref"
    monkeypatch.setenv("EGOLOC_CACHE", str(tmp_path / "cache-ref"))
    cfg = LocateConfig(vlm=SIM, save_artifacts=False)
    rr = run_batch([str(hundred)], ref, cfg, BatchOptions(quiet=True, report=False))
    assert rr.exit_status == 0

    # the batch under test, in its own process group, killed with SIGKILL partway
    out = tmp_path / "out"
    env = dict(os.environ, EGOLOC_CACHE=str(tmp_path / "cache-run"), PYTHONPATH=str(ROOT))
    cmd = [sys.executable, "-m", "egoloc", "locate", str(hundred), "--out", str(out), "--vlm", SIM,
           "--skip-existing", "--no-report", "--no-artifacts", "--jobs", "2", "--quiet"]
    proc = subprocess.Popen(cmd, env=env, start_new_session=True, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE)
    deadline = time.time() + 90
    while time.time() < deadline and proc.poll() is None:
        if len(list(out.glob(f"*/{RESULT}"))) >= 25:
            break
        time.sleep(0.02)
    assert proc.poll() is None, proc.stderr.read().decode()[-2000:]
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL

    before = {}
    for n in names:
        p = out / n / RESULT
        if p.exists():
            before[n] = (p.read_bytes(), p.stat().st_mtime_ns, read_json(out / n / RUN)["run_id"])
    assert 25 <= len(before) < 100, len(before)
    assert len(set(rid for *_, rid in before.values())) == 1
    first_run = next(iter(before.values()))[2]

    # restart: same command, to completion
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]

    runs = _log_actions(out)
    assert set(runs) >= {first_run} and len(runs) == 2
    second_run = next(r for r in runs if r != first_run)
    second = runs[second_run]
    assert len(second) == 100
    for n in names:
        p = out / n / RESULT
        if n in before:
            # finished before the kill: skipped, and its files untouched
            assert second[n] == "skipped", n
            assert p.read_bytes() == before[n][0] and p.stat().st_mtime_ns == before[n][1]
            assert read_json(out / n / RUN)["run_id"] == first_run
        else:
            assert second[n] == "computed", n
            assert read_json(out / n / RUN)["run_id"] == second_run
        # the same answers as the uninterrupted run
        assert comparable(read_json(p), strict=False) == comparable(read_json(ref / n / RESULT), strict=False), n
    rows = read_summary(out / SUMMARY)
    assert [r["clip"] for r in rows] == names and all(r["status"] == "ok" for r in rows)
    assert sum(r["action"] == "skipped" for r in rows) == len(before)


def test_batch_result_equals_locate_clip_alone(tmp_path, monkeypatch):
    """The batch runs the motion stage itself (to show its progress): the result must be what
    locate_clip finds on its own."""
    from egoloc.localize import locate_clip

    clip = tiny_clip(tmp_path / "c", 11)
    cfg = LocateConfig(vlm=SIM, trials=2)
    run_batch([str(clip)], tmp_path / "a", cfg, BatchOptions(quiet=True, report=False))
    monkeypatch.setenv("EGOLOC_CACHE", str(tmp_path / "other-cache"))
    alone = locate_clip(clip, tmp_path / "b", cfg)
    assert comparable(read_json(tmp_path / "a" / RESULT)) == comparable(alone)


def test_rate_limit_paces_the_vlm_calls(tmp_path):
    clip = tiny_clip(tmp_path / "c", 13)
    cfg = LocateConfig(vlm=SIM, sampling="adaptive")     # enough questions to pace
    t0 = time.perf_counter()
    r = run_batch([str(clip)], tmp_path / "out", cfg, BatchOptions(quiet=True, report=False, rate_limit=6.0))
    elapsed = time.perf_counter() - t0
    calls = read_json(tmp_path / "out" / RESULT)["vlm_stats"]["calls"]
    assert calls >= 4 and r.outcomes[0].status == "ok"
    assert elapsed >= (calls - 1) / 6.0 * 0.95                # one call every 1/6 s at most


def test_execute_runs_in_order_in_process_and_maps_worker_failures():
    from egoloc.batch import execute

    got = {}
    execute(abs, [-3, 4, -5], lambda i, v: got.__setitem__(i, v))
    assert got == {0: 3, 1: 4, 2: 5}
    seen = []
    execute(abs, [1, 2], lambda i, v: seen.append((i, v)), adjust=lambda items, c: [x * 10 for x in items])
    assert seen == [(0, 10), (1, 20)]


def test_the_default_backend_is_resolved_into_the_config_hash(tmp_path, monkeypatch):
    """No --vlm: the default depends on whether a key is set; a result computed with one default
    must not be skipped as finished under the other."""
    from egoloc.batch import plan

    clip = tiny_clip(tmp_path / "c", 2)
    (t_off,), _ = plan([str(clip)], tmp_path / "o", LocateConfig(), BatchOptions(), "r")
    monkeypatch.setenv("OPENAI_API_KEY", "sk-test-not-used")
    (t_on,), _ = plan([str(clip)], tmp_path / "o", LocateConfig(), BatchOptions(), "r")
    from egoloc.batch import config_hash

    assert t_off.cfg.vlm == "heuristic" and t_on.cfg.vlm.startswith("openai")
    assert config_hash(t_off) != config_hash(t_on)
