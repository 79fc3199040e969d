"""The `--interactions one` golden runs: their clip, their settings, and how a result is compared
with tests/data/locate_one_golden.json.

Run ``python -m tests.golden_one`` from the repository root to regenerate the golden file after
an intended change of behaviour (say so in the commit message).

Why tolerances: the golden clip is rendered and tracked with Open3D and numpy, whose SIMD paths
differ between CPUs in the last bits; the simulated observer then draws its noise for other
grids. The decisions are compared, not the float bits: the status exactly, every found frame
within FRAME_TOL frames, the questions asked per event type within CALLS_TOL.
"""
from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path

GOLDEN = Path(__file__).parent / "data" / "locate_one_golden.json"

#: frames a found contact / separation may move between CPUs, per golden run. The offline judge
#: decides from geometry and moves at most a frame; the simulated observer (tau 0.1 s = 3 frames
#: at 30 FPS, 5 % lapses) re-draws its noise once a grid differs, so its answers may move by a
#: few tau: measured 7 (sim) and 8 (tpivot) frames apart between an AMD EPYC and an Intel Xeon.
FRAME_TOL = {"heuristic": 2, "sim": 12, "tpivot": 12}
#: questions a run may ask more or fewer per event type (contact, separation)
CALLS_TOL = 2


def configs():
    from egoloc.localize import LocateConfig

    return {"sim": LocateConfig(vlm="sim:tau=0.1,lapse=0.05", trials=2),
            "heuristic": LocateConfig(vlm="heuristic", interactions="one"),
            "tpivot": LocateConfig(method="tpivot", vlm="sim:tau=0.1,lapse=0.05")}


def render(root: Path) -> Path:
    """The golden clip (synth version 2, seed 0, 160x120), in `root`/clip: the clip's name enters
    the observer's draws, so it is always `clip`."""
    from egoloc.synth import render_clip

    return render_clip(Path(root) / "clip", seed=0, version=2, size=(160, 120))


def strip(d):
    """A result without what differs from run to run (timings, paths)."""
    if isinstance(d, dict):
        return {k: strip(v) for k, v in d.items() if k not in ("timings", "latency_s", "clip_path")}
    if isinstance(d, list):
        return [strip(v) for v in d]
    return d


def run(clip: Path, out: Path, name: str, cfg) -> dict:
    """One golden run with its own empty cache; the result as JSON would hold it."""
    import os

    from egoloc.evaluate.truth import annotator
    from egoloc.localize import locate_clip

    old = os.environ.get("EGOLOC_CACHE")
    os.environ["EGOLOC_CACHE"] = str(out / f"cache-{name}")
    try:
        res = locate_clip(clip, out / name, cfg, annotate=annotator(clip))
    finally:
        if old is None:
            os.environ.pop("EGOLOC_CACHE", None)
        else:
            os.environ["EGOLOC_CACHE"] = old
        shutil.rmtree(out / f"cache-{name}", ignore_errors=True)
    return json.loads(json.dumps(strip(res), sort_keys=True))


def calls_by_event(res: dict) -> dict[str, int]:
    """Questions asked per event type over every trial (each round is one question, plus its
    check when the round carries a VLM verdict)."""
    n = {"contact": 0, "separation": 0}
    for t in res["trials"]:
        for r in t["rounds"]:
            n[r["event"]] += 1 + (r.get("vlm_verdict") is not None)
    return n


def decisions(res: dict) -> list:
    """Every decision of a result: the status, the found frames, and each round's grid, answer,
    estimate and verdicts. Two runs with equal decisions asked the same questions and concluded
    the same, whatever their float bits."""
    keys = ("event", "grid_frames", "answer_frame", "estimate", "accepted", "vlm_verdict", "speed_verdict")
    return [res["status"], res.get("contact_frame"), res.get("separation_frame"),
            [[t.get("contact_frame"), t.get("separation_frame"), [[r.get(k) for k in keys] for r in t["rounds"]]]
             for t in res.get("trials", [])]]


def differences(name: str, got: dict, want: dict) -> list[str]:
    """What makes `got` another decision than `want` (empty: the same decisions)."""
    tol = FRAME_TOL[name]
    out = []
    for k in ("status", "method", "mode", "num_frames", "fps", "speed_unit", "simulated", "schema_version"):
        if got.get(k) != want.get(k):
            out.append(f"{k}: {got.get(k)!r} != {want.get(k)!r}")
    pairs = [("", got, want)] + [(f"trial {i} ", g, w) for i, (g, w) in enumerate(zip(got["trials"], want["trials"]))]
    if len(got["trials"]) != len(want["trials"]):
        out.append(f"trials: {len(got['trials'])} != {len(want['trials'])}")
    for where, g, w in pairs:
        for ev in ("contact", "separation"):
            a, b = g.get(f"{ev}_frame"), w.get(f"{ev}_frame")
            if (a is None) != (b is None) or (a is not None and abs(a - b) > tol):
                out.append(f"{where}{ev}_frame: {a} vs {b} (tolerance {tol})")
            if where and g.get(f"{ev}_status") != w.get(f"{ev}_status"):
                out.append(f"{where}{ev}_status: {g.get(f'{ev}_status')} != {w.get(f'{ev}_status')}")
    cg, cw = calls_by_event(got), calls_by_event(want)
    for ev in cg:
        if abs(cg[ev] - cw[ev]) > CALLS_TOL:
            out.append(f"{ev} questions: {cg[ev]} vs {cw[ev]} (tolerance {CALLS_TOL})")
    return out


def main() -> None:
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        clip = render(d)
        golden = {}
        for name, cfg in configs().items():
            res = run(clip, d, name, cfg)
            res.pop("schema_version", None)
            golden[name] = res
            print(f"{name}: {res['status']} contact {res['contact_frame']} separation {res['separation_frame']} "
                  f"questions {calls_by_event(res)}")
    GOLDEN.write_text(json.dumps(golden, indent=1, sort_keys=True) + "\n")
    print(f"wrote {GOLDEN}")


if __name__ == "__main__":
    main()
