"""Tiny clips for batch tests: clip format v1 directories (color/ PNGs, masks/, clip.json,
annotation.json) of a disc ("hand") that reaches a box, pushes it, and leaves. A few milliseconds
each, so a 100-clip batch is cheap; each seed moves differently, so results differ per clip."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np


def tiny_clip(out: Path, seed: int, size=(64, 48), frames: int = 20, fps: float = 5.0) -> Path:
    import cv2

    rng = np.random.default_rng(seed)
    w, h = size
    c = int(rng.integers(4, 8))
    s = int(rng.integers(c + 5, frames - 4))
    box = (int(w * 0.55), int(h * 0.35), int(w * 0.8), int(h * 0.7))
    start = np.array([rng.uniform(2, 10), rng.uniform(h * 0.3, h * 0.7)])
    touch = np.array([box[0] - 4.0, (box[1] + box[3]) / 2])
    leave = np.array([rng.uniform(2, 12), rng.uniform(4, h - 4)])
    (out / "color").mkdir(parents=True, exist_ok=True)
    (out / "masks").mkdir(parents=True, exist_ok=True)
    bg = rng.integers(60, 120)
    for i in range(frames):
        if i <= c:
            p = start + (touch - start) * (i / c)
        elif i <= s:
            p = touch + np.array([0.3 * (i - c), 0.0])
        else:
            p = touch + np.array([0.3 * (s - c), 0]) + (leave - touch) * ((i - s) / (frames - 1 - s))
        img = np.full((h, w, 3), bg, np.uint8)
        cv2.rectangle(img, box[:2], box[2:], (40, 90, 200), -1)
        mask = np.zeros((h, w), np.uint8)
        cv2.circle(mask, (int(p[0]), int(p[1])), 4, 255, -1)
        img[mask > 0] = (200, 160, 130)
        cv2.imwrite(str(out / "color" / f"{i:06d}.png"), img[:, :, ::-1])
        cv2.imwrite(str(out / "masks" / f"{i:06d}.png"), mask)
    (out / "clip.json").write_text(json.dumps({"fps": fps, "width": w, "height": h}))
    (out / "annotation.json").write_text(json.dumps({"contact_frame": c, "separation_frame": s}))
    return out


def tiny_dataset(root: Path, n: int, seed: int = 0) -> list[Path]:
    return [tiny_clip(root / f"clip{i:03d}", seed * 100003 + i) for i in range(n)]


# ---- picklable task functions for worker-pool tests (spawned workers import this module) ------

def die_on_three(x: int) -> int:
    """x * 10, except that item 3 kills its own worker process (as the OOM killer would)."""
    import os
    import signal

    if x == 3:
        os.kill(os.getpid(), signal.SIGKILL)
    return x * 10


def sleep_then_echo(x: float) -> float:
    import time

    time.sleep(x)
    return x
