"""The one VLM interface every backend implements.

A backend turns a `VLMRequest` (prompt text + one PNG image + what the image shows) into a
`VLMReply` (raw text + token counts). Everything else -- the prompt table, parsing, retries,
the response cache and call accounting -- lives once in `egoloc.vlm.client.VLMClient`, so every
backend (openai, azure, hf, heuristic, human, sim) is cached, retried and counted the same way.
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any, Literal

Event = Literal["contact", "separation", "change", "state"]
Kind = Literal["tile", "state", "pair", "frames"]
Hand = Literal["right", "left"]


@dataclass(frozen=True)
class VLMRequest:
    kind: Kind                 # "tile": which numbered tile; "state": is the hand in contact (separated)?
                               # "pair": between two frames, did a contact, a separation or neither happen?
                               # "frames": per tile, is the hand free, holding which object, or not visible?
    event: Event               # "change" for a pair question (it asks about both event types), "state" for frames
    prompt: str                # the full text sent to the model (from the prompt table)
    image_png: bytes           # the grid (tile), the single frame (state) or the two frames (pair), PNG
    frames: tuple[int, ...]    # clip frame index of each tile, in tile order (state: one; pair: (a, b); frames: each tile)
    trial: int = 0
    hand: Hand | None = None   # the wearer's hand asked about; None: whichever hand acts (one-hand methods)


#: completion tokens a per-frame state answer may need per tile ("12: holding red coffee mug")
FRAMES_TOKENS_PER_TILE = 12


def reply_tokens(req: VLMRequest, cap: int | None) -> int | None:
    """The completion-token cap for `req`: a backend's own (sized for "3" or "yes"), raised for a
    per-frame state question so that every tile's line fits (a cut answer is a partial one)."""
    if cap is None or req.kind != "frames":
        return cap
    return max(int(cap), FRAMES_TOKENS_PER_TILE * len(req.frames) + 16)


@dataclass
class VLMReply:
    text: str
    prompt_tokens: int | None = None
    completion_tokens: int | None = None
    extra: dict[str, Any] = field(default_factory=dict)


@dataclass
class ClipContext:
    """What a backend may know about the clip being processed. Real VLMs need only the image;
    the offline judge (heuristic) uses the clip's depth/masks and the hand track; the simulated
    observer reads the annotation (it is evaluation machinery, and marked simulated)."""

    clip: Any                  # egoloc.clip.Clip
    track: Any = None          # egoloc.motion.track.Track
    out_dir: Any = None        # the clip's output folder, when there is one (the human backend's images)
    questions: int | None = None   # at most how many questions the method asks for this clip (None: unknown)
    view: str = "ego"          # "ego" (a worn camera) or "third" (a camera watching the person): the prompts' words


class Backend(ABC):
    """A VLM backend. Subclasses set `name` (the --vlm spec), `model` and `simulated`."""

    name: str = "backend"
    spec: str = ""             # the --vlm spec that made it (set by make_backend; provenance)
    model: str = ""
    simulated: bool = False
    #: a person answers (the human backend): shown no truth, and its images kept where they can be found
    person: bool = False
    #: backends that cost money per call set USD per 1M tokens (prompt, completion)
    price_per_mtok: tuple[float, float] | None = None

    def bind(self, ctx: ClipContext) -> None:
        """Called once per clip before any request about it."""
        self.ctx = ctx

    @abstractmethod
    def complete(self, req: VLMRequest) -> VLMReply:
        """Answer one request. Raise `egoloc.vlm.errors.TransientError` for retryable failures
        (timeouts, 429, 5xx, dropped connections) and `PermanentError` for the rest."""

    def params(self) -> dict:
        """Sampling parameters that change answers (part of the response-cache key)."""
        return {}

    def cache_scope(self) -> str:
        """Extra cache-key scope: backends whose answers depend on more than the image (sim,
        heuristic) return a clip identity here."""
        return ""

    def secrets(self) -> tuple[str, ...]:
        """The credentials this backend sends (API keys, URL passwords); empty for local backends."""
        return ()

    def redact(self, text: str) -> str:
        """`text` with every recognisable piece of `secrets()` masked (egoloc.vlm.redact). The
        client applies it to every reply and every error before anything parses, stores, caches,
        logs or shows them, so each backend only has to say what its secrets are."""
        from .redact import Scrubber

        secrets = tuple(self.secrets())
        if not secrets:
            return text
        cached = getattr(self, "_scrubber", None)
        if cached is None or cached[0] != secrets:
            cached = (secrets, Scrubber(secrets))
            self._scrubber = cached
        return cached[1](text)

    def check_endpoint(self) -> None:
        """Raise InputError when the backend's server cannot be reached (a cheap request, bounded
        in time); backends without a server do nothing."""
