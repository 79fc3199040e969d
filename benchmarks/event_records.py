"""Per-event records of many trials on annotated clips: every grid shown, its answer and the
outcome, beside the truth -- what a sampling's misses are made of, which `egoloc evaluate`'s
per-video rows do not keep.

    python benchmarks/event_records.py DATA OUT.jsonl [--method egoloc] [--sampling fast]
        [--vlm sim:tau=0.1,lapse=0.05] [--trials 20]

DATA is a folder of clips with annotation.json (`egoloc synth`). Trial k uses the same seed as
`egoloc evaluate`'s trial k (seed 0), so the first trials reproduce an evaluate run exactly. One
JSON line per (clip, trial, event): the truth, the estimate and its error, the questions asked
for that event, and its rounds (grid frames, answered frame, "none", outcome). A summary (SR@1,
SR@3, questions per video median and mean) is printed at the end.
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
from collections import defaultdict
from pathlib import Path


def records(clip_dir: Path, method: str, sampling: str, vlm: str, trials: int) -> list[dict]:
    from egoloc.localize import LocateConfig, locate
    from egoloc.stages import client_for

    truth = json.loads((clip_dir / "annotation.json").read_text())
    cfg = LocateConfig(method=method, vlm=vlm, trials=trials, seed=0, save_artifacts=False, sampling=sampling)
    res = locate(clip_dir, None, cfg, client=client_for(cfg.vlm))
    out = []
    for t in res.trials:
        for ev in ("contact", "separation"):
            gt, est = int(truth[f"{ev}_frame"]), getattr(t, f"{ev}_frame")
            rounds = [r for r in t.rounds if r.event == ev]
            out.append({"clip": clip_dir.name, "trial": t.trial, "event": ev, "truth": gt, "estimate": est,
                        "error": None if est is None else est - gt,
                        "questions": sum(1 for r in rounds if r.grid_frames)
                        + sum(1 for r in rounds if r.asked_discriminator),
                        "rounds": [{"frames": list(r.grid_frames), "answer": r.answer_frame, "none": r.answer_none,
                                    "state": r.vlm_verdict, "outcome": r.outcome} for r in rounds]})
    return out


def summary(rows: list[dict]) -> str:
    hit = lambda r, g: r["error"] is not None and abs(r["error"]) <= g   # noqa: E731
    per_video: dict[tuple, int] = defaultdict(int)
    for r in rows:
        per_video[(r["clip"], r["trial"])] += r["questions"]
    q = list(per_video.values())
    return (f"{len(rows)} events: SR@1 {sum(hit(r, 1) for r in rows) / len(rows):.3f}, SR@3 "
            f"{sum(hit(r, 3) for r in rows) / len(rows):.3f}, questions per video median {statistics.median(q):g}, "
            f"mean {statistics.fmean(q):.2f}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data")
    ap.add_argument("out")
    ap.add_argument("--method", default="egoloc")
    ap.add_argument("--sampling", default="fast")
    ap.add_argument("--vlm", default="sim:tau=0.1,lapse=0.05")
    ap.add_argument("--trials", type=int, default=20)
    args = ap.parse_args(argv)
    clips = sorted(p for p in Path(args.data).iterdir() if (p / "annotation.json").is_file()) \
        if Path(args.data).is_dir() else []
    if not clips:
        print(f"event_records: no annotated clip in {args.data}", file=sys.stderr)
        return 2
    rows: list[dict] = []
    with open(args.out, "w") as fh:
        for c in clips:
            for r in records(c, args.method, args.sampling, args.vlm, args.trials):
                fh.write(json.dumps(r) + "\n")
                rows.append(r)
    print(summary(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
