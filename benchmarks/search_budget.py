"""Every-interaction search on the named synthetic scenes: event F1@3 per hand and questions per
interaction (every VLM call of a recording / its true interactions, median over recordings) for
the perfect observer, the noisy observer (3 trials: 3 observer seeds) and the offline judge.

    python benchmarks/search_budget.py --seeds 5801 5802 5803 --out /tmp/sb

Each seed renders the five named scenes (`synth --scene NAME`: their own hands; 4-6 interactions
where the scene has no fixed plan), the third-person camera (`--view third`) and a plain
recording, both with 4-6 interactions by both hands; 160x120 at 15 FPS (the repeated scene keeps
its own 10 FPS). Prints one Markdown table.
"""
from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
from pathlib import Path

SETS = ("switch", "handover", "repeated", "lost", "fingertip", "third", "both")
ANSWERERS = {"perfect": ["sim:tau=0,lapse=0"],
             "noisy": [f"sim:tau=0.1,lapse=0.05,seed={k}" for k in range(3)],
             "offline judge": ["heuristic"]}


def egoloc(*args: str) -> None:
    subprocess.run([sys.executable, "-m", "egoloc", *args], check=True, stdout=subprocess.DEVNULL)


def render(out: Path, seeds: list[int]) -> Path:
    """One recording per seed and set: a named scene with its own plan keeps its hands and
    interactions; the others hold 4-6 interactions (both hands where the scene allows)."""
    from egoloc.synth.scenes import SCENES as NAMED

    data = out / "data"
    for s in seeds:
        for k, name in enumerate(SETS):
            d = data / f"{name}_s{s}"                  # clip names are unique within a set
            if d.exists():
                continue
            ns = NAMED.get(name)
            args = ["--interactions", str(4 + (s + k) % 3)] if ns is None or ns.plan is None else []
            args += ["--hand", "both"] if ns is None else []
            args += ["--view", "third"] if name == "third" else ["--scene", name] if ns else []
            args += [] if name == "repeated" else ["--fps", "15"]
            tmp = data / f".{name}_s{s}"
            egoloc("synth", str(tmp), "--clips", "1", "--seed", str(s * 10 + k), "--size", "160x120", *args)
            (tmp / "synth_0000").rename(d)
            tmp.rmdir()
    return data


def measure(out: Path, data: Path, vlm: str) -> list[dict]:
    ev = out / vlm.replace(":", "_").replace(",", "_").replace("=", "")
    clips = sorted(str(p) for p in data.glob("*_s*") if not p.name.startswith("."))
    egoloc("evaluate", *clips, "--out", str(ev), "--interactions", "all", "--methods", "egoloc",
           "--vlm", vlm, "--trials", "1", "--jobs", "2")
    m = json.loads((ev / "metrics.json").read_text())
    rows = []
    for run in sorted((ev / "runs" / "egoloc").glob("*.json")):
        r = json.loads(run.read_text())
        n_true = len(json.loads((Path(r["clip_path"]) / "annotation.json").read_text())["interactions"])
        rows.append({"calls": r["vlm_calls"], "true": n_true})
    return [m, rows]


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, nargs="+", required=True)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--render-only", action="store_true", help="render the sets and stop")
    a = ap.parse_args()
    data = render(a.out, a.seeds)
    if a.render_only:
        return 0
    print("| answerer | event F1@3 right | event F1@3 left | questions / interaction (median; min-max) |")
    print("|---|---|---|---|")
    for name, specs in ANSWERERS.items():
        f1r, f1l, q = [], [], []
        for spec in specs:
            m, rows = measure(a.out, data, spec)
            agg = _metrics(m)
            f1r.append(agg["right/event_F1@3"])
            f1l.append(agg["left/event_F1@3"])
            q += [r["calls"] / r["true"] for r in rows]
        print(f"| {name} | {statistics.mean(f1r):.3f} | {statistics.mean(f1l):.3f} | "
              f"{statistics.median(q):.2f} ({min(q):.2f}-{max(q):.2f}) |")
    return 0


def _metrics(m: dict) -> dict:
    """The pooled metrics (trial means) of the one method evaluated (metrics.json)."""
    e = m["methods"]["egoloc"]
    return {f"{h}/{k}": v["mean"] for h, per in e["per_hand"].items() for k, v in per.items()}


if __name__ == "__main__":
    raise SystemExit(main())
