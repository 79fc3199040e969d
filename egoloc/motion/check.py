"""The motion stage's acceptance measurements (BENCHMARKS.md), reproducible:

    python -m egoloc.motion.check synth --out out/motion_check [--clips 3] [--size 320x240]
    python -m egoloc.motion.check real --png docs/tracks_real.png [DIR with video1..3.mp4]

    python -m egoloc.motion.check hands CLIP... [--hands masks|mediapipe] [--json FILE]

`synth` renders strong-ego-motion clips (or reuses them) and compares each track, made with the
clips' own masks, against gt/: median 3D hand position error, speed correlation, and the median
speed error with and without ego-motion compensation; and, for the 2D mode, the hand's error in
frame 0's image plane and the image-plane speed correlation. `real` runs MediaPipe in 2D mode on the
real demo clips and draws their tracks. `hands` tracks two-hand clips with `--hand both` and
their per-hand masks (masks_right/, masks_left/) and scores each hand against its own ground truth
(gt/hand_right_cam0.npy, gt/hand_left_cam0.npy, gt/speed_right.npy, gt/speed_left.npy): median
3D position error and speed correlation, per hand. Evaluation code: it reads gt/, the tracker never does.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def synth_metrics(path: Path) -> dict:
    from ..clip import load_clip
    from . import compute_track

    clip = load_clip(path)
    hand0 = np.load(path / "gt" / "hand_cam0.npy")
    speed = np.load(path / "gt" / "speed.npy")
    tr = compute_track(clip, use_cache=False)
    raw = compute_track(clip, use_cache=False, compensate=False)
    pos = np.linalg.norm(tr.hand_world - hand0, axis=1)
    pos_raw = np.linalg.norm(raw.hand_world - hand0, axis=1)
    ok = np.isfinite(tr.speed) & np.isfinite(speed)
    err = float(np.median(np.abs(tr.speed[ok] - speed[ok])))
    err_raw = float(np.median(np.abs(raw.speed[ok] - speed[ok])))
    # 2D mode: the hand in frame 0's image plane against the projection of gt/hand_cam0 (the
    # homography is exact only on the desk plane, so part of this error is the hand's parallax)
    t2 = compute_track(clip, use_cache=False, mode="2d")
    K = clip.intrinsics
    uv = np.stack([hand0[:, 0] / hand0[:, 2] * K.fx + K.cx, hand0[:, 1] / hand0[:, 2] * K.fy + K.cy], 1)
    sp2 = np.linalg.norm(np.diff(uv, axis=0), axis=1) * clip.fps
    sp2 = np.append(sp2, sp2[-1]) if len(sp2) else sp2
    ok2 = np.isfinite(t2.speed) & np.isfinite(sp2)
    return {"clip": path.name, "frames": clip.num_frames, "size": [clip.width, clip.height],
            "pos2d_err_median_px": float(np.nanmedian(np.linalg.norm(t2.hand_plane - uv, axis=1))),
            "speed2d_corr": float(np.corrcoef(t2.speed[ok2], sp2[ok2])[0, 1]),
            "pos_err_median_m": float(np.nanmedian(pos)), "pos_err_p90_m": float(np.nanpercentile(pos, 90)),
            "pos_err_median_uncompensated_m": float(np.nanmedian(pos_raw)),
            "speed_corr": float(np.corrcoef(tr.speed[ok], speed[ok])[0, 1]),
            "speed_corr_uncompensated": float(np.corrcoef(raw.speed[ok], speed[ok])[0, 1]),
            "speed_err_median": err, "speed_err_median_uncompensated": err_raw,
            "compensation_gain": err_raw / max(err, 1e-12),
            "registration": tr.diagnostics.get("registration", {}).get("counts"),
            "track_s": tr.diagnostics["times_s"]["total"]}


def run_synth(args) -> int:
    from ..synth import render_clip
    from ..synth.dataset import DEFAULT_VERSION

    out = Path(args.out)
    w, h = (int(x) for x in args.size.split("x"))
    rows = []
    for k in range(args.clips):   # the synth version in the name: a clip of another version is not reused
        p = out / f"strong_{w}x{h}_seed{args.seed + k}_v{DEFAULT_VERSION}"
        if not (p / "gt" / "speed.npy").exists():
            print(f"rendering {p.name} ...", file=sys.stderr)
            render_clip(p, size=(w, h), seed=args.seed + k, ego_motion="strong")
        r = synth_metrics(p)
        rows.append(r)
        print(f"{r['clip']}: position error median {r['pos_err_median_m'] * 100:.2f} cm (uncompensated "
              f"{r['pos_err_median_uncompensated_m'] * 100:.2f}), speed corr {r['speed_corr']:.3f} (uncompensated "
              f"{r['speed_corr_uncompensated']:.3f}), median speed error {r['speed_err_median']:.3f} vs "
              f"{r['speed_err_median_uncompensated']:.3f} m/s: {r['compensation_gain']:.1f}x; 2d mode: "
              f"{r['pos2d_err_median_px']:.1f} px, speed corr {r['speed2d_corr']:.3f}")
    summary = {k: float(np.median([r[k] for r in rows])) for k in
               ("pos_err_median_m", "speed_corr", "compensation_gain", "pos2d_err_median_px", "speed2d_corr")}
    print("median over clips: " + ", ".join(f"{k} {v:.4g}" for k, v in summary.items()))
    (out / "motion_check.json").write_text(json.dumps({"clips": rows, "median": summary}, indent=2))
    return 0


HAND_GT = {h: (f"hand_{h}_cam0.npy", f"speed_{h}.npy") for h in ("right", "left")}


def hands_metrics(path: Path, hands: str = "masks") -> dict:
    """Per-hand 3D accuracy of a `--hand both` track, with the clip's per-hand masks (`hands`
    "masks") or a detector's hands ("mediapipe": scored where it found the hand)."""
    from ..clip import load_clip
    from . import compute_track

    clip = load_clip(path)
    tr = compute_track(clip, hands=hands, hand="both", use_cache=False)
    out: dict = {"clip": Path(path).name, "hands": hands, "frames": clip.num_frames, "auto_hand": tr.diagnostics.get("hand"),
                 "cuts": tr.cuts, "track_s": tr.diagnostics["times_s"]["total"]}
    for h, (pos_f, speed_f) in HAND_GT.items():
        gt_pos, gt_speed = np.load(path / "gt" / pos_f), np.load(path / "gt" / speed_f)
        ht = tr.hands[h]
        err = np.linalg.norm(ht.hand_world - gt_pos, axis=1)
        ok = np.isfinite(ht.speed) & np.isfinite(gt_speed)
        # the true speed's spread beside the correlation: for a hand that stays still (a few mm
        # of sway over the clip) the correlation compares noise with noise, and the median
        # speed error is the figure that says how close the track is
        out[h] = {"detected": float(ht.hand_detected.mean()), "status": ht.status,
                  "pos_err_median_m": float(np.nanmedian(err)) if np.isfinite(err).any() else None,
                  "speed_corr": float(np.corrcoef(ht.speed[ok], gt_speed[ok])[0, 1]) if ok.sum() > 2 else None,
                  "true_speed_std_m_s": float(np.std(gt_speed[ok])) if ok.any() else None,
                  "speed_err_median_m_s": float(np.median(np.abs(ht.speed[ok] - gt_speed[ok]))) if ok.any() else None}
    return out


def _cm(x) -> str:
    return "n/a" if x is None else f"{x * 100:.2f} cm"


def _cms(x) -> str:
    return "n/a" if x is None else f"{x * 100:.1f} cm/s"


def _num(x) -> str:
    return "n/a" if x is None else f"{x:.3f}"


def run_hands(args) -> int:
    rows = []
    for p in args.clips:
        r = hands_metrics(Path(p), args.hands)
        rows.append(r)
        print(f"{r['clip']}: " + "; ".join(
            f"{h} hand in {r[h]['detected']:.0%} of frames, position error median "
            f"{_cm(r[h]['pos_err_median_m'])}, speed corr {_num(r[h]['speed_corr'])} (true speed std "
            f"{_cms(r[h]['true_speed_std_m_s'])}, median speed error {_cms(r[h]['speed_err_median_m_s'])})"
            for h in HAND_GT))
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2))
    return 0


def run_real(args) -> int:
    from ..clip import load_clip
    from . import compute_track
    from .plot import tracks_sheet

    root = Path(args.dir)
    items = []
    for p in sorted(root.glob("*.mp4")):
        clip = load_clip(p)
        tr = compute_track(clip, hands="mediapipe", mode="2d")
        d = tr.diagnostics
        print(f"{p.stem}: hand in {tr.hand_detected.mean():.1%} of {tr.num_frames} frames "
              f"({int(tr.hand_detected.sum())}), chosen hand {d.get('hand')}, "
              f"2D registration failures {len(d.get('planar', {}).get('failed_frames', []))}, "
              f"track {d['times_s']['total']:.1f} s")
        items.append((p.stem, clip, tr))
    if not items:
        print(f"no .mp4 clips in {root}", file=sys.stderr)
        return 2
    tracks_sheet(items, args.png)
    print(f"wrote {args.png}")
    return 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m egoloc.motion.check")
    sub = p.add_subparsers(dest="what", required=True)
    s = sub.add_parser("synth")
    s.add_argument("--out", default="out/motion_check")
    s.add_argument("--clips", type=int, default=3)
    s.add_argument("--seed", type=int, default=1)
    s.add_argument("--size", default="320x240")
    s.set_defaults(func=run_synth)
    r = sub.add_parser("real")
    r.add_argument("dir", nargs="?", default=str(Path(__file__).resolve().parents[3] / "shared" / "data" / "egoloc-demo"))
    r.add_argument("--png", default="docs/tracks_real.png")
    r.set_defaults(func=run_real)
    h = sub.add_parser("hands")
    h.add_argument("clips", nargs="+", metavar="CLIP")
    h.add_argument("--json", default=None, metavar="FILE")
    h.add_argument("--hands", default="masks", choices=["masks", "mediapipe"])
    h.set_defaults(func=run_hands)
    args = p.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
