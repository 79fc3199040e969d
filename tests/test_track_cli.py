"""`egoloc track` and `egoloc bench` end to end (exit codes, files, schemas)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from egoloc.cli import main


@pytest.fixture(scope="module")
def clip(synth_factory):
    return synth_factory(seed=1, ego_motion="strong", duration_s=2.0)


def test_track_writes_track_json_and_plot(clip, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["track", str(clip), "--out", str(out)]) == 0
    d = json.loads((out / "track.json").read_text())
    n = d["num_frames"]
    assert d["mode"] == "3d" and d["speed_unit"] == "m/s" and d["status"] == "ok"
    assert len(d["speed"]) == len(d["hand_px"]) == len(d["hand_world"]) == len(d["cam0_from_cam"]) == n
    assert np.array(d["cam0_from_cam"]).shape == (n, 4, 4)
    assert all(r is None or len(r) == 3 for r in d["hand_world"])
    png = (out / "speed.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 5000
    assert "status ok" in capsys.readouterr().out
    assert main(["track", str(clip), "--out", str(out), "--mode", "2d", "--hands", "masks"]) == 0
    d2 = json.loads((out / "track.json").read_text())
    assert d2["mode"] == "2d" and d2["speed_unit"] == "px/s" and d2["hand_world"] is None


def test_track_bad_input_exits_2(tmp_path, capsys):
    assert main(["track", str(tmp_path / "nope"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("egoloc: error:") and "\n" not in err


def test_track_rgb_only_video_refuses_3d_and_masks(tmp_path, capsys, demo_clips):
    assert main(["track", str(demo_clips[0]), "--out", str(tmp_path / "o"), "--mode", "3d"]) == 2
    assert "--mode 2d" in capsys.readouterr().err
    assert main(["track", str(demo_clips[0]), "--out", str(tmp_path / "o"), "--hands", "masks"]) == 2


def test_bench_writes_bench_json(tmp_path):
    out = tmp_path / "b"
    assert main(["bench", "--out", str(out), "--size", "160x120", "--frames", "45"]) == 0
    d = json.loads((out / "bench.json").read_text())
    assert d["frames"] == 45 and d["size"] == [160, 120] and d["video_duration_s"] == pytest.approx(1.5)
    assert set(d["stages_s"]) >= {"hands", "lift", "register", "speed"}
    assert d["track_s"] > 0 and d["decode_s"] > 0 and d["peak_rss_mb"] > 0
    # each stage runs within the track's wall time (threaded stages overlap, so they are not summed)
    assert all(d["stages_s"][k] <= d["track_s"] * 1.05 for k in ("hands", "lift", "register", "speed"))
    assert len(d["runs"]) == 1 and d["track_cpu_s"] > 0 and "loadavg_1m" in d["runs"][0]
    ref = d["machine"]["reference_s"]
    assert ref["before"] > 0 and ref["after"] > 0
    assert main(["bench", "--out", str(out), "--frames", "1"]) == 2


def test_bench_video_entry_times_a_real_video(tmp_path, demo_clips):
    out = tmp_path / "b"
    assert main(["bench", "--out", str(out), "--size", "160x120", "--frames", "45",
                 "--video", str(demo_clips[0])]) == 0
    d = json.loads((out / "bench.json").read_text())
    v = d["video"]
    assert v["size"] == [960, 540] and v["frames"] == 32 and v["mode"] == "2d" and v["hands"] == "mediapipe"
    assert v["decode_s"] > 0 and v["track_s"] > 0 and 0.5 < v["detection_rate"] <= 1.0
    assert {"hands", "register", "decode_in_track"} <= set(v["stages_s"])
    assert v["track_over_duration"] == pytest.approx(v["track_s"] / v["video_duration_s"], rel=1e-3)
    assert set(v["cpu_by_thread_s"]) == {"read", "detect", "register", "helpers_and_rest"}


def test_bench_reports_the_median_run_not_the_fastest(monkeypatch):
    import egoloc.motion as motion
    from egoloc.commands import bench

    walls = iter([0.30, 0.10, 0.20])

    class _Track:
        def __init__(self, s):
            self.s = s

    def fake(clip, **kw):
        import time

        s = next(walls)
        time.sleep(s)
        return _Track(s)

    monkeypatch.setattr(motion, "compute_track", fake)
    timing, tr = bench._timed_runs(None, 3)
    assert len(timing["runs"]) == 3 and tr.s == 0.20
    assert timing["track_s"] == sorted(r["wall_s"] for r in timing["runs"])[1]


def test_bench_refuses_a_bad_video_before_rendering(tmp_path, capsys):
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(b"not a video")
    assert main(["bench", "--out", str(tmp_path / "b"), "--video", str(bad)]) == 2
    assert "not a readable video" in capsys.readouterr().err
    assert not (tmp_path / "b" / "bench_clip").exists()
