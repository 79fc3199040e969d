"""`egoloc demo`: renders its clip once (cached), runs offline, writes result.json + report.html."""
import json

import pytest

from egoloc import cli
from egoloc.commands import demo


@pytest.fixture
def small_demo(monkeypatch):
    monkeypatch.setattr(demo, "DEMO_SIZE", (160, 120))   # keep the test fast; same code path


def test_demo_end_to_end_and_cached(small_demo, tmp_path, capsys, monkeypatch):
    out = tmp_path / "demo"
    assert cli.main(["demo", "--out", str(out)]) == 0
    line = capsys.readouterr().out.strip().splitlines()[-1]
    res = json.loads((out / "result.json").read_text())
    assert res["vlm"] == "heuristic" and res["simulated"] is False and res["method"] == "egoloc"
    assert res["status"] == "ok" and res["contact_frame"] is not None
    gt = res["ground_truth"]
    assert f"contact frame {res['contact_frame']} (true {gt['contact_frame']})" in line
    assert f"separation frame {res['separation_frame']} (true {gt['separation_frame']})" in line
    html = (out / "report.html").read_text()
    assert "data:image/png;base64," in html and "<script" not in html.lower()
    assert (out / "speed.png").exists() and list((out / "grids").glob("*.png"))

    # second run: the clip comes from the cache, nothing is rendered again
    def no_render(*a, **k):
        raise AssertionError("rendered again")

    monkeypatch.setattr("egoloc.synth.render_clip", no_render)
    assert cli.main(["demo", "--out", str(tmp_path / "again")]) == 0
    res2 = json.loads((tmp_path / "again" / "result.json").read_text())
    assert res2["contact_frame"] == res["contact_frame"]
