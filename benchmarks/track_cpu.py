"""CPU seconds of the track stage by thread, on a clip already rendered or recorded
(docs/benchmarks-archive.md, the 3D registration's per-frame part beside the detector).

    python benchmarks/track_cpu.py CLIP [--threads 1] [--runs 3] [--mode 3d]

Tracks CLIP `--runs` times with no cache and prints the min and median of the process's CPU
seconds, each stage thread's own CPU seconds (read, detect, register: `thread_time`) and the wall
time. On a shared machine CPU seconds, not wall time, say what the code costs. Run it with the
code before and after a change, back to back (PYTHONPATH=TREE for another tree).
"""
from __future__ import annotations

import argparse
import os
import time


def main(argv=None) -> int:
    from egoloc.clip import load_clip
    from egoloc.motion import compute_track

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("clip")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--runs", type=int, default=3)
    p.add_argument("--mode", default="3d")
    a = p.parse_args(argv)
    clip = load_clip(a.clip)
    rows = []
    for _ in range(max(1, a.runs)):
        t0, c0 = time.perf_counter(), time.process_time()
        tr = compute_track(clip, use_cache=False, threads=a.threads, mode=a.mode)
        st = tr.diagnostics["times_s"]
        rows.append({"cpu": time.process_time() - c0, "read": st["read_cpu"], "detect": st["detect_cpu"],
                     "register": st["register_cpu"], "wall": time.perf_counter() - t0})
    out = []
    for k in ("cpu", "read", "detect", "register", "wall"):
        v = sorted(r[k] for r in rows)
        out.append(f"{k}: min {v[0]:.3f} med {v[len(v) // 2]:.3f}")
    print("; ".join(out) + f"; load {os.getloadavg()[0]:.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
