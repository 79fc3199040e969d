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
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (created if missing)")
    p.add_argument("--hand", action=_NoHand, nargs="?", help=argparse.SUPPRESS)
    from ..vlm.registry import BACKENDS, spec_help

    v = p.add_argument_group("VLM")
    v.add_argument("--vlm", metavar="SPEC", default=None,
                   help=f"{spec_help()} (default: the first of "
                        f"{', '.join(b.name for b in BACKENDS if b.preferred)} whose key is set, else "
                        f"{', '.join(b.name for b in BACKENDS if b.fallback)}; egoloc methods describes each)")
    v.add_argument("--base-url", metavar="URL", default=None,
                   help="an OpenAI-compatible server (vLLM, Ollama, llama.cpp, LM Studio; without --vlm: "
                        "openai:gpt-4o there, no key needed)")
    v.add_argument("--detail", default=None, choices=["high", "low", "auto", "none"],
                   help="image detail sent to openai:/azure: (default high; none leaves the field out)")
    v.add_argument("--timeout", type=float, default=None, metavar="SECONDS",
                   help="seconds to wait for each read of a VLM reply for openai:/azure: (default 60, or "
                        "$EGOLOC_VLM_TIMEOUT); a whole request gets twice that, or $EGOLOC_VLM_DEADLINE")
    v.add_argument("--temperature", type=float, default=None, metavar="T",
                   help="sampling temperature for openai:/azure: (default 0)")
    v.add_argument("--rate-limit", type=float, default=None, metavar="CALLS_PER_S",
                   help="VLM calls per second for the whole batch (split between the workers)")
    v.add_argument("--no-cache", action="store_true", help="do not read or write the VLM response cache")
    from ._config import add_method_args

    motion = add_method_args(p)
    motion.add_argument("--depth", metavar="DIR", default=None, help="aligned uint16 depth PNGs for a plain video")
    motion.add_argument("--intrinsics", metavar="FILE", default=None, help="JSON {fx, fy, cx, cy} for --depth")
    b = p.add_argument_group("batch")
    b.add_argument("--jobs", type=int, default=1, metavar="N", help="clips in parallel, worker processes (default 1)")
    b.add_argument("--skip-existing", action="store_true",
                   help="keep clips whose result.json was computed under the same config (resume a batch)")
    b.add_argument("--executor", default="local", choices=["local", "ray"],
                   help="where clips run: local processes (default) or Ray tasks (ray extra; docs/cluster.md)")
    b.add_argument("--ray-address", metavar="ADDR", default=None, help="an existing Ray cluster (default: local)")
    b.add_argument("--clip-timeout", type=float, default=None, metavar="SECONDS",
                   help="stop a clip that runs longer and record it as an error; the batch goes on (default: no "
                        "limit; not for --vlm human or --executor ray)")
    o = p.add_argument_group("outputs")
    o.add_argument("--report", dest="report", action="store_true", default=True, help="write report.html (default)")
    o.add_argument("--no-report", dest="report", action="store_false", help="no report.html")
    o.add_argument("--no-artifacts", action="store_true",
                   help="no grids, frame images or speed.png: result.json (and run.json, batch.log, summary.csv "
                        "for a batch), for big batches")
    o.add_argument("--segment-mp4", action="store_true", help="also write the in-contact segment as segment.mp4")
    p.set_defaults(func=run)


class _NoHand(argparse.Action):
    """`locate --hand`: not an option of locate (it follows the auto hand, or both hands with
    --interactions all); one line that says where --hand is, instead of "unrecognized"."""

    def __call__(self, parser, namespace, values, option_string=None):
        parser.error("--hand is an option of track and synth; locate follows the hand that moves most "
                     "consistently, or with --interactions all both hands (the hand column of interactions.csv)")


def run(args: argparse.Namespace) -> int:
    from ..batch import NOT_RUN, BatchOptions, run_batch, shown_name
    from ..errors import InputError
    from ._config import locate_config

    if args.ray_address and args.executor != "ray":
        raise InputError("--ray-address needs --executor ray")
    if args.vlm is None and args.base_url:   # a server's URL, no spec: that server (OpenAI-compatible)
        from ..vlm import default_vlm_spec

        args.vlm = default_vlm_spec(base_url=args.base_url)
    cfg = locate_config(args)
    from ..hands import check_spec

    check_spec(args.hands)                 # local weights: fail before any clip
    if args.depth_model:
        from ..motion.pseudodepth import check_options

        check_options(None, args.depth_model)
    http = {"timeout": args.timeout, "temperature": args.temperature, "detail": args.detail}
    given = [f"--{k}" for k, v in http.items() if v is not None]
    if given:
        from ..batch import vlm_spec_of

        from ..vlm.registry import BACKENDS, backend_entry

        spec = vlm_spec_of(cfg)
        e = backend_entry(spec)
        if e is not None and not e.http:
            over = " and ".join(f"{b.name}:" for b in BACKENDS if b.http)
            raise InputError(f"{'/'.join(given)} {'applies' if len(given) == 1 else 'apply'} to the {over} "
                             f"backends only (--vlm is {spec})")
    if args.temperature is not None and not 0 <= args.temperature <= 2:
        raise InputError(f"--temperature must be between 0 and 2 (got {args.temperature:g})")
    if args.vlm or given:  # a bad spec fails before any clip starts (hf: only checks the directory here)
        from ..batch import vlm_spec_of
        from ..vlm import make_backend

        make_backend(vlm_spec_of(cfg), base_url=args.base_url, **{k: v for k, v in http.items() if v is not None})
    from ..vlm.registry import backend_entry

    interactive = backend_entry(args.vlm)
    if interactive is not None and interactive.interactive and (args.jobs > 1 or args.executor == "ray"):
        raise InputError(f"--vlm {args.vlm} reads answers from this terminal: use --jobs 1 and the local executor")
    if args.rate_limit is not None and not args.rate_limit > 0:
        raise InputError(f"--rate-limit must be positive (got {args.rate_limit})")
    if args.clip_timeout is not None:
        import math

        if not (args.clip_timeout > 0 and math.isfinite(args.clip_timeout)):
            raise InputError(f"--clip-timeout must be a positive number of seconds (got {args.clip_timeout:g})")
        if args.executor == "ray":
            raise InputError("--clip-timeout applies to the local executor, not --executor ray")
        if interactive is not None and interactive.interactive and not args.quiet:
            print(f"egoloc: warning: --clip-timeout does not apply to --vlm {args.vlm}: a person answers "
                  "at their own pace", file=sys.stderr)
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
                        intrinsics=args.intrinsics, rate_limit=args.rate_limit, quiet=args.quiet,
                        clip_timeout=args.clip_timeout)
    res = run_batch(args.clips, args.out, cfg, opts)
    many = len(res.outcomes) > 20          # a short summary: per clip only for small batches
    from ..localize.confidence import JUDGE_RGB_CAUTION, without_caution

    judged = sum(JUDGE_RGB_CAUTION in (o.message or "") for o in res.outcomes)
    if judged:   # once per run, not on every clip's line
        of = f" ({judged} of {len(res.outcomes)} clips)" if len(res.outcomes) > 1 else ""
        print(f"egoloc: warning: {JUDGE_RGB_CAUTION}{of}", file=sys.stderr)
    rows: list[dict] = []
    if cfg.finds_all:
        from ..localize.outputs import read_interactions_csv

        path = res.out / "interactions.csv"
        rows = read_interactions_csv(path) if path.exists() else []
    for o in res.outcomes:
        if many and o.status != "error":
            continue
        if o.status in ("error", NOT_RUN):        # nothing found to show: the reason
            print(f"{shown_name(o.clip)}: {o.status}" + (f": {o.message}" if o.message else ""))
            continue
        c = "-" if o.contact_frame is None else o.contact_frame
        s = "-" if o.separation_frame is None else o.separation_frame
        message = without_caution(o.message)
        extra = f" ({message})" if message else ""
        print(f"{shown_name(o.clip)}: {o.status} contact={c} separation={s} calls={o.calls if o.calls is not None else '-'}{extra}")
        for line in interaction_lines([r for r in rows if r.get("clip") == str(o.clip)]):
            print(line)
        if "--interactions all" in message and not args.quiet:
            print(f"egoloc: warning: {o.clip}: {message}", file=sys.stderr)
    if cfg.finds_all:
        path = res.out / "interactions.csv"
        if path.exists():
            unpaired = sum(r["status"] == "unpaired" for r in rows)
            print(f"{len(rows)} interactions ({unpaired} unpaired): {path}")
    if not res.single:
        counts: dict[str, int] = {}
        for o in res.outcomes:
            counts[o.status] = counts.get(o.status, 0) + 1
        skipped = sum(o.action == "skipped" for o in res.outcomes)
        by = ", ".join(f"{k} {v}" for k, v in sorted(counts.items()))
        print(f"{len(res.outcomes)} clips, {len(res.failed)} failed ({by}; {skipped} skipped as done) in "
              f"{res.wall_s or 0:.1f} s ({res.clip_s:.1f} s of clip time); summary: {res.out / 'summary.csv'}")
    sys.stdout.flush()
    return res.exit_status


MAX_INTERACTION_LINES = 12   # per clip on the terminal; interactions.csv lists every one


def interaction_lines(rows: list[dict], limit: int = MAX_INTERACTION_LINES) -> list[str]:
    """One indented line per interaction of a clip (its interactions.csv rows), under the
    clip's line: number, hand, status, frames with times, confidence."""
    def at(r: dict, ev: str) -> str:
        f, t = r.get(f"{ev}_frame") or "-", r.get(f"{ev}_time_s")
        return f"{ev}={f}" + (f" ({t} s)" if t else "")

    out = [f"  #{r.get('interaction')} {r.get('hand') or 'hand'} {r.get('status') or '?'} {at(r, 'contact')} "
           f"{at(r, 'separation')}" + (f" confidence={r['confidence']}" if r.get("confidence") else "")
           for r in rows[:limit]]
    if len(rows) > limit:
        out.append(f"  ... {len(rows) - limit} more interactions in interactions.csv")
    return out
