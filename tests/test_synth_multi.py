"""Synthetic recordings with several interactions (the layout of synth version 3, drawn with the
version-4 hands by default): the interactions are there, in
order, agree with the geometry, and the per-hand files agree with the union."""
from __future__ import annotations

import json

import numpy as np
import pytest

from egoloc.clip import load_clip
from egoloc.synth import CONTACT_MM, render_clip
from egoloc.synth.contact import contact_intervals

SMALL = dict(size=(64, 48), fps=5.0)


@pytest.fixture(scope="module")
def both(tmp_path_factory):
    return render_clip(tmp_path_factory.mktemp("multi") / "both", seed=4, interactions=4, hand="both", **SMALL)


@pytest.fixture(scope="module")
def left(tmp_path_factory):
    return render_clip(tmp_path_factory.mktemp("multi") / "left", seed=3, interactions=2, hand="left", **SMALL)


def _ann(p):
    return json.loads((p / "annotation.json").read_text())


def _png(path):
    import cv2

    return cv2.imread(str(path), cv2.IMREAD_UNCHANGED)


def test_k_interactions_present_ordered_and_first_on_top(both, left):
    for p, k in ((both, 4), (left, 2)):
        a = _ann(p)
        ev = a["interactions"]
        assert len(ev) == k
        assert [e["contact_frame"] for e in ev] == sorted(e["contact_frame"] for e in ev)
        assert (a["contact_frame"], a["separation_frame"]) == (ev[0]["contact_frame"], ev[0]["separation_frame"])
        n = load_clip(p).num_frames
        for e in ev:
            assert e["hand"] in ("right", "left") and isinstance(e["object"], str)
            assert 0 < e["contact_frame"] < e["separation_frame"] < n
        meta = json.loads((p / "clip.json").read_text())["synth"]
        assert meta["version"] == 4 and meta["interactions"] == k
    assert {e["hand"] for e in _ann(left)["interactions"]} == {"left"}


def test_interactions_of_one_hand_do_not_overlap(both):
    ev = _ann(both)["interactions"]
    for h in ("right", "left"):
        mine = sorted((e["contact_frame"], e["separation_frame"]) for e in ev if e["hand"] == h)
        for (c0, s0), (c1, _) in zip(mine, mine[1:]):
            assert s0 <= c1


def test_interactions_follow_the_distance_rule(both):
    """Every interaction is a stretch where that hand is within CONTACT_MM of that object, and
    every such stretch is an interaction."""
    meta = json.loads((both / "gt" / "scene.json").read_text())
    names = [o["name"] for o in meta["objects"]]
    ev = {(e["hand"], e["object"], e["contact_frame"], e["separation_frame"]) for e in _ann(both)["interactions"]}
    found = set()
    for h in ("right", "left"):
        d = np.load(both / "gt" / f"hand_object_distance_{h}.npy")
        assert d.shape == (load_clip(both).num_frames, len(names))
        for j, name in enumerate(names):
            for c, s in contact_intervals(d[:, j], CONTACT_MM):
                found.add((h, name, c, s))
        touching = np.load(both / "gt" / f"contact_{h}.npy")
        assert ((touching >= 0) == (d <= CONTACT_MM / 1000).any(axis=1)).all()
    assert found == ev


def test_per_hand_masks_make_up_the_union(both):
    clip = load_clip(both)
    seen = {"right": 0, "left": 0}
    for i in range(clip.num_frames):
        name = f"{i:06d}.png"
        u = _png(both / "masks" / name) > 0
        r = _png(both / "masks_right" / name) > 0
        l_ = _png(both / "masks_left" / name) > 0
        assert not (r & l_).any()
        assert ((r | l_) == u).all()
        seen["right"] += r.any()
        seen["left"] += l_.any()
    assert seen["right"] > 0 and seen["left"] > 0     # both hands are rendered


def test_per_hand_gt_arrays(both, left):
    n = load_clip(both).num_frames
    g = both / "gt"
    for h in ("right", "left"):
        pos = np.load(g / f"hand_{h}_cam0.npy")
        sp = np.load(g / f"speed_{h}.npy")
        assert pos.shape == (n, 3) and sp.shape == (n,)
        assert np.isfinite(pos).any(axis=1).sum() > n // 4
        np.testing.assert_allclose(sp[:-1], np.linalg.norm(np.diff(pos, axis=0), axis=1) * 5.0, equal_nan=True)
        # each hand's mean lies on its own mask
        clip = load_clip(both)
        K = clip.intrinsics.matrix()
        poses = np.load(g / "cam0_from_cam.npy")
        for i in range(0, n, 9):
            m = _png(both / f"masks_{h}" / f"{i:06d}.png") > 0
            if m.sum() < 8:
                continue
            X = np.linalg.inv(poses[i]) @ np.append(pos[i], 1.0)
            uv = (K @ X[:3] / X[2])[:2]
            ys, xs = np.nonzero(m)
            assert xs.min() - 2 <= uv[0] <= xs.max() + 2 and ys.min() - 2 <= uv[1] <= ys.max() + 2
    # a clip of the left hand alone: the right hand's arrays say it is never seen
    assert np.isnan(np.load(left / "gt" / "hand_right_cam0.npy")).all()
    assert not any((_png(left / "masks_right" / f"{i:06d}.png") > 0).any() for i in range(20))


def test_same_seed_same_bytes_other_seed_other_clip(tmp_path, left):
    from test_synth import _digest

    again = render_clip(tmp_path / "again", seed=3, interactions=2, hand="left", **SMALL)
    assert _digest(again) == _digest(left)
    other = render_clip(tmp_path / "other", seed=1, interactions=2, hand="left", **SMALL)
    assert _digest(other) != _digest(left)


def test_duration_stretches_idle_time_only(tmp_path):
    p = render_clip(tmp_path / "long", seed=3, interactions=2, hand="left", duration_s=40.0, **SMALL)
    assert load_clip(p).num_frames == 200
    assert len(_ann(p)["interactions"]) == 2


def _exit_code(argv) -> int:
    from egoloc.cli import main

    try:
        return main(argv)
    except SystemExit as e:
        return e.code


@pytest.mark.parametrize("bad", [["--interactions", "0"], ["--interactions", "3", "--synth-version", "2"],
                                 ["--hand", "both", "--synth-version", "2"], ["--hand", "third"],
                                 ["--interactions", "6", "--duration", "3"], ["--synth-version", "9"]])
def test_cli_bad_multi_arguments_exit_2(tmp_path, capsys, bad):
    assert _exit_code(["synth", str(tmp_path / "o"), "--clips", "1", "--size", "32x24", "--fps", "5"] + bad) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("egoloc: error:") and "\n" not in err


def test_cli_writes_multi_clips(tmp_path, capsys):
    from egoloc.cli import main

    out = tmp_path / "d"
    assert main(["synth", str(out), "--clips", "1", "--interactions", "2", "--hand", "right", "--size", "32x24",
                 "--fps", "5", "--seed", "1"]) == 0
    assert "2 interactions" in capsys.readouterr().out
    assert len(_ann(out / "synth_0000")["interactions"]) == 2
    # version 3 asked for with one interaction: the multi-interaction format with one entry
    assert main(["synth", str(tmp_path / "e"), "--clips", "1", "--synth-version", "3", "--size", "32x24",
                 "--fps", "5"]) == 0
    a = _ann(tmp_path / "e" / "synth_0000")
    assert len(a["interactions"]) == 1 and a["interactions"][0]["hand"] == "right"
    assert json.loads((tmp_path / "e" / "synth_0000" / "clip.json").read_text())["synth"]["version"] == 3


def test_timeline_sheet_draws_every_interaction(both, tmp_path):
    import cv2

    from egoloc.synth import timeline_sheet

    img = cv2.imread(str(timeline_sheet([both, both], tmp_path / "t.png", tile_width=64)))[:, :, ::-1]
    ev = _ann(both)["interactions"]
    tiles = min(8, 2 * len(ev))
    green = (img[..., 0] == 0) & (img[..., 1] == 170) & (img[..., 2] == 0)
    red = (img[..., 0] == 230) & (img[..., 1] == 0) & (img[..., 2] == 0)
    assert green.any() and red.any()
    # one lane per hand: each hand's bar colour appears once per interaction of that hand
    for h, rgb in (("right", (220, 40, 40)), ("left", (30, 120, 220))):
        lane = (img == np.array(rgb)).all(axis=2)
        bars = cv2.connectedComponents(lane.astype(np.uint8))[0] - 1
        assert bars >= 2 * sum(e["hand"] == h for e in ev)
    assert img.shape[1] >= tiles * (64 + 8)


def _two_hand_episode(kind):
    """The first seed whose two-hand episode of this kind passes the planner's checks, planned
    alone on a desk of four objects, with each hand's distance to each object at 10 Hz."""
    from egoloc.synth import multi as M
    from egoloc.synth.contact import TargetDistance
    from egoloc.synth.scene import HandModel

    for seed in range(20):
        rng = np.random.default_rng(seed)
        objs = M._layout(rng, 4, "both")
        pl = M.Planner(rng, HandModel(), objs, ["right", "left"])
        a, b = ("right", "left") if seed % 2 else ("left", "right")
        try:
            t1 = pl.handover(a, b, 0.5) if kind == "handover" else pl.hold_while_other_acts(a, b, 0.5)
            pl.check(0.5, t1)
        except M.PlanError:
            continue
        times = np.arange(0.0, t1 + 0.5, 0.1)
        dist = {}
        for h in ("right", "left"):
            for o in objs:
                td = TargetDistance(o.shape)
                dist[h, o.name] = np.array([td.between(
                    _bodies(pl, h, t), o.pose(t, pl.tracks)) for t in times])
        return pl, a, b, times, dist
    pytest.fail(f"no seed gives a plausible {kind}")


def _bodies(pl, hand, t):
    from dataclasses import replace

    from egoloc.synth.geometry import rigid
    from egoloc.synth.multi import flip
    from egoloc.synth.scene import hand_bodies

    s, g = pl.tracks[hand].at(t)
    return [replace(b, pose=flip(hand, b.pose)) for b in hand_bodies(pl.hm, rigid(s.rot, s.pos), s.closure, g)]


def _stretches(d):
    return contact_intervals(d, CONTACT_MM)


def test_handover_passes_the_object_from_hand_to_hand():
    pl, giver, taker, times, dist = _two_hand_episode("handover")
    obj = pl.planned[0].obj
    assert [(p.hand, p.obj) for p in pl.planned] == [(giver, obj), (taker, obj)]
    (gc, gs), = _stretches(dist[giver, obj])
    (tc, ts), = _stretches(dist[taker, obj])
    assert gc < tc < gs < ts                      # the taker holds it before the giver lets go
    o = next(x for x in pl.objects if x.name == obj)
    z = np.array([o.pose(t, pl.tracks)[2, 3] for t in times])
    assert z[gc] < 0.005 and z[(tc + gs) // 2] > 0.08 and z[-1] < 0.005   # desk -> in the air -> desk
    steps = np.linalg.norm(np.diff([o.pose(t, pl.tracks)[:3, 3] for t in times], axis=0), axis=1)
    assert steps.max() < 0.1                       # moved continuously, never jumped at the switch
    for (h, name), d in dist.items():
        if name != obj:
            assert d.min() > CONTACT_MM / 1000     # nothing else was touched


def test_one_hand_holds_while_the_other_acts():
    pl, holder, other, _, dist = _two_hand_episode("hold")
    held = next(p.obj for p in pl.planned if p.hand == holder)
    moved = next(p.obj for p in pl.planned if p.hand == other)
    assert held != moved
    (hc, hs), = _stretches(dist[holder, held])
    (oc, os_), = _stretches(dist[other, moved])
    assert hc < oc < os_ < hs                       # the other hand's whole interaction inside the hold


def test_detectability_counts_each_visible_hand(both):
    pytest.importorskip("mediapipe")
    from egoloc.synth.detectability import MIN_PX, detectability

    r = detectability(both)
    visible = sum(int((_png(both / f"masks_{h}" / f"{i:06d}.png") > 0).sum() >= MIN_PX)
                  for h in ("right", "left") for i in range(load_clip(both).num_frames))
    assert r.visible == visible and 0 <= r.found <= r.visible
