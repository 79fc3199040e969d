"""`egoloc track CLIP --out DIR`: hand track and speed -> DIR/track.json and DIR/speed.png."""
from __future__ import annotations

import sys


def register(sub) -> None:
    p = sub.add_parser("track", help="hand detection, 3D (or 2D) hand motion and speed of one clip",
                       description="Writes DIR/track.json (hand positions, ego-motion, speed; unknown values "
                                   "are null) and DIR/speed.png.")
    p.add_argument("clip", metavar="CLIP", help="clip directory or video file")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder: track.json and speed.png")
    from ..hands import HAND_CHOICES, detector_spec, hands_help
    from ..localize.types import MODES

    p.add_argument("--hands", default="auto", type=detector_spec, metavar="SPEC", help=hands_help())
    p.add_argument("--mode", default=None, choices=MODES,
                   help="default: 3d with depth and intrinsics, else 2d")
    p.add_argument("--hand", default=HAND_CHOICES[0], choices=HAND_CHOICES,
                   help="which hand, from the wearer's view (auto: the one present and moving most consistently; "
                        "both: each hand's own curves under \"hands\" in track.json, the auto hand at the top level)")
    p.add_argument("--smoothing", type=int, default=None, metavar="FRAMES",
                   help="centred moving average of positions over this many frames (default: off)")
    p.add_argument("--no-compensation", action="store_true", help="skip ego-motion removal (ablation)")
    p.add_argument("--no-cache", action="store_true", help="recompute even if the stage cache has this track")
    p.add_argument("--depth", metavar="DIR", default=None, help="aligned uint16 depth PNGs for a plain video")
    p.add_argument("--intrinsics", metavar="FILE", default=None, help="JSON {fx, fy, cx, cy}")
    p.add_argument("--depth-model", metavar="hf:DIR", default=None,
                   help="Depth Anything pseudo-depth for RGB-only clips from a local directory (hf extra; implies 3d)")
    p.set_defaults(func=run)


def run(args) -> int:
    from pathlib import Path

    import numpy as np

    from ..runner import Progress
    from ..cache import atomic_write_json
    from ..clip import load_clip
    from ..errors import InputError
    from ..hands import check_spec
    from ..motion import compute_track
    from ..motion.pipeline import check_hand_mode
    from ..stages import speed_mode
    from ..motion.plot import speed_png

    if args.smoothing is not None and args.smoothing < 0:
        raise InputError(f"--smoothing must be a number of frames >= 0 (got {args.smoothing})")
    clip = load_clip(args.clip, depth_dir=args.depth, intrinsics=args.intrinsics)
    mode = speed_mode(clip, args.mode, args.depth_model)
    check_spec(args.hands)                 # local weights: fail fast, one line
    check_hand_mode(args.hand, mode)
    if args.depth_model:
        from ..motion.pseudodepth import check_options

        check_options(None, args.depth_model)
    out = Path(args.out)
    # locate's display: a bar on a terminal, plain lines (never a carriage return) elsewhere
    shown = Progress(1, quiet=args.quiet)
    stages = shown.for_clip(clip.name)
    stages.stage(f"track ({mode}, {clip.num_frames} frames, {clip.width}x{clip.height})")
    try:
        tr = compute_track(clip, hands=args.hands, mode=mode, hand=args.hand, smoothing=args.smoothing,
                           use_cache=not args.no_cache, progress=stages, compensate=not args.no_compensation,
                           depth_model=args.depth_model)
    except BaseException:
        shown.close()                    # the error message gets a line of its own
        raise
    shown.close(done=True)
    out.mkdir(parents=True, exist_ok=True)
    doc = tr.to_dict()
    doc["warnings"] = list(clip.warnings) + ([tr.error] if tr.error else [])
    if clip.color_files is not None:   # position i of every per-frame list is this colour file
        doc["frame_files"] = [clip.frame_name(i) for i in range(len(clip.color_files))]
    atomic_write_json(out / "track.json", doc)
    speed_png(tr, out / "speed.png", title=f"{clip.name}: hand speed ({tr.mode}, {tr.params.get('hands')})")
    v = tr.speed[np.isfinite(tr.speed)]
    det = float(np.mean(tr.hand_detected)) if tr.num_frames else 0.0
    summary = (f"{clip.name}: status {tr.status}, mode {tr.mode}, hand in {det:.0%} of {tr.num_frames} frames, "
               f"speed known in {v.size}/{tr.num_frames}")
    if v.size:
        summary += f", median {np.median(v):.3g} {tr.speed_unit}"
    if tr.cuts:
        summary += f", scene cuts at frames {', '.join(map(str, tr.cuts))}"
    print(summary)
    for w in doc["warnings"]:
        print(f"egoloc: warning: {clip.name}: {w}", file=sys.stderr)
    for h, ht in (tr.hands or {}).items():
        hv = ht.speed[np.isfinite(ht.speed)]
        print(f"  {h} hand: in {float(np.mean(ht.hand_detected)):.0%} of frames, speed known in {hv.size}/{tr.num_frames}")
    print(f"wrote {out / 'track.json'} and {out / 'speed.png'}")
    return 0
