"""Dataset adapters: tiny fake RealSense and EgoPAT3D-DT-style recordings -> clip format v1."""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from egoloc.adapters import convert
from egoloc.adapters.common import parse_camera_info, read_annotation_table
from egoloc.adapters.realsense import load_in_place
from egoloc.cli import main
from egoloc.clip import Annotation, Interaction, load_annotation, load_clip
from egoloc.errors import InputError

W, H = 32, 24


def _frames(folder: Path, n: int, names=lambda i: f"{i:06d}.png", depth=False, size=(W, H)):
    folder.mkdir(parents=True, exist_ok=True)
    for i in range(n):
        if depth:
            img = np.full((size[1], size[0]), 500 + 10 * i, np.uint16)
        else:
            img = np.full((size[1], size[0], 3), (i * 20) % 255, np.uint8)
        cv2.imwrite(str(folder / names(i)), img)


def _realsense(root: Path, n=6, intr=None, names=lambda i: f"_Color_{i}.png") -> Path:
    _frames(root / "color", n, names)
    _frames(root / "depth", n, lambda i: f"_Depth_{i}.png", depth=True)
    (root / "intrinsics.json").write_text(json.dumps(intr or {
        "width": W, "height": H, "ppx": 16.0, "ppy": 12.0, "fx": 30.0, "fy": 31.0, "model": "brown_conrady",
        "coeffs": [0, 0, 0, 0, 0], "depth_scale": 0.00025, "fps": 5}))
    return root


def test_realsense_convert_natural_order_and_metadata(tmp_path):
    rec = _realsense(tmp_path / "rec", n=12)   # _Color_10 must come after _Color_9
    (rec / "annotation.json").write_text(json.dumps({"contact_frame": 2, "separation_frame": 9}))
    [clip] = convert("realsense", rec, tmp_path / "clip")
    assert (clip.num_frames, clip.width, clip.height, clip.fps) == (12, W, H, 5.0)
    assert clip.has_depth and clip.depth_scale == 0.00025
    assert clip.intrinsics.to_dict() == {"fx": 30.0, "fy": 31.0, "cx": 16.0, "cy": 12.0}
    d10 = cv2.imread(str(clip.depth_files[10]), cv2.IMREAD_UNCHANGED)
    assert int(d10[0, 0]) == 600                 # frame 10 in natural order, not lexicographic
    assert load_annotation(load_clip(tmp_path / "clip")) == Annotation(2, 9)


def test_realsense_ros_camera_info_yaml_and_folder_of_recordings(tmp_path):
    for name in ("a", "b"):
        rec = tmp_path / "src" / name
        _frames(rec / "rgb", 4)
        _frames(rec / "aligned_depth", 4, depth=True)
        (rec / "camera_info.yaml").write_text(
            "image_width: 32\nimage_height: 24\ncamera_matrix:\n  rows: 3\n  cols: 3\n"
            "  data: [40.0, 0, 15.5, 0, 41.0, 11.5, 0, 0, 1]\n")
    clips = convert("realsense", tmp_path / "src", tmp_path / "out", fps=30.0)
    assert [c.name for c in clips] == ["a", "b"]
    assert clips[0].intrinsics.fx == 40.0 and clips[0].intrinsics.cy == 11.5
    assert clips[0].depth_scale == 0.001         # D435i default when the file does not say


def test_realsense_in_place(tmp_path):
    rec = _realsense(tmp_path / "rec", n=5)
    clip = load_in_place(rec)
    assert clip.num_frames == 5 and clip.has_depth and clip.fps == 5.0
    frames = dict(clip.iter_frames())
    assert frames[4].shape == (H, W, 3)


@pytest.mark.parametrize("breakage, message", [
    ("no_color", "no colour frames"),
    ("unaligned", "aligned"),
    ("count", "depth frames but"),
    ("no_fps", "frame rate unknown"),
    ("no_intr", "without colour intrinsics"),
    ("rgb_depth", "uint16"),
])
def test_realsense_bad_layouts(tmp_path, breakage, message):
    rec = tmp_path / "rec"
    if breakage == "no_color":
        _frames(rec / "depth", 3, depth=True)
    else:
        _realsense(rec, n=4)
    if breakage == "unaligned":
        _frames(rec / "depth", 4, lambda i: f"_Depth_{i}.png", depth=True, size=(16, 12))
    elif breakage == "count":
        (rec / "depth" / "_Depth_3.png").unlink()
    elif breakage == "no_fps":
        (rec / "intrinsics.json").write_text(json.dumps({"fx": 1.0, "fy": 1.0, "cx": 1.0, "cy": 1.0}))
    elif breakage == "no_intr":
        (rec / "intrinsics.json").unlink()
    elif breakage == "rgb_depth":
        _frames(rec / "depth", 4, lambda i: f"_Depth_{i}.png")
    kw = {"fps": 30.0} if breakage == "no_intr" else {}
    with pytest.raises(InputError, match=message):
        convert("realsense", rec, tmp_path / "out", **kw)


def _egopat(root: Path) -> Path:
    # scene 1, recording bathroomCabinet_1, two DT sequences: one as a video, one as frames with depth
    seq_a = root / "1" / "bathroomCabinet_1" / "clip_000"
    seq_a.mkdir(parents=True)
    vw = cv2.VideoWriter(str(seq_a / "rgb_video.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 30.0, (W, H))
    for i in range(10):
        vw.write(np.full((H, W, 3), i * 20, np.uint8))
    vw.release()
    seq_b = root / "1" / "bathroomCabinet_1" / "clip_001"
    _frames(seq_b / "rgb", 8)
    _frames(seq_b / "depth", 8, depth=True)
    (root / "intrinsics.json").write_text(json.dumps({"fx": 20.0, "fy": 20.0, "cx": 16.0, "cy": 12.0}))
    (root / "annotations.csv").write_text(
        "sequence,contact_frame,separation_frame\n"
        "1/bathroomCabinet_1/clip_000,2,7\n1/bathroomCabinet_1/clip_001,1,5\n")
    return root


def test_egopat3d_convert(tmp_path):
    clips = convert("egopat3d", _egopat(tmp_path / "src"), tmp_path / "out")
    names = [c.name for c in clips]
    assert names == ["1__bathroomCabinet_1__clip_000", "1__bathroomCabinet_1__clip_001"]
    a, b = clips
    assert a.num_frames == 10 and not a.has_depth and a.fps == pytest.approx(30.0)
    assert b.num_frames == 8 and b.has_depth and b.fps == 30.0 and b.intrinsics.fx == 20.0
    assert load_annotation(a) == Annotation(2, 7) and load_annotation(b) == Annotation(1, 5)


def test_egopat3d_txt_and_json_tables(tmp_path):
    t = tmp_path / "a.txt"
    t.write_text("# seq contact separation\nclip_000 3 9\nclip_001, 1, 4\n")
    assert read_annotation_table(t) == {"clip_000": [Interaction(None, 3, 9)], "clip_001": [Interaction(None, 1, 4)]}
    j = tmp_path / "a.json"
    j.write_text(json.dumps({"x": {"contact_frame": 1, "separation_frame": 2}, "y": [4, 6],
                             "z": [{"hand": "L", "contact": 1, "separation": 3}, {"hand": "right", "contact": 2,
                                                                                  "separation": 5}], "e": []}))
    assert read_annotation_table(j) == {"x": [Interaction(None, 1, 2)], "y": [Interaction(None, 4, 6)],
                                        "z": [Interaction("left", 1, 3), Interaction("right", 2, 5)], "e": []}
    t.write_text("clip_000 3 9 right\nclip_000 10 12 right\n")
    assert read_annotation_table(t) == {"clip_000": [Interaction("right", 3, 9), Interaction("right", 10, 12)]}


@pytest.mark.parametrize("breakage, message", [
    ("missing_entry", "no contact/separation annotation"),
    ("extra_entry", "missing sequence"),
    ("bad_order", "must come after"),
    ("out_of_range", "outside the clip"),
    ("empty", "no sequences"),
])
def test_egopat3d_bad_layouts(tmp_path, breakage, message):
    src = _egopat(tmp_path / "src")
    lines = ["sequence,contact_frame,separation_frame",
             "1/bathroomCabinet_1/clip_000,2,7", "1/bathroomCabinet_1/clip_001,1,5"]
    if breakage == "missing_entry":
        lines.pop()
    elif breakage == "extra_entry":
        lines.append("9/nowhere,1,2")
    elif breakage == "bad_order":
        lines[2] = "1/bathroomCabinet_1/clip_001,5,1"
    elif breakage == "out_of_range":
        lines[2] = "1/bathroomCabinet_1/clip_001,1,50"
    (src / "annotations.csv").write_text("\n".join(lines) + "\n")
    if breakage == "empty":
        src = tmp_path / "empty"
        src.mkdir()
    with pytest.raises(InputError, match=message):
        convert("egopat3d", src, tmp_path / "out")


def test_camera_info_forms():
    ros = parse_camera_info({"width": 640, "height": 480, "K": [600, 0, 320, 0, 601, 240, 0, 0, 1]}, "x")
    assert ros.intrinsics.fy == 601 and ros.width == 640
    nested = parse_camera_info({"color": {"fx": 1, "fy": 2, "ppx": 3, "ppy": 4}, "depth_units": 0.0001}, "x")
    assert nested.intrinsics.cx == 3 and nested.depth_scale == 0.0001
    with pytest.raises(InputError):
        parse_camera_info({"K": [1, 2, 3]}, "x")


def test_convert_reads_frames_whose_names_are_not_utf8(tmp_path, capsys):
    """A recording whose folder and frame files are named with Latin-1 bytes converts (OpenCV's own
    file opening cannot take such names); a colour frame that is a FIFO is refused naming it."""
    import os

    rec = _realsense(tmp_path / "rec", n=4)
    for sub in ("color", "depth"):
        for f in sorted((rec / sub).iterdir()):
            os.rename(f, os.path.join(f.parent, os.fsdecode(b"\xe9t\xe9") + f.name))
    latin = Path(os.path.join(tmp_path, os.fsdecode(b"r\xe9c")))
    os.rename(rec, latin)
    assert main(["convert", "--from", "realsense", str(latin), str(tmp_path / "clip")]) == 0, capsys.readouterr()
    capsys.readouterr()
    clip = load_clip(tmp_path / "clip")
    assert clip.num_frames == 4 and clip.has_depth and (clip.width, clip.height) == (W, H)

    fifo = sorted((latin / "color").iterdir())[-1]           # not the first: that one is read for its size
    fifo.unlink()
    os.mkfifo(fifo)
    assert main(["convert", "--from", "realsense", str(latin), str(tmp_path / "clip2")]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "FIFO" in err and "Traceback" not in err, err


def test_convert_cli(tmp_path, capsys):
    rec = _realsense(tmp_path / "rec", n=4)
    assert main(["convert", "--from", "realsense", str(rec), str(tmp_path / "clip")]) == 0
    assert "4 frames" in capsys.readouterr().out
    assert main(["convert", "--from", "realsense", str(tmp_path / "nope"), str(tmp_path / "c2")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no such folder" in err
    assert main(["convert", "--from", "realsense", str(rec), str(tmp_path / "clip")]) == 2  # not empty


def test_egopat3d_several_rows_per_sequence(tmp_path):
    src = _egopat(tmp_path / "src")
    (src / "annotations.csv").write_text(
        "sequence,hand,contact_frame,separation_frame,object\n"
        "1/bathroomCabinet_1/clip_000,right,5,9,cup\n1/bathroomCabinet_1/clip_000,left,1,4,\n"
        "1/bathroomCabinet_1/clip_000,right,2,5,\n1/bathroomCabinet_1/clip_001,,,\n")
    a, b = convert("egopat3d", src, tmp_path / "out")
    ann = load_annotation(a)
    assert (ann.contact_frame, ann.separation_frame) == (1, 4)          # the first interaction's
    assert ann.all_interactions() == (Interaction("left", 1, 4), Interaction("right", 2, 5),
                                      Interaction("right", 5, 9, "cup"))
    assert load_annotation(b) == Annotation(None, None, ())              # annotated: no interaction
    assert json.loads((tmp_path / "out" / b.name / "annotation.json").read_text())["interactions"] == []


@pytest.mark.parametrize("rows, message", [
    ("clip_000,right,2,6\nclip_000,right,4,8\n", "right hand overlap"),
    ("clip_000,,2,4\nclip_000,left,5,8\n", "each needs a hand"),
    ("clip_000,both,2,4\n", "unknown hand 'both'"),
    ("clip_000,right,2,x\n", "integer"),
    ("clip_000,right,2,30\n", "outside"),
])
def test_interaction_tables_are_checked(tmp_path, rows, message):
    src = _egopat(tmp_path / "src")
    (src / "annotations.csv").write_text("sequence,hand,contact,separation\n" + rows + "clip_001,right,1,5\n")
    with pytest.raises(InputError, match=message):
        convert("egopat3d", src, tmp_path / "out")


def test_plain_csv_table_of_videos_and_frame_folders(tmp_path, capsys):
    root = tmp_path / "rec"
    (root / "kitchen").mkdir(parents=True)
    vw = cv2.VideoWriter(str(root / "kitchen" / "take01.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 15.0, (W, H))
    for i in range(20):
        vw.write(np.full((H, W, 3), i * 10, np.uint8))
    vw.release()
    _frames(root / "desk", 6)
    table = root / "interactions.csv"
    table.write_text("sequence,hand,contact,separation\n"
                     "kitchen/take01.mp4,right,2,9\nkitchen/take01.mp4,left,5,15\nkitchen/take01.mp4,right,12,19\n"
                     "desk,,1,4\n")
    assert main(["convert", "--from", "csv", str(table), str(tmp_path / "out"), "--fps", "10"]) == 0
    take = load_clip(tmp_path / "out" / "kitchen__take01")
    assert take.num_frames == 20 and take.fps == 10.0
    assert [(i.hand, i.contact_frame) for i in load_annotation(take).all_interactions()] == \
        [("right", 2), ("left", 5), ("right", 12)]
    assert load_annotation(load_clip(tmp_path / "out" / "desk")) == Annotation(1, 4)   # one row, no hand
    capsys.readouterr()
    # a frame folder needs a rate; a missing recording is named
    assert main(["convert", "--from", "csv", str(table), str(tmp_path / "o2")]) == 2
    assert "--fps" in capsys.readouterr().err
    table.write_text("sequence,hand,contact,separation\nnope.mp4,right,1,2\n")
    assert main(["convert", "--from", "csv", str(table), str(tmp_path / "o3")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "nope.mp4" in err and "neither a video" in err
