"""Localizer strategies on hand-made clips with a given speed curve (no renderer, no motion stage)."""
import json

import numpy as np
import pytest

from egoloc.evaluate.truth import annotator
from egoloc.localize import LocateConfig, locate_clip, lower_median
from egoloc.localize.tpivot import windows_shrink
from egoloc.vlm import VLMClient, make_backend
from egoloc.vlm.errors import PermanentError
from test_localize_helpers import Scripted, first_after, make_clip, make_track, v_speed

N, TC, TS = 60, 20, 40


@pytest.fixture
def clip(tmp_path):
    return make_clip(tmp_path / "c", N, TC, TS)


def run(clip, cfg, backend=None, speed=None, out=None):
    backend = backend or make_backend("sim:tau=0,lapse=0")
    tr = make_track(v_speed(N, (TC, TS)) if speed is None else speed)
    return locate_clip(clip, out, cfg, VLMClient(backend), track=tr, annotate=annotator(clip)), backend


SCHEMA = {"clip": str, "method": str, "vlm": str, "simulated": bool, "status": str, "fps": float,
          "num_frames": int, "vlm_calls": int, "trials": list, "provenance": dict}


def check_schema(res):
    for k, t in SCHEMA.items():
        assert isinstance(res[k], t), k
    assert res["status"] in ("ok", "no_hand", "no_contact", "no_separation", "error")
    for k in ("contact_frame", "separation_frame"):
        assert res[k] is None or isinstance(res[k], int)
    for k in ("contact_time_s", "separation_time_s"):
        assert res[k] is None or isinstance(res[k], float)
    for k in ("prompt_tokens", "completion_tokens"):
        assert res[k] is None or isinstance(res[k], int)
    for t in res["trials"]:
        assert {"contact_frame", "separation_frame", "rounds"} <= set(t)
    for k in ("egoloc_version", "params", "seed"):
        assert k in res["provenance"]
    json.dumps(res, allow_nan=False)


@pytest.mark.parametrize("method", ["egoloc", "egoloc-2d", "tpivot", "greedy"])
@pytest.mark.parametrize("seed", range(4))
def test_perfect_observer_answers_truth_whenever_grid_contains_it(clip, method, seed):
    speed = v_speed(N, (TC + 3 * (seed - 1), TS - 2 * seed))   # minima near, not always at, the truth
    res, _ = run(clip, LocateConfig(method=method, seed=seed, trials=2), speed=speed)
    check_schema(res)
    assert res["simulated"] is True
    truth = {"contact": TC, "separation": TS}
    n_contains = 0
    for t in res["trials"]:
        for r in t["rounds"]:
            assert r["grid_contains_truth"] == (truth[r["event"]] in r["grid_frames"])
            if r["grid_contains_truth"]:
                n_contains += 1
                assert r["answer_frame"] == truth[r["event"]]
    assert res["grid_recall"]["grids"] == sum(len(t["rounds"]) for t in res["trials"])
    if method == "egoloc" and seed == 1:      # speed minima exactly at the truth
        assert n_contains > 0


def test_perfect_observer_egoloc_exact_with_speed_minima_at_truth(clip, tmp_path):
    res, _ = run(clip, LocateConfig(sampling="adaptive"), out=tmp_path / "o")    # grids around the minima
    assert (res["status"], res["contact_frame"], res["separation_frame"]) == ("ok", TC, TS)
    assert res["contact_time_s"] == pytest.approx(TC / 30)
    saved = json.loads((tmp_path / "o" / "result.json").read_text())
    assert saved["contact_frame"] == TC and saved["grid_recall"]["exact"] == 1.0
    assert (tmp_path / "o" / "speed.png").stat().st_size > 1000
    for r in saved["trials"][0]["rounds"]:
        assert (tmp_path / "o" / r["grid_image"]).exists()
    # each found frame and the one before it (the pair the report shows at each event)
    assert saved["frame_images"] == {"contact": f"frames/contact_{TC:06d}.png",
                                     "contact_before": f"frames/contact_before_{TC - 1:06d}.png",
                                     "separation": f"frames/separation_{TS:06d}.png",
                                     "separation_before": f"frames/separation_before_{TS - 1:06d}.png"}
    for rel in saved["frame_images"].values():
        assert (tmp_path / "o" / rel).stat().st_size > 100


def test_feedback_off_is_one_localizer_call_per_event(clip):
    res, b = run(clip, LocateConfig(feedback=False), backend=Scripted(*first_after({"contact": TC, "separation": TS})))
    assert [r["event"] for r in res["trials"][0]["rounds"]] == ["contact", "separation"]
    assert all(q.kind == "tile" for q in b.log) and res["calls"]["discriminator"] == 0
    assert res["trials"][0]["rounds"][0]["outcome"] == "no feedback"


def test_visual_no_resamples_after_the_estimate(clip):
    # localizer always answers tile 1; the discriminator says "no" to the first contact estimate
    said = []

    def state(req):
        said.append(req.frames[0])
        return "no" if len(said) == 1 else "yes"

    b = Scripted(lambda r: "1", state)
    res, _ = run(clip, LocateConfig(sampling="paper"), backend=b)
    rc = [r for r in res["trials"][0]["rounds"] if r["event"] == "contact"]
    assert len(rc) == 2 and rc[0]["vlm_verdict"] is False and rc[0]["accepted"] is False
    est = rc[0]["estimate"]
    assert rc[1]["keyframes"] and all(k > est for k in rc[1]["keyframes"])
    assert rc[0]["speed_verdict"] is None            # never reached
    assert res["contact_frame"] == rc[1]["estimate"]


def test_visual_yes_speed_no_resamples_slower_frames(clip):
    speed = v_speed(N, (TC, TS))
    b = Scripted(lambda r: "4", lambda r: "yes")      # the last tile: a fast frame 2 after the minimum
    res, _ = run(clip, LocateConfig(sampling="paper"), backend=b, speed=speed)
    rc = [r for r in res["trials"][0]["rounds"] if r["event"] == "contact"]
    est = rc[0]["estimate"]
    if rc[0]["speed_verdict"] is False:
        assert len(rc) == 2 and rc[0]["vlm_verdict"] is True
        assert all(speed[k] < speed[est] for k in rc[1]["keyframes"])
    # force the case: make every estimate fast
    fast = speed.copy()
    b2 = Scripted(lambda r: "4", lambda r: "yes")
    res2, _ = run(clip, LocateConfig(mu_vel=0.05, sampling="paper"), backend=b2, speed=fast)
    rc2 = [r for r in res2["trials"][0]["rounds"] if r["event"] == "contact"]
    assert rc2[0]["speed_verdict"] is False and len(rc2) == 2
    assert all(fast[k] < fast[rc2[0]["estimate"]] for k in rc2[1]["keyframes"])


def test_discriminator_switches(clip):
    fast = lambda r: "4"
    # speed discriminator off, VLM yes -> accepted despite the fast estimate
    res, b = run(clip, LocateConfig(mu_vel=0.05, speed_discriminator=False, sampling="paper"), backend=Scripted(fast))
    rc = [r for r in res["trials"][0]["rounds"] if r["event"] == "contact"]
    assert len(rc) == 1 and rc[0]["accepted"] is True and rc[0]["speed_verdict"] is None
    # VLM discriminator off: no state questions, the speed check still runs
    res, b = run(clip, LocateConfig(mu_vel=0.05, vlm_discriminator=False, sampling="paper"), backend=Scripted(fast))
    assert all(q.kind == "tile" for q in b.log)
    rc = [r for r in res["trials"][0]["rounds"] if r["event"] == "contact"]
    assert rc[0]["vlm_verdict"] is None and rc[0]["speed_verdict"] is False and len(rc) == 2
    # both off: accepted immediately
    res, b = run(clip, LocateConfig(vlm_discriminator=False, speed_discriminator=False, sampling="paper"),
                 backend=Scripted(fast))
    assert len(res["trials"][0]["rounds"]) == 2 and all(q.kind == "tile" for q in b.log)


def test_more_feedback_rounds(clip):
    b = Scripted(lambda r: "1", lambda r: "no")
    res, _ = run(clip, LocateConfig(feedback_rounds=3, sampling="paper"), backend=b)
    rc = [r for r in res["trials"][0]["rounds"] if r["event"] == "contact"]
    assert len(rc) == 4 and rc[-1]["outcome"] == "final"
    ests = [r["estimate"] for r in rc]
    assert all(a < b_ for a, b_ in zip(ests, ests[1:]))          # each "no" pushes later


def test_none_answer_means_after_the_grid(clip):
    res, _ = run(clip, LocateConfig(feedback=False), backend=Scripted(lambda r: "-1"))
    r0 = res["trials"][0]["rounds"][0]
    assert r0["answer_none"] and r0["estimate"] == r0["grid_frames"][-1] + 1
    assert r0["estimate_source"] == "after grid: none"
    assert res["contact_frame"] == r0["estimate"]
    # separation: "-1" too; where its grid already ends at the clip's last frame it is not found
    last = res["trials"][0]["rounds"][-1]
    assert res["status"] == ("no_separation" if last["grid_frames"][-1] == N - 1 else "ok")


@pytest.mark.parametrize("sampling", ["paper", "adaptive"])
def test_unreadable_answer_falls_back_to_anchor(clip, sampling):
    res, _ = run(clip, LocateConfig(feedback=False, sampling=sampling), backend=Scripted(lambda r: "I cannot tell"))
    r0 = res["trials"][0]["rounds"][0]
    anchor = r0["anchor"] if sampling == "paper" else r0["edge_anchor"]
    assert not r0["answer_ok"] and r0["estimate"] == anchor and r0["estimate_source"] == "anchor: error"
    assert res["status"] == "error" and res["contact_frame"] is None


def test_failed_calls_give_status_error(clip):
    def boom(req):
        raise PermanentError("HTTP 401 bad key")

    client_backend = Scripted(boom)
    tr = make_track(v_speed(N, (TC, TS)))
    res = locate_clip(clip, None, LocateConfig(), VLMClient(client_backend, max_retries=0), track=tr)
    assert res["status"] == "error" and res["contact_frame"] is None
    check_schema(res)


def test_no_hand(clip):
    tr = make_track(np.full(N, np.nan), detected=False)
    res = locate_clip(clip, None, LocateConfig(), VLMClient(make_backend("sim:tau=0,lapse=0")), track=tr)
    assert res["status"] == "no_hand" and res["vlm_calls"] == 0 and res["contact_frame"] is None
    check_schema(res)


def test_trials_consensus_is_lower_median(clip):
    answers = {0: "1", 1: "4", 2: "2"}
    b = Scripted(lambda r: answers[r.trial], lambda r: "yes")
    res, _ = run(clip, LocateConfig(trials=3, feedback=False, seed=5), backend=b)
    cs = [t["contact_frame"] for t in res["trials"]]
    assert len(set(res["provenance"]["trial_seeds"])) == 3
    assert res["contact_frame"] == sorted(cs)[1] and res["contact_frame"] in cs
    assert lower_median([4, 1, 3, 2]) == 2 and lower_median([None, 7]) == 7 and lower_median([]) is None


def test_tpivot_windows_shrink_and_calls(clip):
    res, _ = run(clip, LocateConfig(method="tpivot"))
    for ev in ("contact", "separation"):
        ws = [r["window"] for r in res["trials"][0]["rounds"] if r["event"] == ev]
        lens = [hi - lo for lo, hi in ws]
        assert len(ws) >= 2 and all(a > b for a, b in zip(lens, lens[1:]))
        assert all(l2 == max(1, l1 // 2) for l1, l2 in zip(lens, lens[1:]))
    sep0 = [r for r in res["trials"][0]["rounds"] if r["event"] == "separation"][0]
    assert sep0["window"][0] == res["trials"][0]["contact_frame"] + 1
    assert windows_shrink(0, 100, 95, (0, 100)) == (50, 100)
    assert windows_shrink(0, 100, 2, (0, 100)) == (0, 50)


def test_greedy_tile_cap_and_two_calls(tmp_path):
    long = make_clip(tmp_path / "long", 200, 60, 150, size=(16, 12))
    tr = make_track(v_speed(200, (60, 150)))
    res = locate_clip(long, None, LocateConfig(method="greedy", greedy_max_tiles=25),
                      VLMClient(make_backend("sim:tau=0,lapse=0")), track=tr)
    rounds = res["trials"][0]["rounds"]
    assert res["vlm_calls"] == 2 and len(rounds) == 2
    assert all(len(r["grid_frames"]) == 25 for r in rounds)
    assert rounds[0]["grid_frames"][0] == 0 and rounds[0]["grid_frames"][-1] == 199
    assert rounds[0]["grid_frames"] == rounds[1]["grid_frames"]      # the holistic sequence both times


def test_egoloc_uses_fewer_calls_than_tpivot(clip):
    e, _ = run(clip, LocateConfig(method="egoloc"))
    t, _ = run(clip, LocateConfig(method="tpivot"))
    assert e["vlm_calls"] < t["vlm_calls"]


def test_bad_config_is_input_error(clip):
    from egoloc.errors import InputError

    for bad in (dict(method="x"), dict(n_adj=5), dict(trials=0), dict(mu_vel=0)):
        with pytest.raises(InputError):
            run(clip, LocateConfig(**bad))


def test_visual_no_with_nothing_left_keeps_the_estimate(clip):
    # the localizer always picks the clip's last frame; "no" there leaves nothing after it to try:
    # the event keeps its estimate (recorded), it must not crash
    last = N - 1
    b = Scripted(lambda r: str(len(r.frames)), lambda r: "no")
    speed = v_speed(N, (N - 3, N - 2))
    res, _ = run(clip, LocateConfig(feedback_rounds=3, trim_rest=False, skip_contact_valley=False, sampling="paper"),
                 backend=b, speed=speed)
    assert res["status"] in ("ok", "no_separation")
    rounds = [r for t in res["trials"] for r in t["rounds"]]
    assert any("nothing left to re-sample" in r["outcome"] for r in rounds)
    assert all(0 <= r["estimate"] <= last for r in rounds)


# ---- adaptive sampling ------------ ------------------------------------------------------------

def _contact_rounds(res):
    return [r for r in res["trials"][0]["rounds"] if r["event"] == "contact"]


def test_adaptive_is_recorded(clip):
    res, _ = run(clip, LocateConfig(sampling="adaptive"))
    p = res["provenance"]["params"]
    assert p["sampling"] == "adaptive" and p["grid_span_s"] == 0.4 and p["max_calls_per_event"] == 4
    r0 = _contact_rounds(res)[0]
    assert r0["stride"] == 4 and len(r0["grid_frames"]) == 4             # 30 FPS, 0.4 s, 2x2
    assert np.all(np.diff(r0["grid_frames"]) == 4)
    res, _ = run(clip, LocateConfig(sampling="paper"))
    assert res["provenance"]["params"]["sampling"] == "paper"
    assert "stride" not in _contact_rounds(res)[0]
    with pytest.raises(Exception):
        LocateConfig(sampling="x").validate()


@pytest.mark.parametrize("seed", range(3))
def test_adaptive_perfect_observer_exact_when_minima_are_off_the_truth(clip, seed):
    # slowest frames 5-8 frames from the events (inside the dwells): the paper's 4 consecutive frames
    # around them cannot contain the truth; the fps-scaled grid, boundary feedback and refinement do
    speed = v_speed(N, (TC + 6, TS - 7))
    tile, state = first_after({"contact": TC, "separation": TS})
    res, _ = run(clip, LocateConfig(seed=seed, sampling="adaptive"), backend=Scripted(tile, state), speed=speed)
    assert (res["contact_frame"], res["separation_frame"]) == (TC, TS)
    assert res["vlm_calls"] <= 8
    for ev in ("contact", "separation"):
        rs = [r for r in res["trials"][0]["rounds"] if r["event"] == ev]
        n_q = len(rs) + sum(r["vlm_verdict"] is not None for r in rs)
        assert n_q <= 4
    paper, _ = run(clip, LocateConfig(seed=seed, sampling="paper"), backend=Scripted(tile, state), speed=speed)
    assert (paper["contact_frame"], paper["separation_frame"]) != (TC, TS)


def test_adaptive_tile_one_looks_before_the_grid(clip):
    b = Scripted(lambda r: "1", lambda r: "yes")
    res, _ = run(clip, LocateConfig(sampling="adaptive"), backend=b)
    rc = _contact_rounds(res)
    est = rc[0]["estimate"]
    assert rc[0]["outcome"] == "tile 1: look before the grid" and rc[0]["vlm_verdict"] is True
    assert rc[1]["grid_frames"][-1] == est and rc[1]["grid_frames"][0] < est
    assert rc[1]["stride"] == rc[0]["stride"]
    # switched off: tile 1 with a visual yes is accepted
    res, _ = run(clip, LocateConfig(boundary_feedback=False, sampling="adaptive"), backend=Scripted(lambda r: "1", lambda r: "yes"))
    assert len(_contact_rounds(res)) == 1 and _contact_rounds(res)[0]["accepted"] is True


def test_adaptive_none_looks_after_the_grid_without_a_discriminator_call(clip):
    answers = iter(["-1"] + ["2"] * 20)
    b = Scripted(lambda r: next(answers), lambda r: "yes")
    res, _ = run(clip, LocateConfig(sampling="adaptive"), backend=b)
    rc = _contact_rounds(res)
    assert rc[0]["answer_none"] and rc[0]["vlm_verdict"] is None
    assert rc[1]["grid_frames"][0] == rc[0]["grid_frames"][-1] + 1


def test_adaptive_refines_between_strided_tiles(clip):
    answers = iter(["3"] + ["2"] * 20)
    b = Scripted(lambda r: next(answers), lambda r: "yes")
    res, _ = run(clip, LocateConfig(sampling="adaptive"), backend=b)
    rc = _contact_rounds(res)
    g = rc[0]["grid_frames"]
    assert rc[0]["outcome"] == "refine between tiles"
    assert rc[1]["stride"] == 1 and rc[1]["grid_frames"] == list(range(g[1] + 1, g[2] + 1))
    # no refinement: the strided answer stands
    res, _ = run(clip, LocateConfig(refine=False, sampling="adaptive"), backend=Scripted(lambda r: "3", lambda r: "yes"))
    assert len(_contact_rounds(res)) == 1


def test_adaptive_visual_no_looks_after_the_estimate(clip):
    said = []

    def state(req):
        said.append(req.frames[0])
        return "no" if len(said) == 1 else "yes"

    res, _ = run(clip, LocateConfig(sampling="adaptive"), backend=Scripted(lambda r: "2", state))
    rc = _contact_rounds(res)
    assert rc[0]["vlm_verdict"] is False and rc[0]["accepted"] is False
    assert min(rc[1]["grid_frames"]) == rc[0]["estimate"] + 1


@pytest.mark.parametrize("budget", [1, 2, 3, 4])
def test_adaptive_call_budget_per_event(clip, budget):
    # an observer that keeps sending the search elsewhere never gets more than the budget
    b = Scripted(lambda r: "1", lambda r: "yes")
    res, _ = run(clip, LocateConfig(max_calls_per_event=budget, trim_rest=False, sampling="adaptive"), backend=b)
    for ev in ("contact", "separation"):
        rs = [r for r in res["trials"][0]["rounds"] if r["event"] == ev]
        assert 1 <= len(rs) + sum(r["vlm_verdict"] is not None for r in rs) <= budget
    assert res["status"] == "ok"


def test_adaptive_stride_is_one_at_low_fps(tmp_path):
    c = make_clip(tmp_path / "c5", 30, 10, 20, fps=5.0)
    tr = make_track(v_speed(30, (10, 20)), fps=5.0)
    res = locate_clip(c, None, LocateConfig(sampling="adaptive"), VLMClient(make_backend("sim:tau=0,lapse=0")), track=tr)
    assert all(r["stride"] == 1 for r in res["trials"][0]["rounds"])
    assert (res["contact_frame"], res["separation_frame"]) == (10, 20)


def test_adaptive_failed_later_call_keeps_the_previous_estimate(clip):
    answers = iter(["3"] + ["I cannot tell"] * 20)      # (a malformed answer is re-asked once)
    res, _ = run(clip, LocateConfig(sampling="adaptive"), backend=Scripted(lambda r: next(answers), lambda r: "yes"))
    rc = _contact_rounds(res)
    assert rc[1]["estimate_source"] == "previous estimate: error"
    assert rc[1]["estimate"] == rc[0]["estimate"] == res["trials"][0]["contact_frame"]
