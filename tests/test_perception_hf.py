"""Learned perception from local weights (the hf extra): the grounded-sam hand detector and
Depth Anything pseudo-depth, with tiny randomly initialised models built from configs here,
saved with save_pretrained and reloaded through the user-facing options. Random weights give
nonsense boxes, masks and depth: what is checked is shapes, units, the scale handling, the
failure paths and that track/locate survive with a clear status."""
from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from egoloc.errors import InputError
from optional import requires

pytestmark = [pytest.mark.hf, requires("torch", "transformers", hint="the hf extra")]

VOCAB = ["[PAD]", "[UNK]", "[CLS]", "[SEP]", "[MASK]", "hand", ".", "a", "the", "object"]


def build_dino(d):
    import torch
    from transformers import (BertConfig, BertTokenizer, GroundingDinoConfig, GroundingDinoForObjectDetection,
                              GroundingDinoImageProcessor, GroundingDinoProcessor, SwinConfig)

    d.mkdir(parents=True)
    (d / "vocab.txt").write_text("\n".join(VOCAB))
    tok = BertTokenizer(str(d / "vocab.txt"))
    swin = SwinConfig(image_size=64, patch_size=4, embed_dim=16, depths=[1, 1, 1, 1], num_heads=[1, 1, 1, 1],
                      window_size=2, out_features=["stage2", "stage3", "stage4"])
    bert = BertConfig(vocab_size=len(VOCAB), hidden_size=32, num_hidden_layers=1, num_attention_heads=2,
                      intermediate_size=32, max_position_embeddings=64)
    cfg = GroundingDinoConfig(backbone_config=swin, text_config=bert, d_model=32, encoder_layers=1, decoder_layers=1,
                              encoder_ffn_dim=32, decoder_ffn_dim=32, encoder_attention_heads=2,
                              decoder_attention_heads=2, num_queries=10, num_feature_levels=4, encoder_n_points=1,
                              decoder_n_points=1, max_text_len=16, use_timm_backbone=False, backbone=None,
                              use_pretrained_backbone=False)
    torch.manual_seed(0)
    GroundingDinoForObjectDetection(cfg).save_pretrained(d)
    GroundingDinoProcessor(image_processor=GroundingDinoImageProcessor(size={"shortest_edge": 64, "longest_edge": 96}),
                           tokenizer=tok).save_pretrained(d)
    return d


def build_sam(d):
    import torch
    from transformers import (SamConfig, SamImageProcessor, SamMaskDecoderConfig, SamModel, SamProcessor,
                              SamPromptEncoderConfig, SamVisionConfig)

    cfg = SamConfig(
        vision_config=SamVisionConfig(hidden_size=16, num_hidden_layers=1, num_attention_heads=2, image_size=64,
                                      patch_size=16, output_channels=16, window_size=2, global_attn_indexes=[0],
                                      mlp_dim=32, num_pos_feats=8),
        prompt_encoder_config=SamPromptEncoderConfig(hidden_size=16, image_size=64, patch_size=16, mask_input_channels=4),
        mask_decoder_config=SamMaskDecoderConfig(hidden_size=16, num_hidden_layers=1, num_attention_heads=2, mlp_dim=32,
                                                 iou_head_hidden_dim=16))
    torch.manual_seed(1)
    SamModel(cfg).save_pretrained(d)
    SamProcessor(image_processor=SamImageProcessor(size={"longest_edge": 64}, pad_size={"height": 64, "width": 64},
                                                   mask_size={"longest_edge": 16},
                                                   mask_pad_size={"height": 16, "width": 16})).save_pretrained(d)
    return d


def build_depth(d, alive: bool):
    """alive=False: the head's final ReLU gives all zeros (a dead network: no valid depth);
    alive=True: a positive bias on the last conv gives positive, varying relative depth."""
    import torch
    from transformers import DepthAnythingConfig, DepthAnythingForDepthEstimation, Dinov2Config, DPTImageProcessor

    bb = Dinov2Config(hidden_size=32, num_hidden_layers=2, num_attention_heads=2, intermediate_size=64, image_size=56,
                      patch_size=14, out_features=["stage1", "stage2"], reshape_hidden_states=False)
    cfg = DepthAnythingConfig(backbone_config=bb, reassemble_hidden_size=32, patch_size=14, neck_hidden_sizes=[16, 32],
                              fusion_hidden_size=16, head_hidden_size=8, reassemble_factors=[2, 1],
                              depth_estimation_type="relative")
    torch.manual_seed(2)
    m = DepthAnythingForDepthEstimation(cfg)
    with torch.no_grad():
        if alive:
            m.head.conv3.bias.fill_(1.0)
            m.head.conv3.weight.mul_(50.0)
        else:
            m.head.conv3.bias.zero_()
            m.head.conv3.weight.zero_()
    m.save_pretrained(d)
    DPTImageProcessor(size={"height": 56, "width": 56}, keep_aspect_ratio=True, ensure_multiple_of=14,
                      do_pad=False).save_pretrained(d)
    return d


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    root = tmp_path_factory.mktemp("hfmodels")
    return {"dino": build_dino(root / "dino"), "sam": build_sam(root / "sam"),
            "depth_dead": build_depth(root / "depth_dead", False), "depth": build_depth(root / "depth", True)}


N_FRAMES = 16


@pytest.fixture
def rgb_only(synth_factory, tmp_path):
    """The first frames of a synthetic clip without depth or intrinsics: what a phone video
    (plus a segmenter's masks/) gives."""
    src = synth_factory(seed=0, ego_motion="strong", duration_s=2.5)   # the clip tests/test_rgb3d.py uses
    d = tmp_path / "rgbonly"
    for sub in ("color", "masks"):
        (d / sub).mkdir(parents=True)
        for f in sorted((src / sub).iterdir())[:N_FRAMES]:
            shutil.copy(f, d / sub / f.name)
    meta = json.loads((src / "clip.json").read_text())
    meta.pop("intrinsics", None)
    (d / "clip.json").write_text(json.dumps(meta))
    # for the sim fallback of _judge() only (nothing that tracks reads it): frames inside the cut
    (d / "annotation.json").write_text(json.dumps({"contact_frame": 5, "separation_frame": 11}))
    return d


def _cli(argv, capsys):
    from egoloc.cli import main

    rc = main(argv)
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def _assert_located(rc, so, err):
    """locate ran the clip to the end (nonsense speeds from random weights included)."""
    assert rc == 0, so + err


def _has_command(name):
    from egoloc.cli import build_parser

    return name in build_parser()._subparsers._group_actions[0].choices


def _judge():
    """The offline judge the brief asks for; the exact simulated observer where it is not built yet."""
    try:
        import egoloc.vlm.heuristic  # noqa: F401
        return "heuristic"
    except ImportError:
        return "sim:tau=0,lapse=0"


# ---- grounded-sam ----------------------------------------------------------------------------------
def test_grounded_sam_spec_and_missing_directories(models, rgb_only, tmp_path):
    from egoloc.clip import load_clip
    from egoloc.hands import make_detector
    from egoloc.hands.grounded_sam import parse_spec

    clip = load_clip(rgb_only)
    assert parse_spec("a,b") == ("a", "b", {})
    assert parse_spec("a, b,box=0.4,text=0.2,batch=3")[2] == {"box_threshold": 0.4, "text_threshold": 0.2, "batch_size": 3}
    for bad in ("", "onlyone", "a,b,colour=3", "a,b,box=high", "box=1,b"):
        with pytest.raises(InputError):
            parse_spec(bad)
    missing = tmp_path / "no-such-dino"
    with pytest.raises(InputError, match="no-such-dino"):
        make_detector(f"grounded-sam:{missing},{models['sam']}", clip)
    with pytest.raises(InputError, match="config.json"):
        make_detector(f"grounded-sam:{models['dino']},{tmp_path}", clip)
    with pytest.raises(InputError, match="threshold"):
        make_detector(f"grounded-sam:{models['dino']},{models['sam']},box=1.5", clip)


def test_grounded_sam_detects_in_batches_with_masks_of_frame_size(models, rgb_only):
    from egoloc.clip import load_clip
    from egoloc.hands import make_detector

    clip = load_clip(rgb_only)
    det = make_detector(f"grounded-sam:{models['dino']},{models['sam']},batch=3", clip)
    assert det.name == "grounded-sam" and det.device in ("cpu", "cuda")
    frames = [f for _, f in clip.iter_frames(0, 4)]
    seq = [det.detect(f, i) for i, f in enumerate(frames)]       # read-ahead batches of 3
    assert set(det._ahead) == {4, 5}   # frames 3..5 were the second batch
    for i, o in enumerate(seq):
        one = det.detect_batch([frames[i]])[0]                    # the same frame alone
        assert o.detected == one.detected
        if o.detected:
            assert o.mask.shape == (clip.height, clip.width) and o.mask.dtype == bool
            assert 0 <= o.centroid_px[0] < clip.width and 0 <= o.centroid_px[1] < clip.height
            assert det.box_threshold <= o.score <= 1.0
            assert o.mask.sum() == max(c.mask.sum() for c in o.candidates)   # the largest plausible mask
            assert len(o.candidates) <= det.max_candidates
            assert abs(int(o.mask.sum()) - int(one.mask.sum())) <= 0.05 * o.mask.size
    p = det.params()
    assert p["box_threshold"] == 0.3 and p["text_threshold"] == 0.25 and p["dino_fingerprint"]
    det.close()
    # nothing plausible (every box larger than the bound): no hand, never a crash
    none = make_detector(f"grounded-sam:{models['dino']},{models['sam']},max_box=0.0000001", clip)
    assert not any(none.detect(f, i).detected for i, f in enumerate(frames[:2]))


def test_grounded_sam_keeps_the_largest_plausible_mask(models, rgb_only, monkeypatch):
    """The documented choice, on boxes and masks given directly (the networks are random)."""
    from egoloc.clip import load_clip
    from egoloc.hands.grounded_sam import GroundedSamDetector

    clip = load_clip(rgb_only)
    det = GroundedSamDetector(clip, spec=f"{models['dino']},{models['sam']}")
    h, w = 120, 160
    frame = np.zeros((h, w, 3), np.uint8)
    small, big, leaky = np.zeros((h, w), bool), np.zeros((h, w), bool), np.zeros((h, w), bool)
    small[10:30, 10:30] = True            # 400 px, box score 0.9
    big[50:100, 60:120] = True            # 3000 px, box score 0.5
    leaky[:, :] = True                    # SAM spilling over the whole image: clipped to its box
    boxes = [[(np.array([10, 10, 30, 30.0]), 0.9), (np.array([60, 50, 120, 100.0]), 0.5)],
             [(np.array([0, 0, 40, 40.0]), 0.8)],
             [(np.array([0, 0, 100, 100.0]), 0.7)],
             []]
    sparse = np.zeros((h, w), bool)
    sparse[0:3, 0:3] = True               # 9 px in a 10,000 px box: below min_fill
    masks = [[small, big], [leaky], [sparse], []]
    monkeypatch.setattr(det, "boxes", lambda frames: boxes)
    monkeypatch.setattr(det, "masks", lambda frames, b: masks)
    a, b, c, d = det.detect_batch([frame] * 4)
    assert a.detected and a.mask.sum() == 3000 and a.score == 0.5 and len(a.candidates) == 2
    assert tuple(np.round(a.centroid_px, 1)) == (89.5, 74.5)
    assert b.detected and b.mask.sum() == 40 * 40 and not b.mask[50:, :].any()
    assert not c.detected and not d.detected and d.candidates == []


def test_track_and_locate_with_grounded_sam(models, rgb_only, tmp_path, capsys):
    from egoloc.clip import load_clip
    from egoloc.motion import compute_track

    spec = f"grounded-sam:{models['dino']},{models['sam']}"
    clip = load_clip(rgb_only)
    tr = compute_track(clip, hands=spec, mode="2d")
    assert tr.params["hands"] == "grounded-sam" and tr.speed_unit == "px/s"
    assert len(tr.hand_detected) == clip.num_frames and tr.status in ("ok", "no_hand", "no_position")
    assert tr.params["detector"]["sam_dir"] == str(models["sam"])
    det = np.asarray(tr.hand_detected)
    assert np.all(np.isfinite(tr.hand_px[det])) and np.all(np.isnan(tr.hand_px[~det]))
    from egoloc.hands import frame_mask

    i = int(np.flatnonzero(det)[0]) if det.any() else None
    if i is not None:   # the mask of a tracked frame is rebuilt from the recorded params
        m = frame_mask(clip, tr, i)
        assert m is not None and m.shape == (clip.height, clip.width)
    # 3d-rgb with a mask detector: distance from the mask area, guessed intrinsics
    tr3 = compute_track(clip, hands=spec, mode="3d-rgb")
    assert tr3.speed_unit == "m/s" and tr3.diagnostics["intrinsics"]["source"].startswith("guessed")

    if _has_command("track"):
        rc, out, err = _cli(["track", str(rgb_only), "--out", str(tmp_path / "tr"), "--hands", spec, "--mode", "2d"], capsys)
        assert rc == 0, out + err
        d = json.loads((tmp_path / "tr" / "track.json").read_text())
        assert d["num_frames"] == clip.num_frames and d["speed_unit"] == "px/s"

    out = tmp_path / "loc"
    rc, so, err = _cli(["locate", str(rgb_only), "--out", str(out), "--vlm", _judge(), "--hands", spec,
                        "--mode", "2d", "--no-report", "--quiet"], capsys)
    _assert_located(rc, so, err)
    res = json.loads((out / "result.json").read_text())
    assert res["status"] in ("ok", "no_hand", "no_contact", "no_separation")
    assert res["provenance"]["track"]["params"]["hands"] == "grounded-sam"
    for k in ("contact_frame", "separation_frame"):
        assert res[k] is None or 0 <= res[k] < clip.num_frames

    # no plausible box anywhere: a clear no_hand, exit 0, nothing asked
    out2 = tmp_path / "loc2"
    rc, so, err = _cli(["locate", str(rgb_only), "--out", str(out2), "--vlm", _judge(), "--hands",
                        spec + ",max_box=0.0000001", "--mode", "2d", "--no-report", "--quiet"], capsys)
    res2 = json.loads((out2 / "result.json").read_text())
    assert res2["status"] == "no_hand" and res2["vlm_calls"] == 0 and res2["contact_frame"] is None


def test_locate_rejects_missing_weights_with_one_line(models, rgb_only, tmp_path, capsys):
    for extra, needle in ((["--hands", f"grounded-sam:{tmp_path / 'nodino'},{models['sam']}"], "nodino"),
                          (["--hands", "grounded-sam:onlyonedir"], "two local model directories"),
                          (["--depth-model", f"hf:{tmp_path / 'nodepth'}"], "nodepth"),
                          (["--depth-model", "midas"], "hf:DIR")):
        rc, so, err = _cli(["locate", str(rgb_only), "--out", str(tmp_path / "x"), "--vlm", _judge(), *extra,
                            "--no-report", "--quiet"], capsys)
        assert rc == 2, (extra, rc, err)
        assert needle in err and len(err.strip().splitlines()) == 1, err


# ---- Depth Anything pseudo-depth -----------------------------------------------------------------
def test_relative_depth_conversion_and_scale():
    from egoloc.motion.pseudodepth import frame_scale, relative_to_depth

    disp = np.array([[4.0, 2.0], [1.0, 0.0]])
    d = relative_to_depth(disp, min_frac=0.02)
    assert np.isnan(d[1, 1]) and d[0, 0] == pytest.approx(0.25) and d[1, 0] == pytest.approx(1.0)
    s = frame_scale(d, 0.6)
    assert np.nanmedian(d * s) == pytest.approx(0.6)
    assert np.all(np.isnan(relative_to_depth(np.zeros((3, 3)))))
    assert np.isnan(frame_scale(np.full((2, 2), np.nan), 0.6))


def test_pseudo_depth_clip_scale_intrinsics_cache(models, rgb_only):
    import cv2

    from egoloc.clip import load_clip
    from egoloc.motion.pseudodepth import PseudoDepthConfig, with_pseudo_depth
    from egoloc.motion.rgb3d import guess_intrinsics

    clip = load_clip(rgb_only)
    assert not clip.has_depth
    pc = with_pseudo_depth(clip, f"hf:{models['depth']}")
    assert pc.has_depth and len(pc.depth_files) == clip.num_frames
    assert pc.intrinsics == guess_intrinsics(clip.width, clip.height)
    info = pc.meta["pseudo_depth"]
    assert info["kind"] == "relative" and info["scale"] == "chain" and info["valid_frames"] == clip.num_frames
    for i in (0, clip.num_frames - 1):
        raw = cv2.imread(str(pc.depth_files[i]), cv2.IMREAD_UNCHANGED)
        assert raw.dtype == np.uint16 and raw.shape == (clip.height, clip.width)
    assert np.nanmedian(pc.depth(0)) == pytest.approx(0.6, abs=0.002)   # metres: frame 0 anchors the assumption
    assert 0.1 < np.nanmedian(pc.depth(clip.num_frames - 1)) < 6.0

    mtime = pc.depth_files[0].stat().st_mtime_ns
    again = with_pseudo_depth(clip, f"hf:{models['depth']}")          # cached: not recomputed
    assert again.depth_files[0].stat().st_mtime_ns == mtime
    far = with_pseudo_depth(clip, f"hf:{models['depth']}", PseudoDepthConfig(median_depth_m=1.2, scale="frame"))
    assert far.depth_files[0] != pc.depth_files[0] and far.meta["pseudo_depth"]["scale"] == "frame"
    for i in (0, clip.num_frames - 1):
        assert np.nanmedian(far.depth(i)) == pytest.approx(1.2, abs=0.002)   # every frame at the assumption
    with pytest.raises(InputError):
        with_pseudo_depth(clip, f"hf:{models['depth']}", PseudoDepthConfig(scale="weird"))
    # --intrinsics overrides the guess (and is part of the cache key)
    from egoloc.clip import Intrinsics

    given = with_pseudo_depth(load_clip(rgb_only, intrinsics=Intrinsics(90.0, 90.0, 80.0, 60.0)), f"hf:{models['depth']}")
    assert given.intrinsics.fx == 90.0 and given.meta["pseudo_depth"]["intrinsics"]["source"] == "clip"
    assert given.depth_files[0] != pc.depth_files[0]


def test_track_and_locate_with_pseudo_depth(models, rgb_only, tmp_path, capsys):
    from egoloc.clip import load_clip
    from egoloc.motion import compute_track

    clip = load_clip(rgb_only)
    tr = compute_track(clip, hands="auto", mode="3d", depth_model=f"hf:{models['depth']}")
    assert tr.mode == "3d" and tr.speed_unit == "m/s" and len(tr.speed) == clip.num_frames
    assert tr.status in ("ok", "no_hand", "no_position")
    # a dead network (all-zero output) gives no valid depth: a clear status, not a crash
    dead = compute_track(clip, hands="auto", mode="3d", depth_model=f"hf:{models['depth_dead']}")
    assert dead.status in ("no_position", "no_hand")
    assert not np.isfinite(dead.speed).any()

    if _has_command("track"):
        rc, so, err = _cli(["track", str(rgb_only), "--out", str(tmp_path / "tr"), "--depth-model",
                            f"hf:{models['depth']}"], capsys)
        assert rc == 0, so + err
        d = json.loads((tmp_path / "tr" / "track.json").read_text())
        assert d["mode"] == "3d" and d["speed_unit"] == "m/s"

    # the Python API with the exact simulated observer (independent of the offline judge)
    from egoloc.localize import LocateConfig, locate_clip

    r = locate_clip(rgb_only, tmp_path / "api", LocateConfig(vlm="sim:tau=0,lapse=0", depth_model=f"hf:{models['depth']}"))
    assert r["mode"] == "3d" and r["speed_unit"] == "m/s" and r["status"] == "ok"
    assert r["provenance"]["track"]["params"].get("cache_key") == tr.params["cache_key"]   # the same (cached) track

    out = tmp_path / "loc"
    rc, so, err = _cli(["locate", str(rgb_only), "--out", str(out), "--vlm", _judge(), "--depth-model",
                        f"hf:{models['depth']}", "--no-report", "--quiet"], capsys)
    _assert_located(rc, so, err)
    res = json.loads((out / "result.json").read_text())
    assert res["mode"] == "3d" and res["speed_unit"] == "m/s"
    assert res["status"] in ("ok", "no_hand", "no_contact", "no_separation")
    out2 = tmp_path / "loc-dead"
    rc, so, err = _cli(["locate", str(rgb_only), "--out", str(out2), "--vlm", _judge(), "--depth-model",
                        f"hf:{models['depth_dead']}", "--no-report", "--quiet"], capsys)
    _assert_located(rc, so, err)   # no valid speed anywhere: a clear status, not an internal error
    res2 = json.loads((out2 / "result.json").read_text())
    assert res2["status"] in ("no_hand", "no_contact", "no_separation") or any(
        "no hand speed is known" in w for w in res2["warnings"])
    assert all(v is None for v in res2["speed"])
