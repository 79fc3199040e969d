"""Scene cuts (motion/cuts.py): found from the pictures, the ego-motion chain restarts, no speed
is taken across a cut; on synthetic clips joined together and on the real demo clips joined."""
from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from videos import join_videos  # noqa: E402

from egoloc.clip import load_clip  # noqa: E402
from egoloc.motion import compute_track  # noqa: E402
from egoloc.motion.cuts import CutDetector, segments  # noqa: E402
from egoloc.motion.speed import scene_speed  # noqa: E402


def test_scene_speed_takes_nothing_across_a_cut():
    pos = np.zeros((20, 3))
    pos[:, 0] = np.arange(20) * 0.01          # 0.3 m/s at 30 fps
    pos[10:] += 5.0                           # another scene: far away
    pos[12] = np.nan                          # a one-frame gap right after the cut
    _, v, _ = scene_speed(pos, np.zeros(20, bool), [10], max_gap=3, smoothing=5, fps=30.0)
    assert np.nanmax(v) <= 0.3 + 1e-9        # the moving average does not reach across either
    _, v, interp = scene_speed(pos, np.zeros(20, bool), [10], max_gap=3, smoothing=None, fps=30.0)
    assert np.nanmax(v) == pytest.approx(0.3)
    assert v[9] == pytest.approx(0.3)         # the scene's last frame repeats its previous speed
    assert interp[12] and not interp[:10].any()
    _, v0, _ = scene_speed(pos, np.zeros(20, bool), [], max_gap=3, smoothing=None, fps=30.0)
    assert np.nanmax(v0) > 100                # without the cut: the jump is a speed


def test_segments():
    assert segments(10, []) == [(0, 10)]
    assert segments(10, [3, 7]) == [(0, 3), (3, 7), (7, 10)]
    assert segments(10, [0, 10, 5]) == [(0, 5), (5, 10)]


def test_cut_detector_on_pictures():
    rng = np.random.default_rng(0)
    a = rng.integers(0, 120, (90, 160, 3), dtype=np.uint8)          # a dark scene
    b = rng.integers(100, 255, (90, 160, 3), dtype=np.uint8)        # a bright one
    det = CutDetector()
    flags = []
    for i in range(40):
        img = np.roll(a if i < 25 else b, 2 * i, axis=1)            # a panning camera
        flags.append(det.add(img))
    assert det.cuts == [25] and flags[25] and sum(flags) == 1
    assert det.add(None) is False


def _join_clips(parts, out: Path) -> int:
    """One clip directory from several synthetic clips (same size and intrinsics) -> first frame of part 2."""
    for d in ("color", "depth", "masks"):
        (out / d).mkdir(parents=True)
    shutil.copy(parts[0] / "clip.json", out / "clip.json")
    k, joins = 0, []
    for p in parts:
        if k:
            joins.append(k)
        names = sorted(x.name for x in (p / "color").iterdir())
        for name in names:
            for d in ("color", "depth", "masks"):
                shutil.copy(p / d / name, out / d / f"{k:06d}.png")
            k += 1
    return joins[0]


@pytest.fixture(scope="module")
def one_scene(synth_factory):
    """A single synthetic clip and its track (computed once for the two tests that read it)."""
    a = synth_factory(seed=1, ego_motion="strong")
    return a, compute_track(load_clip(a), use_cache=False)


def test_joined_synthetic_clips_restart_the_chain_without_a_spike(one_scene, synth_factory, tmp_path):
    (a, one), b = one_scene, synth_factory(seed=4, ego_motion="strong")
    join = _join_clips([a, b], tmp_path / "joined")
    clip = load_clip(tmp_path / "joined")
    tr = compute_track(clip, use_cache=False)
    assert tr.cuts == [join]
    gt = np.concatenate([np.load(a / "gt" / "speed.npy"), np.load(b / "gt" / "speed.npy")])
    near = tr.speed[join - 2: join + 2]
    assert np.nanmax(near) < 1.5 * np.nanmax(gt) + 0.1
    # the new scene starts from the pose of the last frame before the cut
    np.testing.assert_allclose(tr.cam0_from_cam[join], tr.cam0_from_cam[join - 1], atol=1e-9)
    assert tr.diagnostics["registration"]["scene_starts"] == [0, join]
    # within each scene the track is the scene's own
    np.testing.assert_allclose(tr.speed[:join - 1], one.speed[:join - 1], atol=1e-6)
    d = json.loads(json.dumps(tr.to_dict()))
    assert d["cuts"] == [join] and d["diagnostics"]["cuts"]["cuts"] == [join]


def test_no_cut_in_a_single_synthetic_clip(one_scene):
    assert one_scene[1].cuts == []


def test_no_cut_inside_the_real_demo_clips(demo_clips):
    for p in demo_clips:
        det = CutDetector()
        for _, rgb in load_clip(p).iter_frames():
            det.add(rgb)
        assert det.cuts == [], p.name


def test_real_joined_recording_cuts_found_and_no_speed_spike(demo_clips, tmp_path):
    d = demo_clips[0].parent
    video = tmp_path / "joined.mp4"
    joins = join_videos([d / "video2.mp4", d / "video3.mp4", d / "video1.mp4"], video, size=(960, 540))
    clip = load_clip(video)
    tr = compute_track(clip, hands="mediapipe", mode="2d", use_cache=False)
    assert tr.cuts == joins
    v = tr.speed
    p99 = np.nanpercentile(v, 99)
    for c in joins:
        # no speed is taken across the cut: the scene's last frame repeats its previous speed
        assert v[c - 1] == v[c - 2] or not np.isfinite(v[c - 2])
        # and nothing near it jumps: a difference across two scenes is a jump of hundreds of
        # pixels in one frame (thousands of px/s), far above twice the clip's 99th percentile
        # (the hand itself moves fast near the cut at 36: 0.2 % above that percentile)
        near = v[c - 3: c + 3]
        assert not np.any(near > 2 * p99), (c, near, p99)
    assert len(tr.diagnostics["planar"]["scene_starts"]) == 3
