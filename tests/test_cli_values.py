"""Every command-line option, given the values a typo or a script's bug produces (0, -1, nan,
inf, 1e12 and the empty string; 1e12 written out too for whole-number options, which refuse
"1e12" as it is), either runs (exit 0) or stops with one `egoloc: error: ...` line (exit 2):
never an internal error, a traceback or a hang. The options are read from the parser itself, so
an option added later is swept too; `locate --set KEY=` is swept for every key of every method
and sampling, and the openai: backend's options once more with that backend (a local server). Each command starts from a small valid command line, and one option at a time is
replaced."""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest

from batch_helpers import tiny_clip
from egoloc.cli import build_parser, main

VALUES = ["0", "-1", "nan", "inf", "1e12", ""]
BIG_INT = str(10**12)           # 1e12 as a whole number: a count this large must be refused, not run


def _recording(root: Path, n: int = 8) -> Path:
    """A RealSense-viewer-style recording (what `convert --from realsense` reads)."""
    import cv2

    for sub in ("color", "depth"):
        (root / sub).mkdir(parents=True)
    for i in range(n):
        cv2.imwrite(str(root / "color" / f"_Color_{i}.png"), np.full((48, 64, 3), 20 * i, np.uint8))
        cv2.imwrite(str(root / "depth" / f"_Depth_{i}.png"), np.full((48, 64), 700, np.uint16))
    (root / "intrinsics.json").write_text(json.dumps({"width": 64, "height": 48, "fx": 50.0, "fy": 50.0,
                                                      "ppx": 32.0, "ppy": 24.0, "depth_scale": 0.001, "fps": 10}))
    return root


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    """The inputs every sweep starts from: a clip (annotated, with masks), a data folder, a
    recording and a locate output (for review)."""
    root = tmp_path_factory.mktemp("sweep-inputs")
    clip = tiny_clip(root / "data" / "clip", 0)
    rec = _recording(root / "rec")
    out = root / "located"
    rc = main(["locate", str(clip), "--out", str(out), "--vlm", "heuristic", "--quiet", "--no-report"])
    assert rc == 0
    return {"clip": str(clip), "data": str(root / "data"), "rec": str(rec), "located": str(out)}


def _base(cmd: str, i: dict) -> tuple[list[str], dict[str, str]]:
    """A small command line that runs: its positionals and its options ("review-serve": review
    serving the page, without --export)."""
    return {
        "demo": ([], {"--out": "o"}),
        "synth": (["s"], {"--clips": "1", "--size": "64x48", "--fps": "5", "--duration": "1.5"}),
        "track": ([i["clip"]], {"--out": "o"}),
        "locate": ([i["clip"]], {"--out": "o", "--vlm": "heuristic"}),
        "evaluate": ([i["data"]], {"--out": "o", "--methods": "egoloc", "--trials": "1", "--vlm": "heuristic"}),
        "bench": ([], {"--out": "o", "--size": "64x48", "--fps": "5", "--frames": "8"}),
        "convert": ([i["rec"], "c"], {"--from": "realsense"}),
        "review": ([i["located"]], {"--export": "e"}),
        "review-serve": ([i["located"]], {}),
        "locate-openai": ([i["clip"]], {"--out": "o", "--vlm": "openai:gpt-4o", "--base-url": i.get("url", "")}),
    }[cmd]


#: flags every run of the command gets (quiet, no HTML report, no browser)
_FLAGS = {"locate": ["--quiet", "--no-report"], "locate-openai": ["--quiet", "--no-report"],
          "review": ["--no-browser"], "review-serve": ["--no-browser"]}
#: the options of the openai: backend, swept again with it (against a local server)
_OPENAI = ("--base-url", "--detail", "--timeout", "--temperature", "--rate-limit", "--jobs")


def _value_actions(cmd: str) -> list[argparse.Action]:
    """The command's arguments that take a value: options (first spelling) and positionals."""
    p = build_parser()
    sub = next(a for a in p._actions if isinstance(a, argparse._SubParsersAction))
    return [a for a in sub.choices[cmd]._actions if a.nargs != 0 and not isinstance(a, argparse._HelpAction)]


def _takes_int(a: argparse.Action) -> bool:
    """Whether the option reads a whole number (argparse refuses "1e12" for it)."""
    try:
        return a.type is not None and isinstance(a.type("1"), int) and not a.choices
    except Exception:
        return False


def _argv(base: str, i: dict, action: argparse.Action | None, value: str, extra: tuple[str, ...] = ()) -> list[str]:
    cmd = base.split("-")[0]
    pos, opts = _base(base, i)
    pos, opts = list(pos), dict(opts)
    if action is not None and action.option_strings:
        opts[action.option_strings[-1]] = value
    elif action is not None:
        positionals = [a.dest for a in _value_actions(cmd) if not a.option_strings]
        pos[positionals.index(action.dest)] = value
    return [cmd, *pos, *[t for kv in opts.items() for t in kv], *extra, *_FLAGS.get(base, [])]


def _run(argv: list[str], capsys) -> str | None:
    """None when `egoloc argv` exits 0, or 2 with one error line of its own; else what went wrong."""
    try:
        rc = main(argv)
    except SystemExit as e:             # argparse's usage errors
        rc = e.code
    cap = capsys.readouterr()
    err = cap.err
    if "Traceback" in err + cap.out or "internal error" in err:
        return f"{err.strip().splitlines()[-1:]}"
    if rc == 0:
        return None
    lines = [ln for ln in err.split("\n") if ln.strip()]
    if rc != 2:
        return f"exit {rc}: {lines[-1:]}"
    if len(lines) != 1 or not lines[0].startswith("egoloc: error: ") or len(lines[0]) > 400:
        return f"exit 2 without one error line: {err[-400:]!r}"
    return None


def _sweep(base: str, inputs: dict, tmp_path: Path, monkeypatch, capsys, cases) -> list[str]:
    bad = []
    for k, (label, action, value, extra) in enumerate(cases):
        run_dir = tmp_path / f"run{k}"       # a fresh working folder: relative outputs land there
        run_dir.mkdir()
        monkeypatch.chdir(run_dir)
        why = _run(_argv(base, inputs, action, value, extra), capsys)
        if why:
            bad.append(f"{base} {label} {value!r}: {why}")
    return bad


@pytest.fixture(autouse=True)
def _offline(monkeypatch, tmp_path):
    """No key (the default VLM is then the offline judge), a cache of the test's own."""
    for k in ("OPENAI_API_KEY", "AZURE_OPENAI_API_KEY", "OPENAI_BASE_URL", "EGOLOC_TRACK_THREADS"):
        monkeypatch.delenv(k, raising=False)
    monkeypatch.setenv("EGOLOC_CACHE", str(tmp_path / "cache"))


COMMANDS = ["demo", "synth", "track", "locate", "locate-openai", "evaluate", "bench", "convert", "review",
            "review-serve"]


def _label(a: argparse.Action) -> str:
    return a.option_strings[-1] if a.option_strings else f"<{a.dest}>"


@pytest.mark.timeout(900)
@pytest.mark.parametrize("base", COMMANDS)
def test_every_option_with_odd_values_runs_or_is_one_line(base, inputs, tmp_path, monkeypatch, capsys, request):
    cmd = base.split("-")[0]
    if cmd == "review":     # serving: bind, print the URL, then stop at once instead of serving forever
        from egoloc.review import server

        monkeypatch.setattr(server._Server, "serve_forever", lambda self, poll_interval=0.5: None)
    actions = _value_actions(cmd)
    assert actions, cmd
    if base == "review-serve":
        actions = [a for a in actions if "--export" not in a.option_strings]
    if base == "locate-openai":
        from vlm_server import FakeOpenAI, completion

        def respond(body):
            return completion("yes" if "yes or no" in body["messages"][0]["content"][0]["text"] else "2")

        server = FakeOpenAI(responder=respond).__enter__()
        request.addfinalizer(lambda: server.__exit__(None, None, None))
        inputs = {**inputs, "url": server.url}
        monkeypatch.setenv("OPENAI_API_KEY", "sk-test-sweep-0123456789")
        actions = [a for a in actions if set(a.option_strings) & set(_OPENAI)]
    cases = [("(as it is)", None, "", ())]                                 # the base command line runs
    cases += [(_label(a), a, v, ()) for a in actions for v in VALUES + [BIG_INT] * _takes_int(a)]
    bad = _sweep(base, inputs, tmp_path, monkeypatch, capsys, cases)
    assert not bad, "\n".join(bad)
    if base == "locate-openai":
        assert server.requests          # the runs that went ahead asked the server


def _set_keys() -> list[tuple[str, str, str | None]]:
    """(key, a method that has it, the sampling that has it or None) for every `--set` key."""
    from egoloc.commands._config import _NOT_SETTABLE
    from egoloc.localize.methods import METHODS, SAMPLINGS
    from egoloc.localize.types import LocateConfig
    from egoloc.registry import config_fields

    out = {k: ("egoloc", None) for k in config_fields(LocateConfig) if k not in _NOT_SETTABLE}
    for e in METHODS.entries():
        for k in config_fields(e.config):
            out.setdefault(k, (e.name, None))
    for s in SAMPLINGS.entries():
        for k in config_fields(s.config):
            out.setdefault(k, ("egoloc", s.name))
    return [(k, m, s) for k, (m, s) in out.items()]


def test_the_set_keys_are_swept():
    keys = {k for k, _, _ in _set_keys()}
    assert {"object", "n_adj", "anchor_edge", "tpivot_iterations", "greedy_max_tiles", "fast_doubt_s",
            "grid_span_s"} <= keys, keys


@pytest.mark.timeout(900)
def test_every_set_key_with_odd_values_runs_or_is_one_line(inputs, tmp_path, monkeypatch, capsys):
    cases = []
    for key, method, sampling in _set_keys():
        extra = ("--method", method) + (("--sampling", sampling) if sampling else ())
        cases += [(f"--set {key}= ({method}{'/' + sampling if sampling else ''})", None, v,
                   (*extra, "--set", f"{key}={v}")) for v in VALUES + [BIG_INT]]
    bad = _sweep("locate", inputs, tmp_path, monkeypatch, capsys, cases)
    assert not bad, "\n".join(bad)
