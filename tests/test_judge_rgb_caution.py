"""The offline judge on a clip without depth says what it is worth: one warning line on the
terminal, the first warning of result.json, the reports' banner and every confidence capped
(egoloc.localize.confidence: JUDGE_RGB_CAP); with depth, or with another backend, none of it."""
from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from batch_helpers import tiny_clip
from egoloc.runner import RESULT
from egoloc.cache import read_json
from egoloc.cli import main
from egoloc.localize.confidence import JUDGE_RGB_CAP, JUDGE_RGB_CAUTION, capped, judge_caution
from egoloc.localize.confidence import clip_confidence as _typed_clip_confidence
from egoloc.result import LocateResult
from egoloc.review.store import detail, load_output

SIM = "sim:tau=0,lapse=0"


def clip_confidence(res):
    """The confidence of a result read as result.json is read (a dict here for brevity)."""
    return _typed_clip_confidence(res if isinstance(res, LocateResult) else LocateResult.from_dict(res))


def _two_hand_masks(clip: Path) -> Path:
    """The tiny clip's hand as the right hand's mask, an empty left one (both are read with --interactions all)."""
    (clip / "masks_right").mkdir()
    (clip / "masks_left").mkdir()
    for f in sorted((clip / "masks").glob("*.png")):
        shutil.copy(f, clip / "masks_right" / f.name)
        cv2.imwrite(str(clip / "masks_left" / f.name), np.zeros_like(cv2.imread(str(f), cv2.IMREAD_GRAYSCALE)))
    return clip


def _confidences(res: dict) -> list[float]:
    out = []
    for rec in (*(res.get("interactions") or []), *(res.get("events") or [])):
        out += [rec[k] for k in ("confidence", "contact_confidence", "separation_confidence")
                if isinstance(rec.get(k), (int, float))]
    return out


def test_the_judge_on_rgb_only_video_warns_and_caps_confidence(tmp_path, capsys):
    clip = _two_hand_masks(tiny_clip(tmp_path / "kitchen", 9, frames=40))   # colour and hand masks, no depth
    out = tmp_path / "out"
    assert main(["locate", str(clip), "--out", str(out), "--vlm", "heuristic", "--interactions", "all"]) == 0
    cap = capsys.readouterr()
    lines = [ln for ln in cap.err.splitlines() if "offline judge is not a VLM" in ln]
    assert lines == [f"egoloc: warning: {JUDGE_RGB_CAUTION}"]
    for way in ("--vlm openai:MODEL", "OPENAI_API_KEY", "--base-url", "Ollama", "vLLM", "--vlm hf:DIR"):
        assert way in lines[0]
    assert "offline judge" not in cap.out                   # the clip's own line stays short
    res = read_json(out / RESULT)
    assert res["vlm"] == "heuristic" and res["mode"] == "2d"
    assert res["warnings"][0] == JUDGE_RGB_CAUTION
    assert res["confidence_cap"] == {"value": JUDGE_RGB_CAP, "reason": JUDGE_RGB_CAUTION}
    assert res["interactions"], "the judge found nothing: the cap is not exercised"
    conf = _confidences(res)
    assert conf and max(conf) == pytest.approx(JUDGE_RGB_CAP)   # capped from above, not below anyway
    assert clip_confidence(res).confidence <= JUDGE_RGB_CAP + 1e-9
    page = (out / "report.html").read_text()
    assert 'class="banner caution"' in page and "offline judge is not a VLM" in page
    items = load_output(out)                                # the review page's data
    d = detail(items[0], 0)
    assert d["warnings"][0] == JUDGE_RGB_CAUTION and d["confidence"] <= JUDGE_RGB_CAP + 1e-9


def test_the_default_without_a_key_is_the_judge_and_warns(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)                              # no .env file around
    clips = [tiny_clip(tmp_path / "clips" / f"c{i}", 5 + i) for i in range(2)]
    out = tmp_path / "out"
    assert main(["locate", *map(str, clips), "--out", str(out), "--quiet"]) == 0
    err = capsys.readouterr().err
    assert err.count("offline judge is not a VLM") == 1 and "(2 of 2 clips)" in err
    for c in ("c0", "c1"):
        res = read_json(out / c / RESULT)
        assert res["vlm"] == "heuristic" and res["warnings"][0] == JUDGE_RGB_CAUTION
        assert clip_confidence(res).confidence <= JUDGE_RGB_CAP + 1e-9   # one interaction: computed, capped
    assert "2 of 2 clips: the offline judge is not a VLM" in (out / "report.html").read_text()


def test_no_caution_with_depth_or_another_backend(synth_factory, tmp_path, capsys):
    depth_clip = synth_factory(seed=11)
    out = tmp_path / "d"
    assert main(["locate", str(depth_clip), "--out", str(out), "--vlm", "heuristic", "--quiet"]) == 0
    res = read_json(out / RESULT)
    assert "confidence_cap" not in res and JUDGE_RGB_CAUTION not in res["warnings"]
    rgb = tiny_clip(tmp_path / "rgb", 4)
    out = tmp_path / "s"
    assert main(["locate", str(rgb), "--out", str(out), "--vlm", SIM, "--quiet"]) == 0
    res = read_json(out / RESULT)
    assert "confidence_cap" not in res and JUDGE_RGB_CAUTION not in res["warnings"]
    assert "offline judge" not in capsys.readouterr().err


def test_depth_tracked_in_2d_is_no_depth_to_the_judge(synth_factory, tmp_path):
    """--mode 2d on an RGB-D clip: the judge reads only kinematics there, so the caution holds."""
    out = tmp_path / "d2"
    assert main(["locate", str(synth_factory(seed=11)), "--out", str(out), "--vlm", "heuristic",
                 "--mode", "2d", "--quiet"]) == 0
    res = read_json(out / RESULT)
    assert res["mode"] == "2d" and res["confidence_cap"]["value"] == JUDGE_RGB_CAP
    assert res["warnings"][0] == JUDGE_RGB_CAUTION


def test_the_cap_rule():
    assert judge_caution("heuristic", depth_seen=True) is None
    assert judge_caution("sim", depth_seen=False) is None
    cap = judge_caution("heuristic", depth_seen=False)
    assert cap == {"value": JUDGE_RGB_CAP, "reason": JUDGE_RGB_CAUTION}
    assert capped(0.9, cap) == JUDGE_RGB_CAP and capped(0.05, cap) == 0.05
    assert capped(None, cap) is None and capped(0.9, None) == 0.9
    # a result read back: recorded and computed confidences are capped alike; no interaction: capped 0.5
    res = {"status": "ok", "confidence_cap": cap,
           "interactions": [{"contact_frame": 3, "separation_frame": 9, "confidence": 0.8}]}
    cc = clip_confidence(res)
    assert cc.confidence == JUDGE_RGB_CAP and cc.interactions[0].events["contact"].confidence == JUDGE_RGB_CAP
    assert clip_confidence({"status": "ok", "confidence_cap": cap, "interactions": []}).confidence == JUDGE_RGB_CAP
    assert clip_confidence({"status": "ok", "interactions": []}).confidence == 0.5
