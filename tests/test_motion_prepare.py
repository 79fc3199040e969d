"""The 3D registration's per-frame part (EgoMotion.prepare, made in the detect stage) and the
pieces it precomputes: registering prepared frames gives exactly the chain of registering them
inline, whatever falloff correction the detect stage guessed; each precomputed piece equals the
computation it replaces; the joint refinement recovers a known motion."""
from __future__ import annotations

import numpy as np
import pytest

from egoloc.clip import Intrinsics, load_clip
from egoloc.motion.dynamic import DynamicConfig, camera_points, gradient_floor, moving_mask
from egoloc.motion.joint import (JointConfig, depth_maps, exp_se3, photo_frame, photo_gradients, reference_maps,
                                 refine, with_exclusion)
from egoloc.motion.register import UNSETTLED, EgoMotion, RegistrationConfig
from egoloc.motion.vignette import VignetteConfig, basis, falloff_gain

K = Intrinsics(fx=100.0, fy=100.0, cx=79.5, cy=59.5)
H, W = 120, 160


def _surface(seed: int = 0) -> np.ndarray:
    """A depth map (metres) of a generic curved surface (it pins down all six motion degrees),
    with a few holes."""
    vs, us = np.mgrid[0:H, 0:W].astype(np.float64)
    z = 1.0 + 0.08 * np.sin(us / 9.0) * np.cos(vs / 11.0) + 0.002 * us
    rng = np.random.default_rng(seed)
    z[rng.random((H, W)) < 0.02] = np.nan
    return z.astype(np.float32)


def _frames(clip):
    for i, rgb in clip.iter_frames():
        yield clip.depth(i), clip.mask(i), rgb


@pytest.fixture(scope="module")
def strong_clip(synth_factory):
    return load_clip(synth_factory(seed=3, ego_motion="strong", duration_s=1.5))


def test_prepared_frames_register_exactly_as_inline(strong_clip):
    clip = strong_clip
    # the falloff settles after 6 pairs, so most frames are prepared with the settled correction
    cfg = RegistrationConfig(vignette=VignetteConfig(frames=6, apply_after=2))
    shape = (clip.height, clip.width)
    inline, guessed, wrong = (EgoMotion(clip.intrinsics, shape, cfg) for _ in range(3))
    prep = EgoMotion(clip.intrinsics, shape, cfg)     # another instance: prepare uses no chain state
    taken = 0
    for depth, mask, rgb in _frames(clip):
        inline.add(depth, mask, rgb)
        inp = prep.prepare(depth, mask, rgb, gain=guessed.settled_gain())
        gs = inp.feat.get("gs")
        guessed.add(None, None, prepared=inp)
        if gs is not None:      # made in the detect stage with the chain's settled gain: used as is
            assert guessed._prev.feat["gs"] is gs
            taken += 1
        # a guess that is not the chain's gain is made again from the raw grey
        bad = np.full((prep.odo.size[1], prep.odo.size[0]), 1.1, np.float32)
        wrong.add(None, None, prepared=prep.prepare(depth, mask, rgb, gain=bad))
    assert taken >= clip.num_frames // 2
    assert guessed.settled_gain() is not UNSETTLED and guessed.falloff.fixed
    for other in (guessed, wrong):
        assert np.array_equal(np.stack(inline.poses), np.stack(other.poses))
        a, b = inline.diagnostics(), other.diagnostics()
        a.pop("ms_mean"), b.pop("ms_mean")      # timing
        assert a == b


def test_depth_maps_with_an_exclusion_equal_the_excluded_pixels_as_invalid_depth():
    z = _surface()
    excl = np.zeros((H, W), bool)
    excl[30:70, 50:100] = True
    excl[5, 5] = True
    gone = z.copy()
    gone[excl] = np.nan
    for stride in (1, 3, 4):
        a = with_exclusion(depth_maps(z, K, stride), excl)
        b = depth_maps(gone, K, stride)
        assert a.ok.any() and np.array_equal(a.ok, b.ok)
        assert np.array_equal(a.N[a.ok], b.N[b.ok]) and np.array_equal(a.V[a.ok], b.V[b.ok])
        assert np.array_equal(reference_maps(z, excl, K, stride).ok, a.ok)
    assert with_exclusion(depth_maps(z, K, 4), None).ok.sum() > with_exclusion(depth_maps(z, K, 4), excl).ok.sum()


@pytest.mark.parametrize("size", [(320, 240), (161, 97), (7, 5)])
def test_the_separable_falloff_gain_equals_its_basis(size):
    w, h = size
    th = np.random.default_rng(1).normal(0, 0.3, 7)
    vs, us = np.mgrid[0:h, 0:w].astype(np.float64)
    ref = np.exp(-(basis(us, vs, w, h) @ th)).astype(np.float32)
    got = falloff_gain(th, w, h)
    assert got.shape == (h, w) and got.dtype == np.float32
    assert np.allclose(got, ref, rtol=1e-6, atol=0)


def test_moving_mask_and_photo_frame_with_precomputed_parts_are_the_same():
    rng = np.random.default_rng(4)
    z = _surface(1)
    ref = (120 + 40 * rng.random((H, W))).astype(np.float32)
    cur = np.roll(ref, 2, axis=1)
    cur[40:60, 40:80] += 50            # something moved on its own
    T = exp_se3(np.array([0.002, -0.003, 0.001, 0.01, 0.0, 0.002]))
    args = (ref, cur, z, T, K.fx, K.fy, K.cx, K.cy, DynamicConfig())
    plain = moving_mask(*args)
    pre = moving_mask(*args, points=camera_points(z, K.fx, K.fy, K.cx, K.cy), grad=gradient_floor(cur, DynamicConfig()))
    assert plain.any() and np.array_equal(plain, pre)
    ok = np.isfinite(z)
    a = photo_frame(cur, np.nan_to_num(z), ok, K, 1.0, 300)
    b = photo_frame(cur, np.nan_to_num(z), ok, K, 1.0, 300, photo_gradients(cur))
    assert len(a.P) > 50 and np.array_equal(a.P, b.P) and np.array_equal(a.I, b.I)


def test_refine_recovers_a_known_motion_from_geometry_and_features():
    z = _surface(2)
    maps = reference_maps(z, None, K, 2)
    T_true = exp_se3(np.array([0.004, -0.006, 0.003, 0.012, -0.008, 0.005]))     # ref_from_cur
    Vr = maps.V[maps.ok]
    src = Vr[::7] @ T_true[:3, :3] - T_true[:3, :3].T @ T_true[:3, 3]            # the same points, current frame
    cfg = JointConfig(iterations=12, photo_weight=0.0)
    T, info = refine(np.eye(4), src, maps, K, None, cfg)
    assert np.linalg.norm(T[:3, 3] - T_true[:3, 3]) < 5e-4 and info["fitness"] > 0.9
    A = src[::20]
    B = A @ T_true[:3, :3].T + T_true[:3, 3]
    T2, info2 = refine(np.eye(4), src, maps, K, (A, B), cfg)
    assert np.linalg.norm(T2[:3, 3] - T_true[:3, 3]) < 5e-4 and info2["n_assoc"] > 0.9 * len(src)
    assert np.allclose(T2[:3, :3], T_true[:3, :3], atol=1e-3)


def test_a_cut_after_the_falloff_settled_gives_the_track_of_no_guessing(synth_factory, tmp_path, monkeypatch):
    """Frames prepared with the old scene's settled falloff reach the new scene's chain, which has
    none yet: it corrects them again, so the track is the one made without any guess."""
    from test_cuts import _join_clips

    from egoloc.motion import compute_track

    a, b = synth_factory(seed=1, ego_motion="strong", duration_s=1.5), synth_factory(seed=4, ego_motion="strong",
                                                                                       duration_s=1.5)
    join = _join_clips([a, b], tmp_path / "joined")
    clip = load_clip(tmp_path / "joined")
    guessing = [compute_track(clip, use_cache=False, threads=t) for t in (1, 3)]
    monkeypatch.setattr(EgoMotion, "settled_gain", lambda self: UNSETTLED)
    plain = compute_track(clip, use_cache=False, threads=1)
    assert plain.cuts == [join] and plain.diagnostics["registration"]["falloff"] is not None
    for tr in guessing:
        assert tr.cuts == [join]
        assert np.array_equal(tr.cam0_from_cam, plain.cam0_from_cam)
        assert np.array_equal(tr.speed, plain.speed, equal_nan=True)
