"""The track stage's cheaper paths give the same answers: the planar hand-mask dilation on the
hand's box, MediaPipe's gated palm search and downscaled input, and one home for the helpers of
local Hugging Face model directories."""
from __future__ import annotations

import ast
from pathlib import Path

import cv2
import numpy as np
import pytest

from egoloc.motion.planar import _dilate_into

ROOT = Path(__file__).resolve().parents[1]


def test_box_dilation_equals_a_whole_image_dilation():
    rng = np.random.default_rng(0)
    for _ in range(150):
        h, w = (int(x) for x in rng.integers(12, 160, 2))
        hm = np.zeros((h, w), np.uint8)
        for _ in range(int(rng.integers(1, 3))):     # blobs, some cut by the image border
            cv2.circle(hm, (int(rng.integers(-8, w + 8)), int(rng.integers(-8, h + 8))), int(rng.integers(1, 25)), 1, -1)
        r = int(rng.integers(1, 20))
        whole = np.full((h, w), 255, np.uint8)
        whole[cv2.dilate(hm, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))) > 0] = 0
        box = np.full((h, w), 255, np.uint8)
        _dilate_into(box, hm, r)
        assert np.array_equal(whole, box)


def test_mediapipe_options_are_checked():
    from egoloc.hands.mediapipe_hands import MediapipeDetector

    for bad in ({"palm_every": 0}, {"palm_every": 1.5}, {"input_side": 10}, {"chunk_frames": 1}):
        with pytest.raises(ValueError):
            MediapipeDetector(None, **bad)
    p = MediapipeDetector(None).params()
    assert p["palm_every"] == 5 and p["input_side"] == 480     # part of the track's cache key


def test_gated_graph_has_one_more_gate_before_the_palm_detector():
    pytest.importorskip("mediapipe")
    from egoloc.hands.mediapipe_hands import gated_graph

    g = gated_graph()
    gates = [n for n in g.node if n.calculator == "GateCalculator"]
    assert any(list(n.input_stream) == ["palm_detection_image_wanted", "ALLOW:palm_gate"]
               and list(n.output_stream) == ["palm_detection_image"] for n in gates)
    assert "PALM_GATE:palm_gate" in g.input_stream
    palm = [n for n in g.node if n.calculator == "PalmDetectionCpu"]
    assert len(palm) == 1 and list(palm[0].input_stream) == ["IMAGE:palm_detection_image"]


def _landmarks(frames, **kw):
    from egoloc.hands.mediapipe_hands import MediapipeDetector

    d = MediapipeDetector(None, **kw)
    try:
        obs = [d.detect(f, i) for i, f in enumerate(frames)]
    finally:
        d.close()
    return [sorted((tuple(c.landmarks[0]), c.landmarks) for c in o.candidates) for o in obs]


def test_gated_palm_search_keeps_the_tracked_hands_landmarks(demo_clips):
    from egoloc.clip import load_clip

    frames = [f for _, f in load_clip(demo_clips[0]).iter_frames(0, 24)]
    every = _landmarks(frames, palm_every=1, input_side=None)
    gated = _landmarks(frames, palm_every=3, input_side=None)
    assert sum(len(x) > 0 for x in every) >= 20
    assert [len(x) > 0 for x in every] == [len(x) > 0 for x in gated]
    for a, b in zip(every, gated):
        for (_, la), (_, lb) in zip(a, b):     # where both saw the hand: the same landmarks
            assert np.abs(la - lb).max() < 1e-3


def test_downscaled_input_keeps_detections_and_moves_landmarks_little(demo_clips):
    from egoloc.clip import load_clip

    frames = [f for _, f in load_clip(demo_clips[1]).iter_frames(0, 24)]
    full = _landmarks(frames, input_side=None)
    small = _landmarks(frames, input_side=480)
    assert [len(x) > 0 for x in full] == [len(x) > 0 for x in small]
    d = [np.linalg.norm(a[0][1] - b[0][1], axis=1).mean() for a, b in zip(full, small) if a and b]
    assert len(d) >= 20 and np.median(d) < 3.0          # px on 960x540, under the detector's own jitter


HF_HELPERS = {"require_hf", "model_dir", "torch_device", "dir_fingerprint", "dtype_kw", "first_line"}


def test_hf_model_directory_helpers_have_one_home():
    defined: dict[str, list[str]] = {}
    for p in (ROOT / "egoloc").rglob("*.py"):
        for node in ast.walk(ast.parse(p.read_text(encoding="utf-8"))):
            if isinstance(node, ast.FunctionDef):
                name = node.name.lstrip("_")
                if name in HF_HELPERS:
                    defined.setdefault(name, []).append(str(p.relative_to(ROOT)))
    assert defined == {n: ["egoloc/hfmodels.py"] for n in HF_HELPERS}
    from egoloc import hfmodels
    from egoloc.hands import grounded_sam
    from egoloc.motion import pseudodepth
    from egoloc.vlm import hf

    assert grounded_sam.model_dir is hfmodels.model_dir and pseudodepth.model_dir is hfmodels.model_dir
    assert hf.dtype_kw is hfmodels.dtype_kw and hf.torch_device is hfmodels.torch_device


def test_planar_pair_that_fails_with_few_corners_is_retried_with_more(monkeypatch):
    from egoloc.motion.planar import PlanarConfig, PlanarMotion

    asked = []
    pm = PlanarMotion((120, 160), PlanarConfig(max_corners=50, retry_corners=300))

    def rel(prev, cur, max_corners):
        asked.append(max_corners)
        return (None, 3) if max_corners == 50 else (np.eye(3), 40)

    monkeypatch.setattr(pm, "_relative_with", rel)
    rng = np.random.default_rng(0)
    for _ in range(3):
        pm.add(rng.integers(0, 255, (120, 160, 3), dtype=np.uint8), None)
    assert asked == [50, 300, 50, 300] and pm.status == ["ref", "ok", "ok"]
    off = PlanarMotion((120, 160), PlanarConfig(max_corners=50, retry_corners=0))
    monkeypatch.setattr(off, "_relative_with", rel)
    off.add(np.zeros((120, 160, 3), np.uint8), None)
    off.add(np.zeros((120, 160, 3), np.uint8), None)
    assert off.status == ["ref", "failed"]
