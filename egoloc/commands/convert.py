"""`egoloc convert --from realsense|egopat3d SRC OUT`: other recording layouts -> clip format v1."""
from __future__ import annotations

import argparse
import math
import sys


def register(sub) -> None:
    p = sub.add_parser("convert", help="convert a RealSense recording or an EgoPAT3D-DT-style dataset to clips",
                       description="Convert a dataset layout (docs/datasets.md) into clip format v1 directories.")
    from ..adapters import ADAPTERS

    p.add_argument("--from", dest="fmt", required=True, choices=ADAPTERS.names(), help=ADAPTERS.help())
    p.add_argument("src", metavar="SRC", help="recording folder, folder of recordings, or dataset root")
    p.add_argument("out", metavar="OUT", help="output clip folder (one recording) or folder of clips")
    p.add_argument("--fps", type=float, default=None, help="frame rate when the source does not record it")
    p.add_argument("--intrinsics", default=None, help="camera file (JSON/YAML) overriding the source's")
    p.add_argument("--depth-scale", type=float, default=None, help="metres per depth unit (default: file, else 0.001)")
    p.add_argument("--annotations", default=None,
                   help=f"annotation table (csv/json/txt) for {', '.join(a.name for a in ADAPTERS if a.annotations)}")
    p.add_argument("--link", action="store_true", help="hard-link frames instead of copying where possible")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..adapters import convert
    from ..errors import InputError

    if args.fps is not None and not 0 < args.fps <= 1000:
        raise InputError(f"--fps must be in (0, 1000] (got {args.fps})")
    if args.depth_scale is not None and not (args.depth_scale > 0 and math.isfinite(args.depth_scale)):
        raise InputError(f"--depth-scale must be a positive finite number (got {args.depth_scale})")
    clips = convert(args.fmt, args.src, args.out, fps=args.fps, intrinsics=args.intrinsics,
                    depth_scale=args.depth_scale, annotations=args.annotations, link=args.link)
    for c in clips:
        depth = "depth" if c.has_depth else "no depth"
        print(f"{c.path}: {c.num_frames} frames {c.width}x{c.height} @ {c.fps:g} FPS, {depth}")
    if not args.quiet:
        print(f"converted {len(clips)} clip(s) into {args.out}", file=sys.stderr)
    return 0
