"""VLMClient: the questions EgoLoc asks, over any backend, with the one prompt table, parser,
retry policy and response cache. Callers never see a backend exception for a failed call: they
get an answer with ok=False and a reason (only InputError, the user's problem, propagates)."""
from __future__ import annotations

import random
import threading
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable, Sequence

from ..errors import InputError
from .accounting import CallStats, cost_usd
from .base import Backend, ClipContext, VLMReply, VLMRequest
from .cache import CacheEntry, ResponseCache, request_key
from .errors import PermanentError, TransientError
from .objects import ObjectNames
from .parse import (MAX_REPLY_CHARS, ParsedPair, ParsedState, ParsedStates, ParsedTile, answer_text,
                    parse_frame_states, parse_pair, parse_state, parse_tile)
from .prompts import PROMPT_HASH, build_prompt, check_view, reask_prompt
from .redact import kept_text, scrub_value
from .retry import RateLimiter, call_with_retry, policy_from_env

EVENTS = ("contact", "separation")
HANDS = ("right", "left")


@dataclass(frozen=True)
class TileAnswer:
    ok: bool
    tile: int | None = None     # 1-based number as shown on the grid
    frame: int | None = None    # frames[tile - 1]
    none: bool = False          # the model said -1 / none of the tiles
    raw: str = ""
    error: str | None = None
    cached: bool = False


@dataclass(frozen=True)
class StateAnswer:
    ok: bool
    value: bool | None = None   # contact: True = in obvious contact; separation: True = in obvious separation
    raw: str = ""
    error: str | None = None
    cached: bool = False


@dataclass(frozen=True)
class PairAnswer:
    ok: bool
    value: str | None = None    # "contact" | "separation" | "neither" between the two frames
    raw: str = ""
    error: str | None = None
    cached: bool = False


@dataclass(frozen=True)
class FrameState:
    """One tile of a per-frame state answer."""

    frame: int                  # the clip frame the tile shows
    state: str                  # "free" | "holding" (touching or holding `object`) | "not_visible"
    object: str | None = None   # the object's name as first named in this clip (egoloc.vlm.objects)


@dataclass(frozen=True)
class FrameStatesAnswer:
    ok: bool
    states: tuple[FrameState, ...] = ()   # one per tile, in tile order (empty when not ok)
    raw: str = ""
    error: str | None = None
    cached: bool = False


class VLMClient:
    def __init__(self, backend: Backend, cache_dir: str | Path | None = None, use_cache: bool = True,
                 max_retries: int | None = None, backoff_s: float | None = None,
                 max_backoff_s: float | None = None,
                 rate_limiter: RateLimiter | None = None, *, sleep: Callable[[float], None] = time.sleep,
                 seed: int | None = None):
        """Retry settings left as None come from EGOLOC_VLM_RETRIES (4), EGOLOC_VLM_BACKOFF (1 s)
        and EGOLOC_VLM_MAX_BACKOFF (30 s), so a whole `egoloc locate/evaluate` run can be tuned."""
        self.backend = backend
        self.cache = ResponseCache(cache_dir)
        self.use_cache = use_cache
        self.policy = policy_from_env(max_retries, backoff_s, max_backoff_s)
        self.rate_limiter = rate_limiter
        self._sleep = sleep
        self._rng = random.Random(seed)
        self._lock = threading.Lock()
        self.stats = CallStats()
        self.view = "ego"                 # set per clip by bind() (ClipContext.view)
        self.objects = ObjectNames()      # objects named in the bound clip's state answers

    # ---- provenance ---------------------------------------------------------------------------
    @property
    def simulated(self) -> bool:
        return bool(self.backend.simulated)

    def describe(self) -> dict:
        b = self.backend
        return {"backend": b.name, "spec": getattr(b, "spec", "") or b.name, "model": b.model,
                "simulated": bool(b.simulated), "params": b.params(), "prompt_hash": PROMPT_HASH,
                "price_per_mtok": list(b.price_per_mtok) if b.price_per_mtok else None,
                **({"endpoint": b.endpoint()} if callable(getattr(b, "endpoint", None)) else {})}

    def reset_stats(self) -> CallStats:
        """Zero the counters (e.g. per clip); returns the previous ones."""
        with self._lock:
            old, self.stats = self.stats, CallStats()
        return old

    def bind(self, ctx: ClipContext) -> None:
        """Bind the backend to a clip: its view words the prompts, and object names start afresh."""
        view = getattr(ctx, "view", "ego") or "ego"
        check_view(view)
        self.view = view
        self.objects = ObjectNames()
        self.backend.bind(ctx)

    # ---- the two questions --------------------------------------------------------------------
    def choose_tile(self, event: str, grid_png: bytes, frames: Sequence[int], trial: int = 0,
                    hand: str | None = None, *, target: str | None = None) -> TileAnswer:
        """Which numbered tile of the grid is closest to the start (contact) / end (separation)?
        `hand` asks about one of the wearer's hands (None: whichever hand acts); `target` names the
        object in the prompt (prompts.build_prompt)."""
        _check_event(event)
        _check_hand(hand)
        frames = tuple(int(f) for f in frames)
        if not frames:
            raise ValueError("choose_tile needs at least one frame")
        n = len(frames)
        req = VLMRequest(kind="tile", event=event, prompt=build_prompt("tile", event, n, target, hand=hand, view=self.view),  # type: ignore[arg-type]
                         image_png=bytes(grid_png), frames=frames, trial=int(trial), hand=hand)  # type: ignore[arg-type]
        parsed, raw, err, cached = self._ask(req, lambda t: parse_tile(t, n))
        if parsed is None or not parsed.ok:
            return TileAnswer(ok=False, raw=raw, error=err, cached=cached)
        assert isinstance(parsed, ParsedTile)
        frame = frames[parsed.tile - 1] if parsed.tile is not None else None
        return TileAnswer(ok=True, tile=parsed.tile, frame=frame, none=parsed.none, raw=raw, cached=cached)

    def judge_state(self, event: str, frame_png: bytes, frame: int, trial: int = 0,
                    hand: str | None = None, *, target: str | None = None) -> StateAnswer:
        """Is the hand in obvious contact (event contact) / separation (event separation) in this frame?"""
        _check_event(event)
        _check_hand(hand)
        req = VLMRequest(kind="state", event=event, prompt=build_prompt("state", event, 1, target, hand=hand, view=self.view),  # type: ignore[arg-type]
                         image_png=bytes(frame_png), frames=(int(frame),), trial=int(trial), hand=hand)  # type: ignore[arg-type]
        parsed, raw, err, cached = self._ask(req, lambda t: parse_state(t, event))
        if parsed is None or not parsed.ok:
            return StateAnswer(ok=False, raw=raw, error=err, cached=cached)
        assert isinstance(parsed, ParsedState)
        return StateAnswer(ok=True, value=parsed.value, raw=raw, cached=cached)

    def judge_pair(self, pair_png: bytes, a: int, b: int, trial: int = 0, hand: str | None = None) -> PairAnswer:
        """Between frame a and the later frame b (shown side by side), did the hand make contact,
        separate, or neither?"""
        _check_hand(hand)
        if not int(a) < int(b):
            raise ValueError(f"judge_pair needs a < b (got {a}, {b})")
        req = VLMRequest(kind="pair", event="change", prompt=build_prompt("pair", "change", hand=hand, view=self.view),
                         image_png=bytes(pair_png), frames=(int(a), int(b)), trial=int(trial), hand=hand)  # type: ignore[arg-type]
        parsed, raw, err, cached = self._ask(req, parse_pair)
        if parsed is None or not parsed.ok:
            return PairAnswer(ok=False, raw=raw, error=err, cached=cached)
        assert isinstance(parsed, ParsedPair)
        return PairAnswer(ok=True, value=parsed.value, raw=raw, cached=cached)

    def frame_states(self, grid_png: bytes, frames: Sequence[int], trial: int = 0,
                     hand: str | None = None) -> FrameStatesAnswer:
        """The per-frame state question (docs/state-question.md): for each numbered tile of the
        grid, is `hand` free, holding (or touching) an object and which one, or not visible?
        The objects named so far in this clip are offered back in the prompt, and every name in
        the answer is resolved to the first name of its object (egoloc.vlm.objects), so that a
        change of name is a change of object only when it names another one. An answer that
        does not give every tile a state is re-asked once, then a failure."""
        _check_hand(hand)
        frames = tuple(int(f) for f in frames)
        if not frames:
            raise ValueError("frame_states needs at least one frame")
        n = len(frames)
        prompt = build_prompt("frames", "state", n, hand=hand, view=self.view, names=self.objects.offered())
        req = VLMRequest(kind="frames", event="state", prompt=prompt, image_png=bytes(grid_png),  # type: ignore[arg-type]
                         frames=frames, trial=int(trial), hand=hand)  # type: ignore[arg-type]
        parsed, raw, err, cached = self._ask(req, lambda t: parse_frame_states(t, n))
        if parsed is None or not parsed.ok:
            return FrameStatesAnswer(ok=False, raw=raw, error=err, cached=cached)
        assert isinstance(parsed, ParsedStates)
        states = tuple(FrameState(f, st.state, self.objects.resolve(st.object) if st.state == "holding" else None)
                       for f, st in zip(frames, parsed.states))
        return FrameStatesAnswer(ok=True, states=states, raw=raw, cached=cached)

    # ---- machinery ----------------------------------------------------------------------------
    def _ask(self, req: VLMRequest, parse: Callable[[str], ParsedTile | ParsedState | ParsedPair | ParsedStates]):
        """-> (parsed or None, kept raw text, error, cached). Cache, then call; re-ask once if
        unreadable. The raw text handed on (to result.json, reports) and cached is `_kept`: scrubbed
        and short; the cache keeps the parsed answer besides."""
        self._count(questions=1)
        key = request_key(self.backend, req) if self.use_cache else ""
        if self.use_cache:
            hit = self.cache.get(key)
            if hit is not None:
                # format 1 entries hold the whole reply: parsed, then written again, scrubbed and short
                p = parse(hit.answer if hit.answer is not None else self._redact_text(hit.text[:MAX_REPLY_CHARS]))
                if p.ok:                   # an entry the current parser cannot read is a miss
                    text = self._kept(hit.text)
                    if hit.answer is None:
                        self.cache.put(key, replace(hit, text=text, answer=answer_text(p)))
                    self._count(cache_hits=1)
                    return p, text, None, True
        reply, err = self._call(req)
        if reply is None:
            self._count(failures=1)
            return None, "", err, False
        p = parse(reply.text)
        reasked = False
        if not p.ok:
            first_error = p.error
            self._count(reasks=1)
            reply2, err2 = self._call(replace(req, prompt=reask_prompt(req.prompt)))
            if reply2 is None:
                self._count(failures=1)
                return None, self._kept(reply.text), f"unreadable reply ({first_error}); re-ask failed: {err2}", False
            reply, p, reasked = reply2, parse(reply2.text), True
            if not p.ok:
                self._count(failures=1)
                return None, self._kept(reply.text), f"unreadable reply after one re-ask ({p.error})", False
        text = self._kept(reply.text)
        if self.use_cache:
            self.cache.put(key, CacheEntry(text=text, answer=answer_text(p), prompt_tokens=reply.prompt_tokens,
                                           completion_tokens=reply.completion_tokens,
                                           latency_s=reply.extra.get("latency_s"), reasked=reasked))
        return p, text, None, False

    def _call(self, req: VLMRequest) -> tuple[VLMReply | None, str | None]:
        """One backend question under the retry policy; accounts every attempt."""
        def attempt() -> VLMReply:
            t0 = time.perf_counter()
            try:
                reply = self.backend.complete(req)
            finally:
                self._count(calls=1, latency_s=time.perf_counter() - t0)
            if not isinstance(reply, VLMReply):
                reply = VLMReply(text="" if reply is None else str(reply))
            # the one place a server's words enter EgoLoc: scrubbed before anything parses,
            # caches, records or shows them (what the parser reads of a long reply, no more); the
            # reply's other fields are kept short
            reply = VLMReply(text=self._redact_text(str(reply.text)[:MAX_REPLY_CHARS]),
                             prompt_tokens=reply.prompt_tokens, completion_tokens=reply.completion_tokens,
                             extra=scrub_value(dict(reply.extra), self._kept))
            reply.extra.setdefault("latency_s", time.perf_counter() - t0)
            self._count(prompt_tokens=reply.prompt_tokens or 0, completion_tokens=reply.completion_tokens or 0,
                        cost_usd=cost_usd(self.backend.price_per_mtok, reply.prompt_tokens, reply.completion_tokens))
            return reply

        def guarded() -> VLMReply:
            try:
                return attempt()
            except (InputError, KeyboardInterrupt, SystemExit):
                raise
            except TransientError as e:
                if e.connection:
                    self._count(connection_failures=1)
                raise
            except PermanentError:
                raise
            except Exception as e:          # a backend bug: recorded as a failed answer, not a crash
                raise PermanentError(f"{type(e).__name__}: {e}") from e

        out = call_with_retry(guarded, self.policy, sleep=self._sleep, rng=self._rng,
                              before_attempt=self.rate_limiter.acquire if self.rate_limiter else None)
        self._count(retries=out.retries)
        if out.error is not None:
            return None, self._redact(out.error)
        return out.value, None  # type: ignore[return-value]

    def _redact(self, text: str) -> str:
        """An error message for the record: one line, scrubbed, at most 500 characters."""
        return self._redact_text(" ".join(self._redact_text(str(text)).split()))[:500]

    def _kept(self, text: str) -> str:
        """Server text as it is kept (redact.kept_text): scrubbed, at most KEPT_CHARS characters."""
        return kept_text(text, self._redact_text)

    def _redact_text(self, text: str) -> str:
        red = getattr(self.backend, "redact", None)
        return red(text) if callable(red) and isinstance(text, str) else text

    def _count(self, **inc) -> None:
        with self._lock:
            for k, v in inc.items():
                setattr(self.stats, k, getattr(self.stats, k) + v)


def _check_hand(hand: str | None) -> None:
    if hand is not None and hand not in HANDS:
        raise ValueError(f"hand must be 'right', 'left' or None, not {hand!r}")


def _check_event(event: str) -> None:
    if event not in EVENTS:
        raise ValueError(f"event must be 'contact' or 'separation', not {event!r}")
