"""Motion stage: speed, gaps, lifting, rigid fitting, and compute_track on synthetic RGB-D clips
(accuracy against gt/, failure handling, cache)."""
from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from egoloc.clip import Intrinsics, load_clip
from egoloc.errors import InputError
from egoloc.motion import Track, compute_track
from egoloc.motion.joint import exp_se3
from egoloc.motion.lift import LiftConfig, lift_hand
from egoloc.motion.odometry import kabsch
from egoloc.motion.register import RegistrationConfig
from egoloc.motion.speed import fill_gaps, smooth_positions, speed_from_positions

K = Intrinsics(100.0, 100.0, 40.0, 30.0)


# ---- pure functions ----------------------------------------------------------------------
def test_speed_definition_and_short_clips():
    p = np.array([[0, 0, 0], [0.1, 0, 0], [0.1, 0.2, 0], [np.nan] * 3, [0.1, 0.2, 0.3]], float)
    v = speed_from_positions(p, fps=10)
    np.testing.assert_allclose(v[:2], [1.0, 2.0])
    assert np.isnan(v[2]) and np.isnan(v[3]) and np.isnan(v[4])      # V_N = V_{N-1}, unknown stays unknown
    assert np.isnan(speed_from_positions(np.zeros((1, 3)), 30)).all()
    np.testing.assert_allclose(speed_from_positions(np.array([[0, 0.0], [3, 4.0]]), 2), [10, 10])


def test_fill_gaps_short_only_and_never_at_the_ends():
    p = np.full((12, 2), np.nan)
    p[1], p[4], p[9], p[10] = [0, 0], [3, 0], [9, 9], [10, 10]
    f, flag = fill_gaps(p, max_gap=3)
    np.testing.assert_allclose(f[2], [1, 0])
    np.testing.assert_allclose(f[3], [2, 0])
    assert flag.tolist() == [False, False, True, True] + [False] * 8
    assert np.isnan(f[5:9]).all() and np.isnan(f[0]).all() and np.isnan(f[11]).all()   # 4 missing: too long


@settings(max_examples=30, deadline=None)
@given(st.lists(st.one_of(st.none(), st.floats(-5, 5)), min_size=1, max_size=40), st.integers(0, 7))
def test_smoothing_keeps_known_and_unknown(xs, window):
    p = np.array([[np.nan if x is None else x] * 2 for x in xs], float)
    s = smooth_positions(p, window or None)
    assert np.array_equal(np.isfinite(s), np.isfinite(p))
    if np.isfinite(p).any():
        assert np.nanmin(s) >= np.nanmin(p) - 1e-9 and np.nanmax(s) <= np.nanmax(p) + 1e-9


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 10_000))
def test_kabsch_recovers_a_rigid_motion(seed):
    rng = np.random.default_rng(seed)
    T = exp_se3(np.concatenate([rng.normal(0, 0.3, 3), rng.normal(0, 0.2, 3)]))
    A = rng.normal(0, 1, (20, 3))
    B = A @ T[:3, :3].T + T[:3, 3]
    np.testing.assert_allclose(kabsch(A, B), T, atol=1e-8)


def _plane_depth(z=0.8, h=60, w=80):
    return np.full((h, w), z, np.float32)


def test_lift_exact_on_a_plane_and_robust_to_holes_and_outliers():
    d = _plane_depth()
    m = np.zeros_like(d, bool)
    m[20:40, 30:50] = True
    vs, us = np.nonzero(m)
    truth = np.array([((us - K.cx) / K.fx * 0.8).mean(), ((vs - K.cy) / K.fy * 0.8).mean(), 0.8])
    np.testing.assert_allclose(lift_hand(d, m, K).point, truth, atol=1e-6)
    d2 = d.copy()
    d2[20:40, 30:33] = np.nan          # a hole along one edge: filled, not dropped
    d2[25, 40] = 3.0                   # background seen through the mask
    d2[30, 35] = 0.1                   # a flying pixel
    r = lift_hand(d2, m, K)
    assert r.reason == "ok"
    np.testing.assert_allclose(r.point, truth, atol=2e-3)
    no_fill = lift_hand(d2, m, K, LiftConfig(fill_holes=False)).point
    assert np.linalg.norm(no_fill - truth) > np.linalg.norm(r.point - truth)


def test_lift_treats_implausible_depth_as_holes():
    d = _plane_depth()
    m = np.zeros_like(d, bool)
    m[20:40, 30:50] = True
    truth = lift_hand(d, m, K).point
    d2 = d.copy()
    d2[20:40, 30:34] = 65.535          # uint16 65535 (a sensor's "no data") at 1 mm per unit
    d2[22, 40] = 0.01                  # 1 cm: closer than any hand
    r = lift_hand(d2, m, K)
    assert r.reason == "ok" and r.n_inliers == m.sum() - 81
    np.testing.assert_allclose(r.point, truth, atol=1e-6)    # filled like holes, never 65 m
    d3 = np.full_like(d, 65.535)
    assert lift_hand(d3, m, K).reason == "no_depth"
    assert lift_hand(d3, m, K, LiftConfig(max_depth_m=70.0)).reason == "ok"   # configurable


def test_lift_unknown_without_depth_or_mask():
    m = np.zeros((60, 80), bool)
    m[10:20, 10:20] = True
    assert lift_hand(np.full((60, 80), np.nan, np.float32), m, K).reason == "no_depth"
    assert np.isnan(lift_hand(np.full((60, 80), np.nan, np.float32), m, K).point).all()
    assert lift_hand(_plane_depth(), None, K).reason == "no_mask"


# ---- compute_track on synthetic clips -----------------------------------------------------
@pytest.fixture(scope="module")
def strong_clip(synth_factory):
    return synth_factory(seed=1, ego_motion="strong", duration_s=2.0)


@pytest.fixture(scope="module")
def tracks(strong_clip, tmp_path_factory):
    import os

    os.environ["EGOLOC_CACHE"] = str(tmp_path_factory.mktemp("cache"))
    clip = load_clip(strong_clip)
    return clip, compute_track(clip, use_cache=False), compute_track(clip, use_cache=False, compensate=False)


def _gt(path):
    return (np.load(path / "gt" / "hand_cam0.npy"), np.load(path / "gt" / "speed.npy"),
            np.load(path / "gt" / "cam0_from_cam.npy"))


def test_3d_track_against_ground_truth(tracks, strong_clip):
    clip, tr, raw = tracks
    hand0, speed, poses = _gt(strong_clip)
    assert tr.mode == "3d" and tr.speed_unit == "m/s" and tr.params["hands"] == "masks"
    inv = np.linalg.inv(poses)
    hand_cam = np.einsum("nij,nj->ni", inv[:, :3, :3], hand0) + inv[:, :3, 3]
    lift_err = np.linalg.norm(tr.hand_cam - hand_cam, axis=1)
    assert np.nanmedian(lift_err) < 0.006                       # lifting: mm-level even at 160x120
    ok = np.isfinite(tr.speed) & np.isfinite(speed)
    assert ok.mean() > 0.8
    corr = np.corrcoef(tr.speed[ok], speed[ok])[0, 1]
    err = np.median(np.abs(tr.speed[ok] - speed[ok]))
    err_raw = np.median(np.abs(raw.speed[ok] - speed[ok]))
    assert corr > 0.85
    assert err < 0.6 * err_raw                                  # ego-motion compensation pays off
    pos = np.linalg.norm(tr.hand_world - hand0, axis=1)
    pos_raw = np.linalg.norm(raw.hand_world - hand0, axis=1)
    assert np.nanmedian(pos) < np.nanmedian(pos_raw)
    assert tr.cam0_from_cam.shape == (clip.num_frames, 4, 4)
    np.testing.assert_allclose(tr.cam0_from_cam[0], np.eye(4))
    d = tr.diagnostics["registration"]
    assert len(d["status"]) == clip.num_frames and d["status"][0] == "ref"


def test_track_json_round_trip(tracks, tmp_path):
    _, tr, _ = tracks
    tr.save(tmp_path / "t.json")
    d = json.loads((tmp_path / "t.json").read_text())
    for k in ("fps", "num_frames", "mode", "speed_unit", "hand_detected", "hand_px", "hand_cam", "hand_world",
              "cam0_from_cam", "speed"):
        assert k in d
    assert all(v is None or np.isfinite(v) for v in d["speed"])
    back = Track.load(tmp_path / "t.json")
    np.testing.assert_allclose(back.speed, tr.speed, equal_nan=True)
    np.testing.assert_allclose(back.hand_world, tr.hand_world, equal_nan=True)


def test_cache_hit_and_parameter_change(strong_clip):
    clip = load_clip(strong_clip)
    a = compute_track(clip, mode="2d")
    b = compute_track(clip, mode="2d")
    assert a.diagnostics["cache"] == "miss" and b.diagnostics["cache"] == "hit"
    np.testing.assert_allclose(a.speed, b.speed, equal_nan=True)
    c = compute_track(clip, mode="2d", smoothing=5)
    assert c.diagnostics["cache"] == "miss" and c.params["smoothing"] == 5
    assert a.mode == "2d" and a.speed_unit == "px/s" and a.hand_plane is not None


def _subclip(src, dst, frames, depth=None, mask=None):
    """Copy some frames of a clip, optionally rewriting depth/mask per frame (fn(k, array))."""
    for sub in ("color", "depth", "masks"):
        (dst / sub).mkdir(parents=True)
    for k, i in enumerate(frames):
        name = f"{i:06d}.png"
        shutil.copy(src / "color" / name, dst / "color" / f"{k:06d}.png")
        d = cv2.imread(str(src / "depth" / name), cv2.IMREAD_UNCHANGED)
        m = cv2.imread(str(src / "masks" / name), cv2.IMREAD_UNCHANGED)
        if depth is not None:
            d = depth(k, d, m)
        if mask is not None:
            m = mask(k, m)
        cv2.imwrite(str(dst / "depth" / f"{k:06d}.png"), d)
        cv2.imwrite(str(dst / "masks" / f"{k:06d}.png"), m)
    meta = json.loads((src / "clip.json").read_text())
    meta.pop("synth", None)
    (dst / "clip.json").write_text(json.dumps(meta))
    return load_clip(dst)


def test_no_hand_anywhere(strong_clip, tmp_path):
    clip = _subclip(strong_clip, tmp_path / "c", range(10), mask=lambda k, m: np.zeros_like(m))
    for mode in ("3d", "2d"):
        tr = compute_track(clip, mode=mode, use_cache=False)
        assert tr.status == "no_hand" and not tr.hand_detected.any() and np.isnan(tr.speed).all()


def test_hand_leaving_view_is_unknown_not_still(strong_clip, tmp_path):
    gone = set(range(8, 16))
    clip = _subclip(strong_clip, tmp_path / "c", range(30),
                    mask=lambda k, m: np.zeros_like(m) if k in gone or k == 4 else m)
    tr = compute_track(clip, use_cache=False)
    assert tr.status == "ok"
    assert not tr.hand_detected[sorted(gone)].any()
    assert np.isnan(tr.speed[8:15]).all() and np.isnan(tr.hand_world[8:16]).all()   # long gap: unknown
    assert tr.interpolated[4] and np.isfinite(tr.hand_world[4]).all()              # one frame: filled
    assert np.isfinite(tr.speed[[0, 1, 2, 3, 4, 20]]).all()


def test_depth_invalid_in_the_hand_region(strong_clip, tmp_path):
    def holes(k, d, m):
        return np.where(m > 0, 0, d).astype(np.uint16) if 5 <= k <= 6 or k >= 14 else d

    clip = _subclip(strong_clip, tmp_path / "c", range(20), depth=holes)
    tr = compute_track(clip, use_cache=False)
    assert tr.hand_detected[[5, 6, 14]].all()                   # seen, but not located
    assert np.isnan(tr.hand_cam[[5, 6, 14, 19]]).all()
    assert tr.interpolated[5] and tr.interpolated[6]
    assert np.isnan(tr.speed[13:]).all() and np.isfinite(tr.speed[:13]).all()
    assert tr.diagnostics["lift"].get("no_depth", 0) == 8


def test_saturated_depth_is_invalid_in_lifting_and_registration(strong_clip, tmp_path):
    # a quarter of the background, and the hand in frames 5-6, without depth: as 0 (invalid in the
    # PNG) and as 65535 (a sensor's "no data", 65.5 m at 1 mm per unit) the track must be the same
    def blank(value):
        def f(k, d, m):
            d = d.copy()
            d[: d.shape[0] // 2, : d.shape[1] // 2] = value
            return np.where(m > 0, value, d).astype(np.uint16) if 5 <= k <= 6 else d
        return f

    zero = compute_track(_subclip(strong_clip, tmp_path / "z", range(20), depth=blank(0)), use_cache=False)
    sat_clip = _subclip(strong_clip, tmp_path / "s", range(20), depth=blank(65535))
    sat = compute_track(sat_clip, use_cache=False)
    assert np.isnan(sat.hand_cam[[5, 6]]).all() and sat.interpolated[5] and sat.interpolated[6]
    np.testing.assert_array_equal(sat.cam0_from_cam, zero.cam0_from_cam)
    np.testing.assert_array_equal(sat.speed, zero.speed)
    # the range is configurable: taken at face value, the 65 m points move the camera estimate
    far = compute_track(sat_clip, use_cache=False, lift=LiftConfig(max_depth_m=100.0),
                        registration=RegistrationConfig(max_depth_m=100.0))
    assert np.abs(far.cam0_from_cam - sat.cam0_from_cam).max() > 1e-3


def test_registration_failure_does_not_corrupt_the_rest(strong_clip, tmp_path):
    bad = 6
    clip = _subclip(strong_clip, tmp_path / "c", range(16),
                    depth=lambda k, d, m: np.zeros_like(d) if k == bad else d)
    tr = compute_track(clip, use_cache=False)
    ref = compute_track(load_clip(strong_clip), use_cache=False)
    st = tr.diagnostics["registration"]["status"]
    assert st[bad] in ("failed", "no_points") and bad in tr.diagnostics["registration"]["failed_frames"]
    assert st[bad + 1] in ("joint", "features", "recovered", "gicp", "keyframe")
    # frames after the bad one are registered (to the last good frame), not extrapolated forever
    d = np.linalg.norm(tr.cam0_from_cam[bad + 1:16, :3, 3] - ref.cam0_from_cam[bad + 1:16, :3, 3], axis=1)
    assert d.max() < 0.03


@pytest.mark.parametrize("n", [1, 2])
def test_one_and_two_frame_clips(strong_clip, tmp_path, n):
    clip = _subclip(strong_clip, tmp_path / "c", range(n))
    for mode in ("3d", "2d"):
        tr = compute_track(clip, mode=mode, use_cache=False)
        assert tr.num_frames == n and len(tr.speed) == n
        if n == 1:
            assert np.isnan(tr.speed).all()
        else:
            assert np.isfinite(tr.speed).all() and tr.speed[0] == tr.speed[1]


def test_mode_3d_needs_depth(tmp_path, strong_clip):
    clip = load_clip(strong_clip)
    clip.depth_files = None
    with pytest.raises(InputError, match="--mode 2d"):
        compute_track(clip, mode="3d")
    with pytest.raises(InputError):
        compute_track(clip, mode="4d")
