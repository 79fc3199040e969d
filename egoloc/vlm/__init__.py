"""The VLM layer: one interface (`base.Backend`), the backends of docs/formats.md, and
`VLMClient`, which asks EgoLoc's two questions through the one prompt table, parser, retry policy
and response cache, counting calls, tokens and estimated cost.

    backend = make_backend("openai:gpt-4o")            # or default_vlm_spec()
    client = VLMClient(backend)
    client.bind(ClipContext(clip, track))
    ans = client.choose_tile("contact", grid_png, frames, trial=0)   # TileAnswer
    st = client.judge_state("contact", frame_png, frame, trial=0)    # StateAnswer
"""
from __future__ import annotations

from .accounting import PRICES_PER_MTOK, CallStats, price_for
from .base import Backend, ClipContext, VLMReply, VLMRequest
from .client import StateAnswer, TileAnswer, VLMClient
from .errors import PermanentError, TransientError
from .prompts import PROMPT_HASH, build_prompt
from .registry import BACKENDS, BackendEntry, default_vlm_spec, make_backend, preflight
from .retry import MinIntervalLimiter, RetryPolicy

__all__ = [
    "Backend", "CallStats", "ClipContext", "MinIntervalLimiter", "PRICES_PER_MTOK", "PROMPT_HASH",
    "BACKENDS", "BackendEntry", "PermanentError", "RetryPolicy", "StateAnswer", "TileAnswer", "TransientError",
    "VLMClient", "VLMReply", "VLMRequest", "build_prompt", "default_vlm_spec", "make_backend", "preflight", "price_for",
]
