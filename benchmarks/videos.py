"""Synthetic test videos written with PyAV (explicit presentation timestamps, chosen GOP)."""
from __future__ import annotations

from fractions import Fraction
from pathlib import Path
from typing import Callable, Sequence

import numpy as np


def stamp(i: int, size: tuple[int, int]) -> np.ndarray:
    """A frame whose content names its index: 16 bars, bit k of i white or black, on a drifting
    texture (so that the encoder has real motion to code)."""
    w, h = size
    yy, xx = np.mgrid[0:h, 0:w]
    tex = (((xx + 2 * i) // 16 + yy // 16) % 2 * 60 + 60).astype(np.uint8)
    img = np.repeat(tex[:, :, None], 3, axis=2)
    bw = w // 16
    for k in range(16):
        img[: h // 4, k * bw:(k + 1) * bw] = 255 if (i >> k) & 1 else 0
    return img


def read_stamp(rgb: np.ndarray) -> int:
    h, w = rgb.shape[:2]
    bw = w // 16
    bits = [rgb[h // 16: h // 6, k * bw + bw // 4:(k + 1) * bw - bw // 4].mean() > 127 for k in range(16)]
    return int(sum(1 << k for k, b in enumerate(bits) if b))


def write_video(path: Path, n: int, size: tuple[int, int] = (320, 240), fps: int = 30, gop: int = 30,
                times_s: Sequence[float] | None = None, frame: Callable[[int, tuple[int, int]], np.ndarray] = stamp,
                bframes: int = 2, crf: int = 23) -> Path:
    """H.264 mp4 of n frames; `times_s` gives each frame's presentation time (variable frame rate),
    else frame i is at i / fps."""
    import av

    path = Path(path)
    with av.open(str(path), "w") as out:
        s = out.add_stream("libx264", rate=fps)
        s.width, s.height = size
        s.pix_fmt = "yuv420p"
        s.codec_context.gop_size = gop
        s.codec_context.max_b_frames = bframes
        s.codec_context.options = {"crf": str(crf), "preset": "ultrafast" if bframes == 0 else "veryfast",
                                   "keyint_min": str(gop), "sc_threshold": "0"}
        tb = Fraction(1, 90000)
        s.codec_context.time_base = tb
        for i in range(n):
            vf = av.VideoFrame.from_ndarray(frame(i, size), format="rgb24")
            t = times_s[i] if times_s is not None else i / fps
            vf.pts = int(round(t / tb))
            vf.time_base = tb
            for p in s.encode(vf):
                out.mux(p)
        for p in s.encode():
            out.mux(p)
    return path


def letterbox(rgb: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Fit inside size (w, h), keeping the aspect ratio, on black."""
    import cv2

    w, h = size
    s = min(w / rgb.shape[1], h / rgb.shape[0])
    nw, nh = int(round(rgb.shape[1] * s)), int(round(rgb.shape[0] * s))
    out = np.zeros((h, w, 3), np.uint8)
    x, y = (w - nw) // 2, (h - nh) // 2
    out[y:y + nh, x:x + nw] = cv2.resize(rgb, (nw, nh), interpolation=cv2.INTER_AREA)
    return out


def join_videos(paths: Sequence[Path], out: Path, size: tuple[int, int] = (960, 540), fps: int = 30) -> list[int]:
    """One recording from several videos, each letterboxed to `size`; returns the first frame of
    every piece after the first (the joins)."""
    import av

    frames, joins = [], []
    for p in paths:
        if frames:
            joins.append(len(frames))
        with av.open(str(p)) as c:
            for f in c.decode(video=0):
                frames.append(letterbox(f.to_ndarray(format="rgb24"), size))
    write_video(out, len(frames), size=size, fps=fps, gop=60, frame=lambda i, _s: frames[i], crf=20)
    return joins
