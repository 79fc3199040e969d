"""`egoloc locate CLIP... --out DIR`: parse the options into a LocateConfig and BatchOptions
(their own checks say what is wrong), hand over to egoloc.runner, print the outcomes."""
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
    from ._config import add_server_args

    add_server_args(v, between=lambda g: g.add_argument(
        "--detail", default=None, choices=["high", "low", "auto", "none"],
        help="image detail sent to openai:/azure: (default high; none leaves the field out)"))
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
    from ..runner import run_batch
    from ._config import locate_config, server_spec

    server_spec(args)
    opts = batch_options(args)
    cfg = locate_config(args)
    cfg.check_resources()                  # local weights: fail before any clip
    opts.validate(cfg)
    for w in opts.warnings(cfg):
        if not args.quiet:
            print(f"egoloc: warning: {w}", file=sys.stderr)
    opts.preflight(cfg)
    res = run_batch(args.clips, args.out, cfg, opts)
    rows = _interaction_rows(res) if cfg.finds_all else []
    _print_outcomes(res, rows, args.quiet)
    if cfg.finds_all and (res.out / "interactions.csv").exists():
        unpaired = sum(r["status"] == "unpaired" for r in rows)
        print(f"{len(rows)} interactions ({unpaired} unpaired): {res.out / 'interactions.csv'}")
    if not res.single:
        _print_totals(res)
    sys.stdout.flush()
    return res.exit_status


def batch_options(args: argparse.Namespace):
    from ..runner import BatchOptions

    return BatchOptions(jobs=args.jobs, executor=args.executor, ray_address=args.ray_address,
                        skip_existing=args.skip_existing, report=args.report, segment_mp4=args.segment_mp4,
                        use_cache=not args.no_cache, base_url=args.base_url, vlm_timeout=args.timeout,
                        vlm_temperature=args.temperature, vlm_detail=args.detail, depth_dir=args.depth,
                        intrinsics=args.intrinsics, rate_limit=args.rate_limit, quiet=args.quiet,
                        clip_timeout=args.clip_timeout)


def _interaction_rows(res) -> list[dict]:
    from ..localize.outputs import read_interactions_csv

    path = res.out / "interactions.csv"
    return read_interactions_csv(path) if path.exists() else []


def _print_outcomes(res, rows: list[dict], quiet: bool) -> None:
    """A line per clip (per failed clip only for big batches), its interactions under it."""
    from ..localize.confidence import JUDGE_RGB_CAUTION, without_caution
    from ..runner import NOT_RUN, shown_name

    many = len(res.outcomes) > 20          # a short summary: per clip only for small batches
    judged = sum(JUDGE_RGB_CAUTION in (o.message or "") for o in res.outcomes)
    if judged:   # once per run, not on every clip's line
        of = f" ({judged} of {len(res.outcomes)} clips)" if len(res.outcomes) > 1 else ""
        print(f"egoloc: warning: {JUDGE_RGB_CAUTION}{of}", file=sys.stderr)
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
        if "--interactions all" in message and not quiet:
            print(f"egoloc: warning: {o.clip}: {message}", file=sys.stderr)


def _print_totals(res) -> None:
    counts: dict[str, int] = {}
    for o in res.outcomes:
        counts[o.status] = counts.get(o.status, 0) + 1
    skipped = sum(o.action == "skipped" for o in res.outcomes)
    by = ", ".join(f"{k} {v}" for k, v in sorted(counts.items()))
    print(f"{len(res.outcomes)} clips, {len(res.failed)} failed ({by}; {skipped} skipped as done) in "
          f"{res.wall_s or 0:.1f} s ({res.clip_s:.1f} s of clip time); summary: {res.out / 'summary.csv'}")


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
