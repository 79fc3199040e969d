"""`egoloc bench --out DIR [--video FILE]`: time the track stage on a 640x480, 30 FPS, 90-frame
synthetic RGB-D clip (its masks, 3D), and on a real video with the default detector and mode.

Each clip is decoded once on its own (decode_s), then tracked `--repeat` times with no cache; the
figures are the median run's (wall and CPU seconds of all threads, with the load average at the
time: on a shared machine the wall time grows with other processes' load, CPU time much less).
The per-stage times come from the track's own accounting. Writes DIR/bench.json."""
from __future__ import annotations

from ..localize.types import MAX_SEED
from ._args import bounded_int, check_fps, size

MAX_REPEAT = 100        # track runs per clip (the median is reported)


def _cpu_model() -> str:
    try:
        for line in open("/proc/cpuinfo", encoding="utf-8"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return "unknown"


def reference_s(repeat: int = 3) -> float:
    """CPU seconds of a fixed single-threaded workload (a Python loop and a numpy sort, about 0.1 s),
    median of `repeat`: the machine's speed at the time. On a shared machine the same track runs
    tens of per cent slower in some hours than in others; this says which kind of hour it was."""
    import time

    import numpy as np

    vals = np.random.default_rng(0).random(1_000_000)
    runs = []
    for _ in range(max(1, repeat)):
        t0 = time.process_time()
        x = 0
        for i in range(1_500_000):
            x += i * i % 7
        np.sort(vals)
        runs.append(time.process_time() - t0)
    return round(float(np.median(runs)), 4)


def register(sub) -> None:
    p = sub.add_parser("bench", help="time the hand-motion stage on a synthetic RGB-D clip (and a video)",
                       description="Renders a synthetic clip (not timed), then times decoding and each track "
                                   "stage (hands, lift, register, speed); with --video also a real video, "
                                   "with the default hand detector and mode. Writes DIR/bench.json.")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder: bench.json and the rendered clip")
    p.add_argument("--size", type=size, default=(640, 480), metavar="WxH", help="rendered image size (default 640x480)")
    p.add_argument("--fps", type=float, default=30.0, help="rendered frame rate (default 30)")
    p.add_argument("--frames", type=int, default=90, metavar="N", help="rendered clip length in frames (default 90)")
    p.add_argument("--seed", type=bounded_int(0, MAX_SEED), default=0, metavar="S",
                   help=f"seed of the rendered clip (0..{MAX_SEED}, default 0)")
    p.add_argument("--ego-motion", choices=["none", "mild", "strong"], default="strong",
                   help="head motion of the rendered clip (default strong: the registration's worst case)")
    p.add_argument("--registration", choices=["auto", "features", "small_gicp", "open3d"], default="auto",
                   help="ego-motion method to time (default auto: features, GICP fallback)")
    p.add_argument("--repeat", type=bounded_int(1, MAX_REPEAT), default=1, metavar="K",
                   help=f"track K times, report the median run (1..{MAX_REPEAT})")
    p.add_argument("--video", default=None, metavar="FILE",
                   help="also time a real video (or clip directory): the \"video\" entry of bench.json")
    p.add_argument("--threads", type=int, default=None, metavar="N",
                   help="threads of the track pass (default: $EGOLOC_TRACK_THREADS, else 2 on 2+ cores)")
    p.set_defaults(func=run)


def _timed_runs(clip, repeat: int, **kw) -> tuple[dict, object]:
    """Track `repeat` times with no cache -> (the runs and their median, the median run's track)."""
    import os
    import time

    from ..motion import compute_track

    runs = []
    for _ in range(max(1, repeat)):
        t0, c0 = time.perf_counter(), time.process_time()
        tr = compute_track(clip, use_cache=False, **kw)
        runs.append({"wall_s": round(time.perf_counter() - t0, 4), "cpu_s": round(time.process_time() - c0, 4),
                     "loadavg_1m": round(os.getloadavg()[0], 2), "track": tr})
    mid = sorted(runs, key=lambda r: r["wall_s"])[(len(runs) - 1) // 2]
    out = {"track_s": mid["wall_s"],                 # compute_track wall time, all included (median run)
           "track_cpu_s": mid["cpu_s"],              # CPU seconds of all threads
           "loadavg_1m": mid["loadavg_1m"],
           "runs": [{k: v for k, v in r.items() if k != "track"} for r in runs]}
    return out, mid["track"]


def _stages(st: dict) -> dict:
    return {"hands": st["hands"], "lift": st["lift"], "register": st["register"],
            "prepare": st.get("prepare", 0.0), "speed": st["speed"],
            "repeats_cuts": st.get("repeats", 0.0), "decode_in_track": st["decode"],
            "depth_io_in_track": st["depth_io"]}


def _thread_cpu(st: dict, cpu_s: float) -> dict:
    """CPU seconds by thread: each stage's own thread, and the rest of the process (the video
    decoder's and MediaPipe's worker threads, the hand choice, speed). On two idle cores the
    pass cannot take less wall time than half the total, nor than its busiest thread."""
    own = {k: round(st.get(f"{k}_cpu", 0.0), 4) for k in ("read", "detect", "register")}
    return {**own, "helpers_and_rest": round(max(0.0, cpu_s - sum(own.values())), 4)}


def bench_video(path, repeat: int = 1, threads: int | None = None) -> dict:
    """The "video" entry: a real video tracked with the default detector and mode."""
    import time
    from pathlib import Path

    from ..clip import load_clip
    from ..stages import speed_mode

    clip = load_clip(Path(path))
    t0 = time.perf_counter()
    n = sum(1 for _ in clip.iter_frames())
    decode_s = time.perf_counter() - t0
    mode = speed_mode(clip)
    timing, tr = _timed_runs(clip, repeat, mode=mode, threads=threads)
    return {"path": str(path), "frames": clip.num_frames, "size": [clip.width, clip.height], "fps": clip.fps,
            "video_duration_s": round(clip.duration_s, 4), "decode_s": round(decode_s, 4), "decoded_frames": n,
            **timing, "track_over_duration": round(timing["track_s"] / clip.duration_s, 3),
            "goal_s": round(clip.duration_s / 2, 3), "stages_s": _stages(tr.diagnostics["times_s"]),
            "cpu_by_thread_s": _thread_cpu(tr.diagnostics["times_s"], timing["track_cpu_s"]),
            "hands": tr.params.get("hands"), "hand": tr.diagnostics.get("hand"), "mode": tr.mode,
            "detection_rate": round(float(tr.diagnostics.get("detection_rate", 0.0)), 4),
            "track_threads": tr.diagnostics.get("track_threads")}


def _duration(args) -> float:
    """The synthetic clip's seconds, once --frames and --fps are checked."""
    from ..errors import InputError

    if args.frames < 2:
        raise InputError(f"--frames must be at least 2 (got {args.frames})")
    check_fps(args.fps)
    duration = args.frames / args.fps
    if not 1.5 <= duration <= 600:
        raise InputError(f"--frames / --fps must be 1.5 to 600 seconds (got {duration:.2f} s)")
    return duration


def _read_passes(clip) -> tuple[int, float, float]:
    """Frames decoded, and the seconds of one pass over the colour and over the depth frames."""
    import time

    t0 = time.perf_counter()
    n = sum(1 for _ in clip.iter_frames())
    decode_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    for i in range(clip.num_frames):
        clip.depth(i)
    return n, decode_s, time.perf_counter() - t0


def _machine(ref_before: float) -> dict:
    import os
    import platform

    return {"cpus": os.cpu_count(), "loadavg_1m": round(os.getloadavg()[0], 2),
            "cpu_model": _cpu_model(), "python": platform.python_version(),
            "platform": platform.platform(),
            # the same fixed workload before the timed runs and after them (CPU s)
            "reference_s": {"before": ref_before, "after": reference_s()}}


def run(args) -> int:
    import resource
    import sys
    import time
    from pathlib import Path

    from ..cache import atomic_write_json
    from ..clip import load_clip
    from ..motion.register import RegistrationConfig
    from ..motion.stream import track_threads
    from ..synth import render_clip

    duration = _duration(args)
    threads = track_threads(args.threads)
    video = None
    if args.video is not None:
        video = Path(args.video)
        load_clip(video)          # a bad video is refused before anything is rendered
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    w, h = args.size
    if not args.quiet:
        print(f"rendering a {w}x{h} {args.fps:g} fps {args.frames}-frame clip ...", file=sys.stderr)
    t0 = time.perf_counter()
    path = render_clip(out / "bench_clip", size=(w, h), fps=args.fps, seed=args.seed,
                       ego_motion=args.ego_motion, duration_s=duration)
    render_s = time.perf_counter() - t0
    clip = load_clip(path)
    n, decode_s, depth_read_s = _read_passes(clip)

    ref_before = reference_s()
    timing, tr = _timed_runs(clip, args.repeat, registration=RegistrationConfig(method=args.registration),
                             threads=threads)
    wall, cpu = timing["track_s"], timing["track_cpu_s"]
    st = tr.diagnostics["times_s"]
    reg = tr.diagnostics.get("registration", {})
    res = {
        "frames": clip.num_frames, "size": [clip.width, clip.height], "fps": clip.fps,
        "video_duration_s": round(clip.duration_s, 4),
        "decode_s": round(decode_s, 4),            # one sequential pass over color/ PNGs, alone
        "depth_read_s": round(depth_read_s, 4),    # one pass over depth/ PNGs, alone
        "stages_s": _stages(st),
        **timing,
        "cpu_by_thread_s": _thread_cpu(st, timing["track_cpu_s"]),
        "track_over_duration": round(wall / clip.duration_s, 3),
        "goal_s": round(clip.duration_s / 2, 3),
        "registration": {"method": args.registration, "counts": reg.get("counts"), "ms_mean": reg.get("ms_mean")},
        "hands": tr.params.get("hands"), "mode": tr.mode, "decoded_frames": n, "track_threads": threads,
        "render_s": round(render_s, 2),
    }
    print(f"synthetic: track {wall:.2f} s wall ({cpu:.2f} s CPU) for {clip.duration_s:.2f} s of video "
          f"({wall / clip.duration_s:.2f}x; goal 0.5x): hands {st['hands']:.2f}, lift {st['lift']:.2f}, "
          f"register {st['register']:.2f}, speed {st['speed']:.3f}, decode {st['decode']:.2f} s", file=sys.stderr)
    if video is not None:
        v = res["video"] = bench_video(video, args.repeat, threads)
        vs = v["stages_s"]
        print(f"video: track {v['track_s']:.2f} s wall ({v['track_cpu_s']:.2f} s CPU) for {v['video_duration_s']:.2f} s "
              f"of {v['size'][0]}x{v['size'][1]} video ({v['track_over_duration']:.2f}x; goal 0.5x), {v['hands']} "
              f"{v['mode']}: hands {vs['hands']:.2f}, register {vs['register']:.2f}, decode {v['decode_s']:.2f} s "
              f"alone; hand in {v['detection_rate']:.0%} of frames", file=sys.stderr)
    res["peak_rss_mb"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)
    res["machine"] = _machine(ref_before)
    atomic_write_json(out / "bench.json", res)
    ref = res["machine"]["reference_s"]
    print(f"peak RSS {res['peak_rss_mb']:.0f} MB; machine reference {ref['before']:.3f} s before, "
          f"{ref['after']:.3f} s after (a fixed workload: less is a faster hour); wrote {out / 'bench.json'}")
    return 0
