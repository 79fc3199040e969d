"""`sim`: the simulated observer of docs/formats.md (single and several interactions), for offline evaluation only.

For event E at frame T_E, frame f is truly "after E" when f >= T_E. Each shown frame's state is
perceived wrongly with probability 0.5 * exp(-|f - T_E| / (tau * fps)) (tau = 0: never wrong).
A grid is answered with the first tile perceived as after E (-1 if none), except that with
probability `lapse` a uniformly random tile is answered instead. A state question reports the
perceived state of its one frame ("yes" = after E: in contact for contact, separated for
separation). Answers are text, so they pass through the same parser and cache as a real VLM's.
Randomness comes from a numpy Generator seeded by (seed, clip, kind, event, frames, trial).

Several interactions (section 8): a question about event type E of hand h is scored against the
true E event of hand h nearest to the middle of the frames shown (ties: the earlier), then by the
rule above, so a clip with one interaction gets exactly the one-interaction answers; with no hand
given the nearest E event of either hand counts, and an annotation that names no hand matches
every hand. With no such event, every frame is before E (no tile is after it, the state is "no").
A pair question (a, b) perceives each frame as in or out of contact -- in contact while some
interaction of hand h holds, [contact, separation) -- wrongly with probability
0.5 * exp(-d / (tau * fps)), d = the frame's distance to the nearest true event of hand h (no
hand given: the hand of the true event nearest to the pair's middle), and answers "contact" for
out -> in, "separation" for in -> out, "neither" otherwise. The random draws do not depend on the
hand asked about.

Per-frame state (section 9, kind "frames"): for frame f and hand h the truth is "holding o" when
an interaction of h with object o has contact <= f < separation, else "free" (no hand given: any
hand's interaction). It is perceived wrongly with probability 0.5 * exp(-d / (tau * fps)), d =
the distance from f to the nearest true event of h: "holding o" is then seen as "free" or, when
h handles another object, as holding the object of h's nearest interaction with another one
(one of the two, evenly); "free" as holding the object of h's nearest interaction. With
probability `lapse` one uniformly drawn tile gets a uniformly drawn state instead (free or
holding one of h's objects). "Not visible" is never answered. Objects are named as the
annotation names them ("object" when it does not).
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
        self._truth: dict[str, int | None] = {}
        self._interactions: list[tuple[str | None, int, int]] = []
        self._objects: list[str] = []
        self._bound = False
        self._fps = 0.0
        self._clip_id = ""

    def bind(self, ctx: ClipContext) -> None:
        from ..clip import load_annotation   # the observer is evaluation machinery: it reads the truth

        ann = load_annotation(ctx.clip)
        if ann is None:
            raise InputError(f"{getattr(ctx.clip, 'path', ctx.clip)}: --vlm sim needs the clip's annotation.json "
                             "(the simulated observer is for evaluation on annotated clips only)")
        self.ctx = ctx
        inter = ann.all_interactions()
        self._truth = {"contact": ann.contact_frame, "separation": ann.separation_frame}
        self._interactions = [(i.hand, int(i.contact_frame), int(i.separation_frame)) for i in inter]
        self._objects = [getattr(i, "object", None) or "object" for i in inter]   # per interaction
        self._fps = float(ctx.clip.fps)
        key = ctx.clip.content_key() if hasattr(ctx.clip, "content_key") else str(getattr(ctx.clip, "path", ""))
        self._clip_id = f"{getattr(ctx.clip, 'name', '')}:{key}:{self._truth['contact']}:{self._truth['separation']}"
        if len(inter) > 1:      # one interaction keeps the one-interaction identity (and so its answers)
            self._clip_id += ":" + hashlib.sha256(json.dumps(self._interactions).encode()).hexdigest()[:12]
        self._bound = True

    def params(self) -> dict:
        return {"tau": self.tau, "lapse": self.lapse, "seed": self.seed}

    def cache_scope(self) -> str:
        return self._clip_id

    def error_prob(self, f: int, t_event: int | None) -> float:
        if self.tau == 0 or t_event is None:
            return 0.0
        return 0.5 * math.exp(-abs(f - t_event) / (self.tau * self._fps))

    def _rng(self, req: VLMRequest) -> np.random.Generator:
        material = json.dumps([self.seed, self._clip_id, req.kind, req.event, list(req.frames), req.trial])
        digest = hashlib.sha256(material.encode()).digest()
        return np.random.default_rng(np.frombuffer(digest, dtype=np.uint32))

    def _events(self, event: str, hand: str | None) -> list[tuple[str | None, int]]:
        """True (hand, frame) events of type `event` a question about `hand` may be scored against."""
        k = 1 if event == "contact" else 2
        return [(i[0], i[k]) for i in self._interactions if hand is None or i[0] is None or i[0] == hand]

    def event_for(self, event: str, frames, hand: str | None = None) -> int | None:
        """The true frame a question about `event` of `hand` over `frames` is scored against:
        the nearest such event to the middle of the frames shown (ties: the earlier)."""
        evs = self._events(event, hand)
        if not evs:
            return None
        mid = (min(frames) + max(frames)) / 2
        return min((f for _, f in evs), key=lambda f: (abs(f - mid), f))

    def perceive(self, req: VLMRequest) -> tuple[list[bool], float, int]:
        """Per-frame perceived "after E", the lapse draw and the lapse tile (fixed draw order)."""
        if not getattr(self, "_bound", False):
            raise InputError("--vlm sim: bind() the clip before asking (the observer needs its annotation)")
        t_e = self.event_for(req.event, req.frames, getattr(req, "hand", None))
        rng = self._rng(req)
        u = rng.random(len(req.frames))
        lapse_u = float(rng.random())
        lapse_tile = int(rng.integers(1, len(req.frames) + 1))
        seen = [(t_e is not None and f >= t_e) != bool(u[i] < self.error_prob(f, t_e))
                for i, f in enumerate(req.frames)]
        return seen, lapse_u, lapse_tile

    def perceive_pair(self, req: VLMRequest) -> tuple[bool, bool]:
        """Perceived in-contact state of the pair's two frames (docs/formats.md §8)."""
        if not getattr(self, "_bound", False):
            raise InputError("--vlm sim: bind() the clip before asking (the observer needs its annotation)")
        hand = getattr(req, "hand", None)
        a, b = req.frames
        if hand is None:                 # the hand of the true event nearest to the pair's middle
            evs = [(h, f) for it in self._interactions for h, f in ((it[0], it[1]), (it[0], it[2]))]
            mid = (a + b) / 2
            hand = min(evs, key=lambda e: (abs(e[1] - mid), e[1]))[0] if evs else None
        mine = [i for i in self._interactions if hand is None or i[0] is None or i[0] == hand]
        ev_frames = [f for i in mine for f in (i[1], i[2])]
        rng = self._rng(req)
        u = rng.random(2)
        out = []
        for x, f in enumerate((a, b)):
            truth = any(c <= f < s for _, c, s in mine)
            d = min((abs(f - e) for e in ev_frames), default=None)
            p = 0.0 if d is None else self.error_prob(0, d)
            out.append(truth != bool(u[x] < p))
        return out[0], out[1]

    def perceive_states(self, req: VLMRequest) -> list[str | None]:
        """Per tile, the object the hand is perceived holding (None: free), by the rule of the
        module doc (fixed draw order: error draws, choice draws, lapse draw, lapse tile, lapse state)."""
        if not getattr(self, "_bound", False):
            raise InputError("--vlm sim: bind() the clip before asking (the observer needs its annotation)")
        hand = getattr(req, "hand", None)
        mine = [(c, s, o) for (h, c, s), o in zip(self._interactions, self._objects)
                if hand is None or h is None or h == hand]
        events = [f for c, s, _ in mine for f in (c, s)]
        rng = self._rng(req)
        n = len(req.frames)
        u, pick = rng.random(n), rng.random(n)
        lapse_u, lapse_tile, lapse_pick = float(rng.random()), int(rng.integers(n)), float(rng.random())
        out: list[str | None] = []
        for k, f in enumerate(req.frames):
            truth = next((o for c, s, o in mine if c <= f < s), None)
            d = min((abs(f - e) for e in events), default=None)
            p = 0.0 if d is None else self.error_prob(0, d)
            if u[k] < p:
                others = sorted(((min(abs(f - c), abs(f - s)), o) for c, s, o in mine if o != truth),
                                key=lambda x: x[0])
                if truth is None:
                    truth = others[0][1] if others else None
                else:
                    alt: list[str | None] = [None] + ([others[0][1]] if others else [])
                    truth = alt[min(int(pick[k] * len(alt)), len(alt) - 1)]
            out.append(truth)
        if lapse_u < self.lapse:
            choices: list[str | None] = [None] + sorted(set(self._objects[i] for i, (h, _, _) in enumerate(self._interactions)
                                                           if hand is None or h is None or h == hand))
            out[lapse_tile] = choices[min(int(lapse_pick * len(choices)), len(choices) - 1)]
        return out

    def complete(self, req: VLMRequest) -> VLMReply:
        if req.kind == "frames":
            seen = self.perceive_states(req)
            return VLMReply(text="\n".join(f"{k}: free" if o is None else f"{k}: holding {o}"
                                           for k, o in enumerate(seen, 1)))
        if req.kind == "pair":
            in_a, in_b = self.perceive_pair(req)
            return VLMReply(text="contact" if (not in_a and in_b) else "separation" if (in_a and not in_b)
                            else "neither")
        seen, lapse_u, lapse_tile = self.perceive(req)
        if req.kind == "state":
            return VLMReply(text="yes" if seen[0] else "no")
        if lapse_u < self.lapse:
            return VLMReply(text=str(lapse_tile))
        tile = next((i + 1 for i, s in enumerate(seen) if s), -1)
        return VLMReply(text=str(tile))
