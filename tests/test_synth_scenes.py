"""Named synthetic scenes (`synth --scene`, `--view third`): each renders as a valid clip with
named objects and has the property it is named for; the perfect observer's per-frame state
answers reproduce every annotated state on each of them."""
from __future__ import annotations

import json
import re

import numpy as np
import pytest

from egoloc.clip import load_clip
from egoloc.synth import render_clip
from egoloc.synth.scenes import NAME_COLORS, SCENES, SHAPE_WORDS

SMALL = dict(size=(48, 36))
FPS = 5.0
NAME = re.compile(rf"({'|'.join(NAME_COLORS)}) ({'|'.join(SHAPE_WORDS.values())})")


@pytest.fixture(scope="module")
def clips(tmp_path_factory):
    root = tmp_path_factory.mktemp("scenes")
    out = {}
    for name in SCENES:
        kw = {} if name == "repeated" else {"fps": FPS}      # repeated: its own 10 FPS
        out[name] = render_clip(root / name, seed=1, scene=name, **kw, **SMALL)
    out["third"] = render_clip(root / "third", seed=1, view="third", interactions=2, fps=FPS, **SMALL)
    return out


def _ann(p):
    return json.loads((p / "annotation.json").read_text())


def _png(path):
    import cv2

    return cv2.imread(str(path), cv2.IMREAD_UNCHANGED)


def _by_hand(p):
    out: dict[str, list[dict]] = {}
    for e in _ann(p)["interactions"]:
        out.setdefault(e["hand"], []).append(e)
    return out


def test_every_scene_is_a_clip_with_named_objects(clips):
    for name, p in clips.items():
        clip = load_clip(p)
        a, c = _ann(p), json.loads((p / "clip.json").read_text())
        assert clip.num_frames == len(list((p / "color").iterdir())) >= 8
        assert c["synth"].get("scene", "third") == name and c["synth"].get("view", "ego") == \
            ("third" if name == "third" else "ego")
        assert a["interactions"], name
        objects = [o["name"] for o in json.loads((p / "gt" / "scene.json").read_text())["objects"]]
        assert len(set(objects)) == len(objects) and all(NAME.fullmatch(o) for o in objects), objects
        for e in a["interactions"]:
            assert e["object"] in objects and 0 <= e["contact_frame"] < e["separation_frame"] <= clip.num_frames
        assert (a["contact_frame"], a["separation_frame"]) == (a["interactions"][0]["contact_frame"],
                                                               a["interactions"][0]["separation_frame"])


def test_switch_has_no_free_frame_between_two_objects(clips):
    (h, inter), = _by_hand(clips["switch"]).items()
    assert len(inter) == 2
    first, second = inter
    assert first["object"] != second["object"]
    assert first["separation_frame"] == second["contact_frame"]     # the hand is never free between them
    d = np.load(clips["switch"] / "gt" / f"hand_object_distance_{h}.npy")
    touching = (d <= 0.003).any(axis=1)
    assert touching[first["contact_frame"]:second["separation_frame"]].all()


def test_handover_passes_one_object_between_the_hands(clips):
    a = _ann(clips["handover"])["interactions"]
    assert len(a) == 2 and {e["hand"] for e in a} == {"right", "left"}
    give, take = a
    assert give["object"] == take["object"]
    assert give["contact_frame"] < take["contact_frame"] < give["separation_frame"] < take["separation_frame"]


def test_repeated_shows_every_picture_twice_at_10_fps(clips):
    p = clips["repeated"]
    assert load_clip(p).fps == pytest.approx(10.0)
    n = len(list((p / "color").iterdir()))
    changed = 0
    for sub in ("color", "depth", "masks"):
        for k in range(0, n - 1, 2):
            a, b = (p / sub / f"{k:06d}.png").read_bytes(), (p / sub / f"{k + 1:06d}.png").read_bytes()
            assert a == b, (sub, k)
        if sub == "color":
            changed = sum((p / sub / f"{k:06d}.png").read_bytes() != (p / sub / f"{k + 2:06d}.png").read_bytes()
                          for k in range(0, n - 2, 2))
    assert changed > n // 4                                   # the pictures do move between pairs
    for e in _ann(p)["interactions"]:
        assert e["contact_frame"] % 2 == 0 and e["separation_frame"] % 2 == 0


def test_lost_masks_are_empty_over_stretches_that_cover_events(clips):
    p = clips["lost"]
    lost = np.load(p / "gt" / "masks_lost.npy")
    n = len(lost)
    seen = np.isfinite(np.load(p / "gt" / "hand_right_cam0.npy")).all(axis=1)
    for i in range(n):
        m = _png(p / "masks" / f"{i:06d}.png")
        if lost[i]:
            assert not m.any() and not _png(p / "masks_right" / f"{i:06d}.png").any()
        elif seen[i]:
            assert m.any()
    assert (lost & seen).sum() >= 4                            # the hand is in view where the detector lost it
    for e in _ann(p)["interactions"]:
        events = [f for f in (e["contact_frame"], e["separation_frame"]) if f < n]
        assert any(lost[f] for f in events), e


def test_fingertip_touches_and_pushes_without_a_grasp(clips):
    from egoloc.synth.multi import make_multi_scene
    from egoloc.synth.scenes import staging

    p = clips["fingertip"]
    a = _ann(p)["interactions"]
    kinds = [e["kind"] for e in json.loads((p / "gt" / "scene.json").read_text())["episodes_s"]]
    assert kinds == ["touch", "push"] and len(a) == 2
    sc = make_multi_scene(1, interactions=2, staging=staging("fingertip"), fps=FPS)
    for e in a:
        for f in range(e["contact_frame"], e["separation_frame"]):
            state, _ = sc.tracks["right"].at(sc.plan_time(f / FPS))
            assert state.closure <= 0.1                         # the hand stays open
    push = next(o for o in sc.objects if o.holds)
    moved = np.linalg.norm(push.pose(1e9, sc.tracks)[:2, 3] - push.pose0[:2, 3])
    assert 0.015 <= moved <= 0.05
    assert push.pose(1e9, sc.tracks)[2, 3] == pytest.approx(0.0, abs=1e-9)   # slid along the desk


def test_third_person_camera_is_still_and_far(clips):
    p = clips["third"]
    poses = np.load(p / "gt" / "cam0_from_cam.npy")
    assert np.allclose(poses, np.eye(4), atol=1e-9)
    hand = np.load(p / "gt" / "hand_right_cam0.npy")
    far = np.linalg.norm(hand[np.isfinite(hand).all(axis=1)], axis=1)
    assert len(far) > 10 and far.min() > 0.7                   # ego clips: about 0.3-0.5 m
    masks = np.stack([_png(p / "masks" / f"{i:06d}.png") for i in range(len(poses))])
    assert (masks > 0).mean(axis=(1, 2)).max() < 0.03


def test_perfect_observer_reproduces_every_annotated_state(clips, tmp_path):
    """The per-frame state question with tau = 0 and lapse = 0: every frame of every scene,
    for each hand, answers what the annotation says (the object by its annotated name)."""
    from egoloc.vlm.base import ClipContext
    from egoloc.vlm.client import VLMClient
    from egoloc.vlm.sim import SimBackend

    png = b"\x89PNG not looked at"
    for name, p in clips.items():
        clip = load_clip(p)
        client = VLMClient(SimBackend(tau=0.0, lapse=0.0), cache_dir=tmp_path / "cache", use_cache=False)
        client.bind(ClipContext(clip))
        inter = _ann(p)["interactions"]
        for hand in sorted({e["hand"] for e in inter}):
            got = {}
            for a in range(0, clip.num_frames, 9):
                ans = client.frame_states(png, list(range(a, min(a + 9, clip.num_frames))), hand=hand)
                assert ans.ok, (name, ans.error)
                got.update({s.frame: s for s in ans.states})
            for f in range(clip.num_frames):
                truth = next((e["object"] for e in inter if e["hand"] == hand
                              and e["contact_frame"] <= f < e["separation_frame"]), None)
                s = got[f]
                assert (s.state, s.object) == (("holding", truth) if truth else ("free", None)), (name, hand, f)


@pytest.mark.parametrize("argv", [["--scene", "nope"], ["--scene", "handover", "--hand", "right"],
                                  ["--scene", "switch", "--synth-version", "2"], ["--view", "side"],
                                  ["--scene", "switch", "--interactions", "5"]])
def test_cli_bad_scene_arguments_exit_2(tmp_path, capsys, argv):
    from egoloc.cli import main

    with pytest.raises(SystemExit) as e:
        rc = main(["synth", str(tmp_path / "o"), "--clips", "1", "--size", "48x36", *argv])
        raise SystemExit(rc)
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and err.strip()


def test_cli_writes_a_named_scene(tmp_path, capsys):
    from egoloc.cli import main

    assert main(["synth", str(tmp_path / "o"), "--clips", "1", "--size", "48x36", "--fps", "5",
                 "--scene", "switch", "--view", "third"]) == 0
    c = json.loads((tmp_path / "o" / "synth_0000" / "clip.json").read_text())
    assert c["synth"]["scene"] == "switch" and c["synth"]["view"] == "third"
    assert "2 interactions" in capsys.readouterr().out


def test_offline_judge_names_what_the_hand_holds_by_its_colour(clips, tmp_path):
    """The heuristic judge's per-frame answer: where it sees the hand holding something, the
    colour word it gives is that of the annotated object (a handover: one object, both hands)."""
    from egoloc.motion import compute_track
    from egoloc.vlm.base import ClipContext
    from egoloc.vlm.client import VLMClient
    from egoloc.vlm.heuristic import HeuristicBackend

    p = clips["handover"]
    clip = load_clip(p)
    colour = _ann(p)["interactions"][0]["object"].split()[0]
    c = VLMClient(HeuristicBackend(), use_cache=False)
    c.bind(ClipContext(clip, compute_track(clip, mode="3d")))
    named = []
    for hand in ("right", "left"):
        for a in range(0, clip.num_frames, 9):
            ans = c.frame_states(b"\x89PNG", list(range(a, min(a + 9, clip.num_frames))), hand=hand)
            assert ans.ok, ans.error
            named += [s.object for s in ans.states if s.state == "holding"]
    assert len(named) >= 6
    assert sum(n == f"{colour} object" for n in named) >= 0.8 * len(named), named


def test_session_records_each_tile_and_a_failed_answer(clips, tmp_path):
    """Session.ask_frame_states on the repeated scene: tiles are distinct pictures, each tile's
    answer is recorded with its clip frame; an unreadable answer is recorded with its error."""
    from egoloc.localize.session import Session
    from egoloc.localize.types import LocateConfig
    from egoloc.motion import compute_track
    from egoloc.vlm.base import Backend, ClipContext, VLMReply
    from egoloc.vlm.client import VLMClient
    from egoloc.vlm.sim import SimBackend

    class Garbled(Backend):
        name = model = "garbled"

        def complete(self, req):
            return VLMReply(text="1: free\n2: perhaps")

    clip = load_clip(clips["repeated"])
    track = compute_track(clip, mode="3d")
    inter = _ann(clips["repeated"])["interactions"]
    for backend in (SimBackend(tau=0.0, lapse=0.0), Garbled()):
        client = VLMClient(backend, use_cache=False, max_retries=0)
        client.bind(ClipContext(clip, track))
        ss = Session(clip, track, client, LocateConfig(), tmp_path / backend.name, hand="right")
        assert ss.num_frames < clip.num_frames                       # the repeats are one picture each
        pics = list(range(8, 14))
        ans, rec = ss.ask_frame_states(pics, 0, name="states")
        assert rec["frames"] == pics and rec["image"] and len(rec["image_size"]) == 2
        if backend.name == "sim":
            assert ans.ok and rec["error"] is None
            for a, p in zip(rec["answers"], pics):
                f = ss.clip_frame(p)
                truth = next((e["object"] for e in inter if e["contact_frame"] <= f < e["separation_frame"]), None)
                assert a == {"frame": f, "state": "holding" if truth else "free", "object": truth}
        else:
            assert not ans.ok and rec["answers"] == [] and "after one re-ask" in rec["error"]
