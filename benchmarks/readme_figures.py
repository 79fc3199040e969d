"""Re-run every command of the README's results section and print its tables.

    python benchmarks/readme_figures.py OUT [--demo-clips DIR] [--only demo,real,synth,joined,bench]

The README's figures are what these commands print on the day they were run: run this, paste the
tables, and write the date and the machine next to them. `--demo-clips` defaults to the shared
demo folder beside the repository (the real-clip and joined-recording parts are skipped without it).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
EGOLOC = [sys.executable, "-m", "egoloc"]
PARTS = ("demo", "real", "synth", "joined", "bench")
# (set, --vlm, label, evaluate arguments): the README's synthetic table, row by row
SYNTH_RUNS = [
    ("fast", ["--methods", "egoloc,tpivot,greedy"]),
    ("adaptive", ["--methods", "egoloc", "--sampling", "adaptive"]),
    ("paper", ["--methods", "egoloc", "--sampling", "paper"]),
]
LABELS = {"egoloc": "EgoLoc", "tpivot": "T-PIVOT", "greedy": "Greedy VLM"}
SAMPLING = {"fast": " (fast, default)", "adaptive": " (adaptive)", "paper": " (paper sampling)"}


PEAK_MB: list[float] = []     # peak RSS of the last command run


def run(args: list[str]) -> float:
    """Run one command (output hidden unless it fails); returns its wall seconds and records its
    peak RSS in PEAK_MB."""
    t = time.perf_counter()
    with open(os.devnull, "w") as null:
        p = subprocess.Popen(args, stdout=null, stderr=subprocess.PIPE, text=True)
        _, status, usage = os.wait4(p.pid, 0)
        err = p.stderr.read()
        p.stderr.close()
    wall = time.perf_counter() - t
    code = os.waitstatus_to_exitcode(status)
    if code != 0:
        sys.exit(f"failed ({code}): {' '.join(map(str, args))}\n{err[-2000:]}")
    PEAK_MB[:] = [usage.ru_maxrss / 1024.0]
    return wall


def demo(out: Path) -> None:
    wall = run([*EGOLOC, "demo", "--out", str(out / "demo")])
    again = run([*EGOLOC, "demo", "--out", str(out / "demo")])
    r = json.loads((out / "demo" / "result.json").read_text())
    print(f"demo: contact {r['contact_frame']}, separation {r['separation_frame']}, "
          f"{r['vlm_calls']} judge calls; {wall:.1f} s wall the first time, {again:.1f} s when cached\n")


def real(out: Path, clips: Path) -> None:
    print("| clip | frames | size | contact | separation | questions | wall |\n|---|---|---|---|---|---|---|")
    for name in ("video1", "video2", "video3"):
        d = out / name
        wall = run([*EGOLOC, "locate", str(clips / f"{name}.mp4"), "--out", str(d), "--quiet"])
        r = json.loads((d / "result.json").read_text())
        size = _video_size(clips / f"{name}.mp4")
        print(f"| {name} | {r['num_frames']} | {size} | {r['contact_frame']} ({r['contact_time_s']:.2f} s) | "
              f"{r['separation_frame']} ({r['separation_time_s']:.2f} s) | {r['vlm_calls']} | {wall:.1f} s |")
    print()


def _video_size(path: Path) -> str:
    import av

    with av.open(str(path)) as c:
        s = c.streams.video[0]
        return f"{s.codec_context.width}x{s.codec_context.height}"


def synth(out: Path) -> None:
    rows = []
    for fps in (30, 5):
        data = out / f"s{fps}"
        if not (data / "done").exists():
            run([*EGOLOC, "synth", str(data), "--clips", "6", "--fps", str(fps), "--size", "160x120", "--seed", "1"])
            (data / "done").write_text("")
        for vlm, shown in (("heuristic", "heuristic"), ("sim", "sim (SIMULATED)")):
            for sampling, extra in SYNTH_RUNS:
                if fps == 5 and sampling == "paper":
                    continue
                e = out / f"e{fps}_{vlm}_{sampling}"
                run([*EGOLOC, "evaluate", str(data), "--out", str(e), "--vlm", vlm, "--trials", "3", *extra])
                metrics = json.loads((e / "metrics.json").read_text())
                for key, m in metrics["methods"].items():
                    method = m.get("method", key)
                    label = LABELS.get(method, m.get("label", key)) + (SAMPLING[sampling] if method == "egoloc" else "")
                    q = (m.get("cost_per_video") or {}).get("questions_mean")
                    rows.append(f"| {fps} FPS | {shown} | {label} | {m['SR@1']['mean']:.3f} | {m['SR@3']['mean']:.3f} | "
                                f"{m['MAE']['mean']:.2f} | {q if q is None else f'{q:.1f}'} |")
    print("| set | `--vlm` | method | SR@1 | SR@3 | MAE (frames) | questions/video |\n"
          "|---|---|---|---|---|---|---|")
    print("\n".join(rows) + "\n")


def joined(out: Path, clips: Path) -> None:
    sys.path.insert(0, str(ROOT))
    from benchmarks.videos import join_videos

    video = out / "joined.mp4"
    cuts = join_videos([clips / "video2.mp4", clips / "video3.mp4", clips / "video1.mp4"], video)
    wall = run([*EGOLOC, "locate", str(video), "--out", str(out / "joined"), "--interactions", "all", "--quiet"])
    r = json.loads((out / "joined" / "result.json").read_text())
    inter = r.get("interactions") or []
    shown = ", ".join(f"{i.get('hand')} {i.get('contact_frame')}-{i.get('separation_frame')} ({i.get('status')})"
                      for i in inter)
    print(f"joined: scene starts {cuts}; {len(inter)} interactions: {shown}; {r['vlm_calls']} questions, "
          f"{wall:.1f} s wall, peak RSS {PEAK_MB[0]:.0f} MB\n")


def bench(out: Path) -> None:
    run([*EGOLOC, "bench", "--out", str(out / "bench"), "--repeat", "3"])
    b = json.loads((out / "bench" / "bench.json").read_text())
    print("bench:", json.dumps({k: v for k, v in b.items() if not isinstance(v, (dict, list))}), "\n")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--demo-clips", type=Path, default=ROOT.parent / "shared" / "data" / "egoloc-demo")
    ap.add_argument("--only", default=",".join(PARTS))
    a = ap.parse_args()
    a.out.mkdir(parents=True, exist_ok=True)
    os.environ.setdefault("EGOLOC_CACHE", str(a.out / "cache"))
    parts = a.only.split(",")
    have_clips = (a.demo_clips / "video1.mp4").exists()
    print(f"load average at start: {os.getloadavg()[0]:.1f}\n")
    for p in parts:
        if p in ("real", "joined") and not have_clips:
            print(f"{p}: skipped ({a.demo_clips} not found)\n")
            continue
        fn = globals()[p]
        fn(a.out, a.demo_clips) if p in ("real", "joined") else fn(a.out)
    print(f"load average at end: {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
