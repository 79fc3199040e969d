"""`locate --interactions all`: brackets from the speed curve, pairing, outputs, the published
method, the one-interaction mode unchanged, and end to end on a rendered two-hand clip."""
from __future__ import annotations

import csv
import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

import golden_one as G
from egoloc.localize import LocateConfig, locate_clip
from egoloc.localize import candidates as C
from egoloc.pipeline.localize import long_clip_hint
from egoloc.localize.interactions import FoundEvent, pair_events, published_minima
from egoloc.localize.outputs import FIELDS, read_interactions_csv



# ---- speed curves with known movements ------------------------------------------------------

def _curve(n: int, fps: float, moves: list[tuple[float, float]], seed: int = 0, idle: float = 0.01) -> np.ndarray:
    """Idle jitter plus a bell-shaped movement of 0.3 m/s peak per (start_s, length_s)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / fps
    v = np.abs(rng.normal(0, idle, n))
    for a, d in moves:
        u = (t - a) / d
        v += np.where((u >= 0) & (u <= 1), 0.3 * np.sin(np.pi * np.clip(u, 0, 1)) ** 2, 0)
    return v


def _events_between(moves):
    """Where events happen on such a curve: in the slow valley between two movements."""
    return [(a1 + d1 + a2) / 2 for (a1, d1), (a2, _) in zip(moves, moves[1:])]


@pytest.mark.parametrize("n,fps", [(200, 15.0), (2000, 15.0), (20000, 30.0)])
def test_brackets_cover_the_clip_and_hold_one_valley_each(n, fps):
    dur = n / fps
    moves = [(dur * f, 0.8) for f in (0.1, 0.25, 0.4, 0.55, 0.7, 0.85)]
    v = _curve(n, fps, moves, seed=n)
    br = C.partition(v, fps)
    assert br[0].a == 0 and br[-1].b == n - 1
    assert all(x.b == y.a for x, y in zip(br, br[1:])) and all(x.a < x.b for x in br)
    runs = C.motion_runs(v, fps)
    assert len(runs) == len(moves)          # found at every length, idle jitter is not a movement
    for ev_s in _events_between(moves):     # an event in a valley: inside exactly one bracket
        f = int(ev_s * fps)
        assert sum(x.a < f <= x.b for x in br) == 1
    assert len(br) == 2 * len(moves)        # peaks + valley middles: grows with movements, not frames


def test_a_long_rest_adds_no_bracket():
    fps = 15.0
    moves = [(2.0, 0.8), (5.0, 0.8), (8.0, 0.8)]
    short = C.partition(_curve(int(12 * fps), fps, moves), fps)
    long_ = C.partition(_curve(int(600 * fps), fps, moves, seed=3), fps)   # the same, then ten minutes still
    assert len(short) == len(long_)


def test_unknown_speed_and_cuts():
    fps = 15.0
    v = _curve(300, fps, [(3.0, 0.8), (10.0, 0.8)])
    v[100:140] = np.nan
    br = C.partition(v, fps, cuts=(200,))
    assert any(x.a == 200 or x.b == 200 for x in br)
    assert C.partition(np.full(50, np.nan), fps) == [C.Bracket(0, 49, "start")]
    assert C.partition(np.zeros(1), fps) == []


# ---- pairing --------------------------------------------------------------------------------

def _ev(event, frame, hand="right"):
    return FoundEvent(hand, event, frame, (max(0, frame - 5), frame + 5), "pair")


def test_pairing_never_merges_or_drops():
    evs = [_ev("contact", 10), _ev("contact", 50), _ev("separation", 70), _ev("separation", 90),
           _ev("contact", 120)]
    pairs = [(c and c.frame, s and s.frame) for c, s in pair_events(evs)]
    assert pairs == [(10, None), (50, 70), (None, 90), (120, None)]
    # the published pairing merges 10..70 and drops the others (kept for the baseline only)
    merged = [(c.frame, s.frame) for c, s in pair_events(evs, merge_missing=True)]
    assert merged == [(10, 70)]


def test_events_at_the_first_and_last_frame_are_kept():
    pairs = pair_events([_ev("separation", 40), _ev("contact", 0), _ev("contact", 99)])
    assert [(c and c.frame, s and s.frame) for c, s in pairs] == [(0, 40), (99, None)]


def test_published_minima_miss_short_clips_and_endpoints():
    fps = 15.0
    moves = [(2.0, 0.8), (5.0, 0.8), (8.0, 0.8), (11.0, 0.8)]
    v = _curve(int(14 * fps), fps, moves)            # 210 frames: the fixed window smooths it flat
    assert published_minima(v) == []
    v2 = np.r_[np.zeros(5), _curve(3000, fps, [(30.0 * k, 2.0) for k in range(1, 6)])]
    mins = published_minima(v2)
    assert mins and 0 not in mins and len(v2) - 1 not in mins


# ---- the one-interaction mode ---------------------------------------------------------------

def test_one_mode_is_unchanged(tmp_path):
    """`--interactions one` takes the decisions it took before several interactions existed
    (tests/data/locate_one_golden.json, same clip and settings): status exactly, frames and
    question counts within the tolerances of tests/golden_one.py, which says why and regenerates
    the file (`python -m tests.golden_one`)."""
    golden = json.loads(G.GOLDEN.read_text())
    clip = G.render(tmp_path)
    for name, cfg in G.configs().items():
        res = G.run(clip, tmp_path, name, cfg)
        assert res["schema_version"] == 1
        assert G.differences(name, res, dict(golden[name], schema_version=1)) == [], name
        assert "interactions" not in res and not (tmp_path / name / "interactions.csv").exists()


def test_one_mode_warns_on_a_long_recording():
    fps = 15.0
    short = SimpleNamespace(num_frames=60, fps=fps)
    moves1 = [(0.5, 0.8), (2.0, 0.8)]
    assert long_clip_hint(short, SimpleNamespace(speed=_curve(60, fps, moves1))) is None
    long_ = SimpleNamespace(num_frames=int(25 * fps), fps=fps)
    hint = long_clip_hint(long_, SimpleNamespace(speed=_curve(long_.num_frames, fps, moves1)))
    assert hint and "--interactions all" in hint
    many = [(1.0 + 2.5 * k, 0.8) for k in range(6)]
    clip = SimpleNamespace(num_frames=int(17 * fps), fps=fps)
    assert "valleys" in long_clip_hint(clip, SimpleNamespace(speed=_curve(clip.num_frames, fps, many)))


# ---- end to end on a rendered two-hand clip -------------------------------------------------

@pytest.fixture(scope="module")
def two_hands_clip(tmp_path_factory):
    from egoloc.synth import render_clip

    return render_clip(tmp_path_factory.mktemp("two") / "clip", seed=7, interactions=3, hand="both",
                       size=(96, 72), fps=8.0)


@pytest.fixture(scope="module")
def two_hands_tracks(tmp_path_factory):
    return tmp_path_factory.mktemp("two-tracks")


@pytest.fixture
def two_hands(two_hands_clip, two_hands_tracks, _isolated_cache):
    """The rendered clip, with one track cache for the tests of this file (its tracks are computed
    once; content-keyed, so a copy of the clip finds them too); VLM answers stay each test's own."""
    import os

    (Path(os.environ["EGOLOC_CACHE"]) / "track").parent.mkdir(parents=True, exist_ok=True)
    (Path(os.environ["EGOLOC_CACHE"]) / "track").symlink_to(two_hands_tracks, target_is_directory=True)
    return two_hands_clip


def _truth(clip):
    return json.loads((Path(clip) / "annotation.json").read_text())["interactions"]


def test_perfect_observer_finds_every_interaction(two_hands, tmp_path):
    out = tmp_path / "o"
    res = locate_clip(two_hands, out, LocateConfig(vlm="sim:tau=0,lapse=0", interactions="all", trials=2))
    true = sorted((t["hand"], t["contact_frame"], t["separation_frame"]) for t in _truth(two_hands))
    found = sorted((i["hand"], i["contact_frame"], i["separation_frame"]) for i in res["interactions"])
    assert found == true
    assert res["status"] == "ok" and res["simulated"]
    first = res["interactions"][0]
    assert (res["contact_frame"], res["separation_frame"]) == (first["contact_frame"], first["separation_frame"])
    for it in res["interactions"]:      # docs/formats.md §8 keys, confidence in [0, 1], times from the clip
        assert {"hand", "contact_frame", "separation_frame", "contact_time_s", "separation_time_s", "status",
                "confidence"} <= set(it)
        assert it["status"] == "ok" and 0 <= it["confidence"] <= 1
        assert it["contact_time_s"] == pytest.approx(it["contact_frame"] / 8.0)
        assert all(Path(out, e["image"]).exists() for e in it["events"].values())
    assert len(res["trials"]) == 2 and all(len(t["interactions"]) == len(true) for t in res["trials"])
    # questions grow with interactions: a few per event, not one per frame
    assert res["vlm_calls"] < 25 * len(true) and res["vlm_calls"] < res["num_frames"]
    assert res["cost"]["questions"] == res["vlm_calls"] and res["cost"]["models"]["gpt-4o"]["usd"] > 0
    for it in res["interactions"]:      # one grid per event: at most 4x4 (the paper's largest N_adj), distinct tiles
        for t in it["trials"]:
            for r in t["rounds"]:
                assert len(r["grid_frames"]) <= 16 and len(set(r["grid_frames"])) == len(r["grid_frames"])
    rows = read_interactions_csv(out / "interactions.csv")
    assert list(rows[0]) == list(FIELDS) and len(rows) == len(true)
    assert [int(r["contact_frame"]) for r in rows] == [i["contact_frame"] for i in res["interactions"]]
    assert float(rows[0]["contact_time_s"]) == pytest.approx(first["contact_time_s"], abs=1e-3)
    html = (out / "report.html").read_text() if (out / "report.html").exists() else None
    if html is None:
        from egoloc.report.html import write_clip_report

        html = write_clip_report(res, out).read_text()
    assert "Interactions (" in html and "<svg" in html


def test_offline_judge_follows_both_hands(two_hands, tmp_path):
    from egoloc.localize import locate
    from egoloc.result import BracketRecord, EventRecord, Interaction, Round, Trial, TrialInteraction, read_result

    typed = locate(two_hands, tmp_path / "o", LocateConfig(vlm="heuristic", interactions="all"))
    # one family of records, from the search to result.json and back
    assert all(isinstance(i, Interaction) and all(isinstance(t, Trial) for t in i.trials)
               and all(isinstance(e, EventRecord) for e in i.events.values()) for i in typed.interactions)
    assert all(isinstance(t, Trial) and all(isinstance(x, TrialInteraction) for x in t.interactions)
               and all(isinstance(r, Round) for r in t.rounds) for t in typed.trials)
    assert all(isinstance(e, EventRecord) for e in typed.events) and typed.hands
    assert all(isinstance(b, BracketRecord) for brs in typed.brackets.values() for b in brs)
    res = typed.to_dict()
    assert read_result(tmp_path / "o" / "result.json").to_dict() == json.loads(json.dumps(res))
    assert res["status"] in ("ok", "no_contact") and not res["simulated"]
    hands = {i["hand"] for i in res["interactions"]}
    assert hands <= {"right", "left"}
    true = _truth(two_hands)
    assert res["interactions"]
    for i in res["interactions"]:      # at this tiny size it misses some, but what it finds is there
        assert any(t["hand"] == i["hand"] and t["contact_frame"] - 3 <= (i["contact_frame"] or -99) <= t["contact_frame"] + 3
                   for t in true)


def test_published_method_runs_and_gives_up_after_failures(two_hands, tmp_path):
    res = locate_clip(two_hands, tmp_path / "p", LocateConfig(method="egoloc-long-published", vlm="sim:tau=0,lapse=0"))
    assert res["method"] == "egoloc-long-published" and isinstance(res["interactions"], list)
    assert all(i["hand"] == "right" for i in res["interactions"])
    assert (tmp_path / "p" / "interactions.csv").exists()

    from egoloc.localize import interactions as I
    from egoloc.vlm import VLMClient
    from egoloc.vlm.base import Backend
    from egoloc.vlm.errors import PermanentError

    class Down(Backend):
        name, model = "down", "down"

        def complete(self, req):
            raise PermanentError("HTTP 400")

    old = I.published_minima
    I.published_minima = lambda s: list(range(10, len(s) - 10, 12))     # many candidates to fail on
    try:
        client = VLMClient(Down(), use_cache=False, max_retries=0)
        res = locate_clip(two_hands, None, LocateConfig(method="egoloc-long-published", vlm="heuristic"), client=client)
    finally:
        I.published_minima = old
    assert res["status"] == "error" and res["vlm_calls"] == I.PUBLISHED_MAX_FAILURES
    assert any("gave up" in w for w in res["warnings"])


def test_cli_batch_writes_one_interactions_csv(two_hands, tmp_path):
    import shutil

    from egoloc.cli import main

    for k in ("a", "b"):
        shutil.copytree(two_hands, tmp_path / "in" / k)
    rc = main(["locate", str(tmp_path / "in"), "--out", str(tmp_path / "out"), "--interactions", "all",
               "--vlm", "sim:tau=0,lapse=0", "--quiet", "--no-report"])
    assert rc == 0
    with open(tmp_path / "out" / "interactions.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert {r["clip"] for r in rows} == {"a", "b"} and len(rows) == 2 * len(_truth(two_hands))
    assert (tmp_path / "out" / "a" / "interactions.csv").exists()


def test_cli_rejects_a_bad_interactions_mode(tmp_path, capsys):
    from egoloc.cli import main

    with pytest.raises(SystemExit) as e:
        main(["locate", str(tmp_path), "--out", str(tmp_path / "o"), "--interactions", "some"])
    assert e.value.code == 2


def test_confidence_of_a_bracket_search_counts_a_pinned_frame_as_resolved():
    from egoloc.localize.confidence import event_confidence, interaction_confidence
    from egoloc.result import Interaction, Round, Trial

    def rec(exact):
        r = Round(event="contact", round=0, grid_frames=[10, 14, 18, 22], answer_ok=True, vlm_verdict=True,
                  strategy={"exact": True} if exact else {})
        return Interaction(contact_frame=14, separation_frame=None,
                           trials=[Trial(contact_frame=14, contact_status="ok", rounds=[r])])

    assert event_confidence(rec(True), "contact").confidence == 1.0
    assert event_confidence(rec(False), "contact").confidence == 0.5
    assert interaction_confidence(rec(True)).confidence == 0.0       # the missing separation decides


def test_openai_backend_over_http_and_contacts_without_separations(two_hands, monkeypatch, tmp_path):
    """The real OpenAI client against a local server that never sees a hand let go (each hand
    free in the first tile it is shown, holding ever after): each contact is its own `unpaired`
    interaction, over real HTTP with the hand named."""
    import sys

    sys.path.insert(0, str(Path(__file__).parent))
    from vlm_server import FakeOpenAI, completion

    from egoloc.vlm import VLMClient, make_backend

    shown: set[str] = set()

    def answer(body):
        text = body["messages"][0]["content"][0]["text"]
        if "'N: free'" in text:
            n = int(text.split("numbered 1 to ")[1].split(".")[0])
            hand = "left" if "left hand" in text else "right"
            first = hand not in shown
            shown.add(hand)
            return completion("\n".join(f"{k}: free" if first and k == 1 else f"{k}: holding cube"
                                         for k in range(1, n + 1)))
        return completion("yes" if "yes or no" in text else "2")

    monkeypatch.setenv("OPENAI_API_KEY", "sk-test-local")
    with FakeOpenAI(responder=answer) as s:
        client = VLMClient(make_backend("openai:gpt-4o", base_url=s.url, timeout=5.0), cache_dir=tmp_path / "c")
        res = locate_clip(two_hands, None, LocateConfig(vlm="openai:gpt-4o", interactions="all"), client=client)
        prompts = [r["body"]["messages"][0]["content"][0]["text"] for r in s.requests]
    assert res["interactions"] and all(i["status"] == "unpaired" and i["separation_frame"] is None
                                       for i in res["interactions"])
    assert len(res["interactions"]) == sum(e["event"] == "contact" for e in res["events"])
    assert any("wearer's right hand" in p for p in prompts) and any("wearer's left hand" in p for p in prompts)
    assert res["prompt_tokens"] > 0 and res["vlm_calls"] == len(prompts)


def test_report_of_a_long_recording_stays_small(tmp_path):
    from egoloc.report.html import MAX_ROUNDS_SHOWN, clip_report_html

    rounds = [{"event": "contact", "round": k, "grid_frames": [k, k + 1, k + 2, k + 3], "answer_tile": 1}
              for k in range(3 * MAX_ROUNDS_SHOWN)]
    # each interaction carries its own rounds (its grids are drawn in its section): 180 in all
    inter = [{"hand": "right" if k % 2 else "left", "contact_frame": 10 * k, "separation_frame": 10 * k + 5,
              "status": "ok" if k % 3 else "unpaired", "confidence": 0.5,
              "trials": [{"trial": 0, "rounds": rounds[2 * k:2 * k + 2]}] if 2 * k < len(rounds) else []}
             for k in range(100)]
    res = {"clip": "long", "status": "ok", "num_frames": 1000, "fps": 15.0, "interactions": inter,
           "trials": [{"trial": 0, "rounds": [], "interactions": inter}]}
    html = clip_report_html(res, tmp_path)
    assert html.count("<th>grid frames</th>") == MAX_ROUNDS_SHOWN
    assert f"{2 * MAX_ROUNDS_SHOWN} more rounds" in html
    assert html.count("<rect") >= 100 and "Interactions (100)" in html


def test_confidence_marks_an_answer_far_from_the_speed_prior():
    """Certain, consecutive answers (the offline judge) still rank below when they land far from
    where the hand's speed put the event; no anchor recorded: the signal is left out."""
    from egoloc.localize.confidence import event_confidence
    from egoloc.result import Interaction, Round, Trial

    def rec(frame, anchor):
        r = Round(event="contact", round=0, grid_frames=list(range(frame - 4, frame + 5)), answer_ok=True,
                  strategy={} if anchor is None else {"edge_anchor": anchor})
        return Interaction(contact_frame=frame, trials=[Trial(contact_frame=frame, contact_status="ok", rounds=[r])])

    near, far, none = (event_confidence(rec(40, a), "contact") for a in (42, 52, None))
    assert near.kinematics == 1.0 and near.confidence == 1.0
    assert far.kinematics == 0.25 and far.confidence < near.confidence
    assert none.kinematics is None and none.confidence == 1.0


def test_every_interaction_shows_distinct_pictures_only(two_hands):
    """A recording stored at twice its picture rate (every odd frame a repeat): brackets, pair
    images and grids use the first frame of each picture only, and so does every reported frame."""
    import copy

    from egoloc.clip import load_clip
    from egoloc.motion import compute_track

    clip = load_clip(two_hands)
    track = copy.deepcopy(compute_track(clip, mode="3d", hand="both"))
    track.diagnostics = {**(track.diagnostics or {}), "repeated_frames": list(range(1, clip.num_frames, 2))}
    res = locate_clip(clip, None, LocateConfig(vlm="sim:tau=0,lapse=0", interactions="all"), track=track)
    assert res["interactions"] and res["provenance"]["distinct_pictures"] == (clip.num_frames + 1) // 2
    shown = [f for t in res["trials"] for r in t["rounds"] for f in r["grid_frames"]]
    shown += [f for e in res["events"] for f in e["pair"].get("frames", [])]
    assert shown and all(f % 2 == 0 for f in shown)
    for it in res["interactions"]:
        assert all(f is None or f % 2 == 0 for f in (it["contact_frame"], it["separation_frame"]))
    assert all(a % 2 == 0 and b % 2 == 0 for brs in res["brackets"].values() for a, b, _ in brs)


def test_confidence_counts_consecutive_pictures_as_resolved():
    """Where frames repeat, a last grid of consecutive distinct pictures (stride 1 in pictures,
    6 frames apart in the clip) was answered picture by picture."""
    from egoloc.localize.confidence import event_confidence
    from egoloc.result import Interaction, Round, Trial

    r = Round(event="contact", round=0, grid_frames=[39, 45, 51, 57, 63], answer_ok=True,
              strategy={"stride": 1, "edge_anchor": 39})
    c = event_confidence(Interaction(contact_frame=45, trials=[Trial(contact_frame=45, rounds=[r])]), "contact")
    assert c.resolution == 1.0 and 0 < c.kinematics < 1 and c.confidence > 0.5
