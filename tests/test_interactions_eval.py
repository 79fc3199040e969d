"""Several interactions by either hand: annotation validation, the docs/formats.md §8 metrics on hand-made
predictions (numbers computed by hand in the comments), and `evaluate --interactions all`."""
from __future__ import annotations

import csv
import itertools
import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from egoloc.cli import main
from egoloc.clip import Annotation, Interaction, load_annotation, load_clip
from egoloc.errors import InputError
from egoloc.evaluate import events as E
from egoloc.evaluate.run import EvalOptions, evaluate

S = E.Segment


def _clip(root: Path, name: str, n: int, annotation: dict | None, fps: float = 10.0) -> Path:
    d = root / name
    (d / "color").mkdir(parents=True)
    for i in range(n):
        cv2.imwrite(str(d / "color" / f"{i:06d}.png"), np.full((8, 8, 3), i % 256, np.uint8))
    (d / "clip.json").write_text(json.dumps({"fps": fps}))
    if annotation is not None:
        (d / "annotation.json").write_text(json.dumps(annotation))
    return d


def _ann(*items, top=True) -> dict:
    inter = [{"hand": h, "object": "cup", "contact_frame": c, "separation_frame": s} for h, c, s in items]
    d: dict = {"interactions": inter}
    if top:
        d.update(contact_frame=inter[0]["contact_frame"] if inter else None,
                 separation_frame=inter[0]["separation_frame"] if inter else None)
    return d


# ---- annotations -------------------------------------------------------------------------------

def test_annotation_with_interactions_and_without(tmp_path):
    p = _clip(tmp_path, "a", 40, _ann(("right", 2, 10), ("right", 12, 25), ("left", 20, 30)))
    a = load_annotation(load_clip(p))
    assert (a.contact_frame, a.separation_frame) == (2, 10)
    assert a.all_interactions() == (Interaction("right", 2, 10, "cup"), Interaction("right", 12, 25, "cup"),
                                    Interaction("left", 20, 30, "cup"))
    # no interaction at all
    (p / "annotation.json").write_text(json.dumps(_ann()))
    a = load_annotation(load_clip(p))
    assert a == Annotation(None, None, ()) and a.all_interactions() == ()
    # the one-interaction form keeps its meaning: one interaction, hand unknown
    (p / "annotation.json").write_text(json.dumps({"contact_frame": 3, "separation_frame": 9}))
    a = load_annotation(load_clip(p))
    assert a == Annotation(3, 9) and a.all_interactions() == (Interaction(None, 3, 9),)
    # an interactions list without top-level frames, unsorted: sorted by contact
    (p / "annotation.json").write_text(json.dumps(_ann(("left", 20, 30), ("right", 2, 10), top=False)))
    a = load_annotation(load_clip(p))
    assert (a.contact_frame, [i.hand for i in a.all_interactions()]) == (2, ["right", "left"])


@pytest.mark.parametrize("ann, words", [
    (_ann(("right", 2, 10), ("right", 8, 20)), ["right hand overlap"]),
    (_ann(("left", 10, 4)), ["after"]),
    (_ann(("both", 1, 4)), ["unknown hand", "'both'"]),
    (_ann(("right", 1.5, 4)), ["integer"]),
    (_ann(("right", -1, 4)), ["outside"]),
    (_ann(("right", 1, 40)), ["outside", "0..29"]),
    ({"interactions": [{"hand": "right", "contact_frame": 1}]}, ["missing 'separation_frame'"]),
    ({"interactions": {"hand": "right"}}, ["must be a list"]),
    ({"interactions": [], "contact_frame": 3, "separation_frame": 9}, ["first interaction"]),
    ({**_ann(("right", 2, 10), ("left", 1, 5)), "contact_frame": 2}, ["first interaction's (1)"]),
])
def test_bad_annotations_are_one_line_errors_exit_2(tmp_path, capsys, ann, words):
    p = _clip(tmp_path, "c", 30, ann)
    with pytest.raises(InputError) as e:
        load_annotation(load_clip(p))
    msg = str(e.value)
    assert "\n" not in msg and str(p / "annotation.json") in msg
    for w in words:
        assert w in msg
    rc = main(["evaluate", str(p), "--out", str(tmp_path / "o"), "--vlm", "sim", "--interactions", "all"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "annotation.json" in err[0] and "Traceback" not in err[0]


def test_a_hand_may_act_while_the_other_holds(tmp_path):
    p = _clip(tmp_path, "c", 30, _ann(("right", 2, 20), ("left", 5, 10), ("left", 10, 15)))
    assert len(load_annotation(load_clip(p)).all_interactions()) == 3   # touching ends do not overlap


def test_interactions_one_refuses_a_clip_without_interactions(tmp_path, capsys):
    p = _clip(tmp_path, "c", 30, _ann())
    rc = main(["evaluate", str(p), "--out", str(tmp_path / "o"), "--vlm", "sim"])
    err = capsys.readouterr().err
    assert rc == 2 and "holds no interaction" in err and "--interactions all" in err


# ---- the matching ------------------------------------------------------------------------------

def test_prf_conventions():
    assert E.prf(0, 0, 0) == (1.0, 1.0, 1.0)          # nothing to find, nothing claimed
    assert E.prf(0, 3, 0) == (0.0, 0.0, 0.0)          # predictions on an empty clip
    assert E.prf(0, 0, 2) == (0.0, 0.0, 0.0)          # no predictions on a clip with interactions
    assert E.prf(2, 1, 3) == pytest.approx((2 / 3, 2 / 5, 1 / 2))   # F1 = 4/(4+1+3)


def _event_tally(sc: E.ClipInteractionScore, g: int, hands=E.HAND_BUCKETS) -> tuple[int, int, int]:
    t = E.Tally()
    for h in hands:
        t.add(sc.events[(h, g)])
    return t.tp, t.fp, t.fn


def test_misses_and_duplicates():
    true = [S("right", 10, 20), S("right", 50, 60)]
    # a miss: only the first interaction is found (contact 1 late, separation 3 early)
    sc = E.score_clip([S("right", 11, 17)], true, 100)
    assert _event_tally(sc, 1) == (1, 1, 3)       # contact 11~10 matches; separation 17 vs 20 is 3 away
    assert _event_tally(sc, 3) == (2, 0, 2)
    # duplicates: two predictions of the same interaction, one of them counts
    sc = E.score_clip([S("right", 10, 20), S("right", 11, 21)], true[:1], 100)
    assert _event_tally(sc, 1) == (2, 2, 0)
    assert sc.rows[0]["contact_est"] == 10 and sc.rows[-1]["kind"] == "prediction"
    seg = sc.segments[("right", 0.5)]
    assert (seg.tp, seg.fp, seg.fn) == (1, 1, 0)


def test_an_interaction_open_at_the_end_is_held_to_the_last_frame():
    # an annotation writes "still in contact at the last frame" as a separation there (as a
    # contact at frame 0 stands for "already in contact"); an open prediction scores the same
    true = [S("right", 10, 20), S("right", 50, 99), S("left", 0, 99)]
    sc = E.score_clip([S("right", 10, 20), S("right", 51, None), S("left", 0, None)], true, 100)
    assert _event_tally(sc, 1) == (6, 0, 0)
    assert sc.segments[("right", 0.7)].tp == 2 and sc.segments[("left", 0.7)].tp == 1
    # only a hand's last interaction: an open contact followed by another stays open (no
    # separation is invented inside the clip), and a closed last one is left as it is
    held = E.held_to_end([S("right", 10, None), S("right", 30, 40), S("left", 5, None), S("left", 60, None)], 100)
    assert held == [S("right", 10, None), S("right", 30, 40), S("left", 5, None), S("left", 60, 99)]


def test_swapped_hands_never_match():
    true = [S("left", 10, 20)]
    sc = E.score_clip([S("right", 10, 20)], true, 50)
    assert _event_tally(sc, 3) == (0, 2, 2)
    assert _event_tally(sc, 3, ["right"]) == (0, 2, 0) and _event_tally(sc, 3, ["left"]) == (0, 0, 2)
    assert sc.segments[("right", 0.3)].fp == 1 and sc.segments[("left", 0.3)].fn == 1


def test_empty_clips():
    sc = E.score_clip([S(None, 5, 9), S("left", 20, None)], [], 40)
    assert _event_tally(sc, 1) == (0, 4, 0)      # 4 predicted events (the open one held to the last frame)
    m = E.summarize([sc], calls=4, minutes=1.0)
    assert (m["event_P@1"], m["event_R@1"], m["event_F1@1"], m["F1@tIoU0.5"]) == (0, 0, 0, 0)
    assert math.isnan(m["MAE"]) and math.isnan(m["vlm_calls_per_interaction"]) and m["vlm_calls_per_minute"] == 4
    assert _event_tally(sc, 1, ["unknown"]) == (0, 2, 0) and _event_tally(sc, 1, ["left"]) == (0, 2, 0)
    m = E.summarize([E.score_clip([], [], 40)], calls=0, minutes=1.0)
    assert (m["event_P@3"], m["event_R@3"], m["event_F1@3"], m["F1@tIoU0.7"]) == (1, 1, 1, 1)


def test_the_assignment_maximises_matches_within_the_tolerance():
    # predicted contacts 0 and 10, true 9 and 19: the smallest total difference pairs 0-9 and 10-19
    # (9 + 9 = 18, no pair within 3); within gamma = 3 only 10-9 can count, and it does
    assert E.match_events([(None, 0), (None, 10)], [(None, 9), (None, 19)], 3) == [(1, 0)]
    assert sorted(E.match_events([(None, 0), (None, 10)], [(None, 9), (None, 19)], None)) == [(0, 0), (1, 1)]


def test_handless_predictions_match_either_hand_and_count_for_the_nearest():
    true = [S("right", 10, 30), S("left", 50, 80)]
    sc = E.score_clip([S(None, 51, 79), S(None, 200, 210)], true, 300)
    # 51~50 and 79~80 match the left hand; 200 and 210 are false positives of the nearest true
    # events' hand (left contact 50, left separation 80); the right hand's events are missed
    assert _event_tally(sc, 1, ["left"]) == (2, 2, 0) and _event_tally(sc, 1, ["right"]) == (0, 0, 2)


def test_segment_iou():
    assert E.segment_iou((12, 29), (10, 30)) == pytest.approx(17 / 20)
    assert E.segment_iou((5, 5), (0, 10)) == 0.0 and E.segment_iou((0, 5), (5, 9)) == 0.0
    assert E.predicted_span(S(None, 121, None), 200) == (121, 200) and E.predicted_span(S(None, None, 9), 50) == (0, 0)


def _brute_tp(pred, true, gamma):
    """The most pairs within gamma over every one-to-one assignment (tiny inputs only)."""
    best = 0
    for k in range(min(len(pred), len(true)), 0, -1):
        for ps in itertools.permutations(range(len(pred)), k):
            for ts in itertools.combinations(range(len(true)), k):
                ok = sum(1 for i, j in zip(ps, ts) if E.compatible(pred[i][0], true[j][0])
                         and abs(pred[i][1] - true[j][1]) <= gamma)
                best = max(best, ok)
        if best:
            return best
    return best


ev = st.tuples(st.sampled_from(["right", "left", None]), st.integers(0, 30))


@settings(max_examples=150, deadline=None)
@given(st.lists(ev, max_size=4), st.lists(ev, max_size=4), st.integers(0, 3))
def test_matching_finds_the_most_pairs_a_brute_force_finds(pred, true, gamma):
    m = E.match_events(pred, true, gamma)
    assert len({i for i, _ in m}) == len(m) == len({j for _, j in m})
    assert all(E.compatible(pred[i][0], true[j][0]) and abs(pred[i][1] - true[j][1]) <= gamma for i, j in m)
    assert len(m) == _brute_tp(pred, true, gamma)


# ---- evaluate --interactions all on hand-made predictions ---------------------------------------

def _mapper(table: dict):
    """A job runner that answers from {(clip, method): (hand, [trial, ...])}; a trial is
    {"contact_frame", "separation_frame", "calls"} or {"interactions": [...], "calls"}."""
    def mapper(fn, jobs):
        for j in jobs:
            hand, trials = table[(Path(j.clip_path).name, j.variant)]
            yield {"clip_path": j.clip_path, "variant": j.variant, "status": "ok", "error": None, "hand": hand,
                   "vlm_calls": sum(t["calls"] for t in trials), "trials": trials, "seconds": 1.0,
                   "timings": {}, "simulated": True}
    return mapper


def test_one_interaction_method_scored_on_every_interaction_by_hand(tmp_path):
    """Example 1: a method that finds one contact and one separation per clip, with no hand.
    Clip x (100 frames, 10 FPS): right [10, 30), left [50, 80); found (12, 29), 6 calls.
    Clip y (60 frames): no interaction; found (5, 20), 4 calls."""
    data = tmp_path / "data"
    _clip(data, "x", 100, _ann(("right", 10, 30), ("left", 50, 80)))
    _clip(data, "y", 60, _ann())
    table = {("x", "greedy"): (None, [{"contact_frame": 12, "separation_frame": 29, "calls": 6}]),
             ("y", "greedy"): (None, [{"contact_frame": 5, "separation_frame": 20, "calls": 4}])}
    opt = EvalOptions(methods=["greedy"], vlm="sim", trials=1, interactions="all")
    m = evaluate(data, tmp_path / "out", options=opt, mapper=_mapper(table), progress=lambda s: None)
    g = m["methods"]["greedy"]
    # gamma 1: x contact 12 vs 10 is 2 away (FP, and both true contacts FN); x separation 29~30 TP,
    # 80 FN; y: 2 FP.  TP 1, FP 3, FN 3 -> P = R = 1/4, F1 = 2/(2+3+3) = 1/4
    assert (g["event_P@1"]["mean"], g["event_R@1"]["mean"], g["event_F1@1"]["mean"]) == (0.25, 0.25, 0.25)
    # gamma 2 and 3: x contact matches too: TP 2, FP 2, FN 2 -> 1/2
    for k in ("event_P@2", "event_R@2", "event_F1@2", "event_F1@3"):
        assert g[k]["mean"] == 0.5
    # MAE over matched events: |12-10| = 2, |29-30| = 1 -> 1.5
    assert g["MAE"]["mean"] == 1.5
    # segments: x [12,29) vs right [10,30): IoU 17/20 = 0.85 -> TP at 0.3, 0.5, 0.7; left FN;
    # y [5,20) FP -> F1 = 2/(2+1+1) = 1/2 at every threshold
    assert [g[f"F1@tIoU{t}"]["mean"] for t in ("0.3", "0.5", "0.7")] == [0.5, 0.5, 0.5]
    # 10 calls, 2 true interactions, 160 frames / 10 FPS = 16 s
    assert g["vlm_calls_per_interaction"]["mean"] == 5.0
    assert g["vlm_calls_per_minute"]["mean"] == pytest.approx(10 / (16 / 60))
    # per hand (gamma 1): the unmatched hand-less contact 12 counts for the nearest true contact's
    # hand (right, 10): right TP 1 FP 1 FN 1 -> 1/2; left FN 2 -> 0; y's FPs have no truth: unknown
    ph = g["per_hand"]
    assert set(ph) == {"right", "left", "unknown"}
    assert ph["right"]["event_F1@1"]["mean"] == 0.5 and ph["right"]["event_F1@2"]["mean"] == 1.0
    assert ph["left"]["event_R@3"]["mean"] == 0.0 and ph["unknown"]["event_P@1"]["mean"] == 0.0
    out = tmp_path / "out"
    rows = list(csv.DictReader(open(out / "per_video.csv")))
    assert [r["kind"] for r in rows] == ["clip", "truth", "truth", "clip", "prediction"]
    right = rows[1]
    assert (right["hand"], right["contact_est"], right["contact_err"], right["separation_err"]) == ("right", "12", "2", "-1")
    assert float(right["tIoU"]) == pytest.approx(0.85) and rows[2]["contact_est"] == ""
    assert rows[3]["event_F1@1"] == "0.0000" and rows[4]["contact_est"] == "5"
    md = (out / "metrics.md").read_text()
    assert "| Greedy VLM | all | 0.250±0.000 | 0.250±0.000 | 0.250±0.000 | 0.500±0.000" in md
    assert "| | right |" in md.replace("|  |", "| |")


def test_one_interaction_method_with_a_tracked_hand_two_trials_by_hand(tmp_path):
    """Example 2: a one-interaction method whose track names the right hand, 2 trials.
    Clip p (50 frames, 10 FPS): the one-interaction annotation (10, 20), hand unknown.
    Clip q (100 frames): right [5,15), right [40,60), left [20,70)."""
    data = tmp_path / "data"
    _clip(data, "p", 50, {"contact_frame": 10, "separation_frame": 20})
    _clip(data, "q", 100, _ann(("right", 5, 15), ("left", 20, 70), ("right", 40, 60)))
    tr = lambda c, s, calls: {"contact_frame": c, "separation_frame": s, "calls": calls}
    table = {("p", "egoloc"): ("right", [tr(11, 20, 4), tr(None, None, 0)]),
             ("q", "egoloc"): ("right", [tr(41, 61, 6), tr(22, 69, 8)])}
    opt = EvalOptions(methods=["egoloc"], vlm="sim", trials=2, interactions="all")
    g = evaluate(data, tmp_path / "out", options=opt, mapper=_mapper(table), progress=lambda s: None)["methods"]["egoloc"]
    # trial 0: p 11~10, 20=20 (the unknown hand matches the right one); q 41~40, 61~60; missed
    #   5, 15 (right) and 20, 70 (left): TP 4 FP 0 FN 4 at every gamma -> P 1, R 1/2, F1 2/3
    # trial 1: p found nothing (FN 2); q 22 and 69 are 17 and 9 frames from the nearest right
    #   events, and the left ones are the wrong hand: FP 2, FN 6 -> 0
    assert g["event_F1@1"] == {"mean": pytest.approx(1 / 3), "std": pytest.approx(1 / 3)}
    assert g["event_F1@3"]["mean"] == pytest.approx(1 / 3)
    assert (g["event_P@1"]["mean"], g["event_R@2"]["mean"]) == (0.5, 0.25)
    # MAE: trial 0 (1 + 0 + 1 + 1)/4 = 0.75; trial 1 |22-5| = 17, |69-60| = 9 -> 13
    assert g["MAE"]["mean"] == pytest.approx((0.75 + 13) / 2)
    # spans, trial 0: [11,20) 9/10, [41,61) 19/21: TP 2 FN 2 -> 2/3 at every threshold;
    # trial 1: [22,69) vs right [40,60) = 20/47 = 0.43: TP at 0.3 (FN 3: F1 2/5), FP at 0.5 and 0.7
    assert g["F1@tIoU0.3"]["mean"] == pytest.approx((2 / 3 + 2 / 5) / 2)
    assert g["F1@tIoU0.5"]["mean"] == pytest.approx(1 / 3) and g["F1@tIoU0.7"]["mean"] == pytest.approx(1 / 3)
    # per hand, any gamma: unknown (clip p) 1 then 0; right 2/3 then 0; left 0 twice
    ph = g["per_hand"]
    assert [ph[h]["event_F1@2"]["mean"] for h in ("unknown", "right", "left")] == pytest.approx([0.5, 1 / 3, 0.0])
    # calls 10 and 8 over 4 true interactions and 15 s of video
    assert g["vlm_calls_per_interaction"]["mean"] == pytest.approx(2.25)
    assert g["vlm_calls_per_minute"]["mean"] == pytest.approx(36.0)


def test_every_interaction_method_two_trials_by_hand(tmp_path):
    """Example 3: a method that lists interactions with hands (docs/formats.md §8 result schema), 2 trials.
    Clip z (200 frames, 20 FPS): right [20,60), left [40,100), right [120,160)."""
    data = tmp_path / "data"
    _clip(data, "z", 200, _ann(("right", 20, 60), ("left", 40, 100), ("right", 120, 160)), fps=20.0)
    I = lambda h, c, s: {"hand": h, "contact_frame": c, "separation_frame": s}
    t0 = {"interactions": [I("right", 21, 58), I("left", 40, 100), I("right", 121, None)], "calls": 9}
    # trial 1: the left interaction called right, the last one called left
    t1 = {"interactions": [I("right", 20, 60), I("right", 42, 99), I("left", 125, 150)], "calls": 15}
    opt = EvalOptions(methods=["egoloc"], vlm="sim", trials=2, interactions="all")
    m = evaluate(data, tmp_path / "out", options=opt, mapper=_mapper({("z", "egoloc"): (None, [t0, t1])}),
                 progress=lambda s: None)
    g = m["methods"]["egoloc"]
    # trial 0, gamma 1: contacts 3 TP; separations 58 vs 60 FP, 100 TP, 160 FN, and the open
    #   [121, -) held to the last frame, 199 FP -> TP 4 FP 2 FN 2: F1 = 8/12; gamma 2: TP 5 FP 1 FN 1: 10/12
    # trial 1: only 20 and 60 match (42/99 are right-hand guesses of the left interaction, 125/150
    #   left-hand guesses of a right one): TP 2 FP 4 FN 4 -> F1 = 1/3 at every gamma
    assert g["event_F1@1"]["mean"] == pytest.approx((8 / 12 + 1 / 3) / 2)
    assert g["event_F1@1"]["std"] == pytest.approx((8 / 12 - 1 / 3) / 2)
    assert g["event_F1@2"]["mean"] == pytest.approx((10 / 12 + 1 / 3) / 2)
    assert g["event_P@1"]["mean"] == pytest.approx((4 / 6 + 1 / 3) / 2)
    # MAE, assignment with no tolerance: trial 0 errors 1, 0, 1 (contacts), 2, 0, 39 -> 43/6;
    # trial 1 contacts 20-20, 42-120, 125-40 (0, 78, 85), separations 60-60, 99-160, 150-100
    # (0, 61, 50) -> 274/6
    assert g["MAE"]["mean"] == pytest.approx((43 / 6 + 274 / 6) / 2)
    # segments, trial 0: IoU 37/40, 1, [121,199) vs [120,160) = 39/79 -> 3 TP at 0.3 (F1 1),
    #   2 TP + 1 FP + 1 FN at 0.5 and 0.7 (F1 2/3); trial 1: only [20,60) (F1 1/3 everywhere)
    assert g["F1@tIoU0.3"]["mean"] == pytest.approx((1 + 1 / 3) / 2)
    assert g["F1@tIoU0.5"]["mean"] == pytest.approx(0.5) and g["F1@tIoU0.5"]["std"] == pytest.approx(1 / 6)
    # per hand, gamma 1: trial 0 right TP 2 (contacts) FP 2 (58, 199) FN 2 (60, 160): 1/2, left 1;
    #   trial 1 right TP 2 FP 2 FN 2 (1/2), left TP 0 FP 2 FN 2 (0)
    assert g["per_hand"]["right"]["event_F1@1"]["mean"] == pytest.approx((1 / 2 + 1 / 2) / 2)
    assert g["per_hand"]["left"]["event_F1@1"]["mean"] == pytest.approx(0.5)
    assert set(g["per_hand"]) == {"right", "left"}
    # calls: 9 and 15 over 3 interactions and 10 s of video
    assert g["vlm_calls_per_interaction"]["mean"] == pytest.approx(4.0)
    assert g["vlm_calls_per_minute"]["mean"] == pytest.approx((54 + 90) / 2)


def test_the_tracked_hand_is_the_prediction_hand(tmp_path):
    data = tmp_path / "data"
    _clip(data, "x", 100, _ann(("right", 10, 30), ("left", 50, 80)))
    opt = EvalOptions(methods=["greedy"], vlm="sim", trials=1, interactions="all")
    # the track says left: the prediction at the right hand's frames matches nothing
    m = evaluate(data, tmp_path / "out", options=opt, progress=lambda s: None,
                 mapper=_mapper({("x", "greedy"): ("left", [{"contact_frame": 10, "separation_frame": 30, "calls": 2}])}))
    assert m["methods"]["greedy"]["event_F1@3"]["mean"] == 0.0


def test_run_job_passes_a_result_with_an_interactions_list(tmp_path, monkeypatch):
    """A locate result with a top-level `interactions` list (docs/formats.md §8) becomes trial 0's."""
    import egoloc.pipeline as P
    from egoloc.evaluate.run import EvalJob, JobOutcome, run_job

    clip = _clip(tmp_path, "a", 30, _ann(("right", 2, 10)))
    res = {"status": "ok", "vlm_calls": 3, "num_frames": 30, "fps": 10.0, "contact_frame": 2, "separation_frame": 10,
           "provenance": {"track": {"hand": "right"}},
           "interactions": [{"hand": "right", "contact_frame": 2, "separation_frame": 10},
                            {"hand": None, "contact_frame": 15, "separation_frame": None}],
           "trials": [{"contact_frame": 2, "separation_frame": 10, "rounds": []}]}
    from egoloc.result import LocateResult

    monkeypatch.setattr(P, "run_clip", lambda *a, **k: LocateResult.from_dict(res))   # evaluate reads it typed
    out = run_job(EvalJob(str(clip), "egoloc", {"method": "egoloc", "vlm": "sim"}))
    assert out["error"] is None and out["hand"] == "right"
    assert JobOutcome.from_dict(out).trials[0].segments() == [S("right", 2, 10), S(None, 15, None)]


def test_interactions_all_end_to_end_with_a_real_method(tmp_path, synth_factory, capsys):
    """Greedy VLM with the simulated observer on a synthetic clip whose annotation is rewritten
    with a second (left-hand) interaction: the metrics are those of the frames the run found."""
    import shutil

    src = synth_factory(seed=3, fps=10.0, duration_s=2.5)
    data = tmp_path / "data"
    clip = data / "c"
    shutil.copytree(src, clip)
    ann = load_annotation(load_clip(clip))
    n = load_clip(clip).num_frames
    (clip / "annotation.json").write_text(json.dumps(
        _ann(("right", ann.contact_frame, ann.separation_frame), ("left", ann.separation_frame, n - 1))))
    out = tmp_path / "o"
    rc = main(["evaluate", str(data), "--out", str(out), "--vlm", "sim:tau=0,lapse=0", "--trials", "1",
               "--methods", "greedy", "--interactions", "all"])
    assert rc == 0 and "F1@1" in capsys.readouterr().out
    m = json.loads((out / "metrics.json").read_text())["methods"]["greedy"]
    run = json.loads(next((out / "runs").glob("*/c.json")).read_text())
    c, s = run["trials"][0]["contact_frame"], run["trials"][0]["separation_frame"]
    # by hand: a one-interaction prediction can match at most one contact and one separation of
    # the two true interactions (4 true events, 2 predicted)
    true = [("contact", ann.contact_frame), ("contact", ann.separation_frame),
            ("separation", ann.separation_frame), ("separation", n - 1)]
    tp = sum(1 for kind, f in (("contact", c), ("separation", s)) if f is not None and
             min(abs(f - t) for k, t in true if k == kind) <= 3)
    pred_n = (c is not None) + (s is not None)
    assert m["event_P@3"]["mean"] == pytest.approx(tp / pred_n if pred_n else 0.0)
    assert m["event_R@3"]["mean"] == pytest.approx(tp / 4)
    assert m["vlm_calls_per_interaction"]["mean"] == pytest.approx(run["vlm_calls"] / 2)


# ---- the simulated observer with several interactions -----------------------------------------

# answers of the one-interaction observer (contact 100, separation 180, 30 FPS, 300 frames,
# sim:tau=0.5,lapse=0.2,seed=3) recorded before it learned several interactions:
# (kind, event, frames, trial, answer)
PINNED = [('state', 'separation', (123,), 2, 'no'), ('tile', 'contact', (200, 203, 220, 234), 2, '1'), ('tile', 'contact', (86, 97, 108, 109), 0, '3'), ('state', 'separation', (111,), 0, 'no'), ('tile', 'contact', (163, 164, 175, 196), 0, '1'), ('tile', 'separation', (102, 103, 107, 108, 115, 119, 130, 131, 132), 0, '-1'), ('state', 'contact', (114,), 0, 'yes'), ('tile', 'separation', (145, 151, 155, 159, 163, 169, 174, 177, 179), 2, '8'), ('tile', 'separation', (151, 154, 156, 157, 165, 168, 173, 175, 179), 1, '8'), ('state', 'separation', (74,), 2, 'no'), ('tile', 'separation', (153, 154, 166, 178, 179, 180, 184, 186, 187), 0, '3'), ('tile', 'separation', (133, 135, 139, 142, 154, 156, 161, 163, 170), 0, '-1'), ('state', 'separation', (108,), 1, 'no'), ('tile', 'separation', (88, 90, 97, 105, 106, 107, 108, 115, 116), 1, '-1'), ('tile', 'separation', (103, 107, 109, 112), 2, '3'), ('state', 'contact', (94,), 2, 'yes'), ('tile', 'contact', (132, 135, 140, 141, 152, 155, 158, 164, 166), 1, '1'), ('tile', 'separation', (165, 166, 168, 174, 175, 187, 190, 192, 201), 0, '6'), ('state', 'contact', (185,), 0, 'yes'), ('tile', 'contact', (104, 121, 132, 137), 0, '2'), ('tile', 'contact', (165, 172, 178, 194), 1, '4'), ('state', 'separation', (98,), 1, 'no'), ('tile', 'separation', (184, 188, 189, 192, 193, 199, 202, 204, 213), 0, '1'), ('tile', 'separation', (200, 204, 218, 232), 2, '1'), ('state', 'separation', (215,), 0, 'yes'), ('tile', 'separation', (210, 217, 228, 230), 2, '1'), ('tile', 'contact', (174, 176, 193, 195), 1, '1'), ('state', 'contact', (84,), 1, 'yes'), ('tile', 'separation', (153, 170, 171, 176), 0, '3'), ('tile', 'contact', (192, 193, 201, 210), 2, '1'), ('state', 'contact', (204,), 2, 'yes'), ('tile', 'contact', (170, 171, 186, 189), 2, '1'), ('tile', 'separation', (166, 171, 186, 190), 0, '-1'), ('state', 'contact', (76,), 2, 'no'), ('tile', 'separation', (189, 190, 203, 216), 0, '2'), ('tile', 'contact', (202, 206, 207, 221), 0, '3'), ('state', 'separation', (132,), 2, 'no'), ('tile', 'contact', (129, 134, 148, 152, 155, 159, 160, 163, 164), 2, '1'), ('tile', 'contact', (172, 181, 183, 210), 0, '1'), ('state', 'contact', (220,), 2, 'yes')]


def _sim(tmp_path, annotation: dict, spec="sim:tau=0.5,lapse=0.2,seed=3", name="clip", n=300):
    from egoloc.clip import Clip
    from egoloc.vlm import ClipContext, make_backend

    p = tmp_path / name
    p.mkdir(parents=True, exist_ok=True)
    (p / "annotation.json").write_text(json.dumps(annotation))
    b = make_backend(spec)
    b.bind(ClipContext(Clip(path=p, name="clip", fps=30.0, width=8, height=8, num_frames=n, is_dir=True)))
    return b


def _ask(b, kind, event, frames, trial=0, hand=None):
    from egoloc.vlm.base import VLMRequest

    return b.complete(VLMRequest(kind=kind, event=event, prompt="p", image_png=b"x", frames=tuple(frames),
                                 trial=trial, hand=hand)).text


@pytest.mark.parametrize("annotation, hand", [
    ({"contact_frame": 100, "separation_frame": 180}, None),
    (_ann(("right", 100, 180)), None),
    (_ann(("right", 100, 180)), "right"),
    (_ann(("left", 100, 180), top=False), "left"),
])
def test_one_interaction_answers_are_todays(tmp_path, annotation, hand):
    b = _sim(tmp_path, annotation)
    assert [_ask(b, k, e, f, t, hand) for k, e, f, t, _ in PINNED] == [a for *_, a in PINNED]


def test_questions_are_scored_against_the_nearest_event_of_the_hand(tmp_path):
    ann = _ann(("right", 20, 60), ("left", 40, 100), ("right", 120, 160))
    b = _sim(tmp_path, ann, "sim:tau=0,lapse=0")
    grid = [110, 115, 118, 120, 125, 130]                 # middle 120: the right contact at 120
    assert _ask(b, "tile", "contact", grid, hand="right") == "4"
    assert _ask(b, "tile", "contact", grid, hand="left") == "1"   # left contact 40: every tile is after it
    assert _ask(b, "tile", "contact", grid) == "4"                 # either hand: 120 is nearest
    assert _ask(b, "tile", "separation", [90, 95, 98, 101], hand="left") == "4"
    assert _ask(b, "tile", "separation", [90, 95, 98, 101], hand="right") == "1"   # right 60 is nearer than 160
    # a tie between 20 and 60 (middle 40) goes to the earlier event
    assert b.event_for("contact", [0, 80], "right") == 20 and b.event_for("separation", [0, 110], "right") == 60
    assert b.event_for("separation", [40], None) == 60
    assert _ask(b, "state", "contact", [125], hand="right") == "yes"
    assert _ask(b, "state", "contact", [125], hand="left") == "yes"     # nearest left contact 40: after it
    # a hand with no event: every frame is before it
    one = _sim(tmp_path / "r", _ann(("right", 20, 60)), "sim:tau=0,lapse=0")
    assert _ask(one, "tile", "contact", [10, 30, 50], hand="left") == "-1"
    assert _ask(one, "state", "separation", [80], hand="left") == "no"


def test_pair_questions(tmp_path):
    ann = _ann(("right", 20, 60), ("left", 40, 100))
    b = _sim(tmp_path, ann, "sim:tau=0,lapse=0")
    assert _ask(b, "pair", "change", [10, 30], hand="right") == "contact"
    assert _ask(b, "pair", "change", [50, 70], hand="right") == "separation"
    assert _ask(b, "pair", "change", [30, 50], hand="right") == "neither"      # in contact at both
    assert _ask(b, "pair", "change", [30, 50], hand="left") == "contact"
    assert _ask(b, "pair", "change", [10, 70], hand="right") == "neither"      # out at both ends
    # no hand: the hand of the nearest true event to the middle (95 -> left separation 100)
    assert _ask(b, "pair", "change", [90, 100]) == "separation"
    assert _ask(b, "pair", "change", [15, 25]) == "contact"                    # right contact 20
    # errors near an event: tau large -> a frame at an event is a coin flip, far frames are clear
    noisy = _sim(tmp_path / "n", ann, "sim:tau=1,lapse=0")
    at = [_ask(noisy, "pair", "change", [19, 20], t, "right") for t in range(200)]
    assert 0.2 < at.count("contact") / 200 < 0.8
    far = _sim(tmp_path / "f", _ann(("right", 100, 200)), "sim:tau=0.05,lapse=0", n=400)
    assert {_ask(far, "pair", "change", [20, 150], t, "right") for t in range(50)} == {"contact"}


def test_the_client_asks_pair_and_hand_questions_through_the_cache(tmp_path):
    from egoloc.vlm import ClipContext, VLMClient, make_backend
    from egoloc.vlm.parse import parse_pair
    from egoloc.vlm.prompts import build_prompt

    p = _clip(tmp_path, "c", 120, _ann(("right", 20, 60), ("left", 40, 100)))
    c = VLMClient(make_backend("sim:tau=0,lapse=0"), cache_dir=tmp_path / "cache")
    c.bind(ClipContext(load_clip(p)))
    assert c.judge_pair(b"img", 10, 30, hand="right").value == "contact"
    assert c.judge_pair(b"img", 10, 30, hand="left").value == "neither"     # not the cached right answer
    assert c.choose_tile("contact", b"g", [35, 38, 41, 44], hand="left").frame == 41
    assert c.judge_state("separation", b"f", 70, hand="right").value is True
    assert c.stats.questions == 4 and c.stats.cache_hits == 0
    assert c.judge_pair(b"img", 10, 30, hand="left").cached
    with pytest.raises(ValueError):
        c.judge_pair(b"img", 30, 10)
    with pytest.raises(ValueError):
        c.choose_tile("contact", b"g", [1], hand="both")
    assert build_prompt("state", "contact") == build_prompt("state", "contact", hand=None)
    assert "right hand" in build_prompt("tile", "contact", 4, hand="right")
    for text, want in (("contact", "contact"), ("Separation.", "separation"), ("**Neither**", "neither"),
                       ('{"answer": "contact"}', "contact"), ("No change between them", "neither")):
        assert parse_pair(text).value == want, text
    assert not parse_pair("contact or separation").ok and not parse_pair("").ok


def test_interactions_one_scores_the_first_interaction_as_before(tmp_path):
    data = tmp_path / "data"
    _clip(data, "m", 100, _ann(("left", 10, 30), ("right", 20, 60)))
    opt = EvalOptions(methods=["greedy"], vlm="sim", trials=1)
    m = evaluate(data, tmp_path / "out", options=opt, progress=lambda s: None,
                 mapper=_mapper({("m", "greedy"): (None, [{"contact_frame": 11, "separation_frame": 60, "calls": 2}])}))
    g = m["methods"]["greedy"]
    # against the first interaction (10, 30): contact 1 off, separation 30 off
    assert (g["SR@1"]["mean"], g["MAE"]["mean"]) == (0.5, 15.5) and "interactions" not in m


def test_the_observer_on_a_clip_with_no_interaction(tmp_path):
    b = _sim(tmp_path, _ann(), "sim:tau=0.5,lapse=0")
    assert _ask(b, "tile", "contact", [10, 20, 30, 40]) == "-1"
    assert _ask(b, "state", "separation", [10], hand="left") == "no"
    assert _ask(b, "pair", "change", [10, 20]) == "neither"
