"""Batches that never lose or hide work: one batch at a time per output folder (a second is
refused, a stale lock is taken over), a summary of every finished clip however the batch stops
(Ctrl-C at random moments, before the first clip finished), a worker process killed with SIGKILL
costs only its clip, --clip-timeout, FIFOs refused instead of waited on, and file names that are
not UTF-8 (a Latin-1 clip folder, video or frame file) run like any other."""
from __future__ import annotations

import json
import os
import random
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from batch_helpers import die_on_three, sleep_then_echo, tiny_clip, tiny_dataset
from egoloc.pool import ItemTimeout, WorkerLost
from egoloc.runner import LOCK, LOG, RESULT, SUMMARY, BatchLock, execute, read_summary
from egoloc.cache import read_json
from egoloc.cli import main

ROOT = Path(__file__).resolve().parents[1]
SIM = "sim:tau=0.1,lapse=0.05,seed=3"
LATIN1 = os.fsdecode(b"caf\xe9")            # the bytes of a Latin-1 name: not UTF-8


def _env(tmp_path: Path, **kw) -> dict:
    return dict(os.environ, EGOLOC_CACHE=str(tmp_path / "cache"), PYTHONPATH=str(ROOT), **kw)


def _cmd(data, out: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "egoloc", "locate", *map(str, data if isinstance(data, list) else [data]),
            "--out", str(out), *extra]


def _one_line_error(err: str) -> str:
    err = err.strip()
    assert err.startswith("egoloc: error:") and "\n" not in err and "Traceback" not in err, err
    return err


# ---- one batch at a time per output folder ---------------------------------------------------

def test_a_second_batch_into_the_same_folder_is_refused_and_a_stale_lock_taken_over(tmp_path, capsys):
    from vlm_server import FakeOpenAI, completion

    first, second = tmp_path / "first", tmp_path / "second"
    tiny_dataset(first, 2, seed=5)
    tiny_clip(second / "other0", 11)
    tiny_clip(second / "other1", 12)
    out = tmp_path / "out"

    def slow(body):
        r = completion("1")
        r.delay_s = 0.3
        return r

    with FakeOpenAI(responder=slow) as server:
        a = subprocess.Popen(_cmd(first, out, "--vlm", "openai:gpt-4o", "--base-url", server.url, "--quiet",
                                  "--no-report"), env=_env(tmp_path, OPENAI_API_KEY="sk-test-lock"),
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        deadline = time.time() + 60
        while time.time() < deadline and a.poll() is None and not (out / LOCK).exists():
            time.sleep(0.02)
        assert a.poll() is None, a.communicate()[1][-2000:]
        holder = read_json(out / LOCK)
        assert holder["pid"] == a.pid and holder["host"] == socket.gethostname()
        rc = main(["locate", str(second), "--out", str(out), "--vlm", SIM, "--quiet"])
        err = _one_line_error(capsys.readouterr().err)
        assert rc == 2 and "another batch" in err and str(a.pid) in err
        assert a.poll() is None                          # the refusal happened while the first ran
        _, a_err = a.communicate(timeout=120)
    assert a.returncode == 0, a_err[-2000:]
    assert {r["clip"] for r in read_summary(out / SUMMARY)} == {"clip000", "clip001"}
    assert not (out / "other0").exists() and not (out / "other1").exists()   # the refused batch wrote nothing
    assert not (out / LOCK).exists()                     # released at the end
    log = (out / LOG).read_text()
    assert "other0" not in log

    # a lock left by a batch killed with SIGKILL: its process is gone, so it is taken over
    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()
    (out / LOCK).write_text(json.dumps({"pid": gone.pid, "host": socket.gethostname(), "run_id": "old"}))
    rc = main(["locate", str(second), "--out", str(out), "--vlm", SIM, "--quiet"])
    err = capsys.readouterr().err
    assert rc == 0, err
    assert "warning" in err and "stale" in err and str(gone.pid) in err
    assert {r["clip"] for r in read_summary(out / SUMMARY)} == {"other0", "other1"}
    assert not (out / LOCK).exists()

    # a lock from another machine is never guessed about
    (out / LOCK).write_text(json.dumps({"pid": 1, "host": "elsewhere.example", "run_id": "x"}))
    assert main(["locate", str(second), "--out", str(out), "--vlm", SIM, "--quiet"]) == 2
    err = _one_line_error(capsys.readouterr().err)
    assert "elsewhere.example" in err and str(out / LOCK) in err
    assert (out / LOCK).exists()


def test_the_lock_is_refused_to_a_live_holder_in_this_process(tmp_path):
    from egoloc.errors import InputError

    held = BatchLock(tmp_path, "run-a")
    held.acquire()
    try:
        with pytest.raises(InputError, match="another batch"):
            BatchLock(tmp_path, "run-b").acquire()
    finally:
        held.release()
    assert not (tmp_path / LOCK).exists()
    assert not [p.name for p in tmp_path.iterdir()]      # no temporaries either


# ---- a summary of every finished clip, however the batch stops --------------------------------

def _start(cmd: list[str], env: dict) -> subprocess.Popen:
    # Ctrl-C as a terminal delivers it (to the whole process group); the child gets the default
    # SIGINT handling a background job would not
    return subprocess.Popen(cmd, env=env, start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


def _check_summary_lists_every_finished_clip(out: Path) -> int:
    finished = {d.name: read_json(d / RESULT)["status"] for d in out.iterdir() if (d / RESULT).exists()}
    rows = {r["clip"]: r for r in read_summary(out / SUMMARY)}
    missing = set(finished) - set(rows)
    assert not missing, f"finished clips missing from summary.csv: {missing}"
    for name, status in finished.items():
        assert rows[name]["status"] == status
    log = (out / LOG).read_text() if finished else ""
    for name in finished:
        assert f"clip={name} " in log, (name, log)
    assert not (out / LOCK).exists()
    return len(finished)


def test_ctrl_c_before_the_first_clip_finishes_leaves_a_summary(tmp_path):
    from vlm_server import FakeOpenAI, completion

    data = tmp_path / "data"
    tiny_dataset(data, 2, seed=6)
    out = tmp_path / "out"
    arrivals = []

    def slow(body):
        arrivals.append(time.monotonic())
        r = completion("1")
        r.delay_s = 1.0
        return r

    with FakeOpenAI(responder=slow) as server:
        p = _start(_cmd(data, out, "--vlm", "openai:gpt-4o", "--base-url", server.url, "--quiet", "--no-report"),
                   _env(tmp_path, OPENAI_API_KEY="sk-test-early"))
        deadline = time.time() + 60
        while time.time() < deadline and p.poll() is None and not arrivals:
            time.sleep(0.02)
        assert p.poll() is None and arrivals
        os.killpg(p.pid, signal.SIGINT)
        _, err = p.communicate(timeout=30)
    assert p.returncode == 130, err[-2000:]
    assert "Traceback" not in err
    assert not list(out.glob(f"*/{RESULT}"))
    assert read_summary(out / SUMMARY) == []             # the header: a summary of no finished clip
    assert not (out / LOCK).exists()


def test_ctrl_c_at_random_moments_never_hides_a_finished_clip(tmp_path):
    """10 batches of three tiny clips, each interrupted with SIGINT at a random moment after it
    started (half of them with --jobs 2): every clip whose result.json is on disk is in summary.csv
    with the same status, and in batch.log."""
    data = tmp_path / "data"
    tiny_dataset(data, 3, seed=7)
    rng = random.Random(30)
    env = _env(tmp_path)
    listed, codes = 0, []
    for run in range(10):
        out = tmp_path / f"out{run}"
        jobs = "2" if run % 2 else "1"
        p = _start(_cmd(data, out, "--vlm", SIM, "--quiet", "--no-report", "--jobs", jobs), env)
        deadline = time.time() + 60
        while time.time() < deadline and p.poll() is None and not (out / LOCK).exists():
            time.sleep(0.005)
        time.sleep(rng.uniform(0.0, 2.5 if jobs == "1" else 5.0))
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGINT)
        _, err = p.communicate(timeout=60)
        codes.append(p.returncode)
        assert p.returncode in (0, 130), err[-2000:]
        assert "Traceback" not in err, err[-2000:]
        listed += _check_summary_lists_every_finished_clip(out)
    assert 130 in codes                                  # the interrupts did land mid-batch
    assert listed > 0


def test_ctrl_c_as_the_program_ends_keeps_its_exit_status(tmp_path):
    """A Ctrl-C once the work is done (here: sent from an atexit handler, in Python's teardown,
    with worker threads of OpenCV and MediaPipe alive) neither kills the process nor prints a
    traceback: the exit status is the run's own."""
    code = ("import atexit, os, signal, sys\n"
            "def late():\n"
            "    os.kill(os.getpid(), signal.SIGINT)\n"
            "atexit.register(late)\n"
            "sys.argv = ['egoloc', 'methods']\n"
            "from egoloc.cli import run\n"
            "run()\n")
    done = subprocess.run([sys.executable, "-c", code], env=_env(tmp_path), capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, (done.returncode, done.stderr[-2000:])
    assert "Traceback" not in done.stderr and "KeyboardInterrupt" not in done.stderr, done.stderr


# ---- a lost worker loses only its clip ---------------------------------------------------------

def test_a_worker_that_dies_costs_only_its_item():
    got, lost = {}, []
    execute(die_on_three, [1, 2, 3, 4, 5], got.__setitem__, jobs=2, on_error=lambda i, e: e,
            on_lost=lambda i, how: lost.append((i, how)))
    assert {i: got[i] for i in (0, 1, 3, 4)} == {0: 10, 1: 20, 3: 40, 4: 50}
    assert isinstance(got[2], WorkerLost) and "SIGKILL" in str(got[2])
    assert lost == [(2, "killed by SIGKILL")]             # retried once, then recorded


def test_kill_9_of_a_worker_mid_batch_reruns_its_clip_and_the_batch_finishes(tmp_path):
    import psutil

    from vlm_server import FakeOpenAI, completion

    data = tmp_path / "data"
    tiny_dataset(data, 4, seed=8)
    out = tmp_path / "out"
    arrivals = []

    def slow(body):
        arrivals.append(time.monotonic())
        r = completion("1")
        r.delay_s = 0.3
        return r

    with FakeOpenAI(responder=slow) as server:
        p = _start(_cmd(data, out, "--vlm", "openai:gpt-4o", "--base-url", server.url, "--quiet", "--no-report",
                        "--jobs", "2"), _env(tmp_path, OPENAI_API_KEY="sk-test-kill"))
        deadline = time.time() + 90
        while time.time() < deadline and p.poll() is None and not arrivals:
            time.sleep(0.02)
        assert p.poll() is None and arrivals
        workers = [c for c in psutil.Process(p.pid).children() if "resource_tracker" not in " ".join(c.cmdline())]
        assert len(workers) == 2
        workers[0].kill()                                # kill -9 of one worker, mid-clip
        _, err = p.communicate(timeout=180)
    assert p.returncode == 0, err[-2000:]
    assert "worker process was lost (killed by SIGKILL)" in err and "Traceback" not in err
    rows = read_summary(out / SUMMARY)
    assert sorted(r["clip"] for r in rows) == [f"clip{i:03d}" for i in range(4)]
    assert all(r["status"] == "ok" for r in rows), rows


# ---- --clip-timeout ----------------------------------------------------------------------------

def test_an_item_past_its_time_limit_fails_alone():
    got = {}
    t0 = time.monotonic()
    execute(sleep_then_echo, [0.1, 60.0, 0.2], got.__setitem__, jobs=1, timeout_s=3.0, on_error=lambda i, e: e)
    assert time.monotonic() - t0 < 40
    assert got[0] == 0.1 and got[2] == 0.2
    assert isinstance(got[1], ItemTimeout) and "3 s" in str(got[1])


def test_clip_timeout_records_the_slow_clip_as_an_error_and_goes_on(tmp_path):
    from vlm_server import FakeOpenAI, completion

    data = tmp_path / "data"
    tiny_dataset(data, 2, seed=9)
    out = tmp_path / "out"
    arrivals = []

    def first_hangs(body):
        arrivals.append(time.monotonic())
        r = completion("1")
        r.delay_s = 400.0 if len(arrivals) == 1 else 0.0
        return r

    with FakeOpenAI(responder=first_hangs) as server:
        t0 = time.monotonic()
        done = subprocess.run(_cmd(data, out, "--vlm", "openai:gpt-4o", "--base-url", server.url, "--quiet",
                                   "--no-report", "--clip-timeout", "40", "--timeout", "500"),
                              env=_env(tmp_path, OPENAI_API_KEY="sk-test-timeout"), capture_output=True, text=True,
                              timeout=500)
        took = time.monotonic() - t0
    # 40 s: >10x what the good clip needs on an idle 2-core machine, so a loaded one still finishes it
    assert done.returncode == 1, done.stderr[-2000:]
    assert took < 300                                    # not waiting for the hung answer (400 s)
    rows = {r["clip"]: r for r in read_summary(out / SUMMARY)}
    assert rows["clip000"]["status"] == "error" and "timed out" in rows["clip000"]["message"]
    assert "--clip-timeout" in rows["clip000"]["message"]
    assert read_json(out / "clip000" / RESULT)["status"] == "error"
    assert rows["clip001"]["status"] == "ok"


@pytest.mark.parametrize("bad", ["0", "-1", "nan", "inf"])
def test_clip_timeout_must_be_a_positive_number(tmp_path, capsys, bad):
    tiny_clip(tmp_path / "c", 1)
    assert main(["locate", str(tmp_path / "c"), "--out", str(tmp_path / "o"), "--vlm", SIM,
                 "--clip-timeout", bad]) == 2
    assert "--clip-timeout" in _one_line_error(capsys.readouterr().err)


# ---- only regular files are read ---------------------------------------------------------------

def _fifo_clips(root: Path) -> None:
    tiny_clip(root / "good", 1)
    tiny_clip(root / "fifo_json", 2)
    (root / "fifo_json" / "clip.json").unlink()
    os.mkfifo(root / "fifo_json" / "clip.json")
    tiny_clip(root / "fifo_frame", 3)
    (root / "fifo_frame" / "color" / "000004.png").unlink()
    os.mkfifo(root / "fifo_frame" / "color" / "000004.png")
    os.mkfifo(root / "fifo_video.mp4")                   # a video that is a FIFO


def test_a_fifo_is_refused_with_one_line_naming_it(tmp_path, capsys):
    _fifo_clips(tmp_path)
    for name, path in (("fifo_json", "fifo_json/clip.json"), ("fifo_frame", "fifo_frame/color/000004.png"),
                       ("fifo_video.mp4", "fifo_video.mp4")):
        rc = main(["locate", str(tmp_path / name), "--out", str(tmp_path / f"o_{name}"), "--vlm", SIM, "--quiet"])
        err = _one_line_error(capsys.readouterr().err)
        assert rc == 2 and path in err and "FIFO" in err


def test_a_parallel_batch_with_fifos_ends(tmp_path):
    data = tmp_path / "data"
    _fifo_clips(data)
    out = tmp_path / "out"
    done = subprocess.run(_cmd(data, out, "--vlm", SIM, "--quiet", "--no-report", "--jobs", "2"),
                          env=_env(tmp_path), capture_output=True, text=True, timeout=120)
    assert done.returncode == 1, done.stderr[-2000:]
    rows = {r["clip"]: r for r in read_summary(out / SUMMARY)}
    assert rows["good"]["status"] == "ok"
    for name, path in (("fifo_json", "fifo_json/clip.json"), ("fifo_frame", "fifo_frame/color/000004.png"),
                       ("fifo_video", "fifo_video.mp4")):
        assert rows[name]["status"] == "error" and "FIFO" in rows[name]["message"], rows[name]
        assert path in rows[name]["message"]


# ---- any file name the OS allows ---------------------------------------------------------------

@pytest.mark.parametrize("jobs", ["1", "2"])
def test_latin1_named_clip_video_and_frames_run_like_the_others(tmp_path, jobs):
    import cv2
    import numpy as np

    data = tmp_path / "data"
    tiny_clip(data / "a_good", 1)
    tiny_clip(tmp_path / "tmp", 2)
    os.rename(tmp_path / "tmp", os.path.join(data, LATIN1))       # a clip folder named caf\xe9
    tiny_clip(tmp_path / "tmp", 5)
    os.rename(tmp_path / "tmp", os.path.join(data, os.fsdecode(b"clip\xff\xfe")))   # not UTF-8, not Latin-1 text
    tiny_clip(data / "z_good", 3)
    frames = data / "frames"                                      # frame files named fr\xe9_000000.png
    tiny_clip(frames, 4)
    for sub in ("color", "masks"):
        for f in sorted((frames / sub).iterdir()):
            os.rename(f, os.path.join(f.parent, os.fsdecode(b"fr\xe9_") + f.name))
    video = os.path.join(data, os.fsdecode(b"vid\xe9.mp4"))       # a video named vid\xe9.mp4
    w = cv2.VideoWriter(str(tmp_path / "v.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 5.0, (64, 48))
    for i in range(12):
        w.write(np.full((48, 64, 3), 20 * i, np.uint8))
    w.release()
    os.rename(tmp_path / "v.mp4", video)
    Path(os.path.join(data, os.fsdecode(b"vid\xe9.annotation.json"))).write_text(
        '{"contact_frame": 3, "separation_frame": 8}')

    out = tmp_path / "out"
    done = subprocess.run(_cmd(data, out, "--vlm", SIM, "--quiet", "--jobs", jobs), env=_env(tmp_path),
                          capture_output=True, text=True, timeout=180)
    assert "Traceback" not in done.stderr and "internal error" not in done.stdout + done.stderr, done.stderr
    rows = {r["clip"]: r for r in read_summary(out / SUMMARY)}
    shown = "caf\\xe9"                                            # docs/inputs.md: the byte escaped
    assert set(rows) == {"a_good", shown, "clip\\xff\\xfe", "z_good", "frames", "vid\\xe9"}, rows
    for name in ("a_good", shown, "clip\\xff\\xfe", "z_good", "frames"):
        assert rows[name]["status"] == "ok", rows[name]
    assert rows["vid\\xe9"]["status"] == "no_hand"                # a plain grey video: it ran, no hand in it
    folder = read_json(out / shown / RESULT)
    assert folder["clip"] == shown and folder["status"] == "ok"
    res = read_json(out / "frames" / RESULT)
    assert res["contact_file"].startswith("fr\\xe9_")
    log = (out / LOG).read_text(encoding="utf-8")                 # valid UTF-8 throughout
    assert "caf\\\\xe9" in log                                    # JSON-quoted, as names with a backslash are
    assert done.returncode == 0, done.stderr[-2000:]


def test_clip_timeout_is_never_applied_to_a_person_answering(tmp_path, monkeypatch):
    """--vlm human with a time limit far shorter than the person takes: a warning says it does not
    apply, and both clips finish with the person's answers (none is stopped as timed out)."""
    import io

    from test_human import Person

    data = tmp_path / "data"
    tiny_dataset(data, 2, seed=10)
    err = io.StringIO()

    class SlowPerson(Person):
        def readline(self, *a):
            time.sleep(0.4)                              # thinks longer than --clip-timeout allows a clip
            return super().readline(*a)

    monkeypatch.setattr("sys.stdin", SlowPerson(err, lambda n: "1"))
    monkeypatch.setattr("sys.stderr", err)
    t0 = time.monotonic()
    rc = main(["locate", str(data), "--out", str(tmp_path / "o"), "--vlm", "human", "--no-cache", "--no-report",
               "--clip-timeout", "0.2"])
    assert rc == 0, err.getvalue()[-2000:]
    assert time.monotonic() - t0 > 0.4                  # the person was waited for
    assert "--clip-timeout does not apply to --vlm human" in err.getvalue()
    rows = read_summary(tmp_path / "o" / SUMMARY)
    assert [r["status"] for r in rows] == ["ok", "ok"], rows
    assert not any("timed out" in r["message"] for r in rows)
