"""Tiny hand-made clips and scripted backends for the localizer's unit tests (no renderer, no
motion stage: the speed curve is given, so each test controls exactly what sampling sees)."""
from __future__ import annotations

import json
import uuid
from pathlib import Path
from typing import Callable

import numpy as np

from egoloc.motion.track import Track
from egoloc.vlm.base import Backend, VLMReply, VLMRequest


def make_clip(root: Path, n: int = 60, contact: int = 20, separation: int = 40, fps: float = 30.0,
              size=(32, 24)) -> Path:
    import cv2

    d = Path(root)
    (d / "color").mkdir(parents=True, exist_ok=True)
    w, h = size
    for i in range(n):
        img = np.full((h, w, 3), i % 256, np.uint8)
        cv2.imwrite(str(d / "color" / f"{i:06d}.png"), img)
    (d / "clip.json").write_text(json.dumps({"fps": fps, "width": w, "height": h}))
    (d / "annotation.json").write_text(json.dumps({"contact_frame": contact, "separation_frame": separation}))
    return d


def make_track(speed, fps: float = 30.0, detected=True) -> Track:
    s = np.asarray(speed, dtype=np.float64)
    n = len(s)
    return Track(fps=fps, num_frames=n, mode="2d", speed_unit="px/s",
                 hand_detected=np.full(n, bool(detected)), hand_px=np.zeros((n, 2)), speed=s,
                 status="ok" if detected else "no_hand")


def v_speed(n: int, minima: tuple[int, ...], base: float = 100.0) -> np.ndarray:
    """A speed curve with sharp minima at the given frames."""
    x = np.arange(n, dtype=float)
    s = np.full(n, base)
    for m in minima:
        s = np.minimum(s, 2.0 * np.abs(x - m) + 1.0)
    return s


class Scripted(Backend):
    """A backend answering by a function of the request (and logging every request)."""

    name = "scripted"
    model = "scripted"

    def __init__(self, tile: Callable[[VLMRequest], str], state: Callable[[VLMRequest], str] | None = None):
        self._tile, self._state = tile, state or (lambda r: "yes")
        self.log: list[VLMRequest] = []
        self._scope = uuid.uuid4().hex      # never shared: id() is reused once an instance is freed

    def complete(self, req: VLMRequest) -> VLMReply:
        self.log.append(req)
        return VLMReply(text=(self._tile if req.kind == "tile" else self._state)(req))

    def cache_scope(self) -> str:
        return self._scope


def first_after(truth: dict[str, int]):
    """A perfect judge: the first tile at or after the event, else -1."""
    def tile(req: VLMRequest) -> str:
        t = truth[req.event]
        for k, f in enumerate(req.frames):
            if f >= t:
                return str(k + 1)
        return "-1"

    def state(req: VLMRequest) -> str:
        return "yes" if req.frames[0] >= truth[req.event] else "no"

    return tile, state
