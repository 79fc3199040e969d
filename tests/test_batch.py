"""Batches: per-clip folders, summary.csv, a failing clip does not stop the batch, --skip-existing
honours the config hash, no paid answer is lost, and a batch killed with SIGKILL resumes without
recomputing anything finished and ends with the same results as an uninterrupted run."""
from __future__ import annotations

import json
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
from egoloc.runner import (LOG, RESULT, RUN, SUMMARY, BatchOptions, RateLimiter, clip_names, comparable,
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


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the parent-death signal is Linux's")
def test_workers_stop_when_the_batch_process_is_killed_alone(hundred, tmp_path):
    """SIGKILL (or the OOM killer) on the batch process alone cannot stop its workers: the kernel
    must, or they finish their clips and then wait for a next task forever."""
    psutil = pytest.importorskip("psutil")
    out = tmp_path / "out"
    env = dict(os.environ, EGOLOC_CACHE=str(tmp_path / "cache"), PYTHONPATH=str(ROOT))
    cmd = [sys.executable, "-m", "egoloc", "locate", str(hundred), "--out", str(out), "--vlm", SIM,
           "--no-report", "--no-artifacts", "--jobs", "2", "--quiet"]
    proc = subprocess.Popen(cmd, env=env, start_new_session=True, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 90
        while time.time() < deadline and proc.poll() is None and len(list(out.glob(f"*/{RESULT}"))) < 3:
            time.sleep(0.02)
        assert proc.poll() is None, "the batch finished before it could be killed"
        workers = [c for c in psutil.Process(proc.pid).children(recursive=True)
                   if "multiprocessing" in " ".join(c.cmdline())]
        assert len(workers) >= 2
        proc.kill()                                   # the parent alone, not its process group
        proc.wait()
        gone, alive = psutil.wait_procs(workers, timeout=20)
        assert not alive, [w.pid for w in alive]
    finally:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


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
    from egoloc.evaluate.truth import annotator
    from egoloc.localize import locate_clip

    clip = tiny_clip(tmp_path / "c", 11)
    cfg = LocateConfig(vlm=SIM, trials=2)
    run_batch([str(clip)], tmp_path / "a", cfg, BatchOptions(quiet=True, report=False))
    monkeypatch.setenv("EGOLOC_CACHE", str(tmp_path / "other-cache"))
    alone = locate_clip(clip, tmp_path / "b", cfg, annotate=annotator(clip))   # the batch records the truth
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
    from egoloc.runner import execute

    got = {}
    execute(abs, [-3, 4, -5], lambda i, v: got.__setitem__(i, v))
    assert got == {0: 3, 1: 4, 2: 5}
    seen = []
    execute(abs, [1, 2], lambda i, v: seen.append((i, v)), adjust=lambda items, c: [x * 10 for x in items])
    assert seen == [(0, 10), (1, 20)]


def test_the_default_backend_is_resolved_into_the_config_hash(tmp_path, monkeypatch):
    """No --vlm: the default depends on whether a key is set; a result computed with one default
    must not be skipped as finished under the other."""
    from egoloc.runner import plan

    clip = tiny_clip(tmp_path / "c", 2)
    (t_off,), _ = plan([str(clip)], tmp_path / "o", LocateConfig(), BatchOptions(), "r")
    monkeypatch.setenv("OPENAI_API_KEY", "sk-test-not-used")
    (t_on,), _ = plan([str(clip)], tmp_path / "o", LocateConfig(), BatchOptions(), "r")
    from egoloc.runner import config_hash

    assert t_off.cfg.vlm == "heuristic" and t_on.cfg.vlm.startswith("openai")
    assert config_hash(t_off) != config_hash(t_on)


# ---- signals: Ctrl-C and SIGTERM stop a parallel batch at once ---------------------------------

def _alive(pids: list[int]) -> list[int]:
    import psutil

    out = []
    for pid in pids:
        try:
            if psutil.Process(pid).status() != psutil.STATUS_ZOMBIE:
                out.append(pid)
        except psutil.NoSuchProcess:
            pass
    return out


@pytest.mark.parametrize("how", ["ctrl-c", "sigterm"])
def test_a_signal_stops_a_parallel_batch_and_skip_existing_resumes(how, tmp_path):
    """A real batch (--jobs 2, the openai backend over HTTP to a slow local server) gets the
    terminal's Ctrl-C (SIGINT to the whole process group) or SIGTERM (to the parent only, as
    `timeout` and Kubernetes send it) after two clips finished: it exits promptly with 130 / 143,
    its worker processes are gone, no VLM request starts afterwards, every result.json present is
    whole and no temporary is left; --skip-existing then finishes the rest without redoing any."""
    import psutil

    from vlm_server import FakeOpenAI, completion

    data = tmp_path / "data"
    tiny_dataset(data, 6, seed=4)
    arrivals: list[float] = []

    def slow(body):
        arrivals.append(time.monotonic())
        r = completion("1")
        r.delay_s = 0.2
        return r

    out = tmp_path / "out"
    with FakeOpenAI(responder=slow) as server:
        env = dict(os.environ, OPENAI_API_KEY="sk-test-signal", EGOLOC_CACHE=str(tmp_path / "cache"),
                   PYTHONPATH=str(ROOT))
        cmd = [sys.executable, "-m", "egoloc", "locate", str(data), "--out", str(out), "--vlm", "openai:gpt-4o",
               "--base-url", server.url, "--jobs", "2", "--quiet", "--skip-existing", "--no-report"]
        # Ctrl-C as a terminal delivers it: a shell's background job starts with SIGINT ignored,
        # and Python then installs no KeyboardInterrupt handler, so the child gets the default
        proc = subprocess.Popen(cmd, env=env, start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
        deadline = time.time() + 120
        while time.time() < deadline and proc.poll() is None and len(list(out.glob(f"*/{RESULT}"))) < 2:
            time.sleep(0.05)
        assert proc.poll() is None, proc.stderr.read().decode()[-2000:]
        workers = [c.pid for c in psutil.Process(proc.pid).children(recursive=True)]
        assert len(workers) >= 2
        t0 = time.monotonic()
        if how == "ctrl-c":
            os.killpg(proc.pid, signal.SIGINT)
        else:
            proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=30)
        stopped = time.monotonic() - t0
        assert proc.returncode == (130 if how == "ctrl-c" else 143), err.decode()[-2000:]
        assert stopped < 8, stopped
        assert "Traceback" not in err.decode() and "interrupted" in err.decode()
        time.sleep(1.0)
        assert _alive(workers) == [], "worker processes outlived the batch"
        # a request already on the wire may finish; none may start after the stop
        assert not [t for t in arrivals if t > t0 + stopped + 0.05], (len(arrivals), stopped)
        assert not list(out.rglob("*.tmp"))
        finished_before = {}
        for p in out.glob(f"*/{RESULT}"):
            doc = read_json(p)                          # whole: parses, and is a finished result
            assert doc["status"] == "ok" and doc["vlm_calls"] > 0
            finished_before[p.parent.name] = p.stat().st_mtime_ns
        assert 2 <= len(finished_before) < 6
        rows = read_summary(out / SUMMARY)              # written atomically after each clip: whole
        assert {r["clip"] for r in rows} <= {p.name for p in data.iterdir()}

        done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    rows = {r["clip"]: r for r in read_summary(out / SUMMARY)}
    assert len(rows) == 6 and all(r["status"] == "ok" for r in rows.values())
    for name, mtime in finished_before.items():
        assert rows[name]["action"] == "skipped" and (out / name / RESULT).stat().st_mtime_ns == mtime
    assert sum(r["action"] == "computed" for r in rows.values()) == 6 - len(finished_before)


# ---- clip names: batch files are never a clip's folder; one clip is one log line ------------------

RESERVED_CLIPS = ["summary.csv", "report.html", "batch.log", "interactions.csv", "Summary.CSV", "later-file.json"]


def test_clips_named_like_batch_files_get_their_own_folders(tmp_path, capsys):
    from egoloc.runner import BATCH_FILES, clip_folder_name

    clips = tmp_path / "clips"
    for i, n in enumerate(RESERVED_CLIPS):
        tiny_clip(clips / n, 20 + i)
    import shutil

    shutil.copy(ROOT / "tests" / "test_batch.py", clips / "not-a-clip.txt")   # a stray file: ignored
    out = tmp_path / "out"
    argv = ["locate", str(clips), "--out", str(out), "--vlm", SIM, "--quiet", "--skip-existing"]
    assert main(argv) == 0
    rows = {r["clip"]: r for r in read_summary(out / SUMMARY)}   # summary.csv is the batch's, whole
    folders = {n: clip_folder_name(n) for n in RESERVED_CLIPS}
    assert set(rows) == set(folders.values()) and all(r["status"] == "ok" for r in rows.values())
    for name, folder in folders.items():
        assert folder == name + ".clip" and (out / folder / RESULT).is_file()
        assert read_json(out / folder / RESULT)["clip"] == name
    assert "<html" in (out / "report.html").read_text().lower()       # the batch index, not a clip
    assert (out / LOG).is_file() and len((out / LOG).read_text().splitlines()) == len(RESERVED_CLIPS)
    for f in BATCH_FILES:                                             # none of them a folder
        assert not (out / f).is_dir()
    # stable: the rerun finds the same folders finished
    capsys.readouterr()
    assert main(argv) == 0
    assert {r["action"] for r in read_summary(out / SUMMARY)} == {"skipped"}
    # a video named like a batch file too (its stem is the clip name)
    assert clip_names([tmp_path / "summary.csv.mp4", tmp_path / "..mp4", tmp_path / "ok.mp4"]) == [
        "summary.csv.clip", "..clip", "ok"]


def test_control_characters_in_clip_names_never_split_a_log_line(tmp_path, capsys):
    clips = tmp_path / "clips"
    names = ["new\nline", "tab\there", "carriage\rreturn", "plain", "with space", 'quote"d']
    for i, n in enumerate(names):
        tiny_clip(clips / n, 40 + i)
    out = tmp_path / "out"
    import warnings

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert main(["locate", str(clips), "--out", str(out), "--vlm", SIM, "--quiet"]) == 0
    assert not [w for w in caught if issubclass(w.category, UserWarning)], [str(w.message) for w in caught]
    so = capsys.readouterr().out
    log = (out / LOG).read_bytes().decode()
    lines = log.split("\n")[:-1]
    assert len(lines) == len(names) and all(" action=computed status=ok" in ln for ln in lines), log
    assert "\r" not in log and "\t" not in log
    logged = set()
    for ln in lines:
        m = re.search(r' clip=("(?:[^"\\]|\\.)*"|\S+) action=', ln)
        logged.add(json.loads(m.group(1)) if m.group(1).startswith('"') else m.group(1))
    folders = {n.replace("\n", "_").replace("\t", "_").replace("\r", "_") for n in names}
    assert logged == folders
    assert {r["clip"] for r in read_summary(out / SUMMARY)} == folders
    assert {p.name for p in out.iterdir() if p.is_dir()} == folders
    assert len([ln for ln in so.splitlines() if ": ok contact=" in ln]) == len(names)


def test_output_files_of_the_wrong_shape_are_redone_not_a_crash(tmp_path):
    """--skip-existing over a folder whose result.json / run.json hold valid JSON that is not an
    object, or JSON nested 200,000 deep: the clip is computed again."""
    clip = tiny_clip(tmp_path / "c", 3)
    out = tmp_path / "out"
    opts = BatchOptions(skip_existing=True, quiet=True)
    for result, run in (("[1, 2]", "{}"), ("{}", "[1, 2]"), ("[" * 200_000 + "]" * 200_000, "{}"), ("7", "null")):
        out.mkdir(exist_ok=True)
        (out / RESULT).write_text(result)
        (out / RUN).write_text(run)
        r = run_batch([str(clip)], out, LocateConfig(vlm=SIM), opts)
        assert r.outcomes[0].action == "computed" and read_json(out / RESULT)["status"] == "ok"
