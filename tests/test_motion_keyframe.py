"""Keyframe re-registration (RegistrationConfig.key_refine): a frame that becomes the keyframe is
registered again to the previous keyframe, and the correction is spread over the interval."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from egoloc.clip import load_clip
from egoloc.motion import compute_track
from egoloc.motion.joint import exp_se3
from egoloc.motion.register import RegistrationConfig, _rigid, _rotvec


def test_rigid_removes_scale_and_rotvec_inverts_exp():
    rng = np.random.default_rng(0)
    for _ in range(20):
        xi = np.concatenate([rng.normal(0, 0.05, 3), rng.normal(0, 0.01, 3)])
        T = exp_se3(xi)
        np.testing.assert_allclose(_rotvec(T[:3, :3]), xi[:3], atol=1e-12)
        S = T.copy()
        S[:3, :3] *= 1.02                                   # scale picked up by composition
        R = _rigid(S)[:3, :3]
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(R, T[:3, :3], atol=1e-12)
        np.testing.assert_allclose(_rigid(S)[:3, 3], T[:3, 3])
    np.testing.assert_allclose(_rotvec(np.eye(3)), 0.0)


@pytest.fixture(scope="module")
def key_tracks(synth_factory):
    clip = load_clip(synth_factory(seed=1, ego_motion="strong", duration_s=2.0, size=(240, 180)))
    base = replace(RegistrationConfig(), keyframe_every=10, smooth_s=0.0)   # the chain as registered
    off = compute_track(clip, use_cache=False, registration=replace(base, key_refine=False))
    on = compute_track(clip, use_cache=False, registration=replace(base, key_refine=True))
    return clip, off, on


def test_key_refine_spreads_its_correction_over_the_interval(key_tracks):
    clip, off, on = key_tracks
    mm = np.array(on.diagnostics["registration"]["key_correction_mm"])
    kept = np.flatnonzero(mm)
    assert len(mm) == clip.num_frames and len(kept) and not any(off.diagnostics["registration"]["key_correction_mm"])
    P, Q = on.cam0_from_cam, off.cam0_from_cam
    np.testing.assert_allclose(np.linalg.det(P[:, :3, :3]), 1.0, atol=1e-9)
    # frames 0-10 are registered alike in both runs until frame 10 becomes the keyframe; frame
    # 10's correction is then spread linearly over frames 1-9 (no step in a single frame)
    first = int(kept[0])
    assert first == 10
    C = P[first] @ np.linalg.inv(Q[first])
    xi = np.concatenate([_rotvec(C[:3, :3]), C[:3, 3]])
    assert np.linalg.norm(xi) > 0
    for i in range(1, first):
        np.testing.assert_allclose(P[i], exp_se3(xi * i / first) @ Q[i], atol=1e-9)
    np.testing.assert_allclose(P[0], np.eye(4))


def test_key_refine_keeps_the_track_accurate(key_tracks, synth_factory):
    clip, off, on = key_tracks
    path = synth_factory(seed=1, ego_motion="strong", duration_s=2.0, size=(240, 180))
    gt = np.load(path / "gt" / "cam0_from_cam.npy")
    err = {k: np.median(np.linalg.norm(t.cam0_from_cam[:, :3, 3] - gt[:, :3, 3], axis=1)) for k, t in
           (("off", off), ("on", on))}
    assert err["on"] < 0.01, err
    assert err["on"] <= err["off"] + 0.002, err          # a shorter chain: not worse than frame to frame


def test_a_keyframe_solve_that_is_not_kept_leaves_the_chain_as_it_was(key_tracks):
    clip, off, _ = key_tracks
    never = replace(RegistrationConfig(), keyframe_every=10, key_refine=True, key_agree_m=0.0, smooth_s=0.0)
    tr = compute_track(clip, use_cache=False, registration=never)
    assert not any(tr.diagnostics["registration"]["key_correction_mm"])
    np.testing.assert_array_equal(tr.cam0_from_cam, off.cam0_from_cam)   # tracks, masks, RANSAC draws untouched
