"""`egoloc demo [--out DIR]`: the whole pipeline on the embedded default clip, offline.

The default clip is a synthetic RGB-D clip the program renders itself (fixed seed, 320x240,
30 FPS, mild ego-motion), cached under cache_root()/demo so a second run starts at once. It is
localized with EgoLoc and the offline `heuristic` judge (no key, no network), then DIR/result.json
and DIR/report.html are written and one line compares the found frames with the true ones (the
truth is read only for that line, after localization).
"""
from __future__ import annotations

import shutil
import sys
import tempfile
from pathlib import Path

DEMO_SEED = 3   # a clip the pipeline handles (seed 7: the track's ego-motion drifts); averages: BENCHMARKS.md
DEMO_SIZE = (320, 240)
DEMO_FPS = 30.0


def register(sub) -> None:
    p = sub.add_parser("demo", help="run the whole pipeline on an embedded synthetic clip (no key, no network)",
                       description="Render (once, cached) a synthetic RGB-D clip, localize contact and separation "
                                   "with EgoLoc and the offline heuristic judge, write result.json and report.html.")
    p.add_argument("--out", default="out/demo", metavar="DIR", help="output folder (default out/demo)")
    p.set_defaults(func=run)


def demo_clip() -> Path:
    """The embedded default clip, rendered on first use into the cache (atomically: a killed
    render leaves no half clip behind)."""
    from .. import __version__
    from ..cache import cache_root
    from ..synth import render_clip

    w, h = DEMO_SIZE
    dest = cache_root() / "demo" / f"synth-s{DEMO_SEED}-{w}x{h}-{int(DEMO_FPS)}fps-v{__version__}-{_renderer_hash()}"
    if (dest / "clip.json").exists() and (dest / "annotation.json").exists():
        return dest
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".render-", dir=dest.parent))
    try:
        render_clip(tmp / "clip", seed=DEMO_SEED, fps=DEMO_FPS, size=DEMO_SIZE, ego_motion="mild")
        if dest.exists():
            shutil.rmtree(dest)
        (tmp / "clip").rename(dest)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return dest


def _renderer_hash() -> str:
    """A hash of the renderer's source, so a changed renderer re-renders the cached clip."""
    import hashlib

    from .. import synth

    h = hashlib.sha256()
    for p in sorted(Path(synth.__file__).parent.glob("*.py")):
        h.update(p.name.encode())
        h.update(p.read_bytes())
    return h.hexdigest()[:10]


def run(args) -> int:
    from ..clip import load_clip
    from ..evaluate.truth import annotator
    from ..localize import LocateConfig, locate
    from ..vlm.registry import offline_vlm_spec

    out = Path(args.out)
    say = (lambda msg: None) if args.quiet else (lambda msg: print(msg, file=sys.stderr, flush=True))
    say("demo: preparing the embedded synthetic clip (rendered once, then cached) ...")
    clip = load_clip(demo_clip())
    say(f"demo: {clip.num_frames} frames {clip.width}x{clip.height} @ {clip.fps:g} FPS; tracking the hand "
        "and localizing with the offline heuristic judge ...")
    res = locate(clip, out, LocateConfig(vlm=offline_vlm_spec()), annotate=annotator(clip))
    report = write_report(res, out)
    gt = res.ground_truth          # what the annotator recorded, once the method had decided
    truth = (f" (true {gt.contact_frame})", f" (true {gt.separation_frame})") if gt else ("", "")
    print(f"demo: contact frame {res.contact_frame}{truth[0]}, separation frame {res.separation_frame}"
          f"{truth[1]}, status {res.status}, {res.vlm_calls} judge calls -> {report}")
    return 0


def write_report(result, out: Path) -> Path:
    from ..report.html import write_clip_report

    return write_clip_report(result, out)
