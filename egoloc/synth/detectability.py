"""How often a hand detector finds the synthetic hands: a check of the benchmark itself (it reads
the clip's masks, so it is evaluation, never part of a method).

A frame counts once per visible hand (>= MIN_PX mask pixels; per hand where masks_right/ and
masks_left/ exist, else the union mask) and is found when one of the detector's candidates
overlaps that hand's true mask with IoU >= MIN_IOU.

    python -m egoloc.synth.detectability CLIP [CLIP ...]
"""
from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

MIN_PX = 20
MIN_IOU = 0.25


@dataclass(frozen=True)
class Detectability:
    found: int
    visible: int

    @property
    def rate(self) -> float:
        return self.found / self.visible if self.visible else float("nan")


def _true_masks(clip, i: int) -> list[np.ndarray]:
    import cv2

    base = Path(clip.path)
    if (base / "masks_right").is_dir():
        out = []
        for h in ("right", "left"):
            m = cv2.imread(str(base / f"masks_{h}" / f"{i:06d}.png"), cv2.IMREAD_UNCHANGED)
            if m is not None:
                out.append(m > 0)
        return out
    m = clip.mask(i)
    return [] if m is None else [m]


def detectability(clip_dir, detector: str = "mediapipe") -> Detectability:
    """Frames where the detector finds each visible hand, over frames where it is visible."""
    from egoloc.clip import load_clip
    from egoloc.hands import make_detector

    clip = load_clip(clip_dir)
    det = make_detector(detector, clip)
    found = visible = 0
    try:
        for i, rgb in clip.iter_frames():
            obs = det.detect(rgb, i)
            cands = [c for c in (obs.candidates or [obs]) if c.mask is not None]
            for m in _true_masks(clip, i):
                if m.sum() < MIN_PX:
                    continue
                visible += 1
                iou = max((float((c.mask & m).sum()) / max(float((c.mask | m).sum()), 1.0) for c in cands), default=0.0)
                found += iou >= MIN_IOU
    finally:
        det.close()
    return Detectability(found, visible)


def main(argv: list[str]) -> int:
    import json

    by_size: dict[str, list[int]] = {}
    for c in argv:
        r = detectability(c)
        meta = json.loads((Path(c) / "clip.json").read_text())
        key = f"{meta['width']}x{meta['height']}"
        acc = by_size.setdefault(key, [0, 0])
        acc[0] += r.found
        acc[1] += r.visible
        print(f"{c}: {r.found}/{r.visible}")
    for key, (f, v) in by_size.items():
        print(f"{key}: {f}/{v} = {f / max(v, 1):.0%}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
