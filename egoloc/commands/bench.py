"""`egoloc bench --out DIR`: time the track stage on a 640x480, 30 FPS, 90-frame synthetic clip.

The clip is rendered first (not timed), decoded once on its own (decode_s), then tracked with an
empty cache; the per-stage times come from the track's own accounting. Writes DIR/bench.json."""
from __future__ import annotations

from ._args import check_fps, size


def _cpu_model() -> str:
    try:
        for line in open("/proc/cpuinfo", encoding="utf-8"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return "unknown"


def register(sub) -> None:
    p = sub.add_parser("bench", help="time the hand-motion stage on a synthetic RGB-D clip",
                       description="Renders a synthetic clip (not timed), then times decoding and each track "
                                   "stage (hands, lift, register, speed). Writes DIR/bench.json.")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--size", type=size, default=(640, 480), metavar="WxH")
    p.add_argument("--fps", type=float, default=30.0)
    p.add_argument("--frames", type=int, default=90)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--ego-motion", choices=["none", "mild", "strong"], default="strong")
    p.add_argument("--registration", choices=["auto", "features", "small_gicp", "open3d"], default="auto",
                   help="ego-motion method to time (default auto: features, GICP fallback)")
    p.add_argument("--repeat", type=int, default=1, metavar="K", help="track K times, report the fastest")
    p.set_defaults(func=run)


def run(args) -> int:
    import os
    import platform
    import resource
    import sys
    import time
    from pathlib import Path

    from ..cache import atomic_write_json
    from ..clip import load_clip
    from ..errors import InputError
    from ..motion import compute_track
    from ..motion.register import RegistrationConfig
    from ..synth import render_clip

    if args.frames < 2:
        raise InputError(f"--frames must be at least 2 (got {args.frames})")
    check_fps(args.fps)
    duration = args.frames / args.fps
    if not 1.5 <= duration <= 600:
        raise InputError(f"--frames / --fps must be 1.5 to 600 seconds (got {duration:.2f} s)")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    w, h = args.size
    print(f"rendering a {w}x{h} {args.fps:g} fps {args.frames}-frame clip ...", file=sys.stderr)
    t0 = time.perf_counter()
    path = render_clip(out / "bench_clip", size=(w, h), fps=args.fps, seed=args.seed,
                       ego_motion=args.ego_motion, duration_s=duration)
    render_s = time.perf_counter() - t0
    clip = load_clip(path)

    t0 = time.perf_counter()
    n = sum(1 for _ in clip.iter_frames())
    decode_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    for i in range(clip.num_frames):
        clip.depth(i)
    depth_read_s = time.perf_counter() - t0

    best = None
    for _ in range(max(1, args.repeat)):
        t0, c0 = time.perf_counter(), time.process_time()
        tr = compute_track(clip, use_cache=False, registration=RegistrationConfig(method=args.registration))
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        if best is None or wall < best[0]:
            best = (wall, cpu, tr)
    wall, cpu, tr = best
    st = tr.diagnostics["times_s"]
    reg = tr.diagnostics.get("registration", {})
    res = {
        "frames": clip.num_frames, "size": [clip.width, clip.height], "fps": clip.fps,
        "video_duration_s": round(clip.duration_s, 4),
        "decode_s": round(decode_s, 4),            # one sequential pass over color/ PNGs, alone
        "depth_read_s": round(depth_read_s, 4),    # one pass over depth/ PNGs, alone
        "stages_s": {"hands": st["hands"], "lift": st["lift"], "register": st["register"], "speed": st["speed"],
                     "decode_in_track": st["decode"], "depth_io_in_track": st["depth_io"]},
        "track_s": round(wall, 4),                 # compute_track wall time, all included
        "track_cpu_s": round(cpu, 4),              # CPU seconds of all threads (a shared machine's wall
                                                   # time is inflated by other processes; this is not)
        "track_over_duration": round(wall / clip.duration_s, 3),
        "goal_s": round(clip.duration_s / 2, 3),
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
        "registration": {"method": args.registration, "counts": reg.get("counts"), "ms_mean": reg.get("ms_mean")},
        "hands": tr.params.get("hands"), "mode": tr.mode, "decoded_frames": n,
        "render_s": round(render_s, 2),
        "machine": {"cpus": os.cpu_count(), "loadavg_1m": round(os.getloadavg()[0], 2),
                    "cpu_model": _cpu_model(),
                    "python": platform.python_version(), "platform": platform.platform()},
    }
    atomic_write_json(out / "bench.json", res)
    print(f"track {wall:.2f} s wall ({cpu:.2f} s CPU) for {clip.duration_s:.2f} s of video ({wall / clip.duration_s:.2f}x; goal 0.5x): "
          f"hands {st['hands']:.2f}, lift {st['lift']:.2f}, register {st['register']:.2f}, speed {st['speed']:.3f}, "
          f"decode {st['decode']:.2f}, depth read {st['depth_io']:.2f} s; peak RSS {res['peak_rss_mb']:.0f} MB")
    print(f"wrote {out / 'bench.json'}")
    return 0
