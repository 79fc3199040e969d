"""The extension points: every method, sampling, hand detector, VLM backend and dataset format is
a registry entry, its name written once (in its entry), and a new one added from a single file
(here, this test) runs through `egoloc locate` and `egoloc evaluate` like a built-in one."""
from __future__ import annotations

import ast
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from batch_helpers import tiny_clip
from egoloc.adapters import ADAPTERS
from egoloc.cli import main
from egoloc.hands import DETECTORS, HandDetector, HandObservation, mask_centroid, register_detector
from egoloc.localize import METHODS, SAMPLINGS, LocateConfig, Method
from egoloc.localize.records import EventResult, Round, TrialResult
from egoloc.registry import opt
from egoloc.vlm import BACKENDS, Backend, BackendEntry, VLMReply

ROOT = Path(__file__).resolve().parents[1]

#: (file, literal) pairs where a registered name means something else: the package or program
#: name, a folder of the clip format, a Python package that a backend or detector imports
OTHER_MEANINGS = {
    ("egoloc/cli.py", "egoloc"),            # the program's name
    ("egoloc/cache.py", "egoloc"),          # ~/.cache/egoloc
    ("egoloc/errors.py", "egoloc"),         # the package's own module name
    ("egoloc/runner/progress.py", "egoloc"),   # the progress bar's title
    ("egoloc/errors.py", "mediapipe"),      # the Python package a missing-dependency hint names
    ("egoloc/clip.py", "masks"),            # the clip format's masks/ folder
    ("egoloc/review/export.py", "masks"),
    ("egoloc/synth/dataset.py", "masks"),
    ("egoloc/vlm/human.py", "human"),       # the folder of the images a person is shown
    ("egoloc/synth/detectability.py", "mediapipe"),   # measures how visible rendered hands are to it
}


def _registered() -> dict[str, str]:
    names = {}
    for reg in (METHODS, SAMPLINGS, DETECTORS, BACKENDS, ADAPTERS):
        for n in reg.names():
            names[n] = reg.what
    return names


def _allowed_nodes(tree: ast.AST) -> set[int]:
    """Literals that ARE the registration: `name=` of a call, the first argument of
    register_detector, and a class's own `name = "..."` (the implementation an entry builds)."""
    ok: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            for kw in node.keywords:
                if kw.arg == "name" and isinstance(kw.value, ast.Constant):
                    ok.add(id(kw.value))
            fn = node.func.attr if isinstance(node.func, ast.Attribute) else getattr(node.func, "id", "")
            if fn == "register_detector" and node.args and isinstance(node.args[0], ast.Constant):
                ok.add(id(node.args[0]))
        if isinstance(node, ast.ClassDef):
            for st in node.body:
                if (isinstance(st, ast.Assign) and isinstance(st.value, ast.Constant)
                        and any(isinstance(t, ast.Name) and t.id in ("name", "model") for t in st.targets)):
                    ok.add(id(st.value))
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and node.body:
            first = node.body[0]
            if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant):
                ok.add(id(first.value))    # a docstring
    return ok


def test_no_registered_name_is_a_literal_outside_its_entry():
    names = _registered()
    assert {"egoloc", "tpivot", "greedy", "fast", "paper", "mediapipe", "masks", "openai", "sim", "csv"} <= set(names)
    found = []
    for path in sorted((ROOT / "egoloc").rglob("*.py")):
        rel = path.relative_to(ROOT).as_posix()
        if rel.startswith("egoloc/motion/") and path.name == "check.py":
            continue    # the install self-check runs those very detectors by name
        tree = ast.parse(path.read_text(encoding="utf-8"))
        ok = _allowed_nodes(tree)
        for node in ast.walk(tree):
            if (isinstance(node, ast.Constant) and isinstance(node.value, str) and node.value in names
                    and id(node) not in ok and (rel, node.value) not in OTHER_MEANINGS):
                found.append(f"{rel}:{node.lineno}: {names[node.value]} {node.value!r}")
    assert not found, "names written outside their registry entry:\n" + "\n".join(found)


# ---- a toy method (with its own config), detector and backend, from this file only ---------------

@dataclass
class MiddleConfig:
    """The toy method: one grid per event of `tiles` frames spread over the clip."""

    tiles: int = opt(4, "frames in the grid")

    def validate(self) -> None:
        from egoloc.errors import InputError

        if not 2 <= int(self.tiles) <= 16:
            raise InputError(f"tiles must be 2..16 (got {self.tiles})")


def _uniform_trial(ss, trial: int, seed: int) -> TrialResult:
    n = ss.num_frames
    k = min(n, int(ss.cfg.tiles))
    frames = sorted({int(round(i * (n - 1) / (k - 1))) for i in range(k)})
    events = []
    for ev in ("contact", "separation"):
        rnd = Round(event=ev, round=0, grid_frames=frames)
        ss.ask_tile(ev, frames, trial, f"t{trial}_{ev}_toy", rnd)
        rnd.estimate, rnd.outcome = rnd.answer_frame, "final"
        events.append(EventResult(ev, rnd.answer_frame, [rnd],
                                  status="ok" if rnd.answer_frame is not None else "none"))
    return TrialResult(trial, seed, *events)


class ColourDetector(HandDetector):
    """The toy detector: pixels within `tol` of an RGB colour (tiny_clip draws the hand so)."""

    name = "toy-colour"
    needs_rgb = True

    def __init__(self, clip, hand: str = "auto", colour=(200, 160, 130), tol: int = 12):
        self.colour, self.tol = np.array(colour, dtype=np.int16), int(tol)

    def detect(self, rgb, index: int, pre=None) -> HandObservation:
        mask = np.all(np.abs(rgb.astype(np.int16) - self.colour) <= self.tol, axis=-1)
        c = mask_centroid(mask, 4)
        return HandObservation(mask=mask, centroid_px=c, score=1.0) if c is not None else HandObservation()

    def params(self) -> dict:
        return {"hands": self.name, "colour": [int(v) for v in self.colour], "tol": self.tol}


class SlowestTile(Backend):
    """The toy backend: the tile whose frame has the slowest hand (a speed-only judge)."""

    name = "toy-slowest"
    model = "slowest-tile"

    def bind(self, ctx) -> None:
        self.speed = np.asarray(ctx.track.speed, dtype=float)

    def complete(self, req) -> VLMReply:
        if req.kind != "tile":
            return VLMReply(text="yes")
        v = [self.speed[f] if np.isfinite(self.speed[f]) else np.inf for f in req.frames]
        return VLMReply(text=str(int(np.argmin(v)) + 1))


@pytest.fixture
def toys():
    METHODS.register(Method(name="toy-uniform", label="Toy uniform", run=_uniform_trial, config=MiddleConfig))
    register_detector("toy-colour", ColourDetector, "colour threshold")
    BACKENDS.register(BackendEntry(name="toy-slowest", label="slowest tile", run=lambda arg, spec, http: SlowestTile()))
    yield
    METHODS.unregister("toy-uniform")
    DETECTORS.unregister("toy-colour")
    BACKENDS.unregister("toy-slowest")


def test_toy_method_detector_and_backend_run_through_locate(toys, tmp_path, capsys):
    clip = tiny_clip(tmp_path / "clip", 3, frames=24)
    out = tmp_path / "out"
    rc = main(["locate", str(clip), "--out", str(out), "--method", "toy-uniform", "--set", "tiles=9",
               "--hands", "toy-colour", "--vlm", "toy-slowest", "--no-report", "--quiet"])
    assert rc == 0, capsys.readouterr()
    res = json.loads((out / "result.json").read_text())
    assert res["method"] == "toy-uniform" and res["vlm"] == "toy-slowest" and res["status"] == "ok"
    assert res["provenance"]["params"]["tiles"] == 9
    assert res["provenance"]["track"]["params"]["detector"]["hands"] == "toy-colour"
    grid = res["trials"][0]["rounds"][0]["grid_frames"]
    assert len(grid) == 9 and res["vlm_calls"] == 2
    speed = np.array([np.inf if v is None else v for v in res["speed"]])
    assert res["contact_frame"] == grid[int(np.argmin(speed[grid]))]     # the backend's answer, used


def test_toy_detector_runs_through_track(toys, tmp_path, capsys):
    clip = tiny_clip(tmp_path / "clip", 5, frames=16)
    assert main(["track", str(clip), "--out", str(tmp_path / "t"), "--hands", "toy-colour", "--no-cache"]) == 0
    tr = json.loads((tmp_path / "t" / "track.json").read_text())
    assert tr["params"]["detector"]["hands"] == "toy-colour" and all(tr["hand_detected"])


def test_toy_method_runs_through_evaluate(toys, tmp_path, capsys):
    tiny_clip(tmp_path / "d" / "a", 4, frames=24)
    rc = main(["evaluate", str(tmp_path / "d"), "--out", str(tmp_path / "ev"), "--methods", "toy-uniform,greedy",
               "--vlm", "sim", "--trials", "1", "--set", "tiles=6"])
    assert rc == 0, capsys.readouterr().err
    m = json.loads((tmp_path / "ev" / "metrics.json").read_text())
    toy = next(v for v in m["methods"].values() if v["method"] == "toy-uniform")
    assert toy["label"] == "Toy uniform (tiles=6)" and toy["params"]["tiles"] == 6


def test_set_is_checked_against_the_method(toys, tmp_path, capsys):
    clip = tiny_clip(tmp_path / "clip", 3)
    base = ["locate", str(clip), "--out", str(tmp_path / "o"), "--vlm", "sim", "--no-report", "--quiet"]
    for extra, says in ((["--method", "toy-uniform", "--set", "n_key=3"], "--set n_key: unknown option"),
                        (["--method", "toy-uniform", "--set", "tiles=40"], "tiles must be 2..16"),
                        (["--method", "toy-uniform", "--set", "tiles=many"], "--set tiles=many"),
                        (["--method", "tpivot", "--n-key", "3"], "--n-key: not an option of method tpivot"),
                        (["--set", "refine=false"], "--set refine: unknown option"),   # adaptive's, not fast's
                        (["--set", "fast_tiebreak=perhaps"], "expected true or false"),
                        (["--set", "novalue"], "expects key=value")):
        try:
            rc = main(base + extra)
        except SystemExit as e:          # argparse's own checks
            rc = e.code
        assert rc == 2, extra
        err = capsys.readouterr().err
        assert says in err and err.count("\n") == 1, err


def test_set_reaches_every_option_with_typed_values():
    from egoloc.commands._config import locate_config
    from egoloc.cli import build_parser

    a = build_parser().parse_args(["locate", "c", "--out", "o", "--sampling", "adaptive", "--set", "refine=no",
                                   "--set", "grid_span_s=0.8", "--set", "tile_width=none", "--set", "n_adj=3"])
    cfg = locate_config(a)
    assert cfg.refine is False and cfg.grid_span_s == 0.8 and cfg.tile_width is None and cfg.n_adj == 3
    assert cfg.to_dict()["refine"] is False
    # the flags and --set reach the same fields, defaults from the dataclasses
    b = build_parser().parse_args(["locate", "c", "--out", "o", "--grid", "3", "--no-feedback"])
    assert locate_config(b).n_adj == 3 and locate_config(b).feedback is False
    assert locate_config(build_parser().parse_args(["locate", "c", "--out", "o"])).to_dict() == LocateConfig().to_dict()


def test_entries_carry_what_the_special_cases_did():
    assert LocateConfig(method="egoloc-long-published").finds_all
    assert not LocateConfig(method="tpivot", interactions="all").finds_all
    assert LocateConfig(method="egoloc", interactions="all").finds_all
    assert METHODS.get("egoloc-2d").mode == "2d" and SAMPLINGS.get("fast").own_grid
    with pytest.raises(AttributeError):
        LocateConfig(method="greedy").n_adj        # greedy has no grid size
    assert LocateConfig(method="greedy").question_budget() == 2


def test_cli_defaults_and_help_come_from_the_configs(toys):
    from dataclasses import fields

    from egoloc.cli import build_parser
    from egoloc.evaluate.run import EvalOptions

    p = build_parser()
    sub = next(a for a in p._actions if a.__class__.__name__ == "_SubParsersAction").choices
    loc = {a.dest: a for a in sub["locate"]._actions}
    ev = {a.dest: a for a in sub["evaluate"]._actions}
    for name in ("method", "sampling", "trials", "seed", "hands", "mode", "object", "depth_model", "interactions"):
        assert loc[name].default == getattr(LocateConfig(), name), name
    assert ev["trials"].default == EvalOptions.trials and ev["seed"].default == EvalOptions.seed
    assert set(loc["method"].choices) == set(METHODS.names()) and "toy-uniform" in loc["method"].choices
    assert set(loc["sampling"].choices) == set(SAMPLINGS.names())
    from egoloc.commands.methods import listing

    helptext = listing()                                             # `egoloc methods`, --set's reference
    for e in [*METHODS.entries(), *SAMPLINGS.entries()]:
        for f in fields(e.config) if e.config else ():
            assert f"{f.name}={f.default}" in helptext, f.name      # every option, with its default
        assert e.name in helptext
    assert "toy-slowest" in helptext                                 # a registered backend is listed
    assert "egoloc methods" in loc["settings"].help                  # --set points there


def test_evaluate_set_checks_every_listed_method(tmp_path, capsys):
    tiny_clip(tmp_path / "d" / "a", 4)
    rc = main(["evaluate", str(tmp_path / "d"), "--out", str(tmp_path / "ev"), "--methods", "greedy,tpivot",
               "--vlm", "sim", "--set", "n_key=3"])
    err = capsys.readouterr().err
    assert rc == 2 and "--set n_key: unknown option of methods greedy, tpivot" in err and err.count("\n") == 1
