"""Random access by presentation timestamps and times in seconds (egoloc/video.py, clip.times_s)."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from videos import read_stamp, stamp, write_video  # noqa: E402

from egoloc.clip import load_clip  # noqa: E402


@pytest.fixture(scope="module")
def gop_video(tmp_path_factory):
    return write_video(tmp_path_factory.mktemp("v") / "gop.mp4", 240, size=(192, 128), gop=40)


def test_sequential_frames_are_in_presentation_order(gop_video):
    clip = load_clip(gop_video)
    assert clip.num_frames == 240
    assert [read_stamp(f) for _, f in clip.iter_frames()] == list(range(240))
    assert [i for i, _ in clip.iter_frames(97, 103)] == list(range(97, 103))
    assert [read_stamp(f) for _, f in clip.iter_frames(97, 103)] == list(range(97, 103))


@pytest.mark.parametrize("want", [[0], [239], [41, 42, 43], [5, 120, 121, 238], [79, 80], [39, 40, 41]])
def test_random_access_decodes_from_the_keyframe_before(gop_video, want):
    clip = load_clip(gop_video)
    keys = np.flatnonzero(clip.video_index.keyframe)
    assert list(keys) == list(range(0, 240, 40))
    r = clip.reader()
    got = r.read(want)
    assert sorted(got) == sorted(want)
    assert all(read_stamp(got[i]) == i for i in want)
    # cost: per wanted frame at most the frames from its keyframe; never the frames before it
    bound = sum(i - keys[keys <= i][-1] + 1 for i in want)
    assert r.decoded <= bound
    seq = dict(clip.iter_frames(min(want), max(want) + 1))
    assert all(np.array_equal(got[i], seq[i]) for i in want)


def test_read_frames_at_the_end_costs_one_gop_not_the_video(gop_video):
    clip = load_clip(gop_video)
    r = clip.reader()
    r.read([230])
    assert r.decoded <= 40 + 3     # a few leading frames of an open GOP at most


def test_frames_without_b_frames_and_short_gop(tmp_path):
    p = write_video(tmp_path / "nob.mp4", 60, size=(160, 96), gop=7, bframes=0)
    clip = load_clip(p)
    got = clip.read_frames([3, 20, 21, 59])
    assert {i: read_stamp(f) for i, f in got.items()} == {3: 3, 20: 20, 21: 21, 59: 59}


def test_variable_frame_rate_times_come_from_timestamps(tmp_path):
    rng = np.random.default_rng(3)       # a phone slowing its frame rate in low light: 60 fps, then ~10
    steps = np.concatenate([np.full(45, 1 / 60), rng.choice([1 / 12, 1 / 10, 1 / 8], size=44)])
    times = np.concatenate([[0.0], np.cumsum(steps)])
    p = write_video(tmp_path / "vfr.mp4", 90, size=(160, 96), times_s=times, gop=15)
    clip = load_clip(p)
    assert clip.num_frames == 90
    assert np.allclose(clip.times_s, times, atol=1e-4)
    assert clip.time_of(45) == pytest.approx(times[45], abs=1e-4)
    assert abs(clip.time_of(45) - 45 / clip.fps) > 1.0      # frame / fps would be wrong here
    assert clip.time_of(None) is None
    got = clip.read_frames([60, 61])
    assert read_stamp(got[60]) == 60 and read_stamp(got[61]) == 61


def test_constant_rate_times_are_frame_over_fps(gop_video):
    clip = load_clip(gop_video)
    assert np.allclose(clip.times_s, np.arange(240) / 30.0, atol=1e-6)


def test_image_folder_reads_only_the_wanted_files(tmp_path, monkeypatch):
    import cv2

    import egoloc.clip as clipmod

    d = tmp_path / "c"
    (d / "color").mkdir(parents=True)
    for i in range(30):
        cv2.imwrite(str(d / "color" / f"{i:06d}.png"), stamp(i, (160, 96))[:, :, ::-1])
    (d / "clip.json").write_text('{"fps": 10}')
    clip = load_clip(d)
    seen = []
    real = clipmod.read_image_rgb
    monkeypatch.setattr(clipmod, "read_image_rgb", lambda p: seen.append(p.name) or real(p))
    got = clip.read_frames([17, 4])
    assert seen == ["000004.png", "000017.png"]
    assert read_stamp(got[17]) == 17
    assert clip.time_of(17) == pytest.approx(1.7)


def test_out_of_range_frame_is_an_index_error(gop_video):
    clip = load_clip(gop_video)
    with pytest.raises(IndexError):
        clip.read_frames([240])


def test_display_rotation_turns_the_picture_upright():
    """A phone's portrait video: the display matrix says "rotate 90 degrees clockwise" (frame.rotation
    -90, counterclockwise); the decoded picture is turned so (OpenCV's autorotation does the same)."""
    from fractions import Fraction

    from egoloc.video import VideoIndex, _rgb

    class Fake:
        def __init__(self, a):
            self.a = a

        def reformat(self, **kw):
            return self

        def to_ndarray(self):
            return self.a

    a = np.zeros((4, 6, 3), np.uint8)
    a[:, 0] = 255                                         # left column white
    idx = VideoIndex(fps=30, width=4, height=6, pts=None, keyframe=np.ones(1, bool), time_base=Fraction(1, 30),
                     container_frames=1, rotation=90)
    up = _rgb(Fake(a), idx.turns)
    assert up.shape == (6, 4, 3) and up[0].min() == 255 and up[1:].max() == 0     # -> top row
    assert VideoIndex(**{**idx.__dict__, "rotation": 270}).turns == 1
    assert VideoIndex(**{**idx.__dict__, "rotation": 0}).turns == 0
