"""Per-hand tracks (`--hand both`): MediaPipe hand identity across frames, per-hand masks
(masks_right/, masks_left/) and their accuracy against per-hand ground truth, track.json schema."""
from __future__ import annotations

import json
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from two_hands import compose_two_hands  # noqa: E402

from egoloc.clip import load_clip  # noqa: E402
from egoloc.errors import InputError  # noqa: E402
from egoloc.hands import HandObservation  # noqa: E402
from egoloc.hands.mediapipe_hands import choose_hand, split_hands  # noqa: E402
from egoloc.motion import compute_track  # noqa: E402
from egoloc.motion.check import hands_metrics  # noqa: E402
from egoloc.motion.track import Track  # noqa: E402


def _obs(u, v, hand, score=0.9, scale=20.0):
    lm = np.zeros((21, 2)) + [u, v]
    lm[9] = [u, v - scale]     # palm size = scale
    return HandObservation(centroid_px=np.array([u, v], float), score=score, landmarks=lm, handedness=hand)


def _labelled(per, hand):
    return [None if o is None else round(float(o.centroid_px[0])) for o in per[hand]]


def test_hands_that_cross_keep_their_identity():
    # the right hand moves right to left, the left hand left to right; they cross at frame 20,
    # where MediaPipe's labels are unreliable (both hands called the same for 5 frames)
    cands = []
    for i in range(41):
        ru, lu = 300 - 10 * i, 100 + 10 * i
        rl, ll = ("right", "left") if abs(i - 20) > 2 else ("left", "left")
        cands.append([_obs(lu, 120 + 0.5 * i, ll), _obs(ru, 120 - 0.5 * i, rl)])
    per, auto = split_hands(cands)
    assert _labelled(per, "right") == [300 - 10 * i for i in range(41)]
    assert _labelled(per, "left") == [100 + 10 * i for i in range(41)]


def test_a_hand_that_leaves_and_reenters_keeps_its_name():
    cands = []
    for i in range(60):
        c = [_obs(100 + i, 200, "right")]
        if not 20 <= i < 35:                      # the left hand is out of view for 15 frames
            c.append(_obs(400 - 3 * i, 150, "left" if i != 40 else "right"))
        cands.append(c)
    per, auto = split_hands(cands)
    assert auto == "right"
    assert [o is not None for o in per["left"]] == [not 20 <= i < 35 for i in range(60)]
    assert all(o is not None and o.centroid_px[1] == 200 for o in per["right"])


def test_nothing_links_across_a_scene_cut():
    # one hand labelled "left" before the cut; after the cut a hand at the same place labelled
    # "right": without the cut it would be one tracklet (and one name)
    cands = [[_obs(200, 100, "left", score=0.95)] for _ in range(30)] + [[_obs(201, 100, "right")] for _ in range(10)]
    chosen, _ = choose_hand(cands, "right")
    assert [c is not None for c in chosen] == [False] * 40       # linked: one tracklet, named "left"
    chosen, _ = choose_hand(cands, "right", cuts=[30])
    assert [c is not None for c in chosen] == [False] * 30 + [True] * 10


@pytest.fixture(scope="module")
def two_hand_clip(tmp_path_factory):
    from egoloc.synth import render_clip

    root = tmp_path_factory.mktemp("two")
    one = render_clip(root / "one", size=(240, 180), seed=1, ego_motion="strong")
    return compose_two_hands(one, root / "two")


def test_per_hand_tracks_match_per_hand_ground_truth(two_hand_clip):
    r = hands_metrics(two_hand_clip)
    for h in ("right", "left"):
        assert r[h]["detected"] > 0.95
        assert r[h]["pos_err_median_m"] <= 0.01, r
        assert r[h]["speed_corr"] >= 0.95, r
        assert r[h]["true_speed_std_m_s"] > 0.02, r     # both hands move here: the correlation means something
        assert 0 <= r[h]["speed_err_median_m_s"] <= 0.02, r


def test_both_keeps_the_auto_hand_at_the_top_and_right_left_keep_one(two_hand_clip):
    clip = load_clip(two_hand_clip)
    both = compute_track(clip, hand="both", use_cache=False)
    assert set(both.hands) == {"right", "left"}
    top = both.hands[both.diagnostics["hand"]]
    np.testing.assert_array_equal(both.speed, top.speed)
    right = compute_track(clip, hand="right", use_cache=False)
    assert right.hands is None and right.params["detector"]["sources"] == ["masks_right", "masks_left"]
    np.testing.assert_allclose(right.hand_world, both.hands["right"].hand_world, equal_nan=True)
    left = compute_track(clip, hand="left", use_cache=False)
    np.testing.assert_allclose(left.speed, both.hands["left"].speed, equal_nan=True)
    # the hands differ: mirrored about the image centre
    assert np.nanmedian(np.abs(both.hands["right"].hand_px[:, 0] + both.hands["left"].hand_px[:, 0]
                               - (clip.width - 1))) < 3
    auto = compute_track(clip, hand="auto", use_cache=False)   # masks/ (the union): today's single track
    assert auto.hands is None and "sources" not in auto.params["detector"]
    tr = Track.from_dict(json.loads(json.dumps(both.to_dict())))
    np.testing.assert_allclose(tr.hands["left"].hand_world, both.hands["left"].hand_world, equal_nan=True)
    assert tr.hands["left"].status == "ok"


def test_both_needs_per_hand_masks(synth_factory):
    clip = load_clip(synth_factory(seed=2))
    with pytest.raises(InputError, match="masks_right/ and masks_left/"):
        compute_track(clip, hands="masks", hand="both")


def _cli(argv: list[str], capsys) -> tuple[int, str, str]:
    """`egoloc argv` in this process (the command line's parsing, output and exit status)."""
    from egoloc.cli import main

    try:
        rc = main(argv)
    except SystemExit as e:
        rc = e.code
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def test_track_cli_hand_both(two_hand_clip, tmp_path, capsys):
    out = tmp_path / "o"
    rc, stdout, stderr = _cli(["track", str(two_hand_clip), "--out", str(out), "--hand", "both", "--no-cache"], capsys)
    assert rc == 0, stderr
    d = json.loads((out / "track.json").read_text())
    assert set(d["hands"]) == {"right", "left"}
    for h in ("right", "left"):
        assert len(d["hands"][h]["speed"]) == d["num_frames"] and len(d["hands"][h]["hand_world"]) == d["num_frames"]
    assert len(d["time_s"]) == d["num_frames"] and d["cuts"] == []
    assert "right hand" in stdout and "left hand" in stdout
    rc, _, stderr = _cli(["track", str(two_hand_clip), "--out", str(out), "--hand", "both", "--mode", "3d-rgb"], capsys)
    assert rc == 2 and "Traceback" not in stderr and len(stderr.strip().splitlines()) == 1


@pytest.mark.xdist_group("two_hands_rendered")   # its own group: runs beside the rest of the file
@pytest.mark.timeout(1200)     # about 2 min on an idle 2-core machine: the suite's heaviest test
def test_per_hand_tracks_on_a_rendered_two_hand_clip(tmp_path):
    """The renderer's own two-hand clips (both hands act, both forearms in view; per-hand masks and
    ground truth, 19 s). Each hand's speed follows its own ground truth and its position is within
    1.5 cm (what remains is the registration's frame-to-frame drift, BENCHMARKS.md). The forearms
    and held objects are left out of the registration (motion/attached.py): without that the
    camera's turns come out short and its pose drifts twice as far."""
    from egoloc.motion.attached import AttachedConfig
    from egoloc.synth import render_clip

    # synth version 3, the clip these bounds were set on; on version 4 each hand's error is lower
    # (1.4 / 0.9 cm against 1.6 / 2.1) but the union baseline's drops more (0.8 cm)
    clip = render_clip(tmp_path / "c", size=(240, 180), seed=5, ego_motion="strong", interactions=2, hand="both",
                       version=3)
    r = hands_metrics(clip)
    for h in ("right", "left"):
        assert r[h]["detected"] > 0.9
        assert r[h]["pos_err_median_m"] <= 0.015, r
        assert r[h]["speed_corr"] >= 0.95, r
    poses = np.load(clip / "gt" / "cam0_from_cam.npy")

    def camera_error(**kw):
        tr = compute_track(load_clip(clip), use_cache=False, **kw)
        turn = [np.degrees(np.arccos(np.clip((np.trace(g[:3, :3].T @ e[:3, :3]) - 1) / 2, -1, 1)))
                for g, e in zip(poses, tr.cam0_from_cam)]
        return float(np.median(np.linalg.norm(tr.cam0_from_cam[:, :3, 3] - poses[:, :3, 3], axis=1))), \
            float(np.median(turn)), tr

    (with_joined, turn, tr), (hand_only, _, _) = camera_error(), camera_error(attached=AttachedConfig(enabled=False))
    assert with_joined < 0.7 * hand_only, (with_joined, hand_only)
    # the renderer's vignette is learnt from the registered frames (motion/vignette.py) ...
    from egoloc.motion.register import RegistrationConfig
    from egoloc.motion.vignette import VignetteConfig, basis
    from egoloc.synth.render import Camera, Renderer

    h, w = load_clip(clip).height, load_clip(clip).width
    true = Renderer(None, Camera.realsense_like(w, h)).vignette[..., 0]
    vs, us = np.mgrid[0:h:10, 0:w:10].astype(np.float64)
    got = np.exp(basis(us, vs, w, h) @ np.array(tr.diagnostics["registration"]["falloff"]))
    assert np.max(np.abs(got / true[::10, ::10] - 1)) < 0.03
    # ... and without it the camera's turns come out short and its orientation drifts further (on
    # the frame-to-frame chain, where the bias adds up frame by frame; the keyframe re-registration
    # takes part of that drift away by itself)
    chain = RegistrationConfig(key_refine=False)
    _, turn_chain, _ = camera_error(registration=chain)
    _, turn_raw, _ = camera_error(registration=replace(chain, vignette=VignetteConfig(enabled=False)))
    assert turn_chain < 0.7 * turn_raw, (turn_chain, turn_raw)
    assert turn < turn_raw, (turn, turn_raw)
