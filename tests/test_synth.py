"""The synthetic benchmark: files load back, and depth, poses and contact ground truth agree with
the scene geometry they were rendered from."""
from __future__ import annotations


import hashlib
import json

import numpy as np
import pytest

from egoloc.clip import load_annotation, load_clip
import synth_refs as R
from egoloc.synth import CONTACT_MM, render_clip


def _gt(clip_dir):
    g = clip_dir / "gt"
    return (np.load(g / "hand_cam0.npy"), np.load(g / "cam0_from_cam.npy"), np.load(g / "speed.npy"),
            np.load(g / "hand_target_distance.npy"), json.loads((g / "scene.json").read_text()))


@pytest.fixture(scope="module")
def strong(synth_factory):
    return synth_factory(seed=3, clutter="high", ego_motion="strong")


def test_reader_loads_clip_back(synth_factory):
    p = synth_factory(seed=1)
    clip = load_clip(p)
    assert (clip.width, clip.height, clip.fps) == (160, 120, 30.0)
    assert 90 <= clip.num_frames <= 120          # 3-4 s at 30 FPS
    assert clip.has_depth and clip.has_masks and clip.depth_scale == 0.001
    assert clip.intrinsics.fx > 0 and abs(clip.intrinsics.cx - 79.5) < 1e-9
    ann = load_annotation(clip)
    assert 0 < ann.contact_frame < ann.separation_frame < clip.num_frames - 1
    hand, poses, speed, dist, _ = _gt(p)
    assert hand.shape == (clip.num_frames, 3) and poses.shape == (clip.num_frames, 4, 4)
    assert speed.shape == (clip.num_frames,) and dist.shape == (clip.num_frames,)
    np.testing.assert_allclose(poses[0], np.eye(4), atol=1e-12)
    rgb = clip.frame(ann.contact_frame)
    assert rgb.shape == (120, 160, 3) and rgb.std() > 10
    d = clip.depth(ann.contact_frame)
    assert d.shape == (120, 160) and np.nanmin(d) >= 0.2 and np.nanmax(d) <= 4.0
    m = clip.mask(ann.contact_frame)
    assert 20 < m.sum() < 0.3 * m.size          # the hand is there, and is not the whole picture


def test_speed_is_the_finite_difference_of_hand_cam0(synth_factory):
    hand, _, speed, _, _ = _gt(synth_factory(seed=1))
    expect = np.linalg.norm(np.diff(hand, axis=0), axis=1) * 30.0
    np.testing.assert_allclose(speed[:-1], expect, equal_nan=True)
    assert speed[-1] == speed[-2] or (np.isnan(speed[-1]) and np.isnan(speed[-2]))
    assert np.nanmax(speed) > 0.3                # the reach is a real movement (m/s)


def _desk_depth(scene: dict, pose: np.ndarray, K: np.ndarray, w: int, h: int) -> np.ndarray:
    """Analytic z-depth of the desk plane in a frame whose camera is at `pose` (cam0_from_cam),
    NaN where the ray misses the desk rectangle."""
    n0 = np.array(scene["desk_plane_cam0"]["normal"])
    off0 = scene["desk_plane_cam0"]["offset"]
    R, t = pose[:3, :3], pose[:3, 3]
    n, off = R.T @ n0, off0 + n0 @ t              # plane n.X + off = 0 in this camera's frame
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones((h, w))], -1)
    z = -off / (rays @ n)
    world = np.array(scene["world_from_cam0"]) @ np.concatenate(
        [(rays * z[..., None]) @ R.T + t, np.ones((h, w, 1))], -1)[..., None]
    x, y = world[..., 0, 0], world[..., 1, 0]
    ex = scene["desk_extent_world"]
    inside = (z > 0) & (x > ex["x"][0] + 0.01) & (x < ex["x"][1] - 0.01) & (y > ex["y"][0] + 0.01) & (y < ex["y"][1] - 0.01)
    return np.where(inside, z, np.nan)


def test_depth_matches_analytic_desk_plane_in_every_frame(strong):
    """Poses (gt/cam0_from_cam) + the desk plane give the depth of every desk pixel: most pixels
    agree within the noise model; noise grows with distance; invalid pixels are 0."""
    clip = load_clip(strong)
    _, poses, _, _, scene = _gt(strong)
    K = clip.intrinsics.matrix()
    assert np.abs(poses[:, :3, 3] - poses[:1, :3, 3]).max() > 0.01   # the head really moves
    near_res, far_res = [], []
    for i in range(0, clip.num_frames, 7):
        z = _desk_depth(scene, poses[i], K, clip.width, clip.height)
        d = clip.depth(i)
        both = np.isfinite(z) & np.isfinite(d)
        res = d[both] - z[both]
        sigma = 0.0008 + 0.0025 * z[both] ** 2
        inl = np.abs(res) < 4 * sigma + 0.001
        assert inl.mean() > 0.6, f"frame {i}: only {inl.mean():.0%} of desk pixels match the plane"
        assert abs(np.median(res[inl])) < 0.0015
        zz = z[both][inl]
        near_res.append(res[inl][zz < np.quantile(zz, 0.3)])
        far_res.append(res[inl][zz > np.quantile(zz, 0.7)])
    assert np.std(np.concatenate(far_res)) > 1.3 * np.std(np.concatenate(near_res))
    raw = __import__("cv2").imread(str(clip.depth_files[0]), -1)
    valid = raw[raw > 0]
    assert valid.min() >= 200 and valid.max() <= 4000
    assert 0.002 < (raw == 0).mean() < 0.3      # holes exist (edges, dropouts) but are a minority


def test_gt_pose_projects_the_target_onto_its_depth(strong):
    """The target's top centre (world, at rest) projected into early frames through
    world_from_cam0 and cam0_from_cam lands on a pixel whose depth is that point's depth."""
    clip = load_clip(strong)
    _, poses, _, _, scene = _gt(strong)
    K = clip.intrinsics.matrix()
    T = np.array(scene["target"]["world_from_target_at_rest"])
    top = T @ np.array([0, 0, scene["target"]["size"][2], 1.0])
    cam0 = np.linalg.inv(np.array(scene["world_from_cam0"])) @ top
    reach_start = int(scene["phases_s"]["reach"][0] * clip.fps) + 8
    moved = 0
    for i in range(0, reach_start):
        X = np.linalg.inv(poses[i]) @ cam0
        uv = K @ X[:3] / X[2]
        u, v = int(round(uv[0])), int(round(uv[1]))
        assert 0 <= u < clip.width and 0 <= v < clip.height
        d = clip.depth(i)[max(v - 1, 0):v + 2, max(u - 1, 0):u + 2]
        assert np.nanmin(np.abs(d - X[2])) < 0.01, f"frame {i}: depth {np.nanmedian(d):.3f} vs {X[2]:.3f}"
        moved = max(moved, np.hypot(*(uv[:2] - (K @ cam0[:3] / cam0[2])[:2])))
    assert moved > 1.0                              # ego-motion really moved the target in the image


def test_gt_hand_position_lies_on_the_mask(strong):
    clip = load_clip(strong)
    hand, poses, _, _, _ = _gt(strong)
    K = clip.intrinsics.matrix()
    checked = 0
    for i in range(0, clip.num_frames, 5):
        m = clip.mask(i)
        if m.sum() < 30:
            assert m.sum() == 0 or np.isfinite(hand[i]).all()
            continue
        X = np.linalg.inv(poses[i]) @ np.append(hand[i], 1.0)
        u, v = (K @ X[:3] / X[2])[:2]
        ys, xs = np.nonzero(m)
        assert xs.min() - 1 <= u <= xs.max() + 1 and ys.min() - 1 <= v <= ys.max() + 1
        dz = clip.depth(i)[m]
        assert abs(np.nanmedian(dz) - X[2]) < 0.04  # mean of the visible hand points vs their depth
        checked += 1
    assert checked >= 5


def test_contact_and_separation_follow_the_distance_rule(synth_factory, strong):
    for p in (synth_factory(seed=1), strong):
        ann = load_annotation(p)
        dist = np.load(p / "gt" / "hand_target_distance.npy")
        thr = CONTACT_MM / 1000
        c, s = ann.contact_frame, ann.separation_frame
        assert dist[c] <= thr and (dist[:c] > thr).all()
        assert (dist[c:s] <= thr).all() and dist[s] > thr
        assert dist[0] > 0.05 and dist[-1] > 0.05   # starts and ends well away from the object


def test_distance_is_independent_of_the_sampling(synth_factory):
    """Recompute hand-target distances from the scene with a different, denser sampling of the hand
    surface and plain unsigned distance + occupancy: they agree with gt within a millimetre, so
    the contact frame is a property of the geometry, not of the sampling."""
    from egoloc._o3d import open3d
    from egoloc.synth.geometry import apply, inv_rigid
    from egoloc.synth.scene import make_scene

    o3d = open3d()
    p = synth_factory(seed=1)
    meta = json.loads((p / "clip.json").read_text())["synth"]
    scene = make_scene(meta["seed"], fps=30.0, clutter=meta["clutter"], ego_motion=meta["ego_motion"],
                       lifelike=meta["version"] >= 4)
    dist = np.load(p / "gt" / "hand_target_distance.npy")
    v, f = scene.target.shape.mesh()
    rs = o3d.t.geometry.RaycastingScene()
    rs.add_triangles(o3d.core.Tensor(v.astype(np.float32)), o3d.core.Tensor(f.astype(np.uint32)))
    rng = np.random.default_rng(99)
    ann = load_annotation(p)
    for i in sorted({ann.contact_frame - 2, ann.contact_frame - 1, ann.contact_frame, ann.contact_frame + 3,
                     ann.separation_frame - 1, ann.separation_frame, ann.separation_frame + 1}):
        t = i / 30.0
        pts = np.concatenate([apply(b.pose, b.shape.sample_surface(0.001, rng))
                              for b in scene.hand_bodies(t) if b.role == "hand"])
        q = o3d.core.Tensor(apply(inv_rigid(scene.target_pose(t)), pts).astype(np.float32))
        d = rs.compute_distance(q).numpy().min()
        inside = rs.compute_occupancy(q).numpy().any()
        mine = 0.0 if inside else d
        assert abs(mine - max(dist[i], 0.0)) < 0.001, (i, mine, dist[i])


def test_object_moves_rigidly_with_the_hand_only_while_held(synth_factory):
    from egoloc.synth.geometry import inv_rigid
    from egoloc.synth.scene import make_scene

    p = synth_factory(seed=1)
    ann = load_annotation(p)
    meta = json.loads((p / "clip.json").read_text())["synth"]
    scene = make_scene(meta["seed"], fps=30.0, clutter=meta["clutter"], ego_motion=meta["ego_motion"],
                       lifelike=meta["version"] >= 4)
    n = load_clip(p).num_frames
    obj = np.array([scene.target_pose(i / 30) for i in range(n)])
    hand = np.array([scene.hand_pose(i / 30)[0] for i in range(n)])
    moving = np.nonzero(np.abs(np.diff(obj[:, :3, 3], axis=0)).max(axis=1) > 1e-9)[0]
    assert len(moving) > 5
    assert moving[0] >= ann.contact_frame and moving[-1] + 1 < ann.separation_frame
    rel = np.array([inv_rigid(hand[i]) @ obj[i] for i in range(moving[0], moving[-1] + 2)])
    np.testing.assert_allclose(rel, np.broadcast_to(rel[0], rel.shape), atol=1e-9)
    lift = obj[:, 2, 3].max() - obj[0, 2, 3]
    assert lift > 0.03                              # it is carried through the air, not slid


def test_hand_slows_near_the_events(synth_factory):
    hand, _, speed, _, _ = _gt(synth_factory(seed=1))
    ann = load_annotation(synth_factory(seed=1))
    peak = np.nanmax(speed)
    for e in (ann.contact_frame, ann.separation_frame):   # within 0.2 s of each event
        assert np.nanmin(speed[max(e - 6, 0):e + 4]) < 0.35 * peak


def test_five_fps_clips_last_about_six_seconds(synth_factory):
    p = synth_factory(seed=2, fps=5.0, size=(96, 72))
    clip = load_clip(p)
    assert clip.fps == 5.0 and 28 <= clip.num_frames <= 32
    ann = load_annotation(clip)
    assert 0 < ann.contact_frame < ann.separation_frame < clip.num_frames


def test_clutter_levels_and_no_ego_motion(synth_factory, strong):
    meta = json.loads((strong / "clip.json").read_text())["synth"]
    assert meta["objects"] >= 5                    # high: about 6 objects
    p = synth_factory(seed=4, clutter="low", ego_motion="none", duration_s=2.0)
    assert json.loads((p / "clip.json").read_text())["synth"]["objects"] == 1
    poses = np.load(p / "gt" / "cam0_from_cam.npy")
    np.testing.assert_allclose(poses, np.broadcast_to(np.eye(4), poses.shape), atol=1e-12)


def _digest(root):
    h = hashlib.sha256()
    for f in sorted(root.rglob("*")):
        if f.is_file():
            h.update(f.relative_to(root).as_posix().encode())
            h.update(f.read_bytes())
    return h.hexdigest()


def test_same_seed_same_bytes(tmp_path):
    kw = dict(size=(64, 48), fps=5.0, duration_s=2.0, clutter="medium")
    a = render_clip(tmp_path / "a", seed=7, **kw)
    b = render_clip(tmp_path / "b", seed=7, **kw)
    c = render_clip(tmp_path / "c", seed=8, **kw)
    assert _digest(a) == _digest(b)
    assert _digest(a) != _digest(c)


def test_render_clip_overwrites_only_a_synthetic_clip(tmp_path):
    from egoloc.errors import InputError

    kw = dict(size=(32, 24), fps=5.0, duration_s=2.0)
    p = render_clip(tmp_path / "c", seed=1, **kw)
    render_clip(p, seed=2, **kw)                       # an earlier synthetic clip: replaced
    assert json.loads((p / "clip.json").read_text())["synth"]["seed"] == 2
    assert [q.name for q in tmp_path.iterdir()] == ["c"]   # no temporary folder left behind
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "thesis.tex").write_text("precious")
    with pytest.raises(InputError, match="not a synthetic clip"):
        render_clip(mine, seed=1, **kw)
    assert (mine / "thesis.tex").read_text() == "precious"


def test_cli_synth_keeps_a_file_the_user_put_in_a_clip_folder(tmp_path, capsys):
    from egoloc.cli import main

    out = tmp_path / "data"
    args = ["synth", str(out), "--clips", "2", "--fps", "5", "--size", "32x24", "--duration", "2"]
    assert main(args) == 0
    note = out / "synth_0001" / "gt" / "my_notes.txt"
    note.write_text("precious")
    before = (out / "synth_0000" / "clip.json").stat().st_mtime_ns
    capsys.readouterr()
    assert main(args) == 2                               # refused before anything is rendered
    err = capsys.readouterr().err.strip()
    assert err.startswith("egoloc: error:") and "\n" not in err
    assert "synth_0001" in err and "gt/my_notes.txt" in err and "--overwrite" in err
    assert note.read_text() == "precious"
    assert (out / "synth_0000" / "clip.json").stat().st_mtime_ns == before   # nothing replaced
    assert main(args + ["--seed", "3"]) == 2             # again: still refused, still kept
    assert note.read_text() == "precious"
    assert main(args + ["--seed", "3", "--overwrite"]) == 0
    assert not note.exists()
    assert json.loads((out / "synth_0001" / "clip.json").read_text())["synth"]["seed"] == 3001
    assert sorted(q.name for q in out.iterdir()) == ["synth_0000", "synth_0001"]   # no temporaries


def test_cli_synth_writes_loadable_clips(tmp_path, capsys):
    from egoloc.cli import main

    out = tmp_path / "data"
    rc = main(["synth", str(out), "--clips", "2", "--seed", "5", "--fps", "5", "--size", "64x48",
               "--clutter", "medium", "--ego-motion", "none", "--duration", "2"])
    assert rc == 0
    dirs = sorted(out.iterdir())
    assert [d.name for d in dirs] == ["synth_0000", "synth_0001"]
    for d in dirs:
        clip = load_clip(d)
        assert (clip.width, clip.height, clip.fps, clip.num_frames) == (64, 48, 5.0, 10)
        assert load_annotation(clip) is not None
    assert "synth_0001" in capsys.readouterr().out
    assert _digest(dirs[0]) != _digest(dirs[1])


def _exit_code(argv) -> int:
    """egoloc.cli.main's status, whether it returns it or argparse exits with it."""
    from egoloc.cli import main

    try:
        return main(argv)
    except SystemExit as e:
        return e.code


@pytest.mark.parametrize("bad", [["--clips", "0"], ["--clips", "1", "--size", "10x10"],
                                 ["--clips", "1", "--size", "big"], ["--clips", "1", "--clutter", "extreme"],
                                 ["--clips", "1", "--fps", "-5"], ["--clips", "1", "--ego-motion", "wild"],
                                 ["--clips", "1", "--duration", "0.5"], []])
def test_cli_synth_bad_arguments_exit_2(tmp_path, capsys, bad):
    assert _exit_code(["synth", str(tmp_path / "o")] + bad) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("egoloc: error:") and "\n" not in err
    assert not (tmp_path / "o").exists()


def test_cli_synth_refuses_a_file_as_output(tmp_path, capsys):
    from egoloc.cli import main

    f = tmp_path / "file.txt"
    f.write_text("x")
    assert main(["synth", str(f), "--clips", "1"]) == 2
    assert str(f) in capsys.readouterr().err


def test_contact_sheet_marks_the_true_events(synth_factory, tmp_path):
    import cv2

    from egoloc.synth import contact_sheet

    p = synth_factory(seed=1)
    out = contact_sheet([p, p], tmp_path / "sheet.png", tile_width=80, frames_per_clip=5)
    img = cv2.imread(str(out))[:, :, ::-1]
    tile_h = 3 * 60 + 8                              # RGB, depth, mask of 80x60 plus the border
    assert img.shape[0] == 2 * (28 + tile_h + 8)
    green = (img[..., 1] == 200) & (img[..., 0] == 0) & (img[..., 2] == 0)
    red = (img[..., 0] == 230) & (img[..., 1] == 0) & (img[..., 2] == 0)
    assert green.sum() > 2 * 4 * tile_h and red.sum() > 2 * 4 * tile_h   # one border of each per clip


def test_mask_is_the_hand_not_the_forearm(synth_factory):
    """Points on the forearm's axis, projected into the image, land on unmasked pixels whose depth
    is the forearm's (so it is visible, just not in the mask); the palm centre lands on the mask."""
    from egoloc.synth.geometry import apply, inv_rigid
    from egoloc.synth.scene import make_scene

    p = synth_factory(seed=1)
    clip = load_clip(p)
    meta = json.loads((p / "clip.json").read_text())["synth"]
    scene = make_scene(meta["seed"], fps=30.0, clutter=meta["clutter"], ego_motion=meta["ego_motion"],
                       lifelike=meta["version"] >= 4)
    K = clip.intrinsics.matrix()
    c = load_annotation(clip).contact_frame
    bodies = {b.name: b for b in scene.hand_bodies(c / 30)}
    cam_from_world = inv_rigid(scene.world_from_cam(c / 30))
    mask, depth = clip.mask(c), clip.depth(c)
    fa = bodies["forearm"]
    seen = 0
    for s in np.linspace(0.06, 0.2, 8):
        X = apply(cam_from_world, apply(fa.pose, np.array([0.0, 0.0, s])))
        u, v = np.round((K @ X / X[2])[:2]).astype(int)
        if 0 <= u < clip.width and 0 <= v < clip.height:
            assert not mask[v, u]
            if np.isfinite(depth[v, u]) and abs(depth[v, u] - X[2]) < 0.03:   # axis depth minus radius
                seen += 1
    assert seen >= 3
    pc = apply(cam_from_world, apply(bodies["palm"].pose, np.array([0.0, 0.0, 0.01])))
    u, v = np.round((K @ pc / pc[2])[:2]).astype(int)
    assert mask[max(v - 2, 0):v + 3, max(u - 2, 0):u + 3].any()


def test_too_few_frames_is_bad_input(tmp_path, capsys):
    assert _exit_code(["synth", str(tmp_path / "o"), "--clips", "1", "--fps", "1", "--size", "32x24"]) == 2
    err = capsys.readouterr().err
    assert "at least 8" in err and len(err.strip().splitlines()) == 1


# Old generator versions stay the same clips: reference renders in tests/data/synth_refs,
# compared with the tolerances any CPU meets (tests/synth_refs.py says which, and regenerates).
@pytest.mark.parametrize("name", sorted(R.CASES))
def test_old_versions_render_their_reference_clips(tmp_path, name):
    kw = R.CASES[name]
    got = R.pack(render_clip(tmp_path / "a", **kw))
    assert R.differences(got, R.load(name)) == []
    if kw["version"] == 2:   # asking for one right-hand interaction as well is the same request
        again = R.pack(render_clip(tmp_path / "b", interactions=1, hand="right", **kw))
        assert set(again) == set(got) and all(np.array_equal(again[k], got[k]) for k in got)


def test_reference_comparison_sees_a_changed_clip():
    """The tolerant comparison still fails on a real change: a moved event, 1 % of pixels, a
    2 mm depth step, a pose off by 1e-5."""
    ref = R.load("v2_strong")
    assert R.differences(dict(ref), ref) == []
    ann = json.loads(str(ref["json/annotation.json"]))
    ann["contact_frame"] += 1
    assert R.differences(dict(ref, **{"json/annotation.json": np.array(json.dumps(ann))}), ref)
    col = ref["png/color"].copy()
    flat = col.reshape(-1, col.shape[-1])
    flat[:: 90] = 255 - flat[:: 90]
    assert R.differences(dict(ref, **{"png/color": col}), ref)
    dep = ref["png/depth"].copy()
    dep[dep > 0] += 2
    assert R.differences(dict(ref, **{"png/depth": dep}), ref)
    pose = ref["npy/gt/cam0_from_cam.npy"] + 1e-5
    assert R.differences(dict(ref, **{"npy/gt/cam0_from_cam.npy": pose}), ref)


def test_default_is_version_4_and_differs_from_version_2_only_in_the_hand(tmp_path):
    """Same seed, same scene draws: the target, its events and the camera agree closely; the
    hand's pixels differ (another hand, another look), and the clip says version 4."""
    kw = dict(seed=3, size=(96, 72), fps=5.0, duration_s=3.0)
    v4, v2 = render_clip(tmp_path / "v4", **kw), render_clip(tmp_path / "v2", version=2, **kw)
    assert json.loads((v4 / "clip.json").read_text())["synth"]["version"] == 4
    assert json.loads((v2 / "clip.json").read_text())["synth"]["version"] == 2
    s4, s2 = (json.loads((p / "gt" / "scene.json").read_text()) for p in (v4, v2))
    assert s4["target"] == s2["target"]
    a4, a2 = load_annotation(load_clip(v4)), load_annotation(load_clip(v2))
    assert abs(a4.contact_frame - a2.contact_frame) <= 1 and abs(a4.separation_frame - a2.separation_frame) <= 1
    c4, c2 = load_clip(v4), load_clip(v2)
    assert not np.array_equal(c4.mask(a4.contact_frame), c2.mask(a4.contact_frame))
