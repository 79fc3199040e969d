"""locate_clip on rendered synthetic clips with the real motion stage."""
import json

from egoloc.evaluate.truth import annotator
from egoloc.localize import LocateConfig, locate_clip


def test_perfect_observer_on_a_rendered_clip(synth_factory, tmp_path):
    clip = synth_factory(seed=0)
    truth = json.loads((clip / "annotation.json").read_text())
    for method in ("egoloc", "tpivot", "greedy"):
        res = locate_clip(clip, tmp_path / method, LocateConfig(method=method, vlm="sim:tau=0,lapse=0", trials=2),
                          annotate=annotator(clip))
        assert res["simulated"] and res["status"] in ("ok", "no_separation")
        assert res["provenance"]["vlm"]["prompt_hash"] and res["mode"] == "3d"
        for t in res["trials"]:
            for r in t["rounds"]:
                want = truth[f"{r['event']}_frame"]
                if want in r["grid_frames"]:
                    assert r["grid_contains_truth"] and r["answer_frame"] == want
        assert 0 <= res["grid_recall"]["exact"] <= 1
        assert json.loads((tmp_path / method / "result.json").read_text())["contact_frame"] == res["contact_frame"]


def test_heuristic_egoloc_2d_runs_offline(synth_factory, tmp_path):
    clip = synth_factory(seed=0)
    res = locate_clip(clip, None, LocateConfig(method="egoloc-2d", vlm="heuristic"))
    assert res["mode"] == "2d" and res["simulated"] is False and res["vlm_calls"] >= 2
    assert res["status"] in ("ok", "no_contact", "no_separation")
