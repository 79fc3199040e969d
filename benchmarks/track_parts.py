"""Parts of the track stage measured on their own (docs/benchmarks-archive.md, the track stage on two cores).

    python benchmarks/track_parts.py mediapipe VIDEO [--frames 240]   one instance vs two in threads
    python benchmarks/track_parts.py decode VIDEO                     PyAV decoding by thread type
    python benchmarks/track_parts.py align VIDEO                      2D chains: 640 px / 400 corners vs the default

`align` warps frames 6, 12, ... after frames 0, 30 and 60 onto them with each chain's homographies
and prints the mean absolute grey difference over the overlap (lower: the chain aligns better).
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np


def _frames(path: str, n: int | None = None) -> list[np.ndarray]:
    import av

    out = []
    with av.open(path) as c:
        for i, f in enumerate(c.decode(video=0)):
            if n is not None and i >= n:
                break
            out.append(f.to_ndarray(format="rgb24"))
    return out


def mediapipe(args) -> None:
    import threading

    from egoloc.hands.mediapipe_hands import MediapipeDetector

    frames = _frames(args.video, args.frames)
    dets = [MediapipeDetector(chunk_frames=None) for _ in range(2)]
    for d in dets:
        d.detect(frames[0], 0)                     # models loaded before timing
    rest = list(range(1, len(frames)))

    def run(det, idx):
        for i in idx:
            det.detect(frames[i], i)

    t, c = time.perf_counter(), time.process_time()
    run(dets[0], rest)
    print(f"one instance, {len(rest)} frames: wall {time.perf_counter() - t:.2f} s, CPU {time.process_time() - c:.2f} s")
    half = len(rest) // 2
    t, c = time.perf_counter(), time.process_time()
    ths = [threading.Thread(target=run, args=(d, r)) for d, r in zip(dets, (rest[:half], rest[half:]))]
    for th in ths:
        th.start()
    for th in ths:
        th.join()
    print(f"two instances in threads, halves: wall {time.perf_counter() - t:.2f} s, CPU {time.process_time() - c:.2f} s")


def decode(args) -> None:
    import av

    for tt in ("AUTO", "FRAME", "SLICE", None):
        t, c = time.perf_counter(), time.process_time()
        with av.open(args.video) as ct:
            s = ct.streams.video[0]
            if tt:
                s.codec_context.thread_type = tt
            n = sum(1 for f in ct.decode(s) if f.reformat(format="rgb24").to_ndarray() is not None)
        print(f"thread_type {tt or 'default'}: {n} frames, CPU {time.process_time() - c:.2f} s, "
              f"wall {time.perf_counter() - t:.2f} s")


def align(args) -> None:
    import cv2

    from egoloc.clip import load_clip
    from egoloc.motion import compute_track
    from egoloc.motion.planar import PlanarConfig

    clip = load_clip(Path(args.video))
    grey = [cv2.cvtColor(f, cv2.COLOR_RGB2GRAY) for f in _frames(args.video)]
    h, w = grey[0].shape
    for name, cfg in (("640 px, 400 corners", PlanarConfig(max_side=640, max_corners=400, retry_corners=0)),
                      ("default", PlanarConfig())):
        t = compute_track(clip, use_cache=False, mode="2d", hands="mediapipe", planar=cfg)
        H = np.array(t.diagnostics["frame0_from_frame"])
        diffs = []
        for ref in (0, 30, 60):
            for i in range(ref + 6, len(grey), 6):
                Hr = np.linalg.inv(H[ref]) @ H[i]
                warped = cv2.warpPerspective(grey[i], Hr, (w, h))
                seen = cv2.warpPerspective(np.ones_like(grey[i]), Hr, (w, h)) > 0
                if seen.mean() >= 0.2:
                    diffs.append(np.mean(np.abs(grey[ref][seen].astype(float) - warped[seen])))
        print(f"{name}: mean absolute grey difference {np.mean(diffs):.2f} over {len(diffs)} frame pairs")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("part", choices=["mediapipe", "decode", "align"])
    p.add_argument("video")
    p.add_argument("--frames", type=int, default=240)
    args = p.parse_args()
    {"mediapipe": mediapipe, "decode": decode, "align": align}[args.part](args)


if __name__ == "__main__":
    main()
