"""`sim`: the simulated observer of docs/formats.md, for offline evaluation only.

For event E at frame T_E, frame f is truly "after E" when f >= T_E. Each shown frame's state is
perceived wrongly with probability 0.5 * exp(-|f - T_E| / (tau * fps)) (tau = 0: never wrong).
A grid is answered with the first tile perceived as after E (-1 if none), except that with
probability `lapse` a uniformly random tile is answered instead. A state question reports the
perceived state of its one frame ("yes" = after E: in contact for contact, separated for
separation). Answers are text, so they pass through the same parser and cache as a real VLM's.
Randomness comes from a numpy Generator seeded by (seed, clip, kind, event, frames, trial).
"""
from __future__ import annotations

import hashlib
import json
import math

import numpy as np

from ..errors import InputError
from .base import Backend, ClipContext, VLMReply, VLMRequest


class SimBackend(Backend):
    name = "sim"
    model = "simulated-observer"
    simulated = True

    def __init__(self, tau: float = 0.1, lapse: float = 0.05, seed: int = 0):
        if not (math.isfinite(tau) and tau >= 0):
            raise InputError(f"--vlm sim: tau must be >= 0 seconds (got {tau})")
        if not (0.0 <= lapse <= 1.0):
            raise InputError(f"--vlm sim: lapse must be within 0..1 (got {lapse})")
        self.tau, self.lapse, self.seed = float(tau), float(lapse), int(seed)
        self.ctx = None
        self._truth: dict[str, int] = {}
        self._fps = 0.0
        self._clip_id = ""

    def bind(self, ctx: ClipContext) -> None:
        from ..clip import load_annotation

        ann = load_annotation(ctx.clip)
        if ann is None:
            raise InputError(f"{getattr(ctx.clip, 'path', ctx.clip)}: --vlm sim needs the clip's annotation.json "
                             "(the simulated observer is for evaluation on annotated clips only)")
        self.ctx = ctx
        self._truth = {"contact": int(ann.contact_frame), "separation": int(ann.separation_frame)}
        self._fps = float(ctx.clip.fps)
        key = ctx.clip.content_key() if hasattr(ctx.clip, "content_key") else str(getattr(ctx.clip, "path", ""))
        self._clip_id = f"{getattr(ctx.clip, 'name', '')}:{key}:{self._truth['contact']}:{self._truth['separation']}"

    def params(self) -> dict:
        return {"tau": self.tau, "lapse": self.lapse, "seed": self.seed}

    def cache_scope(self) -> str:
        return self._clip_id

    def error_prob(self, f: int, t_event: int) -> float:
        if self.tau == 0:
            return 0.0
        return 0.5 * math.exp(-abs(f - t_event) / (self.tau * self._fps))

    def _rng(self, req: VLMRequest) -> np.random.Generator:
        material = json.dumps([self.seed, self._clip_id, req.kind, req.event, list(req.frames), req.trial])
        digest = hashlib.sha256(material.encode()).digest()
        return np.random.default_rng(np.frombuffer(digest, dtype=np.uint32))

    def perceive(self, req: VLMRequest) -> tuple[list[bool], float, int]:
        """Per-frame perceived "after E", the lapse draw and the lapse tile (fixed draw order)."""
        if not self._truth:
            raise InputError("--vlm sim: bind() the clip before asking (the observer needs its annotation)")
        t_e = self._truth[req.event]
        rng = self._rng(req)
        u = rng.random(len(req.frames))
        lapse_u = float(rng.random())
        lapse_tile = int(rng.integers(1, len(req.frames) + 1))
        seen = [(f >= t_e) != bool(u[i] < self.error_prob(f, t_e)) for i, f in enumerate(req.frames)]
        return seen, lapse_u, lapse_tile

    def complete(self, req: VLMRequest) -> VLMReply:
        seen, lapse_u, lapse_tile = self.perceive(req)
        if req.kind == "state":
            return VLMReply(text="yes" if seen[0] else "no")
        if lapse_u < self.lapse:
            return VLMReply(text=str(lapse_tile))
        tile = next((i + 1 for i, s in enumerate(seen) if s), -1)
        return VLMReply(text=str(tile))
