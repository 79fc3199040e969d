"""Hand detectors: mask centroid, landmark masks, hand choice, masks/ detector, MediaPipe on the
real demo clips (skipped where ../shared is absent)."""
from __future__ import annotations

import json
import os

import cv2
import numpy as np
import pytest

from egoloc.clip import load_clip
from egoloc.errors import InputError
from egoloc.hands import HandObservation, frame_mask, make_detector, mask_centroid, resolve_spec
from egoloc.hands.mediapipe_hands import _suppress_duplicates, choose_hand, landmarks_mask, palm_size


def test_mask_centroid_is_mean_of_pixels():
    m = np.zeros((50, 80), bool)
    m[10:20, 30:34] = True
    m[40, 70] = True
    vs, us = np.nonzero(m)
    np.testing.assert_allclose(mask_centroid(m), [us.mean(), vs.mean()])
    assert mask_centroid(np.zeros((5, 5), bool)) is None
    assert mask_centroid(m, min_pixels=100) is None
    assert mask_centroid(None) is None


def _hand_landmarks(cx=100.0, cy=80.0, scale=40.0):
    rng = np.random.default_rng(0)
    lm = rng.uniform(-1, 1, (21, 2)) * scale + [cx, cy]
    lm[0] = [cx, cy + scale]
    lm[9] = [cx, cy - scale * 0.2]
    return lm


def test_landmarks_mask_covers_hull_and_dilates():
    lm = _hand_landmarks()
    m0 = landmarks_mask(lm, (160, 200), dilate_frac=0.0)
    m1 = landmarks_mask(lm, (160, 200), dilate_frac=0.25)
    hull = np.zeros((160, 200), np.uint8)
    cv2.fillConvexPoly(hull, cv2.convexHull(np.round(lm).astype(np.int32).reshape(-1, 1, 2)), 1)
    assert (m0 == hull.astype(bool)).mean() > 0.995
    assert m1.sum() > m0.sum() and np.all(m1[m0])
    r = 0.25 * palm_size(lm)
    # dilation is a disc of radius r: a point r/2 outside the hull's top is in, 2r outside is not
    top = int(np.floor(lm[:, 1].min()))
    col = int(round(lm[np.argmin(lm[:, 1]), 0]))
    assert m1[int(top - r / 2), col] and not m1[max(0, int(top - 2 * r)), col]


def test_landmarks_mask_at_and_beyond_the_border():
    lm = _hand_landmarks(cx=5, cy=5)
    m = landmarks_mask(lm, (100, 100))
    assert m.shape == (100, 100) and m.any() and m[0, 0]
    assert not landmarks_mask(lm + 1000, (100, 100)).any()


def _obs(u, v, hand, score=0.9, scale=20.0):
    lm = _hand_landmarks(u, v, scale)
    return HandObservation(centroid_px=np.array([u, v], float), score=score, landmarks=lm, handedness=hand)


def test_choose_hand_auto_prefers_the_steady_hand_and_absorbs_label_flips():
    cands = []
    for i in range(30):
        c = [_obs(100 + 2 * i, 80, "right" if i != 7 else "left")]     # one mislabelled frame
        if i in (10, 11):
            c.append(_obs(20, 20, "left", score=0.99))                 # a flash of the other hand
        cands.append(c)
    chosen, hand = choose_hand(cands, "auto")
    assert hand == "right"
    assert all(c is not None and abs(c.centroid_px[0] - (100 + 2 * i)) < 1e-9 for i, c in enumerate(chosen))
    left, hand = choose_hand(cands, "left")
    assert hand == "left"
    assert [i for i, c in enumerate(left) if c is not None] == [10, 11]


def test_choose_hand_empty_and_duplicates():
    chosen, hand = choose_hand([[], []], "auto")
    assert chosen == [None, None] and hand is None
    a, b = _obs(50, 50, "right", 0.9), _obs(52, 51, "right", 0.95)
    assert _suppress_duplicates([a, b]) == [b]
    far = _obs(150, 50, "left", 0.5)
    assert len(_suppress_duplicates([a, far])) == 2


def _write_clip(root, masks):
    (root / "color").mkdir(parents=True)
    (root / "masks").mkdir()
    h, w = masks[0].shape
    for i, m in enumerate(masks):
        cv2.imwrite(str(root / "color" / f"{i:06d}.png"), np.full((h, w, 3), 90, np.uint8))
        cv2.imwrite(str(root / "masks" / f"{i:06d}.png"), m.astype(np.uint8) * 255)
    (root / "clip.json").write_text(json.dumps({"fps": 30.0, "width": w, "height": h}))
    return load_clip(root)


def test_masks_detector(tmp_path):
    m = np.zeros((40, 60), bool)
    m[10:20, 30:40] = True
    clip = _write_clip(tmp_path / "c", [m, np.zeros_like(m)])
    assert resolve_spec("auto", clip) == "masks"
    det = make_detector("auto", clip)
    o = det.detect(None, 0)
    assert o.detected and np.allclose(o.centroid_px, [34.5, 14.5]) and o.mask.sum() == 100
    assert not det.detect(None, 1).detected


def test_make_detector_errors(tmp_path):
    m = np.zeros((20, 20), bool)
    clip = _write_clip(tmp_path / "c", [m])
    with pytest.raises(InputError):
        make_detector("nonsense", clip)
    with pytest.raises(InputError):
        make_detector("masks", clip, hand="both")
    clip.mask_files = None
    with pytest.raises(InputError, match="masks"):
        make_detector("masks", clip)
    assert resolve_spec("auto", clip) == "mediapipe"


@pytest.mark.parametrize("name", ["video1"])   # the hardest (motion blur, hand leaves); all three: motion.check real
def test_mediapipe_finds_the_hand_on_real_clips(demo_clips, name):
    from egoloc.motion import compute_track

    path = [p for p in demo_clips if p.stem == name]
    if not path:
        pytest.skip(f"{name}.mp4 absent")
    clip = load_clip(path[0])
    tr = compute_track(clip, hands="mediapipe", mode="2d")
    assert tr.params["hands"] == "mediapipe" and tr.diagnostics["hand"] == "right"
    assert tr.hand_detected.mean() >= 0.9
    assert tr.hand_landmarks is not None
    i = int(np.flatnonzero(tr.hand_detected)[0])
    m = frame_mask(clip, tr, i)
    assert m is not None and m.shape == (clip.height, clip.width)
    assert np.allclose(mask_centroid(m), tr.hand_px[i], atol=1.0)
    j = np.flatnonzero(~tr.hand_detected)
    if j.size:
        assert frame_mask(clip, tr, int(j[0])) is None
    # the right hand never leaves the lower part of these clips' frames
    assert np.nanmedian(tr.hand_px[:, 1]) > 0.3 * clip.height


def test_a_new_scene_restarts_the_mediapipe_graph_where_its_log_lines_are_muted():
    """MediaPipe logs from its own threads when a graph run starts: the restart a new scene asks
    for happens at the next frame, inside the detector's muted-stderr block, not in new_scene()."""
    from types import SimpleNamespace

    from egoloc import _native
    from egoloc.hands.mediapipe_hands import MediapipeDetector

    calls = []

    class Graph:   # stands in for MediaPipe's graph: records where each call happens
        def reset(self):
            calls.append(("reset", _native._DEPTH))

        def process(self, rgb, search=True):
            calls.append(("process", _native._DEPTH))
            return SimpleNamespace(multi_hand_landmarks=None, multi_handedness=None)

    det = MediapipeDetector(rescue_confidence=None)
    det._tracker, det._tracked = Graph(), 1
    frame = np.zeros((48, 64, 3), np.uint8)
    det.detect(frame, 0)
    det.new_scene()
    assert [c for c, _ in calls] == ["process"]            # nothing started yet
    det.detect(frame, 1)
    det.detect(frame, 2)
    assert [c for c, _ in calls] == ["process", "reset", "process", "process"]   # once, before the frame
    muted = not os.environ.get("EGOLOC_NATIVE_LOGS")
    assert all((depth > 0) == muted for _, depth in calls)
