"""Repeated frames (frame-rate conversion): found cheaply, their hand positions interpolated and
flagged so that the speed has no zero-then-spike pattern, in 2D and 3D modes."""
from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pytest

from egoloc.clip import load_clip
from egoloc.motion import compute_track
from egoloc.motion.register import RegistrationConfig
from egoloc.motion.repeats import RepeatConfig, RepeatDetector
from egoloc.motion.speed import fill_repeats


def _scene(rng, h=120, w=160):
    return rng.integers(0, 255, (h // 8, w // 8, 3), dtype=np.uint8).repeat(8, 0).repeat(8, 1)


def test_repeat_detector_on_arrays():
    rng = np.random.default_rng(0)
    base = _scene(rng)
    det = RepeatDetector()
    noisy = lambda img, s: np.clip(img + rng.normal(0, s, img.shape), 0, 255).astype(np.uint8)  # noqa: E731
    det.add(base)
    assert det.add(noisy(base, 0.4))                  # compression-like noise on a repeat: a repeat
    moved = base.copy()
    moved[50:60, 70:80] = 255 - moved[50:60, 70:80]   # a small object changes, the rest is identical
    assert not det.add(moved)
    assert not det.add(noisy(moved, 3.0))             # a still scene from a noisy sensor: a new picture
    det2 = RepeatDetector(RepeatConfig(max_run=3))
    for k in range(6):                                # 5 identical frames after the first: a still scene
        det2.add(base)
    det2.add(_scene(rng))
    det2.add(_scene(rng))
    det2.add(det2_last := _scene(rng))
    det2.add(det2_last)
    assert det2.flags == [False] + [True] * 5 + [False, False, False, True]
    assert det2.repeated().tolist() == [False] * 9 + [True]   # the run of 5 > max_run stays measured
    assert not RepeatDetector(RepeatConfig(enabled=False)).add(base)


def test_fill_repeats_interpolates_between_pictures():
    p = np.array([[0.0, 0], [0, 0], [0, 0], [3, 6], [3, 6], [np.nan, np.nan], [np.nan, np.nan], [1, 1], [1, 1]])
    rep = np.array([0, 1, 1, 0, 1, 0, 1, 0, 1], bool)
    f, flag = fill_repeats(p, rep)
    np.testing.assert_allclose(f[:4], [[0, 0], [1, 2], [2, 4], [3, 6]])
    assert np.isnan(f[4]).all() and np.isnan(f[6]).all()          # an end is unknown: unknown
    assert np.isnan(f[8]).all()                                    # no next picture: unknown
    assert flag.tolist() == [False, True, True] + [False] * 6


def repeated_clip(src, dst, k=3, n=60, depth=True):
    """dst: src's first n frames shown as every k-th picture repeated k times, colour as mp4, with
    masks/ (and depth/ with `depth`; without it an RGB-only clip: no depth, no intrinsics)."""
    dst.mkdir()
    meta = json.loads((src / "clip.json").read_text())
    if not depth:
        meta = {key: meta[key] for key in ("fps", "width", "height")}
    (dst / "clip.json").write_text(json.dumps(meta))
    folders = ("depth", "masks") if depth else ("masks",)
    for d in folders:
        (dst / d).mkdir()
    colors = sorted((src / "color").glob("*.png"))
    w = cv2.VideoWriter(str(dst / "color.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), meta["fps"],
                        (meta["width"], meta["height"]))
    for i in range(n):
        s = i // k * k
        w.write(cv2.imread(str(colors[s])))
        for d in folders:
            shutil.copy(src / d / f"{s:06d}.png", dst / d / f"{i:06d}.png")
    w.release()
    return dst


@pytest.mark.parametrize("mode", ["2d", "3d"])
def test_repeated_frames_are_interpolated_not_still(synth_factory, tmp_path, mode):
    src = synth_factory(seed=1, ego_motion="strong", duration_s=2.0)
    clip = load_clip(repeated_clip(src, tmp_path / "rep"))
    tr = compute_track(clip, mode=mode, use_cache=False)
    # without repeat detection (and without pose smoothing, which would average the still poses
    # of a repeated picture as if they were measurements: with the detection a repeat ends a run)
    off = compute_track(clip, mode=mode, use_cache=False, repeats=RepeatConfig(enabled=False),
                        registration=RegistrationConfig(smooth_s=0.0))
    expect = [i for i in range(clip.num_frames) if i % 3]
    assert tr.diagnostics["repeated_frames"] == expect
    assert off.diagnostics["repeated_frames"] == []
    assert tr.interpolated[expect[:-2]].all() and not tr.interpolated[::3].any()
    v, v0 = tr.speed, off.speed
    ok = np.isfinite(v) & np.isfinite(v0)
    assert ok.sum() >= 50
    # without the fix the hand "stops" on 2 frames of 3 and jumps on the third
    assert np.median(v0[ok]) < 0.05 * np.max(v0[ok])
    assert np.max(v[ok]) / np.median(v[ok]) < 0.5 * np.max(v0[ok]) / np.median(v0[ok])
    # each picture's motion is spread over its 3 frames: the mean speed is kept (2d: up to the
    # homography chain, which skips the repeats with the fix and chains 2 near-identities more without)
    tol = 0.02 if mode == "3d" else 0.15
    assert abs(np.nanmean(v[:57]) - np.nanmean(v0[:57])) < tol * np.nanmean(v0[:57])
    if mode == "2d":   # a repeat costs no detection and no registration
        st = tr.diagnostics["planar"]["status"]
        assert [i for i, x in enumerate(st) if x == "repeat"] == expect
    if mode == "3d":   # against the truth: the speed of the repeated content, averaged over each picture
        gt = np.load(src / "gt" / "speed.npy")[:60]
        avg = np.repeat(gt.reshape(20, 3).mean(axis=1), 3)
        m = np.isfinite(v[:57])
        assert np.corrcoef(v[:57][m], avg[:57][m])[0, 1] > 0.9


def test_video3_speed_has_no_spike_pattern(demo_clips):
    path = [p for p in demo_clips if p.stem == "video3"]
    if not path:
        pytest.skip("video3.mp4 absent")
    clip = load_clip(path[0])
    det = RepeatDetector()
    for _, rgb in clip.iter_frames():      # the detector alone (the full mediapipe track: motion.check real)
        det.add(rgb)
    rep = det.repeated()
    assert 60 <= rep.sum() <= 80            # pictures shown for about 6 frames
    runs = np.diff(np.flatnonzero(~rep))
    assert np.median(runs) == 6
    tr = compute_track(clip, hands="mediapipe", mode="2d")
    assert tr.diagnostics["repeated_frames"] == np.flatnonzero(rep).tolist()
    v = tr.speed[np.isfinite(tr.speed)]
    assert len(v) >= 0.8 * clip.num_frames
    # measured: max/median 303 (median 22 px/s: the repeats) before, 6.5 after
    assert np.max(v) / np.median(v) < 20 and np.min(v) > 5
