"""`egoloc synth OUT --clips N ...`: render a synthetic RGB-D egocentric benchmark."""
from __future__ import annotations

import sys

from ..errors import InputError
from ..localize.types import MAX_SEED
from ._args import bounded_int, check_fps, size

MAX_CLIPS = 10_000      # clip folders are numbered synth_0000 .. synth_9999


def register(sub) -> None:
    p = sub.add_parser("synth", help="render synthetic RGB-D egocentric clips with exact ground truth",
                       description="Render N synthetic clips (format v1) into OUT/synth_0000, OUT/synth_0001, ...")
    p.add_argument("out", metavar="OUT", help="output folder")
    p.add_argument("--clips", type=bounded_int(1, MAX_CLIPS), required=True, metavar="N",
                   help=f"number of clips (1..{MAX_CLIPS})")
    p.add_argument("--seed", type=bounded_int(0, MAX_SEED), default=0, metavar="S",
                   help=f"dataset seed, 0..{MAX_SEED} (clip k uses seed*1000+k)")
    p.add_argument("--fps", type=float, default=30.0, help="frame rate (30: ~3.5 s clips; below 15: ~6 s clips)")
    p.add_argument("--clutter", choices=["low", "medium", "high"], default="low",
                   help="objects on the desk: low 1, medium 3, high 6 (target included)")
    p.add_argument("--ego-motion", choices=["none", "mild", "strong"], default="mild", help="head motion")
    p.add_argument("--size", type=size, default=(640, 480), metavar="WxH", help="image size (default 640x480)")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="clip length in seconds")
    p.add_argument("--interactions", type=int, default=None, metavar="K",
                   help="interactions per clip, in sequence with idle stretches and non-contact motions "
                        "(default 1; more than 1 uses the layout of synth version 3)")
    p.add_argument("--hand", choices=["right", "left", "both"], default=None,
                   help="the hand(s) that act (default right; left or both use the layout of synth version 3)")
    from ..synth.scenes import SCENES, VIEWS

    p.add_argument("--scene", choices=list(SCENES), default=None, metavar="NAME",
                   help="a named scene that reproduces a case of real footage (docs/formats-synth.md): "
                        + "; ".join(f"{s.name}: {s.about}" for s in SCENES.values()))
    p.add_argument("--view", choices=list(VIEWS), default="ego",
                   help="ego: a head-mounted camera (default); third: a still camera across the desk, "
                        "the hands small and far")
    p.add_argument("--synth-version", type=int, choices=[2, 3, 4], default=None, metavar="V",
                   help="generator version: 4 (default) = hands a hand detector sees, any interactions and "
                        "hands; 2 = the older hand, one right-hand interaction; 3 = the older hand, several "
                        "interactions, one hand or both (2 and 3 reproduce earlier clips byte for byte)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace existing clip folders even when they hold files synth did not write "
                        "(default: refuse, exit status 2)")
    p.set_defaults(func=run)


def run(args) -> int:
    if args.fps is not None:
        check_fps(args.fps)
    if args.duration is not None and not (1.5 <= args.duration <= 600):
        raise InputError(f"--duration must be in [1.5, 600] seconds (got {args.duration})")
    from ..synth.dataset import MAX_INTERACTIONS

    if args.interactions is not None and not 1 <= args.interactions <= MAX_INTERACTIONS:
        raise InputError(f"--interactions must be in 1..{MAX_INTERACTIONS} (got {args.interactions})")
    from pathlib import Path

    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a folder")
    from ..synth import make_dataset

    def progress(k, n, p):
        if not args.quiet:
            print(f"synth: {k}/{n} {p}", file=sys.stderr, flush=True)

    paths = make_dataset(out, args.clips, seed=args.seed, fps=args.fps, clutter=args.clutter,
                         ego_motion=args.ego_motion, size=args.size, duration_s=args.duration,
                         interactions=args.interactions, hand=args.hand, version=args.synth_version, progress=progress,
                         overwrite=args.overwrite, scene=args.scene, view=args.view)
    import json

    for p in paths:
        a = json.loads((p / "annotation.json").read_text())
        n = len(list((p / "color").iterdir()))
        if "interactions" in a:
            ev = ", ".join(f"{e['hand']} {e['contact_frame']}-{e['separation_frame']}" for e in a["interactions"])
            print(f"{p.name}: {n} frames, {len(a['interactions'])} interactions: {ev}")
        else:
            print(f"{p.name}: {n} frames, contact {a['contact_frame']}, separation {a['separation_frame']}")
    return 0
