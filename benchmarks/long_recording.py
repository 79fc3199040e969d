"""Long-recording measurements: random access per grid, and tracking time and peak memory.

    python benchmarks/long_recording.py make OUT --minutes 10 [--size 640x480] [--gop 60]
    python benchmarks/long_recording.py access CLIP [--tiles 4] [--span 0.4]
    python benchmarks/long_recording.py track CLIP --out DIR [--no-compensation]   (seconds, CPU, peak RSS)

`make` writes a clip directory: color.mp4 (H.264, a keyframe every `gop` frames) of a panning
textured scene with a moving skin-coloured hand, its masks/, and clip.json. `access` reads one
grid's frames (tiles frames over `span` seconds) at the start, middle and end of the clip through
the random-access reader and reports the frames decoded and seconds per grid. `track` runs
`egoloc track --hands masks --mode 2d` in a child process and reads its peak RSS.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))


def _scene(size, seed=0):
    import cv2

    w, h = size
    rng = np.random.default_rng(seed)
    big = rng.integers(0, 255, (h // 8 + 40, w // 8 + 80, 3), dtype=np.uint8)
    big = cv2.resize(big, (big.shape[1] * 8, big.shape[0] * 8), interpolation=cv2.INTER_CUBIC)
    return cv2.GaussianBlur(big, (0, 0), 3)


def frame_and_mask(i: int, size, bg) -> tuple[np.ndarray, np.ndarray]:
    import cv2

    w, h = size
    dx = int(160 + 150 * np.sin(i / 90.0))
    dy = int(80 + 70 * np.sin(i / 130.0))
    img = np.ascontiguousarray(bg[dy:dy + h, dx:dx + w])
    c = (int(w / 2 + w / 4 * np.sin(i / 23.0)), int(h / 2 + h / 5 * np.cos(i / 31.0)))
    ax = (w // 12, h // 7)
    cv2.ellipse(img, c, ax, 20, 0, 360, (224, 172, 138), -1)
    m = np.zeros((h, w), np.uint8)
    cv2.ellipse(m, c, ax, 20, 0, 360, 255, -1)
    return img, m


def make(out: Path, minutes: float, size=(640, 480), gop=60, fps=30) -> Path:
    import cv2

    from videos import write_video

    out.mkdir(parents=True, exist_ok=True)
    (out / "masks").mkdir(exist_ok=True)
    n = int(round(minutes * 60 * fps))
    bg = _scene(size)

    def frame(i, _s):
        img, m = frame_and_mask(i, size, bg)
        cv2.imwrite(str(out / "masks" / f"{i:06d}.png"), m)
        return img

    write_video(out / "color.mp4", n, size=size, fps=fps, gop=gop, frame=frame, crf=23)
    (out / "clip.json").write_text(json.dumps({"fps": fps, "width": size[0], "height": size[1]}))
    return out


def access(clip_path: Path, tiles: int = 4, span_s: float = 0.4) -> list[dict]:
    from egoloc.clip import load_clip

    t0 = time.perf_counter()
    clip = load_clip(clip_path)
    open_s = time.perf_counter() - t0
    n = clip.num_frames
    step = max(1, int(round(span_s * clip.fps / (tiles - 1))))
    rows = []
    for where, f in (("start", 0), ("middle", n // 2), ("end", n - 1 - step * (tiles - 1))):
        frames = [f + k * step for k in range(tiles)]
        r = clip.reader()
        t0 = time.perf_counter()
        got = r.read(frames)
        dt = time.perf_counter() - t0
        assert sorted(got) == frames
        rows.append({"where": where, "first_frame": f, "frames": frames, "decoded": r.decoded, "seconds": round(dt, 4)})
    keys = np.flatnonzero(clip.video_index.keyframe)
    print(f"{clip_path}: {n} frames, {len(keys)} keyframes (GOP {int(np.median(np.diff(keys))) if len(keys) > 1 else n}), "
          f"opened and indexed in {open_s:.1f} s")
    for r in rows:
        print(f"  grid at {r['where']:6s} (frame {r['first_frame']}): {r['decoded']} frames decoded, {r['seconds']:.3f} s")
    return rows


def track(clip_path: Path, out: Path, compensate: bool = True) -> dict:
    cmd = [sys.executable, "-m", "egoloc", "track", str(clip_path), "--out", str(out), "--hands", "masks",
           "--mode", "2d", "--no-cache"] + ([] if compensate else ["--no-compensation"])
    # a fresh intermediate process per run: RUSAGE_CHILDREN is the maximum over all children
    wrap = ("import resource, subprocess, sys; r = subprocess.run(sys.argv[1:], capture_output=True, text=True); "
            "sys.stdout.write(r.stdout); sys.stderr.write(r.stderr); "
            "u = resource.getrusage(resource.RUSAGE_CHILDREN); "
            "print('CPU_S', u.ru_utime + u.ru_stime); print('RSS_KB', u.ru_maxrss); sys.exit(r.returncode)")
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-c", wrap, *cmd], capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if r.returncode:
        print(r.stderr, file=sys.stderr)
        raise SystemExit(r.returncode)
    lines = r.stdout.strip().splitlines()
    rss_mb = int(lines[-1].split()[1]) / 1024
    cpu_s = float(lines[-2].split()[1])
    res = {"clip": str(clip_path), "compensate": compensate, "seconds": round(wall, 1), "cpu_s": round(cpu_s, 1),
           "peak_rss_mb": round(rss_mb, 1), "loadavg_1m": round(os.getloadavg()[0], 2), "summary": lines[0]}
    print(json.dumps(res))
    return res


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="benchmarks/long_recording.py")
    sub = p.add_subparsers(dest="what", required=True)
    m = sub.add_parser("make")
    m.add_argument("out")
    m.add_argument("--minutes", type=float, default=10)
    m.add_argument("--size", default="640x480")
    m.add_argument("--gop", type=int, default=60)
    a = sub.add_parser("access")
    a.add_argument("clip")
    a.add_argument("--tiles", type=int, default=4)
    a.add_argument("--span", type=float, default=0.4)
    t = sub.add_parser("track")
    t.add_argument("clip")
    t.add_argument("--out", required=True)
    t.add_argument("--no-compensation", action="store_true", help="skip the 2D ego-motion (registration)")
    args = p.parse_args(argv)
    if args.what == "make":
        w, h = (int(x) for x in args.size.split("x"))
        print(make(Path(args.out), args.minutes, (w, h), args.gop))
    elif args.what == "access":
        access(Path(args.clip), args.tiles, args.span)
    else:
        track(Path(args.clip), Path(args.out), not args.no_compensation)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
