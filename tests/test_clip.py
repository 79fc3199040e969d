"""Clip readers (format v1 directories and plain videos): good input loads and streams, each kind of
bad input stops with one InputError line that names the file and the problem."""
from __future__ import annotations

import json
import types
from pathlib import Path

import cv2
import numpy as np
import pytest

from egoloc.clip import Intrinsics, find_clips, load_annotation, load_clip
from egoloc.errors import InputError

W, H = 32, 24
INTR = {"fx": 30.0, "fy": 30.0, "cx": 15.5, "cy": 11.5}


def _frame(i: int, w: int = W, h: int = H) -> np.ndarray:
    """A distinct, codec-friendly RGB frame: a flat colour that changes with i."""
    img = np.zeros((h, w, 3), np.uint8)
    img[:] = (20 + 20 * i, 200 - 15 * i, 90)
    img[: h // 2, : w // 2] = (250, 250, 250)
    return img


def make_clip_dir(root: Path, n: int = 4, *, meta: dict | None = None, depth: int | None = None,
                  depth_size: tuple[int, int] | None = None, masks: bool = False) -> Path:
    root.mkdir(parents=True, exist_ok=True)
    (root / "color").mkdir()
    for i in range(n):
        cv2.imwrite(str(root / "color" / f"{i:06d}.png"), cv2.cvtColor(_frame(i), cv2.COLOR_RGB2BGR))
    if meta is None:
        meta = {"fps": 10.0, "width": W, "height": H, "intrinsics": INTR, "depth_scale": 0.001}
    if meta != "absent":
        (root / "clip.json").write_text(json.dumps(meta))
    if depth is not None:
        (root / "depth").mkdir()
        dw, dh = depth_size or (W, H)
        for i in range(depth):
            cv2.imwrite(str(root / "depth" / f"{i:06d}.png"), np.full((dh, dw), 500 + i, np.uint16))
    if masks:
        (root / "masks").mkdir()
        for i in range(n):
            m = np.zeros((H, W), np.uint8)
            m[i:i + 5, 3:9] = 255
            cv2.imwrite(str(root / "masks" / f"{i:06d}.png"), m)
    return root


def write_mp4(path: Path, n: int = 10, fps: float = 12.0) -> Path:
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (W * 2, H * 2))
    assert vw.isOpened()
    for i in range(n):
        vw.write(cv2.cvtColor(cv2.resize(_frame(i), (W * 2, H * 2), interpolation=cv2.INTER_NEAREST),
                              cv2.COLOR_RGB2BGR))
    vw.release()
    return path


def _error(fn, *a, **kw) -> str:
    with pytest.raises(InputError) as e:
        fn(*a, **kw)
    msg = str(e.value)
    assert "\n" not in msg
    return msg


# ---- good input --------------------------------------------------------------------------------

def test_frame_folder_clip_loads_with_depth_masks_and_intrinsics(tmp_path):
    p = make_clip_dir(tmp_path / "c", n=4, depth=4, masks=True)
    clip = load_clip(p)
    assert (clip.name, clip.num_frames, clip.fps, clip.width, clip.height) == ("c", 4, 10.0, W, H)
    assert clip.intrinsics == Intrinsics(**INTR) and clip.has_depth and clip.has_masks
    assert clip.duration_s == 0.4 and clip.time_of(3) == pytest.approx(0.3) and clip.time_of(None) is None
    d = clip.depth(2)
    assert d.dtype == np.float32 and d.shape == (H, W) and np.allclose(d, 0.502)
    m = clip.mask(1)
    assert m.dtype == bool and m.sum() == 30 and m[1, 3] and not m[0, 3]


def test_depth_zero_is_nan(tmp_path):
    p = make_clip_dir(tmp_path / "c", n=2, depth=2)
    d = np.full((H, W), 700, np.uint16)
    d[3, 4] = 0
    cv2.imwrite(str(p / "depth" / "000001.png"), d)
    z = load_clip(p).depth(1)
    assert np.isnan(z[3, 4]) and z[0, 0] == pytest.approx(0.7)


def test_iter_frames_streams_in_order(tmp_path):
    p = make_clip_dir(tmp_path / "c", n=5)
    clip = load_clip(p)
    it = clip.iter_frames()
    assert isinstance(it, types.GeneratorType)
    i, first = next(it)                         # the first frame arrives before the rest is decoded
    assert i == 0 and np.array_equal(first, _frame(0))
    rest = list(it)
    assert [k for k, _ in rest] == [1, 2, 3, 4]
    assert all(np.array_equal(f, _frame(k)) for k, f in rest)
    assert [k for k, _ in clip.iter_frames(2, 4)] == [2, 3]


def test_read_frames_returns_exactly_the_asked_frames(tmp_path):
    p = make_clip_dir(tmp_path / "c", n=6)
    clip = load_clip(p)
    got = clip.read_frames([4, 1, 4])
    assert sorted(got) == [1, 4]
    assert np.array_equal(got[1], _frame(1)) and np.array_equal(got[4], _frame(4))
    assert clip.read_frames([]) == {}
    assert np.array_equal(clip.frame(5), _frame(5))
    with pytest.raises(IndexError):
        clip.read_frames([6])


def test_plain_mp4_loads_with_fps_and_count(tmp_path):
    v = write_mp4(tmp_path / "kitchen.mp4", n=10, fps=12.0)
    clip = load_clip(v)
    assert (clip.name, clip.num_frames, clip.fps, clip.width, clip.height) == ("kitchen", 10, 12.0, 2 * W, 2 * H)
    assert not clip.has_depth and clip.mask(0) is None
    frames = list(clip.iter_frames())
    assert [i for i, _ in frames] == list(range(10))
    small = [cv2.resize(f, (W, H), interpolation=cv2.INTER_AREA) for _, f in frames]
    for i, f in enumerate(small):   # lossy codec: colours close to what was written, in order
        assert np.abs(f[H - 2, W - 2].astype(int) - _frame(i)[H - 2, W - 2]).max() < 25
    got = clip.read_frames([7, 2])
    assert sorted(got) == [2, 7]
    assert np.array_equal(got[7], frames[7][1]) and np.array_equal(got[2], frames[2][1])


def test_clip_dir_with_color_mp4_takes_fps_from_container(tmp_path):
    d = tmp_path / "c"
    d.mkdir()
    write_mp4(d / "color.mp4", n=6, fps=15.0)
    clip = load_clip(d)
    assert clip.num_frames == 6 and clip.fps == 15.0 and clip.is_dir


def test_find_clips_expands_folders(tmp_path):
    make_clip_dir(tmp_path / "data" / "a", n=2)
    write_mp4(tmp_path / "data" / "b.mp4", n=3)
    (tmp_path / "data" / "notes.txt").write_text("x")
    got = find_clips([tmp_path / "data"])
    assert [p.name for p in got] == ["a", "b.mp4"]
    assert _error(find_clips, [tmp_path / "nothing*"]).startswith(str(tmp_path / "nothing*"))


def test_content_key_changes_with_content(tmp_path):
    p = make_clip_dir(tmp_path / "c", n=3)
    k0 = load_clip(p).content_key()
    assert load_clip(p).content_key() == k0
    cv2.imwrite(str(p / "color" / "000002.png"), np.zeros((H, W, 3), np.uint8))
    assert load_clip(p).content_key() != k0


# ---- bad input, one case at a time ---------------------------------------------------------------

def test_missing_folder(tmp_path):
    msg = _error(load_clip, tmp_path / "nope")
    assert str(tmp_path / "nope") in msg and "no such file" in msg


def test_corrupt_video(tmp_path):
    v = tmp_path / "bad.mp4"
    good = write_mp4(tmp_path / "good.mp4").read_bytes()
    v.write_bytes(good[:48] + bytes(np.random.default_rng(0).integers(0, 256, 4000, dtype=np.uint8)))
    msg = _error(load_clip, v)
    assert str(v) in msg


def test_empty_video_file(tmp_path):
    v = tmp_path / "empty.mp4"
    v.write_bytes(b"")
    msg = _error(load_clip, v)
    assert str(v) in msg and "empty" in msg


def test_text_file_named_mp4(tmp_path):
    v = tmp_path / "notes.mp4"
    v.write_text("this is not a video\n" * 20)
    msg = _error(load_clip, v)
    assert str(v) in msg and ("not a readable video" in msg or "no decodable frames" in msg)


def test_not_a_clip(tmp_path):
    f = tmp_path / "image.gif"
    f.write_bytes(b"GIF89a")
    assert str(f) in _error(load_clip, f)


def test_folder_without_color(tmp_path):
    d = tmp_path / "c"
    d.mkdir()
    (d / "clip.json").write_text(json.dumps({"fps": 30}))
    msg = _error(load_clip, d)
    assert str(d) in msg and "color" in msg


def test_depth_count_differs_from_color_count(tmp_path):
    p = make_clip_dir(tmp_path / "c", n=4, depth=3)
    msg = _error(load_clip, p)
    assert str(p / "depth") in msg and "3 depth frames but 4 color frames" in msg


def test_mask_count_differs_from_color_count(tmp_path):
    p = make_clip_dir(tmp_path / "c", n=4, masks=True)
    (p / "masks" / "000003.png").unlink()
    assert str(p / "masks") in _error(load_clip, p)


def test_depth_size_differs_from_color_size(tmp_path):
    p = make_clip_dir(tmp_path / "c", n=3, depth=3, depth_size=(W // 2, H // 2))
    msg = _error(load_clip, p)
    assert str(p / "depth" / "000000.png") in msg and f"{W // 2}x{H // 2}" in msg and f"{W}x{H}" in msg


def test_depth_size_differs_in_a_later_frame(tmp_path):
    p = make_clip_dir(tmp_path / "c", n=3, depth=3)
    cv2.imwrite(str(p / "depth" / "000002.png"), np.full((H + 2, W), 500, np.uint16))
    clip = load_clip(p)                          # only the first frame is checked up front
    msg = _error(clip.depth, 2)
    assert str(p / "depth" / "000002.png") in msg and "differs" in msg


def test_unreadable_color_png(tmp_path):
    p = make_clip_dir(tmp_path / "c", n=3)
    bad = p / "color" / "000001.png"
    bad.write_bytes(b"\x89PNG\r\n\x1a\n" + b"garbage" * 10)
    clip = load_clip(p)
    msg = _error(lambda: list(clip.iter_frames()))
    assert str(bad) in msg and "unreadable" in msg
    assert str(bad) in _error(clip.read_frames, [1])


def test_unreadable_first_color_png(tmp_path):
    p = make_clip_dir(tmp_path / "c", n=2)
    bad = p / "color" / "000000.png"
    bad.write_text("not a png")
    assert str(bad) in _error(load_clip, p)


def test_unreadable_depth_png(tmp_path):
    p = make_clip_dir(tmp_path / "c", n=3, depth=3)
    (p / "depth" / "000000.png").write_text("not a png")
    assert str(p / "depth" / "000000.png") in _error(load_clip, p)
    p2 = make_clip_dir(tmp_path / "c2", n=3, depth=3)
    (p2 / "depth" / "000002.png").write_text("not a png")
    clip = load_clip(p2)
    assert str(p2 / "depth" / "000002.png") in _error(clip.depth, 2)


def test_color_depth_png_rejected_as_depth(tmp_path):
    p = make_clip_dir(tmp_path / "c", n=2, depth=2)
    cv2.imwrite(str(p / "depth" / "000001.png"), np.zeros((H, W, 3), np.uint8))
    msg = _error(load_clip(p).depth, 1)
    assert "single-channel" in msg


def test_unreadable_mask_png(tmp_path):
    p = make_clip_dir(tmp_path / "c", n=3, masks=True)
    (p / "masks" / "000002.png").write_bytes(b"")
    assert str(p / "masks" / "000002.png") in _error(load_clip(p).mask, 2)


def test_clip_json_missing_fps_for_a_frame_folder(tmp_path):
    p = make_clip_dir(tmp_path / "c", meta={"width": W, "height": H})
    msg = _error(load_clip, p)
    assert str(p / "clip.json") in msg and "fps" in msg


def test_no_clip_json_for_a_frame_folder(tmp_path):
    p = make_clip_dir(tmp_path / "c", meta="absent")
    assert "fps" in _error(load_clip, p)


@pytest.mark.parametrize("meta, words", [
    ({"fps": -5}, ["fps", "-5"]),
    ({"fps": 0}, ["fps"]),
    ({"fps": "thirty"}, ["fps", "thirty"]),
    ({"fps": True}, ["fps"]),
    ({"fps": float("nan")}, ["fps"]),
    ({"fps": 10, "width": "wide"}, ["width", "wide"]),
    ({"fps": 10, "width": W + 1}, ["width", str(W + 1)]),
    ({"fps": 10, "height": H * 2}, ["height"]),
    ({"fps": 10, "width": W + 0.5}, ["width", "integer"]),
    ({"fps": 10, "intrinsics": {"fx": 0, "fy": 30, "cx": 1, "cy": 1}}, ["fx", "positive"]),
    ({"fps": 10, "intrinsics": {"fx": -3, "fy": 30, "cx": 1, "cy": 1}}, ["fx"]),
    ({"fps": 10, "intrinsics": {"fx": 30, "fy": 30, "cx": 1}}, ["cy", "missing"]),
    ({"fps": 10, "intrinsics": {"fx": "a", "fy": 30, "cx": 1, "cy": 1}}, ["intrinsics.fx"]),
    ({"fps": 10, "intrinsics": [1, 2, 3, 4]}, ["intrinsics"]),
    ({"fps": 10, "depth_scale": -0.001}, ["depth_scale"]),
    ({"fps": 10, "depth_scale": "mm"}, ["depth_scale"]),
])
def test_clip_json_nonsense_fields(tmp_path, meta, words):
    p = make_clip_dir(tmp_path / "c", meta=meta)
    msg = _error(load_clip, p)
    assert str(p / "clip.json") in msg
    for w in words:
        assert w in msg, (w, msg)


def test_clip_json_not_json(tmp_path):
    p = make_clip_dir(tmp_path / "c")
    (p / "clip.json").write_text("{fps: 30")
    msg = _error(load_clip, p)
    assert str(p / "clip.json") in msg and "JSON" in msg
    (p / "clip.json").write_text("[30]")
    assert "object" in _error(load_clip, p)


def test_depth_without_intrinsics(tmp_path):
    p = make_clip_dir(tmp_path / "c", n=2, depth=2, meta={"fps": 10})
    msg = _error(load_clip, p)
    assert str(p) in msg and "intrinsics" in msg
    # ... which the caller may supply
    f = tmp_path / "cam.json"
    f.write_text(json.dumps(INTR))
    assert load_clip(p, intrinsics=f).has_depth


def test_intrinsics_file_problems(tmp_path):
    p = make_clip_dir(tmp_path / "c", n=2, depth=2, meta={"fps": 10})
    assert "no such intrinsics file" in _error(load_clip, p, intrinsics=tmp_path / "missing.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{")
    assert str(bad) in _error(load_clip, p, intrinsics=bad)


def test_depth_dir_for_plain_video(tmp_path):
    v = write_mp4(tmp_path / "v.mp4", n=5)
    d = tmp_path / "depth"
    d.mkdir()
    for i in range(4):
        cv2.imwrite(str(d / f"{i:06d}.png"), np.full((2 * H, 2 * W), 600, np.uint16))
    cam = Intrinsics(60, 60, W - 0.5, H - 0.5)
    assert "4 depth frames but 5 color frames" in _error(load_clip, v, depth_dir=d, intrinsics=cam)
    cv2.imwrite(str(d / "000004.png"), np.full((2 * H, 2 * W), 600, np.uint16))
    clip = load_clip(v, depth_dir=d, intrinsics=cam)
    assert clip.has_depth and np.allclose(clip.depth(4), 0.6)
    assert "depth folder does not exist" in _error(load_clip, v, depth_dir=tmp_path / "none", intrinsics=cam)
    assert "--depth-scale" in _error(load_clip, v, depth_scale=-1.0)


@pytest.mark.parametrize("ann, words", [
    ({"contact_frame": 1}, ["contact_frame"]),
    ({"contact_frame": "1", "separation_frame": 2}, ["contact_frame", "integer"]),
    ({"contact_frame": 2, "separation_frame": 1}, ["after"]),
    ({"contact_frame": 1, "separation_frame": 9}, ["outside"]),
])
def test_bad_annotation(tmp_path, ann, words):
    p = make_clip_dir(tmp_path / "c", n=4)
    (p / "annotation.json").write_text(json.dumps(ann))
    msg = _error(load_annotation, load_clip(p))
    assert str(p / "annotation.json") in msg
    for w in words:
        assert w in msg


def test_annotation_of_a_plain_video_sits_beside_it(tmp_path):
    v = write_mp4(tmp_path / "v.mp4", n=5)
    assert load_annotation(load_clip(v)) is None
    (tmp_path / "v.annotation.json").write_text(json.dumps({"contact_frame": 1, "separation_frame": 3}))
    a = load_annotation(load_clip(v))
    assert (a.contact_frame, a.separation_frame) == (1, 3)


# ---- through the command line: exit status 2 and one line on stderr -------------------------------

def _cli(argv) -> int:
    from egoloc.cli import main

    try:
        return main(argv)
    except SystemExit as e:
        return e.code


@pytest.mark.parametrize("case", ["missing", "empty_mp4", "text_mp4", "depth_count", "depth_size", "no_fps"])
def test_cli_bad_clip_exit_2_one_line(tmp_path, capsys, case):
    if case == "missing":
        bad, named = tmp_path / "nope", tmp_path / "nope"
    elif case == "empty_mp4":
        bad = named = tmp_path / "e.mp4"
        bad.write_bytes(b"")
    elif case == "text_mp4":
        bad = named = tmp_path / "t.mp4"
        bad.write_text("hello")
    elif case == "depth_count":
        bad = make_clip_dir(tmp_path / "c", n=3, depth=2)
        named = bad / "depth"
    elif case == "depth_size":
        bad = make_clip_dir(tmp_path / "c", n=2, depth=2, depth_size=(W, H + 4))
        named = bad / "depth" / "000000.png"
    else:
        bad = make_clip_dir(tmp_path / "c", meta={"width": W})
        named = bad / "clip.json"
    assert _cli(["track", str(bad), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("egoloc: error: ") and str(named) in lines[0], err
    assert not (tmp_path / "out" / "track.json").exists()
