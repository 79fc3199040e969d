"""`egoloc locate CLIP... --out DIR`: parse the options, build a LocateConfig, hand over to
egoloc.batch (all logic lives there)."""
from __future__ import annotations

import argparse
import sys


def register(sub) -> None:
    p = sub.add_parser(
        "locate", help="find the contact and separation frames of one clip or a batch of clips",
        description="One CLIP writes DIR/result.json (and DIR/report.html). Several clips, a folder or a glob "
                    "write DIR/<clip name>/result.json, DIR/summary.csv and DIR/report.html. "
                    "Exit status: 0 all clips ran, 1 some clip failed (see summary.csv), 2 bad arguments.")
    p.add_argument("clips", nargs="+", metavar="CLIP", help="clip directories, video files, folders of them, globs")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--vlm", metavar="SPEC", default=None,
                   help="openai:MODEL, azure:DEPLOYMENT, hf:PATH, heuristic, human, sim[:...] "
                        "(default: openai:gpt-4o with OPENAI_API_KEY, else heuristic). human: you answer "
                        "each question in this terminal, looking at the image it names, saved under the "
                        "clip's output folder in human/ (DIR/human/, or DIR/<clip name>/human/ for several "
                        "clips; also with --no-cache)")
    p.add_argument("--method", default="egoloc", choices=["egoloc", "egoloc-2d", "tpivot", "greedy", "egoloc-long-published"],
                   help="egoloc-long-published: the published long-video algorithm (every interaction, right hand)")
    p.add_argument("--interactions", default="one", choices=["one", "all"],
                   help="one: a contact and a separation (the paper's task); all: every interaction of both hands, "
                        "interactions.csv beside result.json")
    p.add_argument("--grid", type=int, default=2, metavar="N", help="grid of N x N frames (N_adj, 2..4)")
    p.add_argument("--trials", type=int, default=1, metavar="K")
    p.add_argument("--seed", type=int, default=0, metavar="S")
    p.add_argument("--no-feedback", action="store_true", help="no closed-loop feedback (ablation)")
    p.add_argument("--no-vlm-discriminator", action="store_true")
    p.add_argument("--no-speed-discriminator", action="store_true")
    p.add_argument("--feedback-rounds", type=int, default=1, metavar="R")
    p.add_argument("--sampling", default="fast", choices=["fast", "adaptive", "paper"],
                   help="EgoLoc sampling/feedback: fast (default: 2 questions per event on 3x3 grids, a third "
                        "only when they disagree; docs/sampling.md), adaptive (fps-scaled 2x2 grids, refinement, "
                        "boundary feedback) or paper (the paper's Sec. III-D/E as written)")
    p.add_argument("--object", default=None, metavar="TEXT",
                   help='name the target in the prompts, e.g. "the red mug" (default: the universal prompt)')
    p.add_argument("--n-key", type=int, default=4, metavar="N", help="keyframes per sampling round")
    p.add_argument("--mu-vel", type=float, default=0.3, metavar="F", help="speed discriminator: slowest fraction")
    p.add_argument("--hands", default="auto", type=_hands_spec, metavar="auto|mediapipe|masks|grounded-sam:DINO_DIR,SAM_DIR")
    p.add_argument("--mode", default=None, choices=["3d", "2d", "3d-rgb"],
                   help="default: 3d with depth and intrinsics, else 2d (a plain video); "
                        "3d-rgb: approximate m/s from the hand's apparent size (RGB only, no weights)")
    p.add_argument("--depth-model", metavar="hf:DIR", default=None,
                   help="Depth Anything pseudo-depth for RGB-only clips from a local directory (hf extra; implies 3d)")
    p.add_argument("--depth", metavar="DIR", default=None, help="aligned uint16 depth PNGs for a plain video")
    p.add_argument("--intrinsics", metavar="FILE", default=None, help="JSON {fx, fy, cx, cy} for --depth")
    p.add_argument("--base-url", metavar="URL", default=None, help="OpenAI-compatible server")
    p.add_argument("--detail", default=None, choices=["high", "low", "auto", "none"],
                   help="image detail sent to openai:/azure: (default high; none leaves the field out, "
                        "for servers that reject it)")
    p.add_argument("--timeout", type=float, default=None, metavar="SECONDS",
                   help="seconds per VLM request for openai:/azure: (default 60, or $EGOLOC_VLM_TIMEOUT)")
    p.add_argument("--temperature", type=float, default=None, metavar="T",
                   help="sampling temperature for openai:/azure: (default 0)")
    p.add_argument("--skip-existing", action="store_true",
                   help="keep clips whose result.json was computed under the same config (resume a batch)")
    p.add_argument("--jobs", type=int, default=1, metavar="N", help="clips in parallel (worker processes)")
    p.add_argument("--executor", default="local", choices=["local", "ray"])
    p.add_argument("--ray-address", metavar="ADDR", default=None, help="an existing Ray cluster (default: local)")
    p.add_argument("--rate-limit", type=float, default=None, metavar="CALLS_PER_S",
                   help="VLM calls per second for the whole batch (split between the workers)")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    p.add_argument("--no-cache", action="store_true", help="do not read or write the VLM response cache")
    p.add_argument("--report", dest="report", action="store_true", default=True, help="write report.html (default)")
    p.add_argument("--no-report", dest="report", action="store_false")
    p.add_argument("--no-artifacts", action="store_true",
                   help="save only result.json (no grids, frame images, speed.png): smaller outputs for big batches")
    p.add_argument("--segment-mp4", action="store_true", help="also write the in-contact segment as segment.mp4")
    p.set_defaults(func=run)


def _hands_spec(s: str) -> str:
    if s in ("auto", "mediapipe", "masks") or s.startswith("grounded-sam:"):
        return s
    raise argparse.ArgumentTypeError(f"invalid choice: {s!r} (choose auto, mediapipe, masks, grounded-sam:DINO_DIR,SAM_DIR)")


def run(args: argparse.Namespace) -> int:
    from ..batch import BatchOptions, run_batch, shown_name
    from ..errors import InputError
    from ..localize import LocateConfig

    if args.ray_address and args.executor != "ray":
        raise InputError("--ray-address needs --executor ray")
    cfg = LocateConfig(method=args.method, vlm=args.vlm, n_adj=args.grid, n_key=args.n_key, mu_vel=args.mu_vel,
                       feedback=not args.no_feedback, vlm_discriminator=not args.no_vlm_discriminator,
                       speed_discriminator=not args.no_speed_discriminator, feedback_rounds=args.feedback_rounds,
                       trials=args.trials, seed=args.seed, hands=args.hands, sampling=args.sampling, mode=args.mode,
                       object=args.object, depth_model=args.depth_model, interactions=args.interactions,
                       save_artifacts=not args.no_artifacts)
    cfg.validate()
    if args.hands.startswith("grounded-sam") or args.depth_model:   # local weights: fail before any clip
        from ..motion.pseudodepth import check_options

        check_options(args.hands, args.depth_model)
    http = {"timeout": args.timeout, "temperature": args.temperature, "detail": args.detail}
    given = [f"--{k}" for k, v in http.items() if v is not None]
    if given:
        from ..batch import vlm_spec_of

        spec = vlm_spec_of(cfg)
        if spec.split(":", 1)[0].lower() not in ("openai", "azure"):
            raise InputError(f"{'/'.join(given)} {'applies' if len(given) == 1 else 'apply'} to the openai: and "
                             f"azure: backends only (--vlm is {spec})")
    if args.temperature is not None and not 0 <= args.temperature <= 2:
        raise InputError(f"--temperature must be between 0 and 2 (got {args.temperature:g})")
    if args.vlm or given:  # a bad spec fails before any clip starts (hf: only checks the directory here)
        from ..batch import vlm_spec_of
        from ..vlm import make_backend

        make_backend(vlm_spec_of(cfg), base_url=args.base_url, **{k: v for k, v in http.items() if v is not None})
    if args.vlm == "human" and (args.jobs > 1 or args.executor == "ray"):
        raise InputError("--vlm human reads answers from this terminal: use --jobs 1 and the local executor")
    if args.rate_limit is not None and not args.rate_limit > 0:
        raise InputError(f"--rate-limit must be positive (got {args.rate_limit})")
    if args.executor == "ray":   # an address that cannot be reached fails in seconds, not minutes
        from ..batch import check_ray_address, ray_address_of

        if ray_address_of(args.ray_address):
            check_ray_address(ray_address_of(args.ray_address))
    # the VLM setup fails before any clip starts: settings, base URL, spec (hf: only checks the
    # directory here) and whether the server answers at all
    from ..vlm import default_vlm_spec, preflight

    preflight(args.vlm or default_vlm_spec(), base_url=args.base_url)
    opts = BatchOptions(jobs=args.jobs, executor=args.executor, ray_address=args.ray_address,
                        skip_existing=args.skip_existing, report=args.report, segment_mp4=args.segment_mp4,
                        use_cache=not args.no_cache, base_url=args.base_url, vlm_timeout=args.timeout,
                        vlm_temperature=args.temperature, vlm_detail=args.detail, depth_dir=args.depth,
                        intrinsics=args.intrinsics, rate_limit=args.rate_limit, quiet=args.quiet)
    res = run_batch(args.clips, args.out, cfg, opts)
    many = len(res.outcomes) > 20          # a short summary: per clip only for small batches
    for o in res.outcomes:
        if many and o.status != "error":
            continue
        c = "-" if o.contact_frame is None else o.contact_frame
        s = "-" if o.separation_frame is None else o.separation_frame
        extra = f" ({o.message})" if o.message else ""
        print(f"{shown_name(o.clip)}: {o.status} contact={c} separation={s} calls={o.calls if o.calls is not None else '-'}{extra}")
        if "--interactions all" in (o.message or "") and not args.quiet:
            print(f"egoloc: warning: {o.clip}: {o.message}", file=sys.stderr)
    if cfg.finds_all:
        from ..localize.outputs import read_interactions_csv

        path = res.out / "interactions.csv"
        if path.exists():
            rows = read_interactions_csv(path)
            unpaired = sum(r["status"] == "unpaired" for r in rows)
            print(f"{len(rows)} interactions ({unpaired} unpaired): {path}")
    if not res.single:
        counts: dict[str, int] = {}
        for o in res.outcomes:
            counts[o.status] = counts.get(o.status, 0) + 1
        skipped = sum(o.action == "skipped" for o in res.outcomes)
        by = ", ".join(f"{k} {v}" for k, v in sorted(counts.items()))
        print(f"{len(res.outcomes)} clips, {len(res.failed)} failed ({by}; {skipped} skipped as done); "
              f"summary: {res.out / 'summary.csv'}")
    sys.stdout.flush()
    return res.exit_status
