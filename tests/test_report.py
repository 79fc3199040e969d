"""The HTML reports: self-contained (no external assets, no JS), everything the result records is
shown, a missing image never breaks a page, and the page renders in a real browser."""
from __future__ import annotations

import base64
import io
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from egoloc.report.plot import speed_curve
from egoloc.result import LocateResult, Round
from egoloc.report.html import (batch_report_html, clip_report_html, speed_plot_png, write_batch_report,
                                write_clip_report)

ROOT = Path(__file__).resolve().parents[1]


def _png(path: Path, color=(200, 40, 40), size=(64, 48)) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.new("RGB", size, color).save(path)


def _result(simulated=False) -> dict:
    speed = [float(abs(np.sin(i / 8.0))) for i in range(90)]
    speed[5] = None
    return {
        "clip": "kitchen_01", "method": "egoloc", "vlm": "sim" if simulated else "heuristic", "simulated": simulated,
        "status": "ok", "contact_frame": 25, "separation_frame": 60, "contact_time_s": 0.833,
        "separation_time_s": 2.0, "fps": 30.0, "num_frames": 90, "vlm_calls": 5, "prompt_tokens": None,
        "completion_tokens": None, "speed": speed, "speed_unit": "m/s", "warnings": ["container says 91 frames, 90 decode"],
        "frame_images": {"contact": "frames/contact.png", "separation": "frames/separation.png"},
        "trials": [{"contact_frame": 25, "separation_frame": 60, "rounds": [
            {"event": "contact", "round": 0, "keyframes": [24, 26, 30, 12], "anchor": 26, "grid_frames": [25, 26, 27, 28],
             "grid_image": "grids/t0_contact_r0.png", "answer_tile": 1, "answer_frame": 25, "raw": "1",
             "vlm_verdict": False, "speed_verdict": None, "accepted": False, "outcome": "rejected: visual"},
            {"event": "contact", "round": 1, "keyframes": [30, 31], "anchor": 31, "grid_frames": [30, 31, 32, 33],
             "grid_image": "grids/missing.png", "answer_tile": None, "answer_frame": None, "raw": "none of them",
             "vlm_verdict": None, "speed_verdict": None, "accepted": None, "outcome": "final"},
            {"event": "separation", "round": 0, "keyframes": [58, 61], "anchor": 61, "grid_frames": [59, 60, 61, 62],
             "grid_image": "grids/t0_separation_r0.png", "answer_tile": 2, "answer_frame": 60, "raw": "Tile 2.",
             "vlm_verdict": True, "speed_verdict": True, "accepted": True, "outcome": "accepted"},
        ]}],
        "provenance": {"egoloc_version": "0.1.0", "params": {"n_adj": 2, "mode": "3d"}, "seed": 0},
    }


@pytest.fixture
def clip_out(tmp_path):
    out = tmp_path / "kitchen_01"
    _png(out / "grids" / "t0_contact_r0.png", (10, 120, 10))
    _png(out / "grids" / "t0_separation_r0.png", (10, 10, 160))
    _png(out / "frames" / "contact.png")
    _png(out / "frames" / "separation.png")
    return out


def test_clip_report_is_self_contained_and_shows_every_round(clip_out):
    res = _result()
    path = write_clip_report(res, clip_out)
    assert path == clip_out / "report.html"
    page = path.read_text()
    assert "<script" not in page.lower()
    # every src/href that loads something is inline (links to other reports are fine, assets not)
    assert not re.search(r'src="(?!data:)', page)
    assert "stylesheet" not in page
    imgs = re.findall(r'src="data:image/png;base64,([^"]+)"', page)
    assert len(imgs) == 1 + 2 + 2  # the speed plot, two grids found, two frames
    for b in imgs:
        Image.open(io.BytesIO(base64.b64decode(b))).verify()
    assert oct(path.stat().st_mode & 0o777) == "0o644"
    assert "SIMULATED" not in page
    # the answers, verdicts and the grid that is missing on disk
    assert "tile 2 &rarr; frame 60" in page and "tile 1 &rarr; frame 25" in page
    assert "no answer" in page and "not found" in page
    assert page.count('class="round"') == 3
    assert '<span class="no">no</span>' in page and '<span class="yes">yes</span>' in page
    assert "container says 91 frames" in page
    assert "kitchen_01" in page and "heuristic" in page


def test_simulated_results_carry_the_banner(clip_out):
    page = clip_report_html(_result(simulated=True), clip_out)
    assert 'class="banner">SIMULATED' in page
    page2 = batch_report_html([_result(simulated=True), _result()], clip_out.parent)
    assert 'class="banner">SIMULATED' in page2


def test_speed_plot_is_a_png_and_tolerates_missing_speed():
    png = speed_plot_png(_result(), speed_curve(LocateResult.from_dict(_result()), Path("."))[0], "m/s")
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    im = Image.open(io.BytesIO(png))
    assert im.size[0] > 600
    assert speed_plot_png(_result(), None, None) is None


def test_speed_curve_falls_back_to_track_json(tmp_path):
    (tmp_path / "track.json").write_text('{"speed": [0.1, null, 0.3], "speed_unit": "px/s"}')
    r = _result()
    del r["speed"]
    sp, unit = speed_curve(LocateResult.from_dict(r), tmp_path)
    assert sp == [0.1, None, 0.3] and unit == "px/s"


def test_error_result_renders(tmp_path):
    page = clip_report_html({"clip": "broken", "status": "error", "error": "broken.mp4: empty file"}, tmp_path)
    assert "broken.mp4: empty file" in page and "badge err" in page


def test_batch_report_links_and_counts(tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "report.html").write_text("x")
    rows = [dict(_result(), clip="a", cost_usd=0.0125), dict(clip="b", status="error", error="b.mp4: empty file"),
            dict(_result(), clip="c", status="no_contact", contact_frame=None, separation_frame=None)]
    page = write_batch_report(rows, tmp_path).read_text()
    assert '<a href="a/report.html">a</a>' in page
    assert 'href="b/report.html"' not in page  # no report there: no dead link
    assert "b.mp4: empty file" in page and "no_contact" in page
    assert "0.0125" in page
    assert re.search(r'<div class="k">error</div><div class="v">1</div>', page)


def _chromium() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")


def screenshot(html: Path, png: Path, height: int = 2000) -> None:
    """Headless Chromium screenshot of a local page (no network, fresh profile)."""
    exe = _chromium()
    profile = png.parent / ".chromium-profile"
    cmd = [exe, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
           "--disable-background-networking", "--disable-component-update", "--disable-sync",
           f"--user-data-dir={profile}", f"--screenshot={png}", f"--window-size=1280,{height}",
           html.resolve().as_uri()]
    subprocess.run(cmd, check=True, timeout=90, capture_output=True)


@pytest.mark.skipif(_chromium() is None, reason="chromium is not installed (make system-deps)")
def test_report_renders_in_headless_chromium(clip_out, tmp_path):
    page = write_clip_report(_result(simulated=True), clip_out)
    png = tmp_path / "shot.png"
    screenshot(page, png, height=1400)
    im = np.asarray(Image.open(png).convert("RGB")).astype(int)
    assert im.shape[1] == 1280
    # the SIMULATED banner is the top strip, in red
    top = im[5:25, 300:900].reshape(-1, 3).mean(0)
    assert top[0] > 140 and top[1] < 80 and top[2] < 80, top
    # the speed plot rendered (the inline image decoded): a large region of varied pixels below the header
    body = im[200:700]
    assert body.std() > 20


def test_a_minus_one_answer_is_not_shown_as_a_tile(tmp_path):
    r = _result()
    r["trials"][0]["rounds"][0].update(answer_tile=None, answer_frame=None, answer_none=True, raw="-1",
                                       estimate=26, estimate_source="anchor: none")
    rnd = r["trials"][0]["rounds"][0]
    rnd = Round.from_dict(rnd)
    assert rnd.answered_frame is None and rnd.answered_tile is None
    page = clip_report_html(r, tmp_path)
    assert "none of the tiles (-1)" in page and "anchor: none" in page


def test_large_grids_are_embedded_as_jpeg(tmp_path):
    rng = np.random.default_rng(0)
    big = tmp_path / "grids" / "g.png"
    big.parent.mkdir()
    Image.fromarray(rng.integers(0, 255, (480, 640, 3), dtype=np.uint8)).save(big)   # noise: a big PNG
    r = _result()
    r["trials"][0]["rounds"][0]["grid_image"] = "grids/g.png"
    page = clip_report_html(r, tmp_path)
    m = re.search(r'src="data:image/jpeg;base64,([^"]+)"', page)
    assert m and len(base64.b64decode(m.group(1))) < big.stat().st_size
    assert Image.open(io.BytesIO(base64.b64decode(m.group(1)))).size == (640, 480)


def test_batch_index_has_thumbnails_and_segment_bars(tmp_path, clip_out):
    r = dict(_result(), frame_images={"contact": str(clip_out / "frames" / "contact.png")})
    page = batch_report_html([r, dict(clip="b", status="no_hand", num_frames=50)], tmp_path)
    assert page.count('class="thumb" src="data:image/jpeg;base64,') == 1
    # contact 25 .. separation 60 of 90 frames: starts at 27.8 %, covers 36 frames = 40 %
    assert 'left:27.8%;width:40.0%' in page


def test_event_pairs_seconds_and_clip_path(tmp_path):
    out = tmp_path / "k"
    for name, c in (("contact_before", (1, 1, 1)), ("contact", (2, 2, 2)), ("separation", (3, 3, 3))):
        _png(out / "frames" / f"{name}.png", c)
    r = dict(_result(), frame_images={"contact_before": "frames/contact_before.png", "contact": "frames/contact.png",
                                      "separation": "frames/separation.png"},
             timings={"track_s": 5.6, "localize_s": 1.2, "total_s": 7.1})
    page = clip_report_html(r, out)
    assert "frame 24 &middot; before contact" in page and "<b>frame 25 &middot; contact</b>" in page
    assert "<b>frame 60 &middot; separation</b>" in page and "before separation" not in page   # no image: no caption
    assert "7.1" in page and "track 5.6, localize 1.2" in page
    assert "clip path:" not in page                                        # nothing recorded: no empty line
    assert "clip path: /data/k.mp4" in clip_report_html(dict(r, clip_path="/data/k.mp4"), out)


def test_embedded_images_are_shrunk_for_the_page(tmp_path):
    rng = np.random.default_rng(1)
    big = tmp_path / "frames" / "contact.png"
    big.parent.mkdir()
    Image.fromarray(rng.integers(0, 255, (1080, 1440, 3), dtype=np.uint8)).save(big)
    r = dict(_result(), frame_images={"contact": "frames/contact.png"})
    page = clip_report_html(r, tmp_path)
    m = re.search(r'src="data:image/jpeg;base64,([^"]+)"', page)
    im = Image.open(io.BytesIO(base64.b64decode(m.group(1))))
    assert max(im.size) == 960 and im.size[0] / im.size[1] == pytest.approx(1440 / 1080, rel=0.01)
    assert len(base64.b64decode(m.group(1))) < big.stat().st_size / 5


def test_cli_run_times_its_tracking_and_records_the_clip_path(tmp_path):
    import json

    from egoloc.cli import main
    from batch_helpers import tiny_clip

    clip = tiny_clip(tmp_path / "kitchen", 3)
    out = tmp_path / "o"
    assert main(["locate", str(clip), "--out", str(out), "--vlm", "sim:tau=0,lapse=0", "--quiet"]) == 0
    res = json.loads((out / "result.json").read_text())
    t = res["timings"]
    assert t["track_s"] > 0 and t["total_s"] >= t["track_s"] + t["localize_s"] - 1e-3
    run = json.loads((out / "run.json").read_text())
    assert 0 < t["total_s"] <= run["seconds"] + 1e-3   # the run also loads the clip and writes the report
    assert res["clip_path"] == str(clip.resolve())
    page = (out / "report.html").read_text()
    assert f"clip path: {clip.resolve()}" in page and f"track {t['track_s']:.1f}" in page
