"""Progress on stderr: one bar per batch on a terminal, one plain line per clip elsewhere, never
interleaved by parallel workers, and no native log lines from MediaPipe."""
from __future__ import annotations

import io
import re
import subprocess
import sys

import pytest

from egoloc.runner import ClipOutcome, Progress
from egoloc.cli import main
from batch_helpers import tiny_clip

SIM = "sim:tau=0,lapse=0"


class Terminal(io.StringIO):
    def isatty(self):
        return True


def _outcome(i, status="ok"):
    return ClipOutcome(clip=f"c{i}", status=status, action="computed" if status != "error" else "error",
                       message="boom" if status == "error" else "", seconds=0.5, contact_frame=3, separation_frame=9)


def test_plain_lines_when_not_a_terminal():
    s = io.StringIO()
    p = Progress(3, stream=s)
    assert not p.bar
    for i, st in enumerate(["ok", "error", "no_contact"]):
        p.for_clip(f"c{i}").stage("track (2d, 20 frames, 64x48)")   # a batch: stages print nothing
        p.for_clip(f"c{i}")("track", 10, 20)
        p.clip_done(_outcome(i, st))
    p.close()
    lines = s.getvalue().splitlines()
    assert len(lines) == 3
    assert re.match(r"\[1/3\] c0: computed ok contact=3 separation=9 \(0\.5s\) \[elapsed 0:00, ETA 0:00\]$", lines[0])
    assert re.match(r"\[2/3\] c1: error \(0\.5s\): boom \[elapsed", lines[1])     # no "error error contact=-"
    assert lines[2].startswith("[3/3] c2: computed no_contact") and "ETA" not in lines[2]


def test_one_clip_shows_its_stages_as_lines():
    s = io.StringIO()
    p = Progress(1, stream=s, every_s=3600)
    st = p.for_clip("v")
    st.stage("track (2d, 900 frames, 640x480)")
    for i in range(1, 900):
        st("track", i, 900)                                          # throttled: no line per frame
    st.stage("localize (egoloc, heuristic)")
    p.clip_done(_outcome(0))
    lines = s.getvalue().splitlines()
    assert lines[:2] == ["  v: track (2d, 900 frames, 640x480)", "  v: localize (egoloc, heuristic)"]
    assert len(lines) == 3


def test_one_bar_on_a_terminal_with_rate_eta_and_status():
    t = Terminal()
    p = Progress(4, stream=t)
    assert p.bar
    p.for_clip("c0")("track", 5, 20)
    p.clip_done(_outcome(0))
    p.clip_done(_outcome(1, "error"))
    p.for_clip("c2").stage("localize (egoloc, sim)")
    text = t.getvalue()
    p.close()
    assert "c0: track 5/20" in text and "c2: localize" in text
    assert "2/4" in text and ("clip/s" in text or "s/clip" in text)
    assert re.search(r"<\d+:\d+", text)                               # tqdm's ETA
    assert "ok 1" in text and "error 1" in text
    assert "egoloc: c1: error (0.5s): boom" in text                 # failures are printed above the bar
    assert "[1/4]" not in text                                       # no plain lines on a terminal


def test_two_running_clips_show_their_stages_beside_the_bar():
    t = Terminal()
    p = Progress(3, stream=t)
    p.note("starting 2 worker processes")                    # before any worker reports
    assert "starting 2 worker processes" in t.getvalue()
    p.stage("c0", "track 5/20", line=False)
    p.stage("c1", "localize (egoloc, sim)", line=False)
    assert "c0: track 5/20 | c1: localize" in t.getvalue()
    p.clip_done(_outcome(0))
    p.stage("c0", "localize (egoloc, sim)", line=False)      # a worker's late line: the clip is done
    p.close()
    last = t.getvalue().split("\r")[-1]
    assert "c1: localize" in last and "c0:" not in last


def test_worker_processes_report_their_stages(tmp_path):
    from egoloc.runner import BatchOptions, run_batch
    from egoloc.localize import LocateConfig

    for i in range(2):
        tiny_clip(tmp_path / "clips" / f"c{i}", i)
    seen = []

    class Recorder(Progress):
        def stage(self, name, msg, line=True):
            seen.append((name, msg))
            super().stage(name, msg, line)

    t = Terminal()
    res = run_batch([str(tmp_path / "clips")], tmp_path / "o", LocateConfig(vlm=SIM),
                    BatchOptions(jobs=2, report=False), progress=Recorder(2, stream=t))
    assert res.exit_status == 0
    for c in ("c0", "c1"):                                    # each clip's stages, from its worker process
        mine = [m for n, m in seen if n == c]
        assert any(m.startswith("track (") for m in mine) and any(m.startswith("localize (") for m in mine), seen
    assert "c0: " in t.getvalue() and "c1: " in t.getvalue()


def test_parallel_workers_never_interleave(tmp_path, capfd):
    for i in range(3):
        tiny_clip(tmp_path / "clips" / f"c{i}", i)
    rc = main(["locate", str(tmp_path / "clips"), "--out", str(tmp_path / "o"), "--vlm", SIM, "--jobs", "2",
               "--no-report"])
    assert rc == 0
    err = capfd.readouterr().err.splitlines()
    assert err[0].startswith("egoloc: 3 clips -> ")
    body = err[1:]
    assert len(body) == 3, err
    assert all(re.match(r"\[\d/3\] c\d: computed \w+ contact=\S+ separation=\S+ \(\d+\.\ds\) \[elapsed", ln)
               for ln in body), body


def test_mediapipe_native_log_lines_are_silenced(tmp_path):
    pytest.importorskip("mediapipe")
    code = ("import numpy as np\n"
            "from egoloc.hands.mediapipe_hands import MediapipeDetector\n"
            "d = MediapipeDetector()\n"
            "for i in range(3): d.detect(np.zeros((96, 128, 3), np.uint8), i)\n"
            "d.close()\n"
            "import sys; print('python still writes', file=sys.stderr)\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert p.stderr.strip() == "python still writes", p.stderr
