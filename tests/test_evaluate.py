"""`egoloc evaluate`: scoring and tables on fake job outcomes (hand-computed), input errors, and an
end-to-end run of all four methods on tiny synthetic clips with the simulated observer."""
from __future__ import annotations

import csv
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from egoloc.cli import main
from egoloc.errors import InputError
from egoloc.evaluate.run import EvalOptions, evaluate, load_truths, make_variants


def _fake_clip(root: Path, name: str, n: int, contact: int | None, separation: int | None, fps: float = 10.0) -> Path:
    d = root / name
    (d / "color").mkdir(parents=True)
    for i in range(n):
        cv2.imwrite(str(d / "color" / f"{i:06d}.png"), np.full((8, 8, 3), i, np.uint8))
    (d / "clip.json").write_text(json.dumps({"fps": fps}))
    if contact is not None:
        (d / "annotation.json").write_text(json.dumps({"contact_frame": contact, "separation_frame": separation}))
    return d


def _fake_mapper(estimates: dict):
    """A job runner that answers from a table {(clip name, method): [(c, s, calls, grids), ...]}
    instead of localizing, so the scoring can be checked by hand."""
    def mapper(fn, jobs):
        for j in jobs:
            name = Path(j.clip_path).name
            trials = [{"contact_frame": c, "separation_frame": s, "calls": calls, "grids": grids}
                      for c, s, calls, grids in estimates[(name, j.variant)]]
            yield {"clip_path": j.clip_path, "variant": j.variant, "status": "ok", "error": None,
                   "vlm_calls": sum(t["calls"] for t in trials), "trials": trials, "seconds": 2.0,
                   "timings": {"track_s": 1.5, "localize_s": 0.25}, "simulated": True}
    return mapper


def test_scoring_and_tables_by_hand(tmp_path):
    data = tmp_path / "data"
    _fake_clip(data, "a", 10, 3, 7)
    _fake_clip(data, "b", 20, 5, 15)
    g = lambda ev, *fr: {"event": ev, "frames": list(fr)}
    est = {
        # trial 0: a perfect; trial 1: a contact off by 2, separation missing
        ("a", "tpivot"): [(3, 7, 8, [g("contact", 0, 3), g("separation", 9)]), (5, None, 4, [g("contact", 9)])],
        # b: trial 0 separation before contact, trial 1 perfect
        ("b", "tpivot"): [(12, 4, 6, [g("contact", 5)]), (5, 15, 6, [g("separation", 14)])],
    }
    opt = EvalOptions(methods=["tpivot"], vlm="sim", trials=2, recall_gamma=1)
    m = evaluate(data, tmp_path / "out", options=opt, mapper=_fake_mapper(est), progress=lambda s: None)
    t = m["methods"]["tpivot"]
    # SR@1 per trial: t0 = mean(1, 0) = 0.5 ; t1 = mean(0, 1) = 0.5
    assert t["SR@1"] == {"mean": 0.5, "std": 0.0}
    # SR@3: t0 = mean(1, 0) [b: |12-5|=7, |4-15|=11] ; t1 = mean(0.5, 1) = 0.75
    assert t["SR@3"]["mean"] == pytest.approx((0.5 + 0.75) / 2) and t["SR@3"]["std"] == pytest.approx(0.125)
    # MAE: t0 a=0, b=(7+11)/2=9 -> 4.5 ; t1 a=(2+10)/2=6, b=0 -> 3
    assert t["MAE"]["mean"] == pytest.approx(3.75) and t["MAE"]["std"] == pytest.approx(0.75)
    assert t["MAE_s"]["mean"] == pytest.approx(0.375)
    # IoU: t0 b empty -> 0 ; t1 a: {5..9} vs {3..6} = 2/7
    assert t["IoU"]["mean"] == pytest.approx((0.5 + (2 / 7 + 1) / 2) / 2)
    # calls: t0 (8+6)/2 = 7 ; t1 (4+6)/2 = 5
    assert t["vlm_calls_per_video"] == {"mean": 6.0, "std": 1.0}
    # grid recall at gamma=1, pooled over grids: t0 3 grids, hits a-c (3), a-s (gt 7, 9: no), b-c (5) -> 2/3
    #                                             t1 2 grids, a-c (9 vs 3 no), b-s (14 vs 15 yes) -> 1/2
    assert t["grid_recall"]["mean"] == pytest.approx((2 / 3 + 1 / 2) / 2)
    assert t["seconds_per_video"]["mean"] == pytest.approx(1.0)    # 2 s per job / 2 trials
    assert t["localize_seconds_per_video"]["mean"] == pytest.approx(0.125)
    assert t["track_seconds_per_video"]["mean"] == pytest.approx(1.5)
    assert m["videos"] == 2 and m["trials"] == 2 and m["simulated"] is True and m["vlm"] == "sim"

    out = tmp_path / "out"
    assert json.loads((out / "metrics.json").read_text())["methods"]["tpivot"]["MoF"] == t["MoF"]
    rows = list(csv.DictReader(open(out / "per_video.csv")))
    assert len(rows) == 4
    r = next(r for r in rows if r["clip"] == "a" and r["trial"] == "1")
    assert (r["contact_est"], r["separation_est"], r["contact_err"], r["separation_gt"]) == ("5", "", "2", "7")
    md = (out / "metrics.md").read_text()
    assert "SIMULATED observer" in md and "| Approach | SR(γ=1) ↑ | SR(γ=2) ↑ | SR(γ=3) ↑ | MAE ↓ | MoF ↑ | IoU ↑" in md
    assert "| T-PIVOT (N_adj=2) | 0.500±0.000 |" in md


def test_failed_job_counts_as_missing(tmp_path):
    data = tmp_path / "data"
    _fake_clip(data, "a", 10, 3, 7)

    def mapper(fn, jobs):
        for j in jobs:
            yield {"clip_path": j.clip_path, "variant": j.variant, "status": "error", "error": "VLMError: boom",
                   "trials": [], "vlm_calls": 0, "seconds": 0.1}

    m = evaluate(data, tmp_path / "out", options=EvalOptions(methods=["greedy"], vlm="sim", trials=3),
                 mapper=mapper, progress=lambda s: None)
    g = m["methods"]["greedy"]
    assert g["SR@3"]["mean"] == 0.0 and g["MAE"]["mean"] == 10.0 and g["failures"] == 1
    assert m["failures"] == [{"clip": "a", "method": "greedy", "error": "VLMError: boom"}]


def test_variants_grid_list_and_ablations():
    vs = make_variants(["egoloc", "greedy", "tpivot"], [2, 3], {"feedback": False, "sampling": "adaptive"})
    assert [v.key for v in vs] == ["egoloc (N_adj=2) (no feedback, adaptive sampling)",
                                   "egoloc (N_adj=3) (no feedback, adaptive sampling)", "greedy",
                                   "tpivot (N_adj=2)", "tpivot (N_adj=3)"]
    assert vs[0].params == {"n_adj": 2, "feedback": False, "sampling": "adaptive"} and vs[3].params == {"n_adj": 2}
    assert vs[0].label == "EgoLoc (N_adj=2, no feedback, adaptive sampling)"
    # the default (fast) sampling shows its own 3x3 grids: one row, named so, whatever N_adj says
    fast = make_variants(["egoloc", "tpivot"], [2, 3])
    assert [v.key for v in fast] == ["egoloc", "tpivot (N_adj=2)", "tpivot (N_adj=3)"]
    assert fast[0].label == "EgoLoc (3x3 grids)"
    assert make_variants(["egoloc"], params={"sampling": "fast"})[0].label == "EgoLoc (3x3 grids, fast sampling)"
    # searching every interaction, EgoLoc asks the search's questions (its sampling's grids are unused)
    every = make_variants(["egoloc", "egoloc-2d", "egoloc-long-published"], [2, 3], interactions="all")
    assert [v.key for v in every] == ["egoloc", "egoloc-2d", "egoloc-long-published (N_adj=2)",
                                      "egoloc-long-published (N_adj=3)"]
    assert [v.label for v in every[:2]] == ["EgoLoc (per-frame state search)", "EgoLoc-2D (per-frame state search)"]
    assert [v.key for v in make_variants(["egoloc", "tpivot"])] == ["egoloc", "tpivot"]
    with pytest.raises(InputError):
        make_variants(["egoloc", "pivot"])
    with pytest.raises(InputError):
        make_variants(["egoloc"], [5])
    t3 = make_variants(["egoloc", "tpivot"], params={"n_key": 6}, discriminator_table=True)
    assert [v.key for v in t3] == ["egoloc (N_key=6)", "egoloc (N_key=6, speed discriminator only)",
                                   "egoloc (N_key=6, VLM discriminator only)", "egoloc (N_key=6, no feedback)", "tpivot"]
    assert t3[1].params == {"n_adj": 2, "n_key": 6, "vlm_discriminator": False} and t3[4].params == {"n_adj": 2}
    with pytest.raises(InputError):
        make_variants(["egoloc"], params={"feedback": False}, discriminator_table=True)


def test_list_file_and_missing_annotation(tmp_path):
    a = _fake_clip(tmp_path / "d", "a", 10, 3, 7)
    _fake_clip(tmp_path / "d", "b", 10, None, None)
    lst = tmp_path / "clips.txt"
    lst.write_text("# my set\nd/a\n")
    assert [t.name for t in load_truths(lst)] == ["a"]
    with pytest.raises(InputError, match="no ground truth"):
        load_truths(tmp_path / "d")
    assert load_truths(a)[0].separation == 7


@pytest.mark.parametrize("args, message", [
    (["{tmp}/missing"], "no such file"),
    (["{tmp}/empty"], "holds no clips"),
    (["{tmp}/noann"], "no ground truth"),
    (["{tmp}/ok", "--methods", "egoloc,bogus"], "unknown method 'bogus'"),
    (["{tmp}/ok", "--grid", "2,x"], "--grid"),
    (["{tmp}/ok", "--trials", "0"], "--trials"),
])
def test_cli_bad_input_one_line_exit_2(tmp_path, capsys, args, message):
    (tmp_path / "empty").mkdir()
    _fake_clip(tmp_path / "noann", "c", 10, None, None)
    _fake_clip(tmp_path / "ok", "c", 10, 3, 7)
    argv = ["evaluate", *[a.format(tmp=tmp_path) for a in args], "--out", str(tmp_path / "out"), "--vlm", "sim"]
    try:
        code = main(argv)
    except SystemExit as e:     # refused by the parser itself (a bounded option)
        code = e.code
    assert code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err


def test_end_to_end_sim_all_methods(tmp_path, synth_factory, capsys):
    """The four methods on two tiny synthetic clips with the simulated observer: the schema of
    docs/formats.md, per-trial call counts that add up to locate_clip's, resumption, and EgoLoc asking
    fewer questions than T-PIVOT at the default settings."""
    data = tmp_path / "data"
    data.mkdir()
    for seed in (1, 2):
        src = synth_factory(seed=seed, fps=10.0, duration_s=2.5)
        (data / f"clip{seed}").symlink_to(src, target_is_directory=True)
    out = tmp_path / "eval"
    rc = main(["evaluate", str(data), "--out", str(out), "--vlm", "sim", "--trials", "2",
               "--methods", "egoloc,tpivot,greedy,egoloc-2d"])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "SIMULATED observer" in printed and "Greedy VLM" in printed
    m = json.loads((out / "metrics.json").read_text())
    assert set(m) >= {"videos", "trials", "vlm", "simulated", "methods"}
    assert (m["videos"], m["trials"], m["simulated"]) == (2, 2, True)
    assert set(m["methods"]) == {"egoloc", "tpivot", "greedy", "egoloc-2d"}
    for name, r in m["methods"].items():
        for k in ("SR@1", "SR@2", "SR@3", "MAE", "MoF", "IoU", "vlm_calls_per_video", "seconds_per_video",
                  "grid_recall"):
            assert "mean" in r[k], (name, k)
        for k in ("SR@1", "SR@3", "MoF", "IoU", "grid_recall"):
            assert 0.0 <= r[k]["mean"] <= 1.0
        assert r["failures"] == 0
    for run in (out / "runs").glob("*/*.json"):
        d = json.loads(run.read_text())
        assert sum(t["calls"] for t in d["trials"]) == d["vlm_calls"]
    assert m["methods"]["egoloc"]["vlm_calls_per_video"]["mean"] < m["methods"]["tpivot"]["vlm_calls_per_video"]["mean"]
    # T-PIVOT: at most 4 iterations per event (fewer once the window is a single grid), 2 events
    assert 2.0 <= m["methods"]["tpivot"]["vlm_calls_per_video"]["mean"] <= 8.0
    rows = list(csv.DictReader(open(out / "per_video.csv")))
    assert len(rows) == 2 * 4 * 2
    # a second run resumes every job and reproduces the numbers
    assert main(["evaluate", str(data), "--out", str(out), "--vlm", "sim", "--trials", "2",
                 "--methods", "egoloc,tpivot,greedy,egoloc-2d"]) == 0
    assert "0 jobs to run, 8 resumed" in capsys.readouterr().err
    assert json.loads((out / "metrics.json").read_text())["methods"]["egoloc"]["MAE"] == m["methods"]["egoloc"]["MAE"]


def test_cli_unknown_hands_one_line_exit_2(tmp_path, capsys):
    _fake_clip(tmp_path / "ok", "c", 10, 3, 7)
    with pytest.raises(SystemExit) as e:
        main(["evaluate", str(tmp_path / "ok"), "--out", str(tmp_path / "out"), "--vlm", "sim", "--hands", "bogus"])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--hands" in err


def test_hands_flag_runs_mediapipe_on_a_clip_with_masks(tmp_path, synth_factory, capsys):
    """`--hands mediapipe` asks for the detector even though the clip has masks/: each run
    records its detector, so the two are separate jobs (and separate cached tracks)."""
    pytest.importorskip("mediapipe")
    data = tmp_path / "data"
    data.mkdir()
    (data / "c").symlink_to(synth_factory(seed=1, fps=5.0, duration_s=6.0), target_is_directory=True)
    out = {h: tmp_path / h for h in ("masks", "mediapipe")}
    for h, o in out.items():
        assert main(["evaluate", str(data), "--out", str(o), "--vlm", "heuristic", "--trials", "1",
                     "--methods", "egoloc", "--hands", h]) == 0
    runs = {h: json.loads(next((o / "runs").glob("*/*.json")).read_text()) for h, o in out.items()}
    assert runs["mediapipe"]["cfg"]["hands"] == "mediapipe" and runs["masks"]["cfg"]["hands"] == "masks"
    assert runs["mediapipe"]["config_hash"] != runs["masks"]["config_hash"]


def test_run_job_reports_errors_and_maps_in_processes(tmp_path):
    """A job whose config is bad comes back as an error record (never raises), also from a
    spawned worker process."""
    from egoloc.evaluate.run import EvalJob, run_job
    from egoloc.runner.executor import job_mapper

    clip = _fake_clip(tmp_path, "a", 10, 3, 7)
    jobs = [EvalJob(str(clip), "x", {"method": "egoloc", "vlm": "sim", "n_adj": 9}),
            EvalJob(str(clip), "y", {"method": "nope", "vlm": "sim"})]
    direct = run_job(jobs[0])
    assert direct["status"] == "error" and "N_adj" in direct["error"] and direct["trials"] == []
    pooled = sorted(job_mapper("local", 2)(run_job, jobs), key=lambda r: r["variant"])
    assert [r["variant"] for r in pooled] == ["x", "y"]
    assert all(r["status"] == "error" for r in pooled) and "method" in pooled[1]["error"]


def test_sampling_switch_reaches_egoloc_variants_only():
    vs = {v.method: v for v in make_variants(["egoloc", "tpivot", "greedy"], params={"sampling": "paper"})}
    assert vs["egoloc"].params["sampling"] == "paper" and "paper sampling" in vs["egoloc"].label
    assert "sampling" not in vs["tpivot"].params and "sampling" not in vs["greedy"].params
    assert "sampling" not in make_variants(["egoloc"])[0].params          # default: LocateConfig's
    from egoloc.cli import build_parser

    a = build_parser().parse_args(["evaluate", "D", "--out", "O", "--sampling", "paper"])
    assert a.sampling == "paper"
    a = build_parser().parse_args(["locate", "C", "--out", "O", "--sampling", "paper"])
    assert a.sampling == "paper"
    assert build_parser().parse_args(["locate", "C", "--out", "O"]).sampling == "fast"
    with pytest.raises(SystemExit):
        build_parser().parse_args(["locate", "C", "--out", "O", "--sampling", "uniform"])
