"""`egoloc evaluate DATA --out DIR`: the paper's comparison (Table I) and ablations on annotated clips."""
from __future__ import annotations

import argparse
import sys

DEFAULT_METHODS = "egoloc,tpivot,greedy,egoloc-2d"


def register(sub) -> None:
    p = sub.add_parser("evaluate", help="score methods on annotated clips (SR, MAE, MoF, IoU; Table I)",
                       description="Run several methods over annotated clips for K trials and write "
                                   "DIR/per_video.csv, DIR/metrics.json and DIR/metrics.md.")
    p.add_argument("data", metavar="DATA", nargs="+", help="folder of clips, clip(s), or a list file (.txt)")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--methods", default=DEFAULT_METHODS, help=f"comma list (default {DEFAULT_METHODS})")
    p.add_argument("--vlm", default=None, metavar="SPEC", help="backend for every method (default: as locate)")
    p.add_argument("--trials", type=int, default=5, metavar="K", help="trials per clip (default 5)")
    p.add_argument("--seed", type=int, default=0, help="trial k uses seed S+k (default 0)")
    p.add_argument("--grid", default="2", metavar="N[,N..]", help="N_adj (2..4); a list gives one row per value")
    p.add_argument("--sampling", default=None, choices=["adaptive", "paper", "fast"],
                   help="EgoLoc sampling/feedback (default fast: 2 questions per event; adaptive; paper = the "
                        "paper's Sec. III-D/E as written)")
    p.add_argument("--object", default=None, metavar="TEXT", help="name the target in the prompts")
    p.add_argument("--n-key", type=int, default=None, help="EgoLoc keyframes N_key (default 4)")
    p.add_argument("--mu-vel", type=float, default=None, help="speed discriminator threshold (default 0.3)")
    p.add_argument("--no-feedback", action="store_true", help="EgoLoc without closed-loop feedback")
    p.add_argument("--no-vlm-discriminator", action="store_true", help="feedback without the VLM discriminator")
    p.add_argument("--no-speed-discriminator", action="store_true", help="feedback without the speed discriminator")
    p.add_argument("--discriminator-table", action="store_true",
                   help="EgoLoc rows with both, speed-only, VLM-only and no discriminators (paper Table III)")
    p.add_argument("--hands", default=None, type=_hands, metavar="auto|mediapipe|masks",
                   help="hand detector for every method (default auto: the clip's masks/ when present, else "
                        "MediaPipe); mediapipe measures the detector users run on clips without masks")
    p.add_argument("--tpivot-iterations", type=int, default=None, help="T-PIVOT iterations (default 4)")
    p.add_argument("--interactions", choices=["one", "all"], default="one",
                   help="one: the first interaction per clip, the paper's metrics (default); all: every "
                        "interaction of both hands, event P/R/F1 and interaction F1 (docs/metrics.md)")
    p.add_argument("--recall-gamma", type=int, default=3, help="tolerance for grid recall (default 3 frames)")
    p.add_argument("--jobs", type=int, default=1, metavar="N", help="worker processes (default 1: in order)")
    p.add_argument("--no-resume", action="store_true", help="recompute jobs already saved under DIR/runs")
    p.add_argument("--executor", choices=["local", "ray"], default="local",
                   help="run the (clip, method) jobs locally or as Ray tasks (same outputs)")
    p.add_argument("--ray-address", default=None, metavar="ADDR",
                   help="an existing Ray cluster (default: $RAY_ADDRESS, else a private local instance)")
    p.set_defaults(func=run)


def _hands(s: str) -> str:
    from .locate import _hands_spec

    return _hands_spec(s)


def _grids(text: str) -> list[int]:
    from ..errors import InputError

    try:
        vals = [int(t) for t in text.split(",") if t.strip()]
    except ValueError:
        raise InputError(f"--grid must be N or a comma list like 2,3,4 (got {text!r})")
    if not vals:
        raise InputError("--grid is empty")
    return vals


def run(args: argparse.Namespace) -> int:
    from ..errors import InputError
    from ..evaluate.run import EvalOptions, evaluate, render_markdown

    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    if args.jobs < 1:
        raise InputError(f"--jobs must be at least 1 (got {args.jobs})")
    if args.trials < 1:
        raise InputError(f"--trials must be at least 1 (got {args.trials})")
    extra = {}
    if args.tpivot_iterations is not None:
        extra["tpivot_iterations"] = args.tpivot_iterations
    if args.hands is not None:
        extra["hands"] = args.hands
    if args.object is not None:
        from ..localize import LocateConfig

        LocateConfig(object=args.object).validate()     # a bad phrase stops before any clip
        extra["object"] = args.object
    opt = EvalOptions(methods=methods, vlm=args.vlm, trials=args.trials, seed=args.seed, grids=_grids(args.grid),
                      feedback=not args.no_feedback, vlm_discriminator=not args.no_vlm_discriminator,
                      speed_discriminator=not args.no_speed_discriminator, n_key=args.n_key, mu_vel=args.mu_vel,
                      discriminator_table=args.discriminator_table, recall_gamma=args.recall_gamma,
                      resume=not args.no_resume, jobs=args.jobs, extra=extra, sampling=args.sampling,
                      interactions=args.interactions)
    if args.ray_address and args.executor != "ray":
        raise InputError("--ray-address needs --executor ray")
    mapper = None
    if args.executor == "ray":
        from ..batch import check_ray_address, ray_address_of, ray_mapper

        if ray_address_of(args.ray_address):
            check_ray_address(ray_address_of(args.ray_address))

        mapper = ray_mapper(jobs=args.jobs, ray_address=args.ray_address)
    metrics = evaluate(args.data if len(args.data) > 1 else args.data[0], args.out, options=opt, mapper=mapper)
    sys.stdout.write(render_markdown(metrics))
    print(f"wrote {args.out}/metrics.json, metrics.md, per_video.csv", file=sys.stderr)
    return 1 if metrics.get("failures") else 0
