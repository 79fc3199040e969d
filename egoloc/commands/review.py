"""`egoloc review OUT`: check and correct a locate output in the browser; `--export DIR`: the
corrected set as annotated clips for `egoloc evaluate`."""
from __future__ import annotations

import argparse
import sys


def register(sub) -> None:
    p = sub.add_parser("review", help="review and correct results in the browser; --export them as annotations",
                       description="Serve a local page over a locate output (a batch or one result folder): "
                                   "the clips least certain first, the frames around contact and separation, "
                                   "keyboard corrections saved in each clip's review.json. With --export DIR, "
                                   "write the corrected set as clip directories with annotation.json instead.")
    p.add_argument("out", metavar="OUT", help="a locate output folder (OUT/<clip>/result.json or OUT/result.json)")
    p.add_argument("--port", type=int, default=0, help="port (default 0: a free one; the URL is printed)")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1: this machine only)")
    p.add_argument("--no-browser", action="store_true", help="do not open a browser; just print the URL")
    p.add_argument("--reviewer", default=None, metavar="NAME", help="name recorded in review.json (default: login name)")
    p.add_argument("--data", default=None, metavar="DIR",
                   help="where the clips are, when they moved since locate (found by clip name)")
    p.add_argument("--export", default=None, metavar="DIR",
                   help="write annotated clip directories (links to the original frames) and interactions.csv")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..errors import InputError
    from ..review.store import load_output, reviewer_name

    if not 0 <= args.port <= 65535:
        raise InputError(f"--port must be in 0..65535 (got {args.port})")
    if args.export is not None:
        from pathlib import Path

        from ..review.export import export

        items = load_output(args.out, args.data)
        rep = export(items, Path(args.out), args.export)
        for name, why in rep.skipped:
            print(f"review: skipped {name}: {why}", file=sys.stderr)
        print(f"exported {len(rep.clips)} clip(s) ({rep.reviewed} reviewed, {len(rep.clips) - rep.reviewed} as "
              f"found), {rep.interactions} interaction(s) into {rep.out}; list: {rep.out / 'interactions.csv'}")
        return 0
    from ..review.server import ReviewApp, serve

    app = ReviewApp(args.out, reviewer_name(args.reviewer), data=args.data)
    try:
        serve(app, args.host, args.port, open_browser=not args.no_browser)
    except OSError as e:
        raise InputError(f"cannot listen on {args.host}:{args.port} ({e.strerror or e})")
    return 0
