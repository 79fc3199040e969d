"""The fast sampling (two questions per event), distinct pictures in every grid, the tile-size
limits, the image-token and USD accounting, and --object in the prompts and provenance."""
import json
import subprocess
import sys

import numpy as np
import pytest

from egoloc import grid as G
from egoloc.localize import LocateConfig, locate_clip
from egoloc.localize.fast import K, bracket_grid, first_grid, outside_grid
from egoloc.motion.repeats import distinct_pictures
from egoloc.vlm import VLMClient, make_backend
from egoloc.vlm.accounting import high_detail_size, image_tokens, images_cost
from egoloc.vlm.prompts import PROMPT_HASH, build_prompt, prompt_hash
from test_localize_helpers import Scripted, first_after, make_clip, make_track, v_speed

N, TC, TS = 90, 31, 63


def _run(clip, cfg, backend, speed, track=None):
    tr = track or make_track(speed)
    return locate_clip(clip, None, cfg, VLMClient(backend), track=tr)


def _questions(res):
    return [(r["event"], r["vlm_verdict"] is not None) for t in res["trials"] for r in t["rounds"]]


@pytest.fixture
def clip(tmp_path):
    return make_clip(tmp_path / "c", N, TC, TS)


# ---- the question budget -----------------------------------------------------------------------

@pytest.mark.parametrize("minima", [(TC, TS), (TC + 12, TS - 15), (5, 85), (45, 46)])
@pytest.mark.parametrize("lapse", [0.0, 0.3])
@pytest.mark.parametrize("tiebreak", [True, False])
def test_question_budget_per_event_and_no_state_question(clip, minima, lapse, tiebreak):
    backend = make_backend(f"sim:tau=0.1,lapse={lapse}")
    res = _run(clip, LocateConfig(method="egoloc", sampling="fast", trials=3, fast_tiebreak=tiebreak), backend,
               v_speed(N, minima))
    for t in res["trials"]:
        for ev in ("contact", "separation"):
            rounds = [r for r in t["rounds"] if r["event"] == ev]
            assert 1 <= len(rounds) <= (3 if tiebreak else 2)
            if len(rounds) == 3:                      # a third question only when the answers disagree
                assert rounds[2]["sampling"].startswith("answers disagree")
            # a state question only as that third question, when no grid could show a new frame
            stated = [r for r in rounds if r["state_image_size"] is not None]
            assert len(rounds) + len(stated) <= (3 if tiebreak else 2)
            assert all(r is rounds[-1] and len(rounds) == 2 and "no new frame" in r["outcome"] for r in stated)
            assert all(len(r["grid_frames"]) <= 9 for r in rounds)
    assert res["cost"]["questions"] == res["vlm_calls"] <= (6 if tiebreak else 4) * 3


def test_agreeing_answers_stop_at_two_and_disagreeing_ones_get_a_third(tmp_path):
    d = make_clip(tmp_path / "c5", 30, 8, 20, fps=5.0)
    speed = v_speed(30, (8, 20))
    res = _run(d, LocateConfig(sampling="fast"), make_backend("sim:tau=0,lapse=0"), speed)
    assert [len([r for r in res["trials"][0]["rounds"] if r["event"] == e]) for e in ("contact", "separation")] == [2, 2]
    # "-1" on the refinement contradicts the first answer: a third look after it
    answers = iter(["6", "-1", "3"])
    res = _run(d, LocateConfig(sampling="fast"), Scripted(lambda req: next(answers, "2")), speed)
    c = [r for r in res["trials"][0]["rounds"] if r["event"] == "contact"]
    assert len(c) == 3 and c[2]["sampling"].startswith("answers disagree")
    assert c[2]["grid_frames"][0] == c[1]["grid_frames"][-1] + 1 and len(c[2]["grid_frames"]) == 9
    assert res["trials"][0]["contact_frame"] == c[2]["grid_frames"][2]
    res = _run(d, LocateConfig(sampling="fast", fast_tiebreak=False), Scripted(lambda req: "-1"), speed)
    assert all(len([r for r in t["rounds"] if r["event"] == "contact"]) <= 2 for t in res["trials"])


def _one_slip(truth, event, slip, at=0):
    """A perfect observer except that question `at` about `event` is answered `slip`."""
    tile, _ = first_after(truth)
    asked = {"contact": 0, "separation": 0}

    def answer(req):
        k = asked[req.event]
        asked[req.event] += 1
        return slip(req) if req.event == event and k == at else tile(req)
    return answer


@pytest.mark.parametrize("slip", ["1", "-1"])
def test_one_slip_at_the_searchs_edge_is_checked_not_accepted(tmp_path, slip):
    # separation searched right from the frame after the contact: a careless tile 1 ("-1") on the
    # first grid (cell centres, inside the search) is looked at again, never accepted
    d = make_clip(tmp_path / "c5", 30, 8, 24, fps=5.0)
    truth = {"contact": 8, "separation": 24}
    cfg = LocateConfig(sampling="fast", skip_contact_valley=False)
    res = _run(d, cfg, Scripted(_one_slip(truth, "separation", lambda req: slip)), v_speed(30, (8, 24)))
    s = [r for r in res["trials"][0]["rounds"] if r["event"] == "separation"]
    f0, f1 = s[0]["grid_frames"], s[1]["grid_frames"]
    assert 9 <= f0[0] and f0[-1] <= 29
    # fewer than K frames outside the grid on the slip's side: K consecutive frames at that edge,
    # the answered tile among them
    assert len(s) in (2, 3) and f1 == list(range(f1[0], f1[0] + K))
    assert (f1[0] == 9 and f0[0] in f1) if slip == "1" else (f1[-1] == 29 and f0[-1] in f1)
    assert res["separation_frame"] == 24


def test_a_refinement_answer_outside_the_bracket_gets_a_third_look(tmp_path):
    d = make_clip(tmp_path / "c5", 30, 8, 24, fps=5.0)
    truth = {"contact": 8, "separation": 24}
    res = _run(d, LocateConfig(sampling="fast"), Scripted(_one_slip(truth, "contact", lambda req: "1", at=1)),
               v_speed(30, (8, 24)))
    c = [r for r in res["trials"][0]["rounds"] if r["event"] == "contact"]
    assert c[1]["answer_frame"] < c[0]["grid_frames"][c[0]["answer_tile"] - 2]    # before the bracket
    assert len(c) == 3 and "outside the bracket" in c[2]["sampling"]
    assert res["contact_frame"] == 8
    # inside the bracket (or one frame before it) the refinement is the answer: two questions
    res = _run(d, LocateConfig(sampling="fast"), Scripted(first_after(truth)[0]), v_speed(30, (8, 24)))
    assert len([r for r in res["trials"][0]["rounds"] if r["event"] == "contact"]) == 2


@pytest.mark.parametrize("fps,before", [(30.0, False), (5.0, True)])
def test_refinement_shows_frames_before_its_bracket_only_at_low_picture_rates(tmp_path, fps, before):
    # at high rates the one frame before the bracket is the first grid's own tile (re-shown)
    d = make_clip(tmp_path / "c", 60, 20, 45, fps=fps)
    truth = {"contact": 20, "separation": 45}
    res = _run(d, LocateConfig(sampling="fast"), Scripted(first_after(truth)[0]), v_speed(60, (20, 45)))
    c = [r for r in res["trials"][0]["rounds"] if r["event"] == "contact"]
    f0, i = c[0]["grid_frames"], c[0]["answer_tile"]
    assert i > 1 and f0[i - 1] - f0[i - 2] < K                   # a bracket narrower than the grid
    assert (c[1]["grid_frames"][0] < f0[i - 2]) == before
    assert before or c[1]["grid_frames"][0] == f0[i - 2]
    assert res["contact_frame"] == 20


def test_perfect_observer_exact_in_two_questions_when_speed_is_off(clip):
    # speed minima 10 frames away from the events: the first grid brackets, the second pins
    res = _run(clip, LocateConfig(method="egoloc-2d", sampling="fast", trials=2),
               make_backend("sim:tau=0,lapse=0"), v_speed(N, (TC + 10, TS - 10)))
    assert (res["contact_frame"], res["separation_frame"]) == (TC, TS)
    assert res["vlm_calls"] <= 8


def test_first_question_failure_is_asked_once_more(clip):
    seen = []

    def tile(req):
        seen.append(req.frames)
        return "no idea" if len(seen) <= 2 else "1"     # unreadable, then its re-ask: a failed question
    res = _run(clip, LocateConfig(sampling="fast"), Scripted(tile), v_speed(N, (TC, TS)))
    c = [r for r in res["trials"][0]["rounds"] if r["event"] == "contact"]
    assert len(c) == 2 and not c[0]["answer_ok"] and c[1]["answer_ok"]
    assert c[0]["grid_frames"] == c[1]["grid_frames"]


def test_grid_helpers():
    f = first_grid(10, 60, 30, (0, 90))
    assert len(f) == K and 10 < f[0] <= 13 and 56 <= f[-1] < 60 and max(np.diff(f)) <= 6   # cell centres
    far = first_grid(0, 400, 200, (0, 400))
    assert len(far) == K and set(np.diff(far)) == {K} and far[4] == 200
    b = bracket_grid(20, 26, (0, 90))
    assert len(b) == K and set(range(21, 27)) <= set(b) and b == list(range(b[0], b[0] + K))
    assert bracket_grid(0, 3, (0, 5)) == [0, 1, 2, 3, 4]
    assert bracket_grid(20, 26, (0, 90), pad_before=False) == list(range(21, 30))
    assert bracket_grid(20, 26, (0, 28), pad_before=False) == list(range(19, 28))     # slid inside
    before = outside_grid(30, 6, "before", (0, 90))
    assert before[-1] == 30 and len(before) == K and set(np.diff(before)) == {2}
    after = outside_grid(30, 6, "after", (0, 90))
    assert after[0] == 31 and len(after) == K


def test_paper_and_adaptive_unchanged_by_the_new_value(clip):
    cfg = LocateConfig(sampling="paper")
    res = _run(clip, cfg, make_backend("sim:tau=0,lapse=0"), v_speed(N, (TC, TS)))
    assert all(len(r["grid_frames"]) == 4 for t in res["trials"] for r in t["rounds"])
    assert LocateConfig().sampling == "fast"


# ---- distinct pictures -------------------------------------------------------------------------

def _repeated_clip(tmp_path, pictures=20, rep=6):
    """A 5-picture-per-second video stored at 30 FPS: every picture shown `rep` frames."""
    import cv2

    d = tmp_path / "rep"
    (d / "color").mkdir(parents=True)
    for i in range(pictures * rep):
        img = np.full((24, 32, 3), 10 * (i // rep) % 256, np.uint8)
        cv2.imwrite(str(d / "color" / f"{i:06d}.png"), img)
    (d / "clip.json").write_text(json.dumps({"fps": 30.0, "width": 32, "height": 24}))
    (d / "annotation.json").write_text(json.dumps({"contact_frame": 6 * 5, "separation_frame": 6 * 13}))
    n = pictures * rep
    tr = make_track(v_speed(n, (33, 75)))
    tr.diagnostics = {"repeated_frames": [i for i in range(n) if i % rep]}
    return d, tr


def test_distinct_pictures_helper():
    assert distinct_pictures(8, [1, 2, 4, 5, 6]) == [0, 3, 7]
    assert distinct_pictures(3, None) == [0, 1, 2]


@pytest.mark.parametrize("method,sampling", [("egoloc", "fast"), ("egoloc", "adaptive"), ("egoloc", "paper"),
                                             ("egoloc-2d", "fast"), ("tpivot", "adaptive"), ("greedy", "adaptive")])
def test_every_tile_is_a_distinct_picture_first_of_its_repeats(tmp_path, method, sampling):
    d, tr = _repeated_clip(tmp_path)
    backend = Scripted(lambda req: "2")
    res = _run(d, LocateConfig(method=method, sampling=sampling, trials=2), backend, None, track=tr)
    assert backend.log
    for req in backend.log:
        assert all(f % 6 == 0 for f in req.frames), req.frames             # the first of its repeats
        assert len(set(f // 6 for f in req.frames)) == len(req.frames)    # no picture twice
    for t in res["trials"]:
        for r in t["rounds"]:
            assert all(f % 6 == 0 for f in r["grid_frames"])
            assert r["estimate"] is None or r["estimate"] % 6 == 0
    assert res["provenance"]["distinct_pictures"] == 20


def test_fast_on_repeats_uses_the_picture_rate(tmp_path):
    # 5 pictures a second: the first grid spans the segment in consecutive pictures (no refinement)
    d, tr = _repeated_clip(tmp_path)
    res = _run(d, LocateConfig(sampling="fast"), make_backend("sim:tau=0,lapse=0"), None, track=tr)
    assert res["contact_frame"] == 30 and res["separation_frame"] == 78


def test_fast_records_name_clip_frames_on_repeats(tmp_path):
    import re

    d, tr = _repeated_clip(tmp_path)
    res = _run(d, LocateConfig(sampling="fast", trials=3), make_backend("sim:tau=0.1,lapse=0.3"), None, track=tr)
    texts = [re.sub(r"tiles? \d+( and \d+)?", "", r["sampling"] or "") for t in res["trials"] for r in t["rounds"]]
    named = [int(x) for x in re.findall(r"\d+", " ".join(texts))]
    assert any("outside the bracket" in x for x in texts)
    assert named and all(f % 6 == 0 for f in named), named


# ---- tile size limits --------------------------------------------------------------------------

@pytest.mark.parametrize("w,h", [(1920, 1080), (1440, 1080), (960, 540), (1080, 1920), (640, 480),
                                 (3840, 960), (320, 240), (160, 120)])
def test_fast_tiles_are_legible_after_the_providers_scaling(w, h):
    tw = G.min_tile_width(w, h)
    lay = G.grid_layout(K, w, h, tw)
    gw, gh = lay.size
    sw, sh = high_detail_size(gw, gh)
    seen_long = max(lay.tile_w, lay.tile_h) * sw / gw
    assert seen_long >= min(320, max(w, h)) - 1e-9
    assert (sw, sh) == (gw, gh)                    # the provider does not shrink it further
    assert lay.cols * lay.rows <= 9


def test_fast_grids_sent_are_the_small_tiles(tmp_path):
    d = make_clip(tmp_path / "big", 40, 12, 28, size=(960, 540))
    res = _run(d, LocateConfig(sampling="fast", save_artifacts=False), make_backend("sim:tau=0,lapse=0"),
               v_speed(40, (12, 28)))
    sizes = {tuple(r["image_size"]) for t in res["trials"] for r in t["rounds"]}
    assert sizes <= {(968, 548), (644, 364), (644, 180), (320, 180), (968, 364), (968, 180)}
    assert res["cost"]["models"]["gpt-4o"]["image_tokens"] <= 765 * res["cost"]["questions"]


def _textured_clip(tmp_path, size, pictures=16, rep=3, contact=5, separation=11):
    """`pictures` distinct pictures, each stored `rep` times (a low-rate video at a higher frame
    rate); every picture has its own colour and a vertical gradient, so no tile column is ever
    the grid's separator colour and two tiles look alike only when they show the same picture."""
    import cv2

    w, h = size
    d = tmp_path / f"tex{w}x{h}"
    (d / "color").mkdir(parents=True)
    ramp = np.linspace(60, 230, h, dtype=np.float64)[:, None]
    for i in range(pictures * rep):
        p = i // rep
        img = np.empty((h, w, 3), np.uint8)
        img[..., 0] = (50 + 11 * p) % 200 + 50
        img[..., 1] = ramp.astype(np.uint8)
        img[..., 2] = (np.arange(w)[None, :] * (p + 3) // max(1, w // 40)) % 180 + 60
        cv2.imwrite(str(d / "color" / f"{i:06d}.png"), img)
    (d / "clip.json").write_text(json.dumps({"fps": 30.0, "width": w, "height": h}))
    (d / "annotation.json").write_text(json.dumps({"contact_frame": contact * rep, "separation_frame": separation * rep}))
    n = pictures * rep
    tr = make_track(v_speed(n, (contact * rep + 1, separation * rep + 2)))
    tr.diagnostics = {"repeated_frames": [i for i in range(n) if i % rep]}
    return d, tr


def _tiles_seen(png: bytes) -> tuple[list[np.ndarray], float]:
    """The tiles of a grid image as cut by its separators, and the factor the provider scales
    the image by at high detail (so a tile's size as the model sees it is its size x factor)."""
    import cv2

    img = G.decode_png(png)
    fg = np.any(img != np.array(G._GAP_COLOUR, np.uint8), axis=2).astype(np.uint8)
    n, _, stats, _ = cv2.connectedComponentsWithStats(fg, connectivity=4)
    tiles = [img[y:y + hh, x:x + ww] for x, y, ww, hh, area in stats[1:] if area >= 0.9 * ww * hh]
    sw, _ = high_detail_size(img.shape[1], img.shape[0])
    return tiles, sw / img.shape[1]


METHODS = [("egoloc", "fast"), ("egoloc-2d", "fast"), ("egoloc", "adaptive"), ("egoloc", "paper"),
           ("egoloc-2d", "adaptive"), ("tpivot", "adaptive"), ("greedy", "adaptive")]


@pytest.mark.parametrize("size", [(960, 540), (450, 600), (200, 150)])
@pytest.mark.parametrize("method,sampling", METHODS)
def test_every_grid_sent_obeys_the_limits(tmp_path, method, sampling, size):
    """Measured on the PNG each question sends: every tile is one distinct picture, the first
    frame of its repeats; at most 9 tiles; each tile's long side as the model sees it at least
    320 px (the frame's own when smaller). Greedy keeps its published whole-clip grid (up to
    `greedy_max_tiles` tiles, however small): the one method exempt from the size limits."""
    rep = 3
    d, tr = _textured_clip(tmp_path, size, rep=rep)
    backend = make_backend("sim:tau=0.1,lapse=0.3")
    log = []
    inner = backend.complete
    backend.complete = lambda req: (log.append(req), inner(req))[1]
    res = _run(d, LocateConfig(method=method, sampling=sampling, trials=2, save_artifacts=False), backend, None,
               track=tr)
    tiles_asked = [r for r in log if r.kind == "tile"]
    assert tiles_asked
    for req in log:
        assert all(f % rep == 0 for f in req.frames), req.frames            # the first of its repeats
        if req.kind != "tile":
            continue
        tiles, scale = _tiles_seen(req.image_png)
        assert len(tiles) == len(req.frames)                                 # one visible tile per frame
        for a in range(len(tiles)):                                          # no picture twice
            for b in range(a + 1, len(tiles)):
                assert tiles[a].shape != tiles[b].shape or not np.array_equal(tiles[a][30:], tiles[b][30:])
        if method == "greedy":
            assert len(tiles) <= LocateConfig(method=method).greedy_max_tiles
            continue
        assert len(tiles) <= 9
        seen = min(max(t.shape[:2]) for t in tiles) * scale
        assert seen >= min(320, max(size)) - 1, (method, sampling, size, seen)
    for ev in ("contact_frame", "separation_frame"):
        assert res[ev] is None or res[ev] % rep == 0


# ---- image tokens and USD ----------------------------------------------------------------------

def test_image_tokens_follow_the_published_rule():
    assert high_detail_size(2048, 4096) == (768, 1536)
    assert image_tokens("gpt-4o", 2048, 4096) == 85 + 170 * 6
    assert image_tokens("gpt-4o", 1024, 1024) == 765           # 768x768: 4 squares
    assert image_tokens("gpt-4o", 512, 512) == 255
    assert image_tokens("gpt-4o-mini", 512, 512) == 2833 + 5667
    assert image_tokens("gpt-4o-mini", 968, 728) == 2833 + 4 * 5667
    c = images_cost([(968, 728), (512, 384)])
    assert c["questions"] == 2
    a = c["models"]["gpt-4o"]
    assert a["image_tokens"] == 765 + 255
    assert a["usd"] == pytest.approx((a["prompt_tokens"] * 2.5 + a["completion_tokens"] * 10.0) / 1e6)
    m = c["models"]["gpt-4o-mini"]
    assert m["usd"] == pytest.approx((m["prompt_tokens"] * 0.15 + m["completion_tokens"] * 0.6) / 1e6)
    assert m["usd"] > a["usd"]                     # the mini model's image tokens cost more here
    # a small image is never enlarged (the API bills a 128x64 image one square on both models)
    assert high_detail_size(128, 64) == (128, 64)
    assert (image_tokens("gpt-4o", 128, 64), image_tokens("gpt-4o-mini", 128, 64)) == (255, 8500)
    # short side capped after the 2048 fit; the squares are counted on the scaled size
    assert high_detail_size(4096, 1024) == (2048, 512) and image_tokens("gpt-4o", 4096, 1024) == 85 + 170 * 4
    assert high_detail_size(1600, 1200) == (1024, 768) and image_tokens("gpt-4o", 1600, 1200) == 765
    # dated snapshots count like their family
    assert image_tokens("gpt-4o-mini-2024-07-18", 512, 512) == 2833 + 5667
    assert image_tokens("gpt-4o-2024-08-06", 512, 512) == 255


# ---- --object ----------------------------------------------------------------------------------

def test_object_in_prompts_and_provenance(clip):
    assert "the red mug" not in build_prompt("tile", "contact", 9)
    p = build_prompt("tile", "contact", 9, "the red mug")
    assert "'Grasping the red mug' started" in p
    assert "the hand and the red mug are in obvious separation" in build_prompt("state", "separation", 1, "the red mug")
    assert prompt_hash(None) == PROMPT_HASH != prompt_hash("the red mug")
    backend = Scripted(lambda req: "2", lambda req: "yes")
    res = _run(clip, LocateConfig(object="the red mug"), backend, v_speed(N, (TC, TS)))
    assert backend.log and all("the red mug" in r.prompt and "the object" not in r.prompt for r in backend.log)
    assert res["provenance"]["prompts"] == {"object": "the red mug", "hash": prompt_hash("the red mug")}
    assert res["provenance"]["params"]["object"] == "the red mug"
    plain = Scripted(lambda req: "2", lambda req: "yes")
    res2 = _run(clip, LocateConfig(), plain, v_speed(N, (TC, TS)))
    assert all("the object" in r.prompt for r in plain.log)
    assert res2["provenance"]["prompts"]["object"] is None


@pytest.mark.parametrize("bad", ["", "   ", "a\nb", "x" * 101])
def test_bad_object_is_a_one_line_error(clip, tmp_path, bad):
    r = subprocess.run([sys.executable, "-m", "egoloc", "locate", str(clip), "--out", str(tmp_path / "o"),
                        "--vlm", "heuristic", "--object", bad], capture_output=True, text=True)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "--object" in r.stderr and len(r.stderr.strip().splitlines()) == 1


# ---- the cost table and the figure --------------------------------------------------------------

def _metrics(tmp_path):
    from egoloc.evaluate.run import _cost_summary

    costs = [{"questions": q, "usd": {"gpt-4o": 0.002 * q, "gpt-4o-mini": 0.004 * q},
              "image_tokens": {"gpt-4o": 765 * q, "gpt-4o-mini": 25501 * q}} for q in (3, 4, 4, 9)]
    m = {"vlm": "sim", "simulated": True, "methods": {
        "egoloc": {"label": "EgoLoc (fast sampling)", "method": "egoloc", "params": {},
                   "SR@3": {"mean": 0.8, "std": 0.05}, "cost_per_video": _cost_summary(costs)},
        "tpivot": {"label": "T-PIVOT", "method": "tpivot", "params": {"tpivot_iterations": 2},
                   "SR@3": {"mean": 0.5, "std": 0.0}, "cost_per_video": _cost_summary(costs[:1])}}}
    f = tmp_path / "metrics.json"
    f.write_text(json.dumps(m))
    return m, f


def test_cost_summary_median_and_mean(tmp_path):
    from egoloc.evaluate.run import cost_markdown

    m, _ = _metrics(tmp_path)
    c = m["methods"]["egoloc"]["cost_per_video"]
    assert c["questions_median"] == 4.0 and c["questions_mean"] == 5.0
    assert c["gpt-4o"]["image_tokens_mean"] == 765 * 5
    md = cost_markdown(m)
    assert "| EgoLoc (fast sampling) | 4.0 | 5.00 | 3825 |" in md


def test_questions_vs_sr_figure(tmp_path):
    from egoloc.evaluate.plot import collect, plot_questions_vs_sr

    _, f = _metrics(tmp_path)
    pts = collect([f])
    assert {p["label"] for p in pts} == {"EgoLoc (fast sampling)", "T-PIVOT (2 it.)"}
    out = plot_questions_vs_sr({"a": [f], "b": [f]}, tmp_path / "fig.png", ncols=2)
    assert out.stat().st_size > 5000 and out.read_bytes()[:4] == b"\x89PNG"


def test_summary_row_has_the_cost_estimate():
    from egoloc.runner import SUMMARY_FIELDS, ClipOutcome

    est = images_cost([(968, 728)] * 4)
    row = ClipOutcome("c", "ok", "computed", estimate=est).row()
    assert set(row) == set(SUMMARY_FIELDS)
    assert row["image_tokens_gpt4o"] == "3060"
    assert float(row["usd_gpt4o_est"]) == pytest.approx(est["models"]["gpt-4o"]["usd"], abs=1e-6)
    assert ClipOutcome("c", "error", "error").row()["usd_gpt4o_est"] == ""


@pytest.mark.parametrize("n", [2, 3, 5])
def test_tiny_clips_do_not_crash(tmp_path, n):
    d = make_clip(tmp_path / "t", n, 0, n - 1)
    for answer, ok in (("1", True), ("-1", True), ("no idea", False)):
        res = _run(d, LocateConfig(sampling="fast", trials=2), Scripted(lambda req, a=answer: a), np.linspace(5, 1, n))
        assert res["status"] in (("ok", "no_contact", "no_separation") if ok else ("error",))
        assert all(len(set(r["grid_frames"])) == len(r["grid_frames"]) for t in res["trials"] for r in t["rounds"])


def test_bad_object_stops_evaluate_before_any_clip(tmp_path):
    r = subprocess.run([sys.executable, "-m", "egoloc", "evaluate", str(tmp_path), "--out", str(tmp_path / "e"),
                        "--object", "a\nb"], capture_output=True, text=True)
    assert r.returncode == 2 and "--object" in r.stderr and "Traceback" not in r.stderr


def test_the_re_shown_tile_read_as_after_gets_a_third_look(tmp_path):
    # 30 FPS, a bracket of 0.2 s or more: the refinement starts with the first grid's tile before
    # the bracket; that tile now read as after contradicts the first answer
    d = make_clip(tmp_path / "c", 130, 45, 100, fps=30.0)
    truth = {"contact": 45, "separation": 100}
    speed = v_speed(130, (45, 100))
    res = _run(d, LocateConfig(sampling="fast"), Scripted(_one_slip(truth, "contact", lambda req: "1", at=1)), speed)
    c = [r for r in res["trials"][0]["rounds"] if r["event"] == "contact"]
    f0, i = c[0]["grid_frames"], c[0]["answer_tile"]
    prev, cur = f0[i - 2], f0[i - 1]
    assert 6 <= cur - prev < K and c[1]["grid_frames"][0] == prev and c[1]["answer_frame"] == prev
    assert len(c) == 3 and "now as after" in c[2]["sampling"]
    assert c[2]["grid_frames"] == list(range(prev - 2, prev + 7))
    assert res["contact_frame"] == 45                               # the third answer decides
    # agreeing answers: two questions; the check switched off: nothing before the bracket, no third
    res = _run(d, LocateConfig(sampling="fast"), Scripted(first_after(truth)[0]), speed)
    assert len([r for r in res["trials"][0]["rounds"] if r["event"] == "contact"]) == 2
    res = _run(d, LocateConfig(sampling="fast", fast_recheck_s=0),
               Scripted(_one_slip(truth, "contact", lambda req: "1", at=1)), speed)
    c = [r for r in res["trials"][0]["rounds"] if r["event"] == "contact"]
    assert len(c) == 2 and c[1]["grid_frames"][0] == prev + 1


def test_a_short_bracket_keeps_its_re_shown_tile_answer(tmp_path):
    # a bracket shorter than fast_recheck_s: an answer at the re-shown tile is within a few
    # frames of the event whichever way it was misread, so it is accepted
    d = make_clip(tmp_path / "c", 130, 45, 100, fps=30.0)
    truth = {"contact": 45, "separation": 100}
    res = _run(d, LocateConfig(sampling="fast", fast_recheck_s=1.0),
               Scripted(_one_slip(truth, "contact", lambda req: "1", at=1)), v_speed(130, (45, 100)))
    c = [r for r in res["trials"][0]["rounds"] if r["event"] == "contact"]
    assert len(c) == 2 and c[1]["grid_frames"][0] == c[0]["grid_frames"][c[0]["answer_tile"] - 2]
    assert res["contact_frame"] == c[1]["grid_frames"][0]


@pytest.mark.parametrize("state,expect", [("yes", 24), ("no", 28)])
def test_a_contradiction_with_no_new_frame_to_show_asks_the_contested_frames_state(tmp_path, state, expect):
    # 5 FPS, separation at 23 near the clip's end: the first grid answers 24, the refinement (the
    # clip's last 9 frames) its last tile, 28; a tie-break grid between the two answers would
    # repeat those 9 frames (and their answer), so the state of frame 24 is asked instead
    d = make_clip(tmp_path / "c5", 29, 8, 23, fps=5.0)
    truth = {"contact": 8, "separation": 23}
    backend = Scripted(_one_slip(truth, "separation", lambda req: str(len(req.frames)), at=1),
                       state=lambda req: state)
    res = _run(d, LocateConfig(sampling="fast"), backend, v_speed(29, (8, 23)))
    s = [r for r in res["trials"][0]["rounds"] if r["event"] == "separation"]
    assert len(s) == 2 and s[0]["answer_frame"] == 24 and s[1]["grid_frames"] == list(range(20, 29))
    assert s[1]["answer_frame"] == 28 and s[1]["vlm_verdict"] is (state == "yes")
    assert [list(r.frames) for r in backend.log if r.kind == "state"] == [[24]]
    assert res["separation_frame"] == expect
    assert sum(1 for r in s if r["grid_frames"]) + sum(r["vlm_verdict"] is not None for r in s) == 3


def test_none_then_the_very_next_frame_gets_a_third_look(tmp_path):
    # "-1" on the first grid, then the frame right after its last tile (the second grid's tile
    # 1): either the first grid's last tiles were misread or the event is exactly there; the 9
    # consecutive frames centred on that last tile settle it
    d = make_clip(tmp_path / "c", 130, 58, 100, fps=30.0)
    truth = {"contact": 58, "separation": 100}
    tile, _ = first_after(truth)
    asked = []

    def answer(req):
        if req.event == "contact":
            asked.append(list(req.frames))
            if len(asked) == 1:
                return "-1"
        return tile(req)
    res = _run(d, LocateConfig(sampling="fast"), Scripted(answer), v_speed(130, (58, 100)))
    c = [r for r in res["trials"][0]["rounds"] if r["event"] == "contact"]
    last = c[0]["grid_frames"][-1]
    assert c[0]["answer_none"] and c[0]["grid_frames"][0] <= 58 <= last
    assert c[1]["grid_frames"][0] == last + 1 and c[1]["answer_frame"] == last + 1
    assert len(c) == 3 and "the frame after a grid read as before" in c[2]["sampling"]
    assert c[2]["grid_frames"] == list(range(last - 4, last + 5))
    assert res["contact_frame"] == 58
    # the frames after it read as after only from their second tile on: that agrees with "-1",
    # two questions
    answers = iter(["-1", "2"])
    res = _run(d, LocateConfig(sampling="fast"), Scripted(lambda req: next(answers) if req.event == "contact"
                                                          else tile(req)), v_speed(130, (58, 100)))
    c = [r for r in res["trials"][0]["rounds"] if r["event"] == "contact"]
    assert len(c) == 2 and res["contact_frame"] == c[1]["grid_frames"][1]
