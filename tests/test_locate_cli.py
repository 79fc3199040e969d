"""`egoloc locate`: the docs/formats.md contract -- one clip -> DIR/result.json, several -> per-clip
folders + summary.csv, plain videos in 2D, bad input -> one line and exit 2, progress on stderr
(silenced by --quiet), a short summary on stdout, the in-contact segment as an mp4."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from batch_helpers import tiny_clip
from egoloc.runner import RESULT, SUMMARY, read_summary
from egoloc.cache import read_json
from egoloc.cli import main

SIM = "sim:tau=0,lapse=0"
SCHEMA = {"clip": str, "method": str, "vlm": str, "simulated": bool, "status": str, "fps": float,
          "num_frames": int, "vlm_calls": int, "trials": list, "provenance": dict}


def _video(path: Path, frames: int = 12, size=(64, 48), fps: float = 10.0) -> Path:
    import cv2

    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, size)
    for i in range(frames):
        img = np.full((size[1], size[0], 3), 90, np.uint8)
        img[10:30, 4 + 3 * i: 14 + 3 * i] = (30, 200, 90)
        w.write(img)
    w.release()
    return path


def test_one_clip_writes_result_and_report(tmp_path, capsys):
    clip = tiny_clip(tmp_path / "kitchen", 3)
    out = tmp_path / "out"
    rc = main(["locate", str(clip), "--out", str(out), "--vlm", SIM, "--grid", "3", "--trials", "2",
               "--sampling", "adaptive"])     # --grid sizes the adaptive/paper grids
    assert rc == 0
    res = read_json(out / RESULT)
    for k, t in SCHEMA.items():
        assert isinstance(res[k], t), k
    ann = json.loads((clip / "annotation.json").read_text())
    assert res["clip"] == "kitchen" and res["simulated"] is True and res["status"] == "ok"
    assert res["provenance"]["params"]["n_adj"] == 3 and len(res["trials"]) == 2
    # 3x3 grids of distinct pictures (this noiseless clip's near-still frames count as repeats)
    assert all(len(set(r["grid_frames"])) == len(r["grid_frames"]) <= 9 for t in res["trials"] for r in t["rounds"])
    assert any(len(r["grid_frames"]) > 4 for t in res["trials"] for r in t["rounds"])
    # a perfect observer finds the true frames whenever its grid showed them
    for ev in ("contact", "separation"):
        if any(r["grid_contains_truth"] for t in res["trials"] for r in t["rounds"] if r["event"] == ev):
            assert res[f"{ev}_frame"] == ann[f"{ev}_frame"]
    assert res["contact_time_s"] == pytest.approx(res["contact_frame"] / res["fps"])
    page = (out / "report.html").read_text()
    assert "SIMULATED" in page and "data:image/png;base64," in page
    assert not (out / SUMMARY).exists()                       # one clip: no batch layout
    cap = capsys.readouterr()
    assert cap.out.strip().startswith("kitchen: ok contact=")
    assert "[1/1] kitchen: computed ok" in cap.err                # progress on stderr, one line per clip
    assert "kitchen: track (2d, 20 frames" in cap.err and "kitchen: localize (egoloc" in cap.err   # stages


def test_several_clips_and_globs_use_the_batch_layout(tmp_path, capsys):
    for i in range(3):
        tiny_clip(tmp_path / "clips" / f"c{i}", 10 + i)
    out = tmp_path / "out"
    rc = main(["locate", str(tmp_path / "clips" / "c*"), "--out", str(out), "--vlm", SIM, "--quiet", "--no-report"])
    assert rc == 0
    rows = read_summary(out / SUMMARY)
    assert [r["clip"] for r in rows] == ["c0", "c1", "c2"]
    assert list(rows[0]) == ["clip", "status", "frames", "seconds", "calls", "cost", "contact_frame",
                             "separation_frame", "contact_time_s", "separation_time_s", "action", "message",
                             "image_tokens_gpt4o", "usd_gpt4o_est", "usd_gpt4o_mini_est", "contact_timecode",
                             "separation_timecode"]                     # new columns go last
    for r in rows:
        res = read_json(out / r["clip"] / RESULT)
        assert int(r["frames"]) == res["num_frames"] == 20 and r["status"] == res["status"]
        assert not (out / r["clip"] / "report.html").exists()   # --no-report
    assert capsys.readouterr().err == ""


def test_plain_video_runs_in_2d_and_segment_mp4(tmp_path):
    import cv2

    video = _video(tmp_path / "phone.mp4")
    out = tmp_path / "out"
    assert main(["locate", str(video), "--out", str(out), "--vlm", "heuristic", "--quiet", "--segment-mp4"]) in (0,)
    res = read_json(out / RESULT)
    assert res["clip"] == "phone" and res["mode"] == "2d" and res["num_frames"] == 12
    assert res["fps"] == pytest.approx(10.0)
    # the segment: contact..separation inclusive, when both were found
    if res["contact_frame"] is not None and res["separation_frame"] is not None:
        cap = cv2.VideoCapture(str(out / "segment.mp4"))
        n = 0
        while cap.read()[0]:
            n += 1
        assert n == res["separation_frame"] - res["contact_frame"] + 1
    else:
        assert not (out / "segment.mp4").exists()


def test_segment_mp4_has_the_in_contact_frames(tmp_path):
    import cv2

    clip = tiny_clip(tmp_path / "c", 4)
    out = tmp_path / "out"
    assert main(["locate", str(clip), "--out", str(out), "--vlm", SIM, "--quiet", "--segment-mp4"]) == 0
    res = read_json(out / RESULT)
    cap = cv2.VideoCapture(str(out / "segment.mp4"))
    assert cap.get(cv2.CAP_PROP_FPS) == pytest.approx(5.0)
    n = 0
    while cap.read()[0]:
        n += 1
    assert n == res["separation_frame"] - res["contact_frame"] + 1 > 1


@pytest.mark.parametrize("argv, needle", [
    (["/nonexistent/clip"], "no such file"),
    (["{clip}", "--depth", "{tmp}"], "--depth and --intrinsics go together"),
    (["{clip}", "--vlm", "nonsense"], "unknown VLM backend"),
    (["{clip}", "--grid", "7"], "N_adj"),
    (["{clip}", "--jobs", "0"], "--jobs"),
    (["{clip}", "--ray-address", "x:1"], "--executor ray"),
    (["{clip}", "--method", "magic"], "invalid choice"),
    (["{tmp}/empty"], "holds no clips"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, argv, needle):
    clip = tiny_clip(tmp_path / "c", 1)
    (tmp_path / "empty").mkdir()
    argv = [a.format(clip=clip, tmp=tmp_path) for a in argv]
    try:
        rc = main(["locate", *argv, "--out", str(tmp_path / "out"), "--quiet"])
    except SystemExit as e:  # argparse's own usage errors
        rc = e.code
    err = capsys.readouterr().err
    assert rc == 2
    assert needle in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "out" / RESULT).exists()


def test_depth_and_intrinsics_make_a_plain_video_3d(tmp_path):
    import cv2

    video = _video(tmp_path / "rs.mp4", frames=8)
    depth = tmp_path / "depth"
    depth.mkdir()
    for i in range(8):
        cv2.imwrite(str(depth / f"{i:06d}.png"), np.full((48, 64), 800, np.uint16))
    intr = tmp_path / "intr.json"
    intr.write_text(json.dumps({"fx": 60.0, "fy": 60.0, "cx": 32.0, "cy": 24.0}))
    out = tmp_path / "out"
    rc = main(["locate", str(video), "--out", str(out), "--depth", str(depth), "--intrinsics", str(intr),
               "--vlm", "heuristic", "--quiet", "--no-report"])
    assert rc == 0
    assert read_json(out / RESULT)["mode"] == "3d"


def test_variable_frame_rate_times_in_result_and_summary(tmp_path):
    """A clip whose color.mp4 runs at 60 fps, then 4 fps: times are its timestamps, not frame / fps."""
    import shutil
    import sys

    import cv2

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from videos import write_video

    times = np.concatenate([np.arange(10) / 60.0, 9 / 60.0 + np.arange(1, 11) / 4.0])
    clips = []
    for k in range(2):
        c = tiny_clip(tmp_path / "clips" / f"v{k}", 40 + k)
        pngs = sorted((c / "color").iterdir())
        write_video(c / "color.mp4", len(pngs), size=(64, 48), times_s=times, gop=6, crf=10,
                    frame=lambda i, _s: cv2.imread(str(pngs[i]))[:, :, ::-1].copy())
        shutil.rmtree(c / "color")
        (c / "clip.json").write_text("{}")        # fps from the container
        clips.append(c)
    out = tmp_path / "out"
    assert main(["locate", str(tmp_path / "clips" / "v*"), "--out", str(out), "--vlm", SIM, "--quiet", "--no-report"]) == 0
    rows = {r["clip"]: r for r in read_summary(out / SUMMARY)}
    for c in clips:
        res = read_json(out / c.name / RESULT)
        for ev in ("contact", "separation"):
            f = res[f"{ev}_frame"]
            assert f is not None
            assert res[f"{ev}_time_s"] == pytest.approx(times[f], abs=1e-3)
            assert float(rows[c.name][f"{ev}_time_s"]) == pytest.approx(times[f], abs=1e-3)
        f = res["contact_frame"]
        assert f < 10 and abs(times[f] - f / res["fps"]) > 0.3    # in the 60-fps part frame / fps is wrong
