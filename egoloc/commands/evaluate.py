"""`egoloc evaluate DATA --out DIR`: the paper's comparison (Table I) and ablations on annotated clips."""
from __future__ import annotations

import argparse
import sys


def register(sub) -> None:
    p = sub.add_parser("evaluate", help="score methods on annotated clips (SR, MAE, MoF, IoU; Table I)",
                       description="Run several methods over annotated clips for K trials and write "
                                   "DIR/per_video.csv, DIR/metrics.json and DIR/metrics.md.")
    p.add_argument("data", metavar="DATA", nargs="+", help="folder of clips, clip(s), or a list file (.txt)")
    p.add_argument("--out", required=True, metavar="DIR",
                   help="output folder: per_video.csv, metrics.json, metrics.md, runs/ (resumed)")
    from ..evaluate.run import EvalOptions
    from ..localize.methods import METHODS, compared_methods
    from ..localize.types import MAX_SEED, MAX_TRIALS
    from ._args import bounded_int
    from ._config import add_method_args

    default_methods = ",".join(compared_methods())
    e = p.add_argument_group("evaluation")
    e.add_argument("--methods", default=default_methods,
                   help=f"comma list of {', '.join(METHODS.names())} (default {default_methods})")
    e.add_argument("--vlm", default=None, metavar="SPEC", help="backend for every method (default: as locate)")
    from ._config import add_server_args

    add_server_args(e)
    e.add_argument("--trials", type=bounded_int(1, MAX_TRIALS), default=EvalOptions.trials, metavar="K",
                   help=f"trials per clip (1..{MAX_TRIALS}, default {EvalOptions.trials})")
    e.add_argument("--seed", type=bounded_int(0, MAX_SEED), default=EvalOptions.seed, metavar="S",
                   help=f"trial k uses seed S+k (default {EvalOptions.seed})")
    e.add_argument("--grid", default=None, metavar="N[,N..]", help="N_adj (2..4); a list gives one row per value")
    e.add_argument("--discriminator-table", action="store_true",
                   help="EgoLoc rows with both, speed-only, VLM-only and no discriminators (paper Table III)")
    e.add_argument("--interactions", choices=["one", "all"], default="one",
                   help="one: the first interaction per clip, the paper's metrics (default); all: every "
                        "interaction of both hands, event P/R/F1 and interaction F1 (docs/metrics.md)")
    e.add_argument("--recall-gamma", type=int, default=EvalOptions.recall_gamma, metavar="G",
                   help=f"tolerance for grid recall (default {EvalOptions.recall_gamma} frames)")
    add_method_args(p, evaluate=True)
    b = p.add_argument_group("batch")
    b.add_argument("--jobs", type=int, default=EvalOptions.jobs, metavar="N",
                   help="worker processes (default 1: in order)")
    b.add_argument("--no-resume", action="store_true", help="recompute jobs already saved under DIR/runs")
    b.add_argument("--executor", choices=["local", "ray"], default="local",
                   help="run the (clip, method) jobs locally or as Ray tasks (same outputs)")
    b.add_argument("--ray-address", default=None, metavar="ADDR",
                   help="an existing Ray cluster (default: $RAY_ADDRESS, else a private local instance)")
    p.set_defaults(func=run)


def _grids(text: str | None) -> list[int]:
    from ..errors import InputError
    from ..evaluate.run import EvalOptions

    if text is None:
        return list(EvalOptions.grids)
    parts = [t.strip() for t in text.split(",")]
    if not all(t.lstrip("-").isdigit() for t in parts):
        raise InputError(f"--grid must be N or a comma list like 2,3,4 (got {text!r})")
    return [int(t) for t in parts]


def run(args: argparse.Namespace) -> int:
    from ..evaluate.run import EvalOptions, evaluate, render_markdown
    from ..runner import check_executor, check_http, check_ray
    from ._config import evaluate_params, server_spec

    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    check_executor(args.jobs, args.executor, args.ray_address)
    server_spec(args)
    if args.timeout is not None:
        from ..vlm import default_vlm_spec

        check_http(args.vlm or default_vlm_spec(), {"timeout": args.timeout})
    params = evaluate_params(args, methods)
    if params.get("object") is not None:                # --object or --set object=...
        from ..localize import LocateConfig
        from ._config import validate

        validate(LocateConfig(object=params["object"]), args.settings)   # a bad phrase stops before any clip
    opt = EvalOptions(methods=methods, vlm=args.vlm, trials=args.trials, seed=args.seed, grids=_grids(args.grid),
                      params=params, discriminator_table=args.discriminator_table, recall_gamma=args.recall_gamma,
                      resume=not args.no_resume, jobs=args.jobs, interactions=args.interactions,
                      base_url=args.base_url, vlm_timeout=args.timeout, executor=args.executor,
                      ray_address=args.ray_address, quiet=args.quiet)
    check_ray(args.executor, args.ray_address)
    metrics = evaluate(args.data if len(args.data) > 1 else args.data[0], args.out, options=opt,
                       progress=(lambda msg: None) if args.quiet else None)
    sys.stdout.write(render_markdown(metrics))
    if not args.quiet:
        print(f"wrote {args.out}/metrics.json, metrics.md, per_video.csv", file=sys.stderr)
    return 1 if metrics.get("failures") else 0
