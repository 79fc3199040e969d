"""`--mode 3d-rgb`: metric hand distance from apparent size (PnP on MediaPipe world landmarks, or
the mask's area), the homography transfer to frame 0, and the whole mode on synthetic and real
clips. Run as a script (`python tests/test_rgb3d.py CLIP...`) it prints the figures recorded in
BENCHMARKS.md against the synthetic ground truth."""
from __future__ import annotations

import json
import math
import sys

import numpy as np
import pytest

from egoloc.clip import Intrinsics, load_clip
from egoloc.errors import InputError
from egoloc.motion import compute_track
from egoloc.motion.rgb3d import (Rgb3dConfig, depth_from_area, depth_from_landmarks, depth_window_frames,
                                 guess_intrinsics, smooth_log_depth, transfer_to_frame0)

K = Intrinsics(fx=500.0, fy=500.0, cx=320.0, cy=240.0)


def _rot(rx, ry, rz):
    from scipy.spatial.transform import Rotation

    return Rotation.from_euler("xyz", [rx, ry, rz]).as_matrix()


def test_guessed_intrinsics_follow_the_field_of_view():
    k = guess_intrinsics(640, 480, 65.0)
    assert k.cx == 320 and k.cy == 240 and k.fx == k.fy
    assert math.isclose(2 * math.degrees(math.atan(320 / k.fx)), 65.0, rel_tol=1e-9)
    assert guess_intrinsics(640, 480, 90.0).fx == pytest.approx(320.0)


@pytest.mark.parametrize("z", [0.25, 0.5, 1.2])
def test_depth_from_area_inverts_the_pinhole_projection(z):
    import cv2

    side = 0.1   # a 10 cm square facing the camera: area 0.01 m^2
    half = side / 2 * K.fx / z
    m = np.zeros((480, 640), np.uint8)
    cv2.rectangle(m, (int(round(320 - half)), int(round(240 - half))), (int(round(320 + half)) - 1, int(round(240 + half)) - 1), 1, -1)
    est = depth_from_area(float(m.sum()), K.fx, K.fy, hand_area_m2=side * side)
    assert est == pytest.approx(z, rel=0.03)
    assert math.isnan(depth_from_area(0, K.fx, K.fy))
    # a hand seen at half its assumed area is put sqrt(2) too far: the documented failure mode
    assert depth_from_area(float(m.sum()) / 2, K.fx, K.fy, side * side) == pytest.approx(z * math.sqrt(2), rel=0.03)


def test_pnp_on_world_landmarks_recovers_the_hand_distance():
    rng = np.random.default_rng(0)
    W = rng.normal(0, 0.04, (21, 3))     # a hand-sized 3D point set, hand-centred (metres)
    W[:, 2] *= 0.4
    for z0, ang in ((0.35, (0.3, -0.2, 0.5)), (0.7, (-0.6, 0.4, 2.0)), (1.1, (0.1, 0.9, -1.0))):
        R, t = _rot(*ang), np.array([0.05, -0.03, z0])
        Xc = W @ R.T + t
        uv = Xc[:, :2] / Xc[:, 2:] * K.fx + [K.cx, K.cy]
        assert depth_from_landmarks(uv, W, K) == pytest.approx(Xc[:, 2].mean(), rel=1e-3)
        noisy = uv + rng.normal(0, 1.0, uv.shape)   # 1 px landmark jitter
        assert depth_from_landmarks(noisy, W, K) == pytest.approx(Xc[:, 2].mean(), rel=0.06)
    assert math.isnan(depth_from_landmarks(np.full((21, 2), np.nan), W, K))


def test_transfer_is_exact_for_a_rotating_camera():
    R = _rot(0.1, -0.15, 0.05)           # camera t orientation in frame 0: X0 = R Xt
    H = K.matrix() @ R @ np.linalg.inv(K.matrix())
    Xt = np.array([0.08, -0.05, 0.45])
    uv = Xt[:2] / Xt[2] * K.fx + [K.cx, K.cy]
    np.testing.assert_allclose(transfer_to_frame0(H, uv, Xt, K), R @ Xt, atol=1e-9)
    assert np.all(np.isnan(transfer_to_frame0(H, np.array([np.nan, 1.0]), Xt, K)))


def test_depth_smoothing_rejects_spikes_keeps_unknowns_and_has_no_steps():
    z = np.full(31, 0.5)
    z[10] = 0.9          # a one-frame PnP outlier
    z[20] = np.nan       # an unknown frame
    s = smooth_log_depth(z, 9)
    assert np.isnan(s[20]) and np.all(np.isfinite(np.delete(s, 20)))
    assert np.nanmax(np.abs(s - 0.5)) < 1e-9
    ramp = np.linspace(0.4, 0.8, 40)
    sr = smooth_log_depth(ramp, 9)
    assert np.max(np.abs(np.diff(sr))) < 2 * (ramp[1] - ramp[0])
    np.testing.assert_array_equal(smooth_log_depth(z, 1), z)
    assert depth_window_frames(Rgb3dConfig(), 30.0) == 9 and depth_window_frames(Rgb3dConfig(depth_window_s=0), 30) == 1


def test_config_validation():
    for bad in (Rgb3dConfig(hfov_deg=1.0), Rgb3dConfig(hand_area_m2=0.0), Rgb3dConfig(depth_window_s=-1)):
        with pytest.raises(InputError):
            bad.validate()


# ---- pseudo-depth scale handling (egoloc/motion/pseudodepth.py; no weights needed) --------------
class _ScaledOracle:
    """A relative-depth 'network' that returns true inverse depth times a per-frame unknown scale."""
    kind = "relative"

    def __init__(self, depth, scales):
        self.depth, self.scales, self.i = depth, list(scales), 0

    def predict(self, frames):
        out = []
        for _ in frames:
            out.append(self.scales[self.i] / self.depth)
            self.i += 1
        return out


def test_pseudo_depth_scales_cancel_a_wobbling_network(synth_factory, tmp_path):
    import dataclasses

    from egoloc.motion.pseudodepth import PseudoDepthConfig, with_pseudo_depth

    src = load_clip(synth_factory(seed=0, ego_motion="strong", duration_s=2.5))
    clip = dataclasses.replace(src, depth_files=None, intrinsics=None, num_frames=6)
    depth = np.linspace(0.4, 1.0, clip.width)[None, :].repeat(clip.height, 0)   # a static slanted scene
    (tmp_path / "m").mkdir()
    (tmp_path / "m" / "config.json").write_text("{}")
    wobble = [1.0, 1.3, 0.7, 1.1, 0.9, 1.25]
    for scale, leak in (("chain", 0.0), ("frame", 0.0), ("chain", 0.01)):
        pc = with_pseudo_depth(clip, f"hf:{tmp_path / 'm'}", PseudoDepthConfig(scale=scale, chain_leak=leak),
                               model=_ScaledOracle(depth, wobble))
        meds = [float(np.nanmedian(pc.depth(i))) for i in range(6)]
        assert meds == pytest.approx([0.6] * 6, abs=0.002), (scale, meds)   # the network's wobble is gone
        assert pc.intrinsics.fx == pytest.approx(guess_intrinsics(clip.width, clip.height).fx)
    # one clip-wide factor keeps the wobble (what a real relative network's flicker would do)
    pc = with_pseudo_depth(clip, f"hf:{tmp_path / 'm'}", PseudoDepthConfig(scale="clip"), model=_ScaledOracle(depth, wobble))
    meds = np.array([np.nanmedian(pc.depth(i)) for i in range(6)])
    assert np.ptp(meds) > 0.2


# ---- the mode on clips ----------------------------------------------------------------------------
def gt_camera_points(clip_dir) -> np.ndarray:
    gt = np.load(clip_dir / "gt" / "hand_cam0.npy")
    T = np.linalg.inv(np.load(clip_dir / "gt" / "cam0_from_cam.npy"))
    return np.einsum("nij,nj->ni", T[:, :3, :3], gt) + T[:, :3, 3]


def measure(clip_dir, **track_kw) -> dict:
    """Errors of a 3d-rgb track against the synthetic ground truth (evaluation only)."""
    clip = load_clip(clip_dir)
    tr = compute_track(clip, hands="masks", mode="3d-rgb", use_cache=False, **track_kw)
    gt = np.load(clip_dir / "gt" / "hand_cam0.npy")
    gs = np.load(clip_dir / "gt" / "speed.npy")
    gz = gt_camera_points(clip_dir)[:, 2]
    z = np.array([np.nan if v is None else v for v in tr.diagnostics["hand_distance_m"]])
    ok = np.isfinite(tr.speed) & np.isfinite(gs)
    return {"frames": int(clip.num_frames), "status": tr.status,
            "pos_err_m": float(np.nanmedian(np.linalg.norm(tr.hand_world - gt, axis=1))),
            "depth_ratio": float(np.nanmedian(z / gz)),
            "depth_rel_spread": float(np.nanpercentile(z / gz, 90) / np.nanpercentile(z / gz, 10)),
            "speed_corr": float(np.corrcoef(tr.speed[ok], gs[ok])[0, 1]),
            "speed_mae": float(np.mean(np.abs(tr.speed[ok] - gs[ok]))),
            "speed_med_abs_err": float(np.median(np.abs(tr.speed[ok] - gs[ok]))),
            "gt_speed_median": float(np.median(gs[ok])), "track": tr}


def calibrated_area(clip_dir) -> float:
    """The synthetic hand's true median visible area (m^2) from gt: what a right prior would be."""
    clip = load_clip(clip_dir)
    gz = gt_camera_points(clip_dir)[:, 2]
    a = np.array([clip.mask(i).sum() for i in range(clip.num_frames)], float)
    return float(np.nanmedian(np.where(a > 0, a, np.nan) * gz ** 2 / (clip.intrinsics.fx * clip.intrinsics.fy)))


def test_3d_rgb_on_a_synthetic_clip_gives_metric_speeds(synth_factory):
    p = synth_factory(seed=0, ego_motion="strong", duration_s=2.5)
    # the default prior (an adult hand seen from the back) vs the synthetic hand
    default = measure(p)
    tr = default["track"]
    assert tr.mode == "3d-rgb" and tr.speed_unit == "m/s" and tr.status == "ok"
    assert tr.hand_world.shape == (tr.num_frames, 3) and tr.cam0_from_cam is None
    assert set(tr.diagnostics["depth_source"]) == {"area"}
    assert tr.diagnostics["intrinsics"]["source"] == "clip"
    d = tr.to_dict()
    json.dumps(d)
    assert d["mode"] == "3d-rgb" and len(d["speed"]) == tr.num_frames
    # the principle: with the right hand-area prior, distance is right to ~15 %, speed follows gt
    cal = measure(p, rgb3d=Rgb3dConfig(hand_area_m2=calibrated_area(p)))
    assert abs(cal["depth_ratio"] - 1) < 0.15
    assert cal["speed_corr"] > 0.7
    # a wrong prior scales distance by sqrt(prior / truth), exactly the documented behaviour
    expect = math.sqrt(Rgb3dConfig().hand_area_m2 / calibrated_area(p))
    assert default["depth_ratio"] == pytest.approx(expect, rel=0.1)
    # camera-motion compensation matters under strong ego-motion
    raw = measure(p, rgb3d=Rgb3dConfig(hand_area_m2=calibrated_area(p)), compensate=False)
    assert raw["speed_med_abs_err"] > cal["speed_med_abs_err"]


def test_3d_rgb_guesses_intrinsics_for_a_plain_video_and_caches(synth_factory, tmp_path):
    import cv2

    p = synth_factory(seed=0, ego_motion="strong", duration_s=2.5)
    clip = load_clip(p)
    vid = tmp_path / "rgb_only.mp4"
    w = cv2.VideoWriter(str(vid), cv2.VideoWriter_fourcc(*"mp4v"), clip.fps, (clip.width, clip.height))
    for _, rgb in clip.iter_frames(0, 20):   # short: MediaPipe searches every frame of a hand it never finds
        w.write(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    w.release()
    v = load_clip(vid)
    tr = compute_track(v, hands="mediapipe", mode="3d-rgb")   # found or not, the status says which
    assert tr.diagnostics["intrinsics"]["source"].startswith("guessed")
    assert tr.diagnostics["intrinsics"]["fx"] == pytest.approx(guess_intrinsics(v.width, v.height).fx)
    assert tr.status in ("ok", "no_hand", "no_position")   # a clear status, not a crash
    assert tr.speed_unit == "m/s" and len(tr.speed) == v.num_frames
    assert not np.any(np.asarray(tr.speed)[~np.isfinite(tr.speed)] == 0)
    again = compute_track(v, hands="mediapipe", mode="3d-rgb")
    assert again.diagnostics["cache"] == "hit"
    other = compute_track(load_clip(vid, intrinsics=Intrinsics(200, 200, 80, 60)), hands="mediapipe", mode="3d-rgb")
    assert other.diagnostics["cache"] == "miss" and other.diagnostics["intrinsics"]["fx"] == 200


def test_3d_rgb_on_a_real_clip_uses_pnp_and_gives_plausible_distances(demo_clips):
    clip = load_clip(demo_clips[0])
    tr = compute_track(clip, hands="mediapipe", mode="3d-rgb", use_cache=False)
    src = tr.diagnostics["depth_source"]
    assert src.get("pnp", 0) >= 0.9 * tr.num_frames
    z = np.array([v for v in tr.diagnostics["hand_distance_m"] if v is not None])
    assert np.all((z > 0.2) & (z < 1.5))         # a hand within reach of a head-worn camera
    sp = tr.speed[np.isfinite(tr.speed)]
    assert np.median(sp) < 1.0 and np.max(sp) < 5.0   # hand speeds, not depth jitter


def test_track_cli_3d_rgb(synth_factory, tmp_path):
    from egoloc.cli import build_parser, main

    choices = build_parser()._subparsers._group_actions[0].choices
    if "track" not in choices:
        pytest.skip("egoloc track is not registered yet (egoloc/commands/track.py)")
    p = synth_factory(seed=0, ego_motion="strong", duration_s=2.5)
    out = tmp_path / "t"
    assert main(["track", str(p), "--out", str(out), "--hands", "masks", "--mode", "3d-rgb"]) == 0
    d = json.loads((out / "track.json").read_text())
    assert d["mode"] == "3d-rgb" and d["speed_unit"] == "m/s"
    assert any(v is not None for v in d["hand_world"])


def measure_pseudo_depth_oracle(clip_dir, scale: str, wobble: float = 0.2, seed: int = 0) -> dict:
    """--mode 3d on pseudo-depth from an oracle network (true inverse depth x a log-normal
    per-frame scale), against the synthetic ground truth (docs/perception.md)."""
    import dataclasses
    import tempfile
    from pathlib import Path

    from egoloc.motion.pseudodepth import PseudoDepthConfig, with_pseudo_depth

    clip = load_clip(clip_dir)
    rng = np.random.default_rng(seed)

    class Oracle:
        kind, i = "relative", 0

        def predict(self, frames):
            out = []
            for _ in frames:
                d = clip.depth(self.i)
                self.i += 1
                out.append(np.where(np.isfinite(d), 1.0 / d, 0.0) * float(np.exp(rng.normal(0, wobble))))
            return out

    rgb = dataclasses.replace(clip, depth_files=None, intrinsics=None)
    spec = Path(tempfile.mkdtemp())
    (spec / "config.json").write_text("{}")
    pc = with_pseudo_depth(rgb, f"hf:{spec}", PseudoDepthConfig(scale=scale), model=Oracle())
    tr = compute_track(pc, hands="masks", mode="3d", use_cache=False)
    gs = np.load(clip_dir / "gt" / "speed.npy")
    ok = np.isfinite(tr.speed) & np.isfinite(gs)
    return {"scale": scale, "wobble": wobble, "speed_corr": round(float(np.corrcoef(tr.speed[ok], gs[ok])[0, 1]), 4),
            "speed_ratio": round(float(np.median(tr.speed[ok]) / np.median(gs[ok])), 4)}


if __name__ == "__main__":   # the BENCHMARKS.md figures: python tests/test_rgb3d.py [--oracle] CLIP_DIR...
    from pathlib import Path

    if sys.argv[1:2] == ["--oracle"]:
        import os
        import tempfile

        os.environ["EGOLOC_CACHE"] = tempfile.mkdtemp()   # the oracle is not part of the cache key
        for a in sys.argv[2:]:
            for sc in ("chain", "frame", "clip"):
                print(Path(a).name, json.dumps(measure_pseudo_depth_oracle(Path(a), sc)), flush=True)
        sys.exit(0)
    rows = []
    for a in sys.argv[1:]:
        p = Path(a)
        area = calibrated_area(p)
        r = {"clip": p.name, "true_area_m2": round(area, 5)}
        for name, kw in (("default", {}), ("calibrated", {"rgb3d": Rgb3dConfig(hand_area_m2=area)}),
                         ("calibrated_nocomp", {"rgb3d": Rgb3dConfig(hand_area_m2=area), "compensate": False}),
                         ("calibrated_raw_depth", {"rgb3d": Rgb3dConfig(hand_area_m2=area, depth_window_s=0)})):
            m = measure(p, **kw)
            m.pop("track")
            r[name] = {k: (round(v, 4) if isinstance(v, float) else v) for k, v in m.items()}
        rows.append(r)
        print(json.dumps(r), flush=True)
