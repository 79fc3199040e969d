"""Call and token accounting, and the price table behind the cost estimate.

Prices are USD per 1M tokens (prompt, completion), list prices of the OpenAI API as published in
2025. They are ESTIMATES: providers change prices, image tokens depend on `detail` and size, and
Azure or proxy pricing differs. Unknown models (local servers, hf) cost 0 in the estimate.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Iterable

PRICES_PER_MTOK: dict[str, tuple[float, float]] = {
    "gpt-4o-mini": (0.15, 0.60),
    "gpt-4o": (2.50, 10.00),
    "gpt-4.1-nano": (0.10, 0.40),
    "gpt-4.1-mini": (0.40, 1.60),
    "gpt-4.1": (2.00, 8.00),
    "gpt-4-turbo": (10.00, 30.00),
    "gpt-5-nano": (0.05, 0.40),
    "gpt-5-mini": (0.25, 2.00),
    "gpt-5": (1.25, 10.00),
    "o4-mini": (1.10, 4.40),
    "o3": (2.00, 8.00),
}


def _table_name(model: str, names) -> str | None:
    """The longest of `names` that is the model name or a prefix of it followed by "-"
    ("gpt-4o-mini-2024-07-18" -> gpt-4o-mini, "gpt-4o-2024-08-06" -> gpt-4o), else None."""
    m = (model or "").lower()
    hits = [n for n in names if m == n or m.startswith(n + "-")]
    return max(hits, key=len) if hits else None


def price_for(model: str) -> tuple[float, float] | None:
    """The model's (prompt, completion) USD per 1M tokens by its table name, else None."""
    best = _table_name(model, PRICES_PER_MTOK)
    return PRICES_PER_MTOK[best] if best else None


def cost_usd(price: tuple[float, float] | None, prompt_tokens: int | None, completion_tokens: int | None) -> float:
    if price is None:
        return 0.0
    return ((prompt_tokens or 0) * price[0] + (completion_tokens or 0) * price[1]) / 1e6


@dataclass
class CallStats:
    """What a client spent. `calls` counts backend invocations made in this process (retries and
    re-asks included); tokens, latency and cost are for those calls only, so a fully cached
    replay reports zero. `questions` counts choose_tile/judge_state calls, `failures` the
    questions whose answer is ok=False, `connection_failures` the calls that never reached the
    server (refused, DNS, dropped)."""

    calls: int = 0
    cache_hits: int = 0
    failures: int = 0
    retries: int = 0
    prompt_tokens: int = 0
    completion_tokens: int = 0
    latency_s: float = 0.0
    cost_usd: float = 0.0
    questions: int = 0
    reasks: int = 0
    connection_failures: int = 0     # calls that could not reach the server at all

    def to_dict(self) -> dict:
        d = asdict(self)
        d["latency_s"] = round(self.latency_s, 6)
        d["cost_usd"] = round(self.cost_usd, 6)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "CallStats":
        """Inverse of to_dict (unknown keys ignored), e.g. to sum stats sent back by workers."""
        return cls(**{k: d[k] for k in cls.__dataclass_fields__ if k in d and d[k] is not None})

    def add(self, other: "CallStats") -> "CallStats":
        return CallStats(**{k: getattr(self, k) + getattr(other, k) for k in self.__dataclass_fields__})


# ---- image tokens and the cost of the images sent ---------------------------------------------
#
# OpenAI's published rule for a high-detail image (platform.openai.com/docs/guides/vision,
# "Calculating costs"): the image is scaled to fit within 2048 x 2048, then so that its short side
# is at most 768 px (only ever shrunk: a 128x64 image is billed one square on both models, as
# measured against the API); the result is cut into 512-px squares and billed
# base + per_tile x squares tokens. gpt-4o: 85 + 170; gpt-4o-mini: 2833 + 5667 (its image tokens
# are multiplied so that an image costs about as much as on gpt-4o at its lower token price).
# Newer families (gpt-4.1-mini/nano, o4-mini) bill 32-px patches instead; they are estimated with
# gpt-4o's rule here.

#: (base, per 512-px square) image tokens at high detail
IMAGE_TOKENS_HIGH: dict[str, tuple[int, int]] = {"gpt-4o": (85, 170), "gpt-4o-mini": (2833, 5667)}
#: the models the cost estimate of every result is given for
COST_MODELS = ("gpt-4o", "gpt-4o-mini")
#: when the prices above were taken from the provider's list (USD per 1M tokens)
PRICES_AS_OF = "2025 list prices (openai.com/api/pricing); used unchanged 2026-12-14"
#: text tokens of one question (prompt + message framing) and of its reply, estimated
TEXT_TOKENS_PER_QUESTION = 80
COMPLETION_TOKENS_PER_QUESTION = 2


def high_detail_size(w: int, h: int) -> tuple[int, int]:
    """The size the provider scales a high-detail image to (fit 2048x2048, then short side <= 768)."""
    w, h = float(w), float(h)
    f = min(1.0, 2048.0 / max(w, h))
    w, h = w * f, h * f
    f = min(1.0, 768.0 / min(w, h))
    return int(math.floor(w * f)), int(math.floor(h * f))


def image_tokens(model: str, w: int, h: int) -> int:
    """Prompt tokens one high-detail image of w x h px costs on `model` (by its table name, so a
    dated snapshot counts like its family; gpt-4o's rule for models without their own entry)."""
    base, per = IMAGE_TOKENS_HIGH[_table_name(model, IMAGE_TOKENS_HIGH) or "gpt-4o"]
    sw, sh = high_detail_size(w, h)
    return base + per * math.ceil(sw / 512) * math.ceil(sh / 512)


def images_cost(sizes: Iterable[tuple[int, int]], models: Iterable[str] = COST_MODELS) -> dict:
    """Questions, image tokens and estimated USD per model for the images sent (one per
    question): what these questions would cost on each model, whichever backend answered."""
    sizes = [(int(w), int(h)) for w, h in sizes]
    out: dict = {"questions": len(sizes), "models": {}}
    for m in models:
        img = sum(image_tokens(m, w, h) for w, h in sizes)
        prompt = img + TEXT_TOKENS_PER_QUESTION * len(sizes)
        completion = COMPLETION_TOKENS_PER_QUESTION * len(sizes)
        out["models"][m] = {"image_tokens": img, "prompt_tokens": prompt, "completion_tokens": completion,
                            "usd": round(cost_usd(price_for(m), prompt, completion), 9)}
    out["prices_per_mtok"] = {m: list(price_for(m) or (0.0, 0.0)) for m in models}
    out["prices_as_of"] = PRICES_AS_OF
    return out
