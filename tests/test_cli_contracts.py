"""The command line as a new user meets it (docs/formats.md "Command line"): no abbreviated
flags, help on every option in groups with `locate --help` on one screen, the per-method options
listed once by `egoloc methods`, the same --quiet and --debug on every command, progress without
carriage returns into a file, errors of the Python API that name the field, summary.csv's
timecodes and documented columns, and the review page's favicon and frame placeholders."""
from __future__ import annotations

import argparse
import csv
import inspect
import subprocess
from pathlib import Path

import pytest

from batch_helpers import tiny_clip
from egoloc.cli import COMMANDS, QUIET, build_parser, main

ROOT = Path(__file__).resolve().parents[1]
SIM = "sim:tau=0,lapse=0"


def _subparsers() -> dict[str, argparse.ArgumentParser]:
    p = build_parser()
    return next(a for a in p._actions if isinstance(a, argparse._SubParsersAction)).choices


def _one_error(capsys) -> str:
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("egoloc: error: "), err
    return err


# ---- parsers -----------------------------------------------------------------------------------

def test_no_command_takes_an_abbreviated_flag(tmp_path, capsys):
    sub = _subparsers()
    assert set(sub) == set(COMMANDS)
    assert all(sp.allow_abbrev is False for sp in sub.values())
    clip = tiny_clip(tmp_path / "c", 1)
    with pytest.raises(SystemExit) as e:
        main(["locate", str(clip), "--out", str(tmp_path / "o"), "--job", "1"])
    assert e.value.code == 2 and "--job" in _one_error(capsys)
    with pytest.raises(SystemExit) as e:
        main(["track", str(clip), "--out", str(tmp_path / "o"), "--smooth", "3"])
    assert e.value.code == 2 and "--smooth" in _one_error(capsys)


def test_locate_has_no_hand_flag_and_says_where_it_is(tmp_path, capsys):
    clip = tiny_clip(tmp_path / "c", 1)
    with pytest.raises(SystemExit) as e:
        main(["locate", str(clip), "--out", str(tmp_path / "o"), "--hand", "right"])
    err = _one_error(capsys)
    assert e.value.code == 2 and "--hands" not in err.split(":")[2]     # not a flag the user never typed
    assert "track" in err and "synth" in err and "--interactions all" in err
    sub = _subparsers()
    has_hand = {n for n, sp in sub.items() if any("--hand" in a.option_strings and a.help != argparse.SUPPRESS
                                                  for a in sp._actions)}
    assert has_hand == {"track", "synth"}
    readme = " ".join((ROOT / "README.md").read_text().split())
    assert "`--hand` is an option of `track` and `synth`" in readme and "`locate` takes no `--hand`" in readme


def test_quiet_and_debug_on_every_command_that_needs_them():
    sub = _subparsers()
    for name, sp in sub.items():
        flags = {f for a in sp._actions for f in a.option_strings}
        assert "--debug" in flags, name
        assert ("--quiet" in flags) == (name in QUIET), name
    assert QUIET == set(COMMANDS) - {"review", "methods"}


# ---- help ----------------------------------------------------------------------------------------

def test_every_option_has_help_and_locate_help_fits_a_screen():
    sub = _subparsers()
    for name, sp in sub.items():
        missing = [a.option_strings or a.dest for a in sp._actions if not a.help]
        assert not missing, (name, missing)
        for g in sp._action_groups:                         # grouped: no group holds everything
            assert len(g._group_actions) <= 20, (name, g.title)
    text = sub["locate"].format_help()
    assert len(text.splitlines()) <= 100, len(text.splitlines())
    assert sub["locate"].format_usage().count("\n") == 1                # one usage line, not twelve
    for title in ("VLM", "hand motion", "batch", "outputs", "common options"):
        assert f"\n{title}" in text, title
    settings = next(a for a in sub["locate"]._actions if a.dest == "settings")
    assert len(settings.help) < 120 and "egoloc methods" in settings.help
    grid = next(a for a in sub["locate"]._actions if "--grid" in a.option_strings)
    assert "fast (the default) asks its own 3x3 grids" in grid.help       # not "default 2" alone


def test_methods_lists_each_config_option_once(capsys):
    from dataclasses import fields

    from egoloc.localize.methods import EgoLocConfig

    assert main(["methods"]) == 0
    out = capsys.readouterr().out
    head = "Options of egoloc, egoloc-2d, egoloc-long-published (--set KEY=VALUE):"   # they share one config
    assert out.count("Options of ") == out.count("\nOptions of ") and out.count(head) == 1
    section = out[out.index(head):].split("\n\n")[0]
    for f in fields(EgoLocConfig):
        assert section.count(f"\n  {f.name}=") == 1 and out.count(f"\n  {f.name}=") <= 2, f.name
    assert main(["methods", "tpivot"]) == 0
    one = capsys.readouterr().out
    assert "tpivot_iterations=" in one and "greedy_max_tiles" not in one
    assert main(["methods", "nope"]) == 2
    _one_error(capsys)


# ---- progress ------------------------------------------------------------------------------------

def _egoloc(args: list[str], tmp_path: Path) -> subprocess.CompletedProcess:
    from egoloc_command import EGOLOC

    env = {**__import__("os").environ, "EGOLOC_CACHE": str(tmp_path / "cache"), "PYTHONPATH": str(ROOT)}
    return subprocess.run([*EGOLOC, *args], capture_output=True, text=True, timeout=300, env=env)


def test_track_into_a_file_writes_plain_lines_and_quiet_writes_none(tmp_path):
    clip = tiny_clip(tmp_path / "c", 2)
    p = _egoloc(["track", str(clip), "--out", str(tmp_path / "t"), "--hands", "masks"], tmp_path)
    assert p.returncode == 0, p.stderr
    assert "\r" not in p.stderr and "c: track (" in p.stderr
    q = _egoloc(["track", str(clip), "--out", str(tmp_path / "q"), "--hands", "masks", "--quiet"], tmp_path)
    assert q.returncode == 0 and q.stderr == "" and "status ok" in q.stdout


def test_quiet_keeps_the_summary_on_stdout(tmp_path, capsys):
    for i in range(2):
        tiny_clip(tmp_path / "clips" / f"c{i}", i)
    rc = main(["locate", str(tmp_path / "clips"), "--out", str(tmp_path / "o"), "--vlm", SIM, "--quiet",
               "--no-report"])
    cap = capsys.readouterr()
    assert rc == 0 and cap.err == ""
    assert "c0: " in cap.out and "2 clips, 0 failed" in cap.out and "s of clip time" in cap.out


def test_synth_quiet(tmp_path, capsys):
    pytest.importorskip("open3d")
    args = ["synth", str(tmp_path / "s"), "--clips", "1", "--size", "64x48", "--duration", "1.5"]
    assert main(args) == 0
    assert "synth: 1/1" in capsys.readouterr().err
    assert main([*args[:1], str(tmp_path / "q"), *args[2:], "--quiet"]) == 0
    cap = capsys.readouterr()
    assert cap.err == "" and "synth_0000: " in cap.out


def test_a_failed_clip_reads_as_its_reason_not_error_error(tmp_path, capfd):
    clips = tmp_path / "clips"
    tiny_clip(clips / "a", 2)
    (clips / "broken.mp4").write_bytes(b"")                 # an empty video file
    assert main(["locate", str(clips), "--out", str(tmp_path / "o"), "--vlm", SIM, "--no-report"]) == 1
    cap = capfd.readouterr()
    line = next(ln for ln in cap.out.splitlines() if ln.startswith("broken:"))
    assert line.startswith("broken: error: ") and "empty file" in line and "contact=" not in line
    err = next(ln for ln in cap.err.splitlines() if "broken" in ln and "error" in ln)
    assert "error error" not in err and "contact=" not in err and "empty file" in err


def test_no_artifacts_keeps_what_the_readme_says(tmp_path, capsys):
    clip = tiny_clip(tmp_path / "c", 3)
    assert main(["locate", str(clip), "--out", str(tmp_path / "o"), "--vlm", SIM, "--quiet", "--no-artifacts",
                 "--no-report"]) == 0
    capsys.readouterr()
    assert sorted(p.name for p in (tmp_path / "o").iterdir()) == ["batch.log", "result.json", "run.json"]
    readme = " ".join((ROOT / "README.md").read_text().split())
    assert "(`result.json`, `run.json` and `batch.log` stay; a batch's `summary.csv` too)" in readme


# ---- the Python API ------------------------------------------------------------------------------

def test_api_errors_name_the_field_and_the_cli_the_flag(tmp_path, capsys):
    from egoloc.errors import InputError
    from egoloc.localize import LocateConfig

    for kw, field in [({"trials": 0}, "trials"), ({"seed": -1}, "seed"), ({"n_adj": 7}, "n_adj"),
                      ({"mode": "4d"}, "mode"), ({"n_key": 0}, "n_key")]:
        with pytest.raises(InputError) as e:
            LocateConfig(**kw).validate()
        assert str(e.value).startswith(f"{field} must be") and "--" not in str(e.value), e.value
    params = inspect.signature(LocateConfig).parameters
    assert params["trials"].annotation in (int, "int") and params["trials"].default == 1
    assert params["method"].kind is inspect.Parameter.KEYWORD_ONLY
    clip = tiny_clip(tmp_path / "c", 1)
    assert main(["locate", str(clip), "--out", str(tmp_path / "o"), "--grid", "7"]) == 2
    assert "--grid must be 2, 3 or 4" in _one_error(capsys)
    assert main(["locate", str(clip), "--out", str(tmp_path / "o"), "--set", "n_key=0"]) == 2
    assert "--set n_key must be at least 1" in _one_error(capsys)


# ---- summary.csv and the batch report --------------------------------------------------------------

def test_timecodes():
    from egoloc.runner import timecode

    assert [timecode(v) for v in (0.0, 1.234, 61.5, 3725.0004, None)] == \
        ["00:00:00.000", "00:00:01.234", "00:01:01.500", "01:02:05.000", ""]


def test_summary_has_timecodes_and_every_column_is_documented(tmp_path, capsys):
    from egoloc.runner import SUMMARY_FIELDS, timecode

    for i in range(2):
        tiny_clip(tmp_path / "clips" / f"c{i}", i)
    assert main(["locate", str(tmp_path / "clips"), "--out", str(tmp_path / "o"), "--vlm", SIM, "--quiet"]) == 0
    capsys.readouterr()
    with open(tmp_path / "o" / "summary.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    for r in rows:
        for ev in ("contact", "separation"):
            t = r[f"{ev}_time_s"]
            assert r[f"{ev}_timecode"] == (timecode(float(t)) if t else "")
    assert any(r["contact_timecode"] for r in rows)
    doc = (ROOT / "docs" / "formats.md").read_text()
    table = doc[doc.index("- `summary.csv`"):doc.index("- `batch.log`")]
    for col in SUMMARY_FIELDS:
        assert f"`{col}`" in table, col
    page = (tmp_path / "o" / "report.html").read_text()
    assert "wall time (s)" in page and "clip time (s)" in page


# ---- the review page -----------------------------------------------------------------------------

def test_review_page_has_a_favicon_and_frame_placeholders(tmp_path):
    from review_helpers import Running

    tiny_clip(tmp_path / "clips" / "c0", 0)
    tiny_clip(tmp_path / "clips" / "c1", 1)
    out = tmp_path / "o"
    assert main(["locate", str(tmp_path / "clips"), "--out", str(out), "--vlm", SIM, "--quiet", "--no-report"]) == 0
    with Running(out) as srv:
        st, page, _ = srv.request("GET", "")
        assert st == 200 and b'rel="icon" href="static/favicon.svg"' in page
        st, icon, h = srv.request("GET", "static/favicon.svg")
        assert st == 200 and h["Content-Type"] == "image/svg+xml" and icon.startswith(b"<svg")
        st, _, h = srv.request("GET", "/favicon.ico", token=False)     # asked for without the token
        assert st == 200 and h["Content-Type"] == "image/svg+xml"
    from egoloc.review.server import STATIC

    css = (STATIC / "app.css").read_text()
    rule = css[css.index(".thumb {"):css.index("}", css.index(".thumb {"))]
    assert "aspect-ratio" in rule and "background" in rule                  # a box of the frame's shape
    assert "keepShape(" in (STATIC / "app.js").read_text()
