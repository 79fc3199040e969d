"""Tiles a model can judge: a crop around the tracked hand (at most 1/3 of the frame's width,
sent at >= 320 px on its long side), the whole frame where the hand is not tracked, and the
rounds' record of each image's size and crop box (DESIGN §9, "Image scale")."""
from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from egoloc import grid as G
from egoloc.localize import LocateConfig, locate_clip
from egoloc.localize.session import Session


def _contains(outer, inner) -> bool:
    return outer[0] <= inner[0] and outer[1] <= inner[1] and outer[2] >= inner[2] and outer[3] >= inner[3]


@pytest.mark.parametrize("W,H", [(640, 480), (1920, 1080), (480, 640), (96, 72)])
def test_crop_box_is_at_most_a_third_and_holds_the_hand(W, H):
    rng = np.random.default_rng(W + H)
    for _ in range(300):
        bw, bh = rng.integers(1, max(2, W // 3)), rng.integers(1, max(2, int(W / 3 * H / W)))
        x0, y0 = rng.integers(0, W - bw + 1), rng.integers(0, H - bh + 1)
        hand = (int(x0), int(y0), int(x0 + bw), int(y0 + bh))
        near = None
        if rng.random() < 0.5:                      # an object region beside the hand
            ox, oy = rng.integers(0, W - 10), rng.integers(0, H - 10)
            near = (int(ox), int(oy), int(ox + 10), int(oy + 10))
        box = G.crop_box(W, H, hand, near)
        if box is None:                             # only a hand taller than the largest crop
            assert bh > int(int(W * G.CROP_MAX_FRAC) * H / W)
            continue
        cw, ch = box[2] - box[0], box[3] - box[1]
        assert cw <= W / 3 and _contains(box, hand)
        assert 0 <= box[0] and 0 <= box[1] and box[2] <= W and box[3] <= H
        assert cw >= int(W * G.CROP_MIN_FRAC)
        assert ch == pytest.approx(cw * H / W, abs=1.0) or ch == bh   # the frame's aspect ratio


def test_crop_box_takes_in_the_touched_object_and_refuses_a_huge_hand():
    W, H = 640, 480
    hand = (300, 200, 340, 240)
    obj = (345, 215, 380, 245)
    box = G.crop_box(W, H, hand, obj)
    assert _contains(box, hand) and _contains(box, obj)
    assert G.crop_box(W, H, (0, 0, 300, 100)) is None           # wider than a third: the whole frame
    assert G.crop_box(W, H, (700, 10, 720, 30)) is None         # outside the frame
    # a far object cannot stretch the crop past a third; the hand stays in it
    box = G.crop_box(W, H, hand, (0, 0, 10, 10))
    assert box[2] - box[0] <= W / 3 and _contains(box, hand)


@pytest.mark.parametrize("cw,ch,width", [(32, 24, None), (213, 160, None), (213, 160, 160), (640, 360, 320),
                                         (60, 80, None), (24, 32, 100)])
def test_a_crop_is_sent_at_320_px_or_more(cw, ch, width):
    w = G.send_width(cw, ch, width)
    long_side = max(w, w * ch / cw)
    assert long_side >= G.MIN_TILE_LONG_SIDE - 1e-9
    for n in (1, 2, 4, 8, 9):                  # up to a 3x3 grid the bounds leave 320 px
        size = G.tile_size([np.zeros((ch, cw, 3), np.uint8)] * n, w)
        assert max(size) >= G.MIN_TILE_LONG_SIDE - 1


@pytest.mark.parametrize("W,H,n", [(640, 480, 18), (160, 120, 18), (1920, 1080, 18), (500, 500, 12),
                                   (480, 640, 16)])
def test_a_state_question_keeps_its_crops_at_320_px(W, H, n):
    """The per-frame state question shows as many frames as keep a crop at >= 320 px on its long
    side within the size bounds: 6x3 for 4:3 and 16:9, fewer for other shapes; and any grid of
    crops is arranged to keep them there (16 tiles of 4:3: 6x3, where 4x4 would shrink them to
    252 px)."""
    k = G.crop_grid_tiles(W, H)
    assert k == n
    least = G.MIN_TILE_LONG_SIDE
    cw = int(W * G.CROP_MAX_FRAC)
    crop = np.zeros((round(cw * H / W), cw, 3), np.uint8)
    w = G.send_width(crop.shape[1], crop.shape[0])
    for m in range(1, k + 1):
        img = G.build_grid([crop] * m, tile_width=w, min_long=least)
        assert max(G.tile_size([crop] * m, w, least)) >= least
        assert max(img.shape[:2]) <= G.MAX_LONG_SIDE and min(img.shape[:2]) <= G.MAX_SHORT_SIDE
    if k < G.GRID_MOST_TILES:                   # one more frame would shrink the tiles
        assert max(G.tile_size([crop] * (k + 1), w, least)) < least
    if W * 3 == H * 4:                           # the plain square layout would
        assert max(G.tile_size([crop] * 16, w)) < least


# ---- the session's tiles on a hand that is tracked in some frames only ---------------------

def _session(detected, crop="auto", interactions="all", landmarks=False):
    n, W, H = len(detected), 640, 480
    frames = {i: np.full((H, W, 3), i, np.uint8) for i in range(n)}
    px = np.array([[320.0 + 5 * i, 240.0] if d else [np.nan, np.nan] for i, d in enumerate(detected)])
    lm = None
    if landmarks:
        lm = np.full((n, 21, 2), np.nan)
        for i, d in enumerate(detected):
            if d:
                lm[i] = [[300 + j, 220 + j] for j in range(21)]     # a 21 x 21 px hand
    clip = SimpleNamespace(num_frames=n, fps=10.0, width=W, height=H, mask_files=None, hand_mask_files={},
                           read_frames=lambda idx: {i: frames[i] for i in idx})
    track = SimpleNamespace(hand_detected=np.array(detected), hand_px=px, hand_landmarks=lm, hands=None,
                            speed=np.zeros(n), diagnostics={"hand": "right"})
    cfg = LocateConfig(vlm="sim", interactions=interactions, crop=crop)
    return Session(clip, track, None, cfg)


def test_untracked_frames_are_whole_frames_and_tracked_ones_crops():
    ss = _session([True, False, True, False])
    assert ss.crops
    tiles = ss.tiles([0, 1, 2, 3])
    assert [t.crop is None for t in tiles] == [False, True, False, True]
    assert tiles[1].image.shape == (480, 640, 3)                     # the whole frame
    for t, cx in ((tiles[0], 320.0), (tiles[2], 330.0)):
        hand = G.centre_box(cx, 240.0, 640)
        assert _contains(t.crop, hand) and t.crop[2] - t.crop[0] <= 640 / 3
        assert t.image.shape[:2] == (t.crop[3] - t.crop[1], t.crop[2] - t.crop[0])
    # a grid of them: every tile sent at the crop's size policy, >= 320 px long
    img, tiles, size = ss.tile_grid([0, 1, 2, 3])
    assert max(size) >= 320 and img.shape[1] >= 2 * size[0]


def test_the_other_hands_track_gives_no_box():
    ss = _session([True, True])
    ss.hand = "left"                     # the track follows the right hand only
    assert ss.hand_box(0) is None and ss.tiles([0])[0].crop is None
    ss.hand = "right"
    assert ss.hand_box(0) is not None


def test_landmarks_give_the_hand_box():
    ss = _session([True, True], landmarks=True)
    assert ss.hand_box(0) == (300, 220, 321, 241)
    assert _contains(ss.tiles([0])[0].crop, (300, 220, 321, 241))


def test_crops_default_to_the_every_interaction_search():
    assert not _session([True], interactions="one").crops
    assert _session([True], interactions="one", crop="on").crops
    assert not _session([True], crop="off").crops
    assert _session([True, True], crop="off").tiles([0])[0].crop is None
    from egoloc.errors import InputError

    with pytest.raises((InputError, ValueError)):
        LocateConfig(interactions="all", crop="maybe").validate()


# ---- end to end: --interactions all records each image's size and crop box ------------------

@pytest.fixture(scope="module")
def small_clip(tmp_path_factory):
    from egoloc.synth import render_clip

    return render_clip(tmp_path_factory.mktemp("crops") / "clip", seed=7, interactions=2, hand="both",
                       size=(96, 72), fps=8.0)


def test_every_interaction_rounds_record_sizes_and_crops(small_clip, tmp_path):
    from egoloc.result import read_result

    res = locate_clip(small_clip, tmp_path / "o", LocateConfig(vlm="sim:tau=0,lapse=0", interactions="all"))
    W = json.loads((Path(small_clip) / "clip.json").read_text())["width"]
    rounds = [r for i in res["interactions"] for t in i["trials"] for r in t["rounds"]]
    assert rounds
    crops = []
    for r in rounds:
        assert len(r["tile_crops"]) == len(r["grid_frames"]) and len(r["image_size"]) == 2
        assert max(r["tile_size"]) >= 320
        crops += [c for c in r["tile_crops"] if c is not None]
    assert crops and all(c[2] - c[0] <= W / 3 for c in crops)
    # the per-frame state questions (the search's coverage) record theirs the same way
    states = [q for h in res["coverage"]["hands"].values() for q in h["questions"]]
    assert states and any("crops" in q for q in states)

    # a question with a crop sends its tiles at >= 320 px too (grid.crop_grid_tiles: 18 in 6x3 for 4:3)
    assert all(len(q["crops"]) == len(q["frames"]) <= G.crop_grid_tiles(W, W * 3 // 4) and max(q["tile_size"]) >= 320
               for q in states if "crops" in q and any(q["crops"]))
    # the typed record reads them back
    typed = read_result(tmp_path / "o" / "result.json")
    assert any(r.tile_crops for r in typed.rounds)
    # crops off: whole frames, nothing recorded
    off = locate_clip(small_clip, tmp_path / "off", LocateConfig(vlm="sim:tau=0,lapse=0", interactions="all",
                                                                  crop="off"))
    assert all("tile_crops" not in r for i in off["interactions"] for t in i["trials"] for r in t["rounds"])
    # the simulated observer reads no pixels: the same interactions either way
    key = lambda r: [(i["hand"], i["contact_frame"], i["separation_frame"]) for i in r["interactions"]]   # noqa: E731
    assert key(off) == key(res)


def test_each_hands_landmarks_are_kept_and_give_its_box():
    from egoloc.motion.track import HandTrack

    n = 3
    lm = np.full((n, 21, 2), np.nan)
    lm[1] = [[400 + j, 100 + 2 * j] for j in range(21)]
    ht = HandTrack(hand_detected=np.array([False, True, False]), hand_px=np.array([[np.nan] * 2, [410, 120], [np.nan] * 2]),
                   speed=np.zeros(n), hand_landmarks=lm)
    back = HandTrack.from_dict(json.loads(json.dumps(ht.to_dict())), n)
    assert np.allclose(back.hand_landmarks[1], lm[1]) and np.isnan(back.hand_landmarks[0]).all()
    ss = _session([False, False, False])
    ss.track.hands = {"left": back}
    ss.hand = "left"
    assert ss.hand_box(1) == (400, 100, 421, 141) and ss.hand_box(0) is None
