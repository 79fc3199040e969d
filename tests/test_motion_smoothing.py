"""Pose smoothing (RegistrationConfig.smooth_s): a quadratic Savitzky-Golay filter over the
chained camera poses, scene by scene."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from egoloc.clip import load_clip
from egoloc.motion import compute_track
from egoloc.motion.joint import exp_se3
from egoloc.motion.register import RegistrationConfig, _rotvec, savgol_weights, smooth_poses


def _trajectory(n: int, fps: float, noise: float = 0.0, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A head turning with constant angular acceleration about a fixed axis and moving on a
    parabola (a quadratic in time: the filter must leave it as it is), and the same with white
    per-frame pose noise. -> (clean, noisy)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / fps
    axis = np.array([0.2, 1.0, 0.1]) / np.linalg.norm([0.2, 1.0, 0.1])
    clean, noisy = [], []
    for ti in t:
        xi = np.concatenate([axis * (0.3 * ti + 0.4 * ti ** 2), [0.05 * ti, -0.02 * ti ** 2, 0.01 * ti]])
        T = exp_se3(xi)
        clean.append(T)
        noisy.append(T @ exp_se3(rng.normal(0, noise, 6)) if noise else T)
    return np.array(clean), np.array(noisy)


def test_savgol_weights_keep_a_quadratic():
    for w in (5, 7, 11):
        c, k = savgol_weights(w), np.arange(-(w // 2), w // 2 + 1)
        assert c.sum() == pytest.approx(1.0) and c @ k == pytest.approx(0.0, abs=1e-12)
        assert c @ k ** 2 == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(savgol_weights(5) * 35, [-3, 12, 17, 12, -3])


def test_a_smooth_head_motion_is_left_as_it_is_and_noise_is_reduced():
    clean, noisy = _trajectory(120, 30.0, noise=4e-4)
    # translation is quadratic: kept exactly; the rotation about a fixed axis is quadratic in its
    # angle: kept to rounding
    np.testing.assert_allclose(smooth_poses(clean, 30.0), clean, atol=1e-9)
    S = smooth_poses(noisy, 30.0)
    np.testing.assert_allclose(np.linalg.det(S[:, :3, :3]), 1.0, atol=1e-9)
    np.testing.assert_array_equal(S[:2], noisy[:2])
    np.testing.assert_array_equal(S[-2:], noisy[-2:])

    def step_error(P):   # error of each frame-to-frame step (what goes into the hand's speed)
        e = []
        for i in range(1, len(P)):
            D = np.linalg.inv(np.linalg.inv(clean[i - 1]) @ clean[i]) @ (np.linalg.inv(P[i - 1]) @ P[i])
            e.append(np.linalg.norm(np.concatenate([_rotvec(D[:3, :3]), D[:3, 3]])))
        return np.sqrt(np.mean(np.square(e)))

    assert step_error(S) < 0.7 * step_error(noisy)


def test_smoothing_stays_within_scenes_and_is_off_at_low_frame_rates():
    _, noisy = _trajectory(60, 30.0, noise=4e-4, seed=1)
    whole, cut = smooth_poses(noisy, 30.0), smooth_poses(noisy, 30.0, cuts=[30])
    np.testing.assert_array_equal(cut[28:32], noisy[28:32])        # two frames kept on each side of the cut
    np.testing.assert_array_equal(cut[2:28], whole[2:28])          # nothing averaged across it
    assert np.abs(whole[28:32] - noisy[28:32]).max() > 0
    rep = np.zeros(60, bool)
    rep[[40, 41]] = True                       # frames 40 and 41 repeat frame 39's picture
    r = smooth_poses(noisy, 30.0, repeated=rep)
    np.testing.assert_array_equal(r[38:44], noisy[38:44])   # a repeat ends a run of new pictures
    np.testing.assert_array_equal(r[2:38], whole[2:38])
    assert np.abs(r[44:58] - noisy[44:58]).max() > 0
    stairs = smooth_poses(noisy, 30.0, repeated=np.arange(60) % 3 > 0)   # every picture shown 3 times
    np.testing.assert_array_equal(stairs, noisy)
    np.testing.assert_array_equal(smooth_poses(noisy, 15.0), noisy)    # 0.2 s is 3 frames: off
    np.testing.assert_array_equal(smooth_poses(noisy, 30.0, window_s=0.0), noisy)
    assert np.abs(smooth_poses(noisy, 60.0) - noisy)[5:-5].max() > 0  # 11 frames at 60 FPS


def test_the_track_uses_the_smoothed_chain_and_its_speed_is_closer_to_the_truth(synth_factory):
    path = synth_factory(seed=1, ego_motion="strong", duration_s=2.0, size=(240, 180))
    clip = load_clip(path)
    off = compute_track(clip, use_cache=False, registration=replace(RegistrationConfig(), smooth_s=0.0))
    on = compute_track(clip, use_cache=False)
    rep = np.zeros(clip.num_frames, bool)
    rep[on.diagnostics["repeated_frames"]] = True
    np.testing.assert_allclose(on.cam0_from_cam, smooth_poses(off.cam0_from_cam, clip.fps, on.cuts, repeated=rep),
                               atol=1e-12)
    gt = np.load(path / "gt" / "speed.npy")
    err = {k: np.nanmean(np.abs(t.speed - gt)) for k, t in (("off", off), ("on", on))}
    assert err["on"] < err["off"], err
