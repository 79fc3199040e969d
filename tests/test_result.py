"""The typed result (egoloc.result): every shape result.json takes reads back to the same keys,
values and order; the readers (report, evaluate, batch) go through it; bad files fail in one line."""
import json
from pathlib import Path

import pytest

from egoloc.runner import BatchOptions, run_batch
from egoloc.cli import main
from egoloc.clip import load_annotation
from egoloc.evaluate.run import job_record, trial_record
from egoloc.evaluate.truth import annotator, attach_truth
from egoloc.localize import LocateConfig, locate
from egoloc.report.html import clip_report_html
from egoloc.result import SCHEMA_VERSION, LocateResult, ResultError, Round, read_result
from egoloc.vlm import VLMClient, make_backend
from test_localize_helpers import Scripted, make_clip, make_track, v_speed

GOLDEN = Path(__file__).parent / "data" / "locate_one_golden.json"
N, TC, TS = 60, 20, 40
SIM = "sim:tau=0,lapse=0"


def _text(d) -> str:
    return json.dumps(d, indent=2) + "\n"


def _round_trip(path: Path) -> LocateResult:
    """The file read and written back is the same text (keys, values and their order)."""
    text = path.read_text()
    res = read_result(path)
    assert _text(res.to_dict()) == text
    return res


@pytest.fixture
def clip(tmp_path):
    return make_clip(tmp_path / "c", N, TC, TS)


def _locate(clip, out, cfg, backend=None, detected=True, annotate=True):
    tr = make_track(v_speed(N, (TC, TS)), detected=detected)
    client = VLMClient(backend or make_backend(SIM))
    return locate(clip, out, cfg, client, track=tr, annotate=annotator(clip) if annotate else None)


def test_a_single_interaction_result_round_trips(clip, tmp_path):
    res = _locate(clip, tmp_path / "o", LocateConfig(vlm=SIM, trials=2))
    back = _round_trip(tmp_path / "o" / "result.json")
    assert back.schema_version == SCHEMA_VERSION and list(back.to_dict())[0] == "schema_version"
    assert back.status == "ok" and (back.contact_frame, back.separation_frame) == (TC, TS)
    assert len(back.trials) == 2 and all(isinstance(r, Round) for r in back.rounds)
    assert back.rounds[0].keyframes == res.rounds[0].keyframes and back.rounds[0].grid_frames
    assert back.truth == {"contact": TC, "separation": TS} and back.grid_recall.grids == len(back.rounds)
    assert back.cost.questions == sum(t.questions for t in back.trials)


def test_every_interaction_result_round_trips(clip, tmp_path):
    _locate(clip, tmp_path / "o", LocateConfig(vlm=SIM, interactions="all"))
    back = _round_trip(tmp_path / "o" / "result.json")
    assert back.interactions and back.interactions[0].contact_frame == TC
    assert back.trials[0].interactions[0].separation_frame == TS and back.events
    assert back.ground_truth.interactions[0].contact_frame == TC
    # DESIGN section 9's coverage block: each hand's observed frames, both ends, the longest gap
    cov = back.coverage
    assert set(cov) >= {"longest_unobserved_s", "hands"} and cov["hands"]
    for h in cov["hands"].values():
        obs = h["observed_frames"]
        assert obs[0] == 0 and obs[-1] == back.num_frames - 1 and obs == sorted(obs)
        assert 0 <= h["longest_unobserved_s"] <= cov["longest_unobserved_s"] <= 1.0 + 1e-9
        assert [q["frames"] for q in h["questions"]] and len(h["states"]) == len(obs)
    # a result of every interaction has no single truth per event: its grids are not scored
    assert back.grid_recall.grids == 0 and all(r.grid_contains_truth is None for r in back.rounds)


@pytest.mark.parametrize("answer, status", [("-1", "no_separation"), (None, "no_hand")])
def test_results_without_frames_round_trip(clip, tmp_path, answer, status):
    backend = Scripted(lambda req: answer or "1", lambda req: "no")
    res = _locate(clip, tmp_path / "o", LocateConfig(vlm=SIM), backend, detected=answer is not None)
    assert res.status == status
    back = _round_trip(tmp_path / "o" / "result.json")
    assert back.separation_frame is None and back.status == status


def test_a_failed_clip_round_trips_and_renders(tmp_path, clip):
    bad = tmp_path / "in" / "broken.mp4"
    bad.parent.mkdir()
    bad.write_bytes(b"not a video")
    run_batch([str(bad), str(clip)], tmp_path / "out", LocateConfig(vlm=SIM), BatchOptions(quiet=True))
    back = _round_trip(tmp_path / "out" / "broken" / "result.json")
    assert back.status == "error" and back.error and back.trials == []
    assert list(back.to_dict())[:7] == ["schema_version", "clip", "method", "vlm", "simulated", "status", "error"]
    assert back.error in clip_report_html(back, tmp_path / "out" / "broken").replace("&#x27;", "'")
    rows = (tmp_path / "out" / "summary.csv").read_text()
    assert "\nbroken,error," in rows and "\nc," in rows


def test_results_written_before_the_schema_version_read_as_version_1():
    for name, old in json.loads(GOLDEN.read_text()).items():
        res = LocateResult.from_dict(old, name)
        assert res.schema_version == 1
        again = res.to_dict()
        assert again.pop("schema_version") == 1
        assert list(again) == list(old) and again == old, name   # the same keys, values and order
        assert res.rounds and all(r.event in ("contact", "separation") for r in res.rounds)


@pytest.mark.parametrize("change, words", [
    ({"schema_version": SCHEMA_VERSION + 1}, "newer than this egoloc reads"),
    ({"schema_version": "2"}, "schema_version: must be an integer"),
    ({"schema_version": 0}, "unknown result schema version 0"),
    ({"trials": {"a": 1}}, "trials: must be a list"),
    ({"trials": [{"rounds": [{"round": 0}]}]}, "trials[0].rounds[0]: no 'event'"),
    ({"contact_frame": "12"}, "contact_frame: must be an integer or null"),
    ({"provenance": []}, "provenance: must be an object"),
])
def test_a_bad_or_newer_result_is_one_line(tmp_path, clip, change, words):
    _locate(clip, tmp_path / "o", LocateConfig(vlm=SIM))
    p = tmp_path / "o" / "result.json"
    p.write_text(json.dumps({**json.loads(p.read_text()), **change}))
    with pytest.raises(ResultError) as e:
        read_result(p)
    assert words in str(e.value) and str(p) in str(e.value) and "\n" not in str(e.value)


@pytest.mark.parametrize("text, words", [("[1, 2]", "not a result"), ("{", "not JSON"), ('{"clip": "x"}', "no 'status'")])
def test_what_is_not_a_result_is_refused(tmp_path, text, words):
    p = tmp_path / "result.json"
    p.write_text(text)
    with pytest.raises(ResultError, match=words):
        read_result(p)
    with pytest.raises(ResultError, match="no such file"):
        read_result(tmp_path / "missing.json")


def test_a_command_reading_a_newer_result_exits_2(tmp_path, clip, capsys):
    _locate(clip, tmp_path / "o", LocateConfig(vlm=SIM))
    p = tmp_path / "o" / "result.json"
    p.write_text(json.dumps({**json.loads(p.read_text()), "schema_version": SCHEMA_VERSION + 1}))
    capsys.readouterr()
    assert main(["review", str(tmp_path / "o"), "--export", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip()
    assert "newer than this egoloc reads" in err and len(err.splitlines()) == 1 and "Traceback" not in err


def test_evaluate_reads_trials_through_the_typed_result(tmp_path, clip):
    """evaluate's job record comes from the typed trials: questions are one per grid plus one
    per discriminator asked, the grids are the rounds' own."""
    res = _locate(clip, None, LocateConfig(vlm=SIM, sampling="paper", trials=2), annotate=False)
    assert res.ground_truth is None and res.grid_recall is None      # the localizer never reads the truth
    rec = job_record(res, VLMClient(make_backend(SIM)))
    assert [t["contact_frame"] for t in rec["trials"]] == [t.contact_frame for t in res.trials]
    for t, r in zip(res.trials, rec["trials"]):
        assert r["calls"] == len(t.rounds) + sum(x.vlm_verdict is not None or x.vlm_raw is not None for x in t.rounds)
        assert r["grids"] == [{"event": x.event, "frames": x.grid_frames} for x in t.rounds]
    assert trial_record(res.trials[0]) == rec["trials"][0]
    attach_truth(res, load_annotation(clip))
    assert res.truth == {"contact": TC, "separation": TS}
    assert res.grid_recall.exact == pytest.approx(sum(TC in r.grid_frames if r.event == "contact" else
                                                      TS in r.grid_frames for r in res.rounds) / len(res.rounds))


def test_the_report_reads_the_typed_result(tmp_path, clip):
    res = _locate(clip, tmp_path / "o", LocateConfig(vlm=SIM))
    page = clip_report_html(res, tmp_path / "o")
    assert page == clip_report_html(res.to_dict(), tmp_path / "o") == clip_report_html(read_result(
        tmp_path / "o" / "result.json"), tmp_path / "o")
    assert "ground truth" in page and f"round {res.rounds[-1].round}" in page
    assert (tmp_path / "o" / "speed.png").read_bytes()[:4] == b"\x89PNG"


def test_the_localizer_never_reads_the_annotation(clip, tmp_path, monkeypatch):
    """locate without evaluation's annotator records no truth, and reads no annotation: the one
    reader (egoloc.clip.load_annotation, as evaluation and the observer call it) is not called."""
    import egoloc.clip as C
    import egoloc.evaluate.truth as T

    def refuse(*a, **k):
        raise AssertionError("the annotation was read")

    monkeypatch.setattr(C, "load_annotation", refuse)
    monkeypatch.setattr(T, "load_annotation", refuse)
    res = _locate(clip, tmp_path / "o", LocateConfig(vlm="scripted"), Scripted(lambda r: "1", lambda r: "yes"),
                  annotate=False)
    saved = json.loads((tmp_path / "o" / "result.json").read_text())
    assert res.status in ("ok", "no_separation") and "ground_truth" not in saved and saved["grid_recall"] is None
    with pytest.raises(AssertionError, match="annotation was read"):   # the simulated observer reads it there
        _locate(clip, None, LocateConfig(vlm=SIM), annotate=False)
