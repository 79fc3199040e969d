"""The version-4 hand: its geometry keeps the grasp surfaces of the older hand, its wrist leaves
the back of the hand in view, its look changes colours only, and MediaPipe finds it more often."""
from __future__ import annotations

import json

import numpy as np
import pytest

from egoloc.synth.geometry import Shape, apply, inv_rigid, rigid
from egoloc.synth.scene import Grip, HandModel, hand_bodies, rot_x, rot_z

GRIPS = [(0.0, Grip(0.0, 0.0, 0.0, -0.02)), (0.5, Grip(1.2, 0.3, 0.4, -0.03)), (1.0, Grip(np.pi / 2, 0.0, 0.0, -0.04))]
POSES = [rigid(rot_z(0.3), (0.05, 0.3, 0.12)), rigid(rot_z(-0.2) @ rot_x(-0.4), (0.2, 0.05, 0.07)),
         rigid(rot_z(0.1) @ np.array([[0, 0, 1], [0, 1, 0], [-1, 0, 0]], float), (0.0, 0.35, 0.08))]


def _points_in_hand(bodies, names, H, spacing=0.002):
    rng = np.random.default_rng(0)
    pts = [apply(b.pose, b.shape.sample_surface(spacing, rng)) for b in bodies if b.name in names]
    return apply(inv_rigid(H), np.concatenate(pts))


def test_elliptic_cylinder_surface_normals_and_inside():
    a, b, h = 0.03, 0.012, 0.2
    sh = Shape("cylinder", (a, b, h))
    v, _ = sh.mesh()
    side = (v[:, 2] > 1e-9) & (v[:, 2] < h - 1e-9)
    np.testing.assert_allclose((v[side, 0] / a) ** 2 + (v[side, 1] / b) ** 2, 1.0, atol=1e-9)
    ang = np.linspace(0, 2 * np.pi, 50)
    q = np.stack([a * np.cos(ang), b * np.sin(ang), np.full_like(ang, h / 2)], axis=1)
    n = sh.normals(q, np.zeros_like(q))
    tangent = np.stack([-a * np.sin(ang), b * np.cos(ang), np.zeros_like(ang)], axis=1)
    np.testing.assert_allclose(np.einsum("ij,ij->i", n, tangent), 0.0, atol=1e-12)
    assert (np.einsum("ij,ij->i", n, q * [1, 1, 0]) > 0).all()          # outward
    assert sh.contains(q * [0.98, 0.98, 1]).all() and not sh.contains(q * [1.02, 1.02, 1]).any()
    # a round one is what it always was
    r = Shape("cylinder", (a, a, h))
    assert r.contains(np.array([[0.0, 0.029, 0.1]]))[0] and not r.contains(np.array([[0.0, 0.031, 0.1]]))[0]


@pytest.mark.parametrize("closure,grip", GRIPS)
def test_lifelike_palm_has_the_old_palm_surface_and_extent(closure, grip):
    old, new = HandModel(), HandModel(lifelike=True)
    H = POSES[0]
    pw, pl, pt = old.palm
    po = _points_in_hand(hand_bodies(old, H, closure, grip), {"palm"}, H)
    pn = _points_in_hand(hand_bodies(new, H, closure, grip), {"palm", "palm_edge_r", "palm_edge_l"}, H)
    for p in (po, pn):
        assert abs(p[:, 2].min()) < 1e-6 and abs(p[:, 0].min() + pw / 2) < 2e-4 and abs(p[:, 0].max() - pw / 2) < 2e-4
        assert abs(p[:, 1].min() + pl / 2) < 1e-6 and abs(p[:, 1].max() - pl / 2) < 1e-6
    # the fingers and thumb are where they were: the grasp surfaces do not move
    keep = {b.name: b.pose for b in hand_bodies(old, H, closure, grip) if b.name.startswith(("finger", "thumb"))}
    for b in hand_bodies(new, H, closure, grip):
        if b.name in keep:
            np.testing.assert_allclose(b.pose, keep[b.name], atol=1e-12)


@pytest.mark.parametrize("H", POSES)
def test_lifelike_wrist_leaves_the_back_of_the_hand_in_view(H):
    """Over the palm (beyond its heel) no forearm point rises above the back of the hand; the
    older round forearm covers it. Alongside the palm the new wrist reaches no further under the
    palm's plane (where a held object is) than the older one."""
    lowest = []
    for hm, covers in ((HandModel(), True), (HandModel(lifelike=True), False)):
        pw, pl, pt = hm.palm
        top = pt + 0.009 * hm.scale
        arm = _points_in_hand(hand_bodies(hm, H, 0.3, GRIPS[1][1]), {"forearm", "wrist"}, H)
        over = (np.abs(arm[:, 0]) < pw / 2) & (arm[:, 1] > -pl / 2 + 0.015) & (arm[:, 1] < pl / 2)
        assert bool((arm[over, 2] > top + 0.002).any()) == covers
        lowest.append(arm[arm[:, 1] > -pl / 2 - 0.005, 2].min())   # alongside the palm, to 5 mm behind it
    assert lowest[1] >= lowest[0] - 1e-3


def test_look_changes_colours_only():
    from egoloc.synth.render import LIFELIKE_LOOK, Camera, Look, Renderer
    from egoloc.synth.scene import make_scene

    sc = make_scene(4, fps=5.0, duration_s=4.0, lifelike=True)
    cam = Camera.realsense_like(96, 72)
    t = float(sc.timeline.t_lift)
    a = Renderer(sc, cam, Look()).render(t, np.random.default_rng(1))
    b = Renderer(sc, cam, LIFELIKE_LOOK).render(t, np.random.default_rng(1))
    assert np.array_equal(a.mask, b.mask) and np.array_equal(a.depth_true, b.depth_true)
    assert np.array_equal(a.depth_mm, b.depth_mm) and np.array_equal(a.hand_world, b.hand_world)
    assert a.mask.any() and not np.array_equal(a.color, b.color)
    # the lens blur: less pixel-to-pixel contrast across the image
    grad = [np.abs(np.diff(f.color.astype(float), axis=1)).mean() for f in (a, b)]
    assert grad[1] < grad[0]


def test_mediapipe_finds_the_version_4_hand_more_often(tmp_path):
    """One 320x240 clip, both versions (same seed): the real detector, the detectability rule
    (measured: 18/30 frames for version 2, 26/30 for version 4)."""
    pytest.importorskip("mediapipe")
    from egoloc.synth import render_clip
    from egoloc.synth.detectability import detectability

    kw = dict(seed=2, fps=5.0, duration_s=6.0, size=(320, 240))
    r2 = detectability(render_clip(tmp_path / "v2", version=2, **kw))
    v4 = render_clip(tmp_path / "v4", **kw)
    assert json.loads((v4 / "clip.json").read_text())["synth"]["version"] == 4
    r4 = detectability(v4)
    assert r2.visible >= 25 and r4.visible >= 25
    assert r4.rate >= r2.rate + 0.15, (r2, r4)
