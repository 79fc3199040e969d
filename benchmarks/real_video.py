"""An 18 s real test recording: demo clips 1 and 2, each played forward then backward, four times.

    python benchmarks/real_video.py OUT.mp4 [--demo DIR] [--times 4]

960x540, 30 FPS, H.264 (PyAV). Played backward, the hands' motion reverses, so the recording
keeps real hands, real camera motion and real compression for 18 s from 2.3 s of footage.
"""
from __future__ import annotations

import argparse
from fractions import Fraction
from pathlib import Path


def decode(path: Path) -> list:
    import av

    with av.open(str(path)) as c:
        return [f.to_ndarray(format="rgb24") for f in c.decode(c.streams.video[0])]


def make(out: Path, demo: Path, times: int = 4, fps: int = 30) -> int:
    import av

    pieces = [decode(demo / "video1.mp4"), decode(demo / "video2.mp4")]
    frames = []
    for _ in range(times):
        for p in pieces:
            frames += p + p[::-1]
    h, w = frames[0].shape[:2]
    with av.open(str(out), "w") as o:
        s = o.add_stream("libx264", rate=fps)
        s.width, s.height, s.pix_fmt = w, h, "yuv420p"
        s.codec_context.options = {"crf": "18", "preset": "veryfast"}
        s.codec_context.time_base = Fraction(1, fps)
        for i, rgb in enumerate(frames):
            vf = av.VideoFrame.from_ndarray(rgb, format="rgb24")
            vf.pts, vf.time_base = i, Fraction(1, fps)
            for pk in s.encode(vf):
                o.mux(pk)
        for pk in s.encode():
            o.mux(pk)
    return len(frames)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--demo", type=Path, default=Path("/work/shared/data/egoloc-demo"))
    ap.add_argument("--times", type=int, default=4)
    a = ap.parse_args()
    n = make(a.out, a.demo, a.times)
    print(f"wrote {a.out}: {n} frames")


if __name__ == "__main__":
    main()
