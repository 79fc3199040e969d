"""Every interaction's evidence, shown right: each image a question showed has its own name
(interaction, hand, event, trial, round), every grid on the report shows the frames its round
lists, the terminal lists every interaction, result.json and the report record the scene cuts,
and a batch index has its thumbnails whatever `--out` is."""
from __future__ import annotations

import base64
import copy
import io
import json
import re
import shutil

import numpy as np
import pytest

from batch_helpers import tiny_dataset
from egoloc import grid as G
from egoloc.cli import main
from egoloc.clip import load_clip
from egoloc.localize import LocateConfig, locate_clip
from egoloc.localize.session import image_name

SIM = "sim:tau=0,lapse=0"
TOL = 6.0        # mean absolute difference (0-255) of a tile and the frame it shows (PNG: ~0; JPEG: a few)


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """Four interactions, two by each hand, 32 s at 8 fps, 96x72."""
    from egoloc.synth import render_clip

    return render_clip(tmp_path_factory.mktemp("rec") / "rec", seed=11, interactions=4, hand="both",
                       size=(96, 72), fps=8.0)


def _decode(b64: str) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(base64.b64decode(b64))).convert("RGB"))


def _tiles(img: np.ndarray, n: int, w0: int, h0: int):
    """The tiles of a grid of `n` frames of w0 x h0 (the report may have shrunk it: scaled back)."""
    import cv2

    lay = G.grid_layout(n, w0, h0)
    if (img.shape[1], img.shape[0]) != lay.size:
        img = cv2.resize(img, lay.size, interpolation=cv2.INTER_LINEAR)
    for k in range(n):
        x, y = lay.position(k)
        yield img[y:y + lay.tile_h, x:x + lay.tile_w].astype(np.float32)


def _shows(img: np.ndarray, listed: list[int], frames: np.ndarray) -> bool:
    """Whether every tile shows its listed frame: closer to it than to any other frame of the clip
    (up to frames that look the same), and close in absolute terms. The number box is left out."""
    n, h0, w0 = len(listed), frames.shape[1], frames.shape[2]
    mask = np.ones((h0, w0), bool)
    mask[: int(0.5 * h0), : int(0.55 * w0)] = False        # the boxed tile number, top left
    for tile, f in zip(_tiles(img, n, w0, h0), listed):
        if tile.shape[:2] != (h0, w0):
            return False
        err = np.abs(frames - tile[None])[:, mask].mean(axis=(1, 2))
        if not (err[f] < TOL and err[f] <= err.min() + 0.5):
            return False
    return True


ROUND = re.compile(r'<div class="round"([^>]*)><div class="img"><img src="data:image/(?:png|jpeg);base64,([^"]+)"'
                   r'.*?<h3>(.*?)</h3>.*?<tr><th>grid frames</th><td>([^<]*)</td>', re.S)


def test_every_report_grid_shows_the_frames_its_round_lists(recording, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)           # the README's form: a relative --out
    # whole-frame tiles, so each is compared with its frame (crop tiles: tests/test_crops.py)
    assert main(["locate", str(recording), "--out", "out/rec", "--vlm", SIM, "--interactions", "all",
                 "--trials", "2", "--set", "crop=off"]) == 0
    out = tmp_path / "out" / "rec"
    res = json.loads((out / "result.json").read_text())
    inter = res["interactions"]
    assert len(inter) >= 3 and {i["hand"] for i in inter} == {"left", "right"}

    # one name per round, naming its interaction, hand, event, trial and round; the file is there
    rounds = {}
    for k, it in enumerate(inter):
        for t in it["trials"]:
            for r in t["rounds"]:
                key = (k, it["hand"], r["event"], t["trial"], r["round"])
                assert key not in rounds
                rounds[key] = r
                assert r["grid_image"] == f"grids/{image_name(f'i{k}', it['hand'], r['event'], t['trial'], r['round'])}.png"
                assert (out / r["grid_image"]).is_file()
        for name, ev in it["events"].items():   # found between two frames seen in different states
            assert ev["source"] in ("state", "start state") and ev["pair"]["frames"]
    for cov in res["coverage"]["hands"].values():   # every state question's picture is there
        assert cov["questions"] and all((out / q["image"]).is_file() for q in cov["questions"])
    paths = [r["grid_image"] for r in rounds.values()]
    assert len(paths) == len(set(paths)) and len(rounds) >= 2 * len(inter)

    # the report: every round of every interaction, its grid showing the frames it lists
    clip = load_clip(recording)
    frames = np.stack([clip.read_frames([f])[f] for f in range(clip.num_frames)]).astype(np.float32)
    html = (out / "report.html").read_text()
    blocks = ROUND.findall(html)
    assert len(blocks) == len(rounds)
    seen = {}
    for attrs, b64, head, listed in blocks:
        a = dict(re.findall(r'data-([a-z]+)="([^"]*)"', attrs))
        key = (int(a["interaction"]), a["hand"], a["event"], int(a["trial"]), int(a["round"]))
        r = rounds[key]
        shown = [int(x.split(":")[1]) for x in listed.split(", ")]
        assert shown == r["grid_frames"] and a["frames"] == ",".join(map(str, shown))
        assert head.startswith(f"Interaction {key[0]} &middot; {key[1]} hand &middot; {key[2]} &middot; "
                               f"trial {key[3] + 1} &middot; round {key[4]}")
        img = _decode(b64)
        assert _shows(img, shown, frames), (key, shown)
        seen[key] = (img, shown)
    assert set(seen) == set(rounds)
    # the check sees a wrong picture: a grid of the first interaction against the last one's frames
    first = next(v for k, v in seen.items() if k[0] == 0)
    last = next(v for k, v in seen.items() if k[0] == len(inter) - 1)
    assert not _shows(first[0], last[1][:len(first[1])], frames)

    # the page is organised by interaction: cards, one section each, a speed panel per hand
    assert '<div class="k">interactions</div>' in html and '<div class="k">contact frame</div>' not in html
    for k, it in enumerate(inter):
        assert f'<h2 id="interaction-{k}">Interaction {k} &middot; {it["hand"]} hand' in html
    from PIL import Image

    one = Image.open(io.BytesIO(_plot_of(res, None)))
    assert one.size[1] > 500                     # two panels (one per hand), not the one-curve plot's 390 px

    # the terminal: one line per interaction, under the clip's line
    lines = capsys.readouterr().out.splitlines()
    at = next(i for i, line in enumerate(lines) if line.startswith("rec: ok"))
    for k, (line, it) in enumerate(zip(lines[at + 1:], inter)):
        assert line.startswith(f"  #{k} {it['hand']} {it['status']} contact={it['contact_frame']} ("), line
        assert f" separation={it['separation_frame']} (" in line
    assert "cuts" not in res                     # one scene: nothing to record


def _plot_of(res, hands):
    from egoloc.report.plot import speed_curve, speed_plot_png
    from egoloc.result import LocateResult

    r = LocateResult.from_dict(res)
    if hands is not None:
        r.hand_speed = hands
    return speed_plot_png(r, *speed_curve(r))


def test_scene_cuts_are_recorded_and_drawn(recording, tmp_path):
    from egoloc.motion import compute_track

    clip = load_clip(recording)
    track = copy.deepcopy(compute_track(clip, mode="3d", hand="both"))
    track.cuts = [190]                       # as if a new scene started before the last interaction
    out = tmp_path / "o"
    res = locate_clip(clip, out, LocateConfig(vlm=SIM, interactions="all"), track=track)
    assert res["cuts"] == [{"frame": 190, "time_s": pytest.approx(clip.time_of(190))}]
    from egoloc.report.html import write_clip_report

    html = write_clip_report(res, out).read_text()
    assert 'class="cut" data-frame="190"' in html          # the timeline
    assert "scene cuts at frame 190 (23.75 s)" in html
    assert json.loads((out / "result.json").read_text())["cuts"] == res["cuts"]


def test_readme_examples_with_a_relative_out_have_thumbnails(tmp_path, monkeypatch):
    tiny_dataset(tmp_path / "videos", 2)
    monkeypatch.chdir(tmp_path)
    assert main(["locate", "videos/", "--out", "out/b", "--vlm", SIM, "--quiet"]) == 0        # a batch
    page = (tmp_path / "out" / "b" / "report.html").read_text()
    assert page.count('class="thumb" src="data:image/jpeg;base64,') == 2
    shutil.rmtree(tmp_path / "out")
    assert main(["locate", "videos/clip000", "--out", "out/c1", "--vlm", SIM, "--quiet"]) == 0  # one clip
    page = (tmp_path / "out" / "c1" / "report.html").read_text()
    assert "<h2>Found frames</h2>" in page and "not found)" not in page and "no image recorded" not in page


def test_image_names():
    assert image_name("i2", "left", "contact", 1, 0) == "i2_left_contact_t1_r0"
    assert image_name("i0", None, "separation", 0, 3, "state") == "i0_hand_separation_t0_r3_state"
    assert image_name("i1", "right", "contact", kind="pair") == "i1_right_contact_pair"
    assert image_name("b000012-000056", "right", kind="pair") == "b000012-000056_right_pair"


def test_review_plot_data_follows_each_hand():
    from egoloc.review.store import PLOT_POINTS, plot_data

    n = 3 * PLOT_POINTS + 1
    left = [0.0] * n
    left[7] = 2.0
    from egoloc.result import LocateResult

    res = {"status": "ok", "num_frames": n, "speed": [0.5] * n, "speed_unit": "m/s",
           "hand_speed": {"right": [0.1] * n, "left": left}, "cuts": [{"frame": 40, "time_s": 1.0}]}
    p = plot_data(LocateResult.from_dict(res))
    assert p["step"] == 4 and set(p["curves"]) == {"right", "left", "any"} and p["unit"] == "m/s"
    assert len(p["curves"]["left"]) == -(-n // 4) and p["curves"]["left"][1] == 2.0    # a peak survives sampling
    assert p["cuts"] == [40]
    one = plot_data(LocateResult.from_dict({"status": "ok", "num_frames": 3, "speed": [0.1, None, 0.3]}))
    assert one == {"step": 1, "unit": None, "curves": {"any": [0.1, None, 0.3]}, "cuts": []}


def test_one_interaction_grids_and_state_frames_are_named_and_saved(tmp_path):
    from batch_helpers import tiny_clip

    clip = tiny_clip(tmp_path / "c", seed=3)
    out = tmp_path / "o"
    res = locate_clip(clip, out, LocateConfig(vlm="sim:tau=0.3,lapse=0.1", sampling="paper", trials=2, seed=4))
    rounds = [(t["trial"], r) for t in res["trials"] for r in t["rounds"]]
    assert rounds
    paths = []
    for t, r in rounds:
        assert r["grid_image"] == f"grids/i0_hand_{r['event']}_t{t}_r{r['round']}.png"
        paths.append(r["grid_image"])
        if r["state_image_size"] is not None:          # the frame the state question showed, saved beside
            assert r["state_image"] == f"grids/i0_hand_{r['event']}_t{t}_r{r['round']}_state.png"
            paths.append(r["state_image"])
            from PIL import Image

            assert list(Image.open(out / r["state_image"]).size) == r["state_image_size"]
        else:
            assert "state_image" not in r
    assert len(paths) == len(set(paths)) and all((out / p).is_file() for p in paths)
    assert any("state_image" in r for _, r in rounds)
    from egoloc.report.html import clip_report_html

    html = clip_report_html(res, out)
    assert html.count("the state question showed") == sum("state_image" in r for _, r in rounds)
