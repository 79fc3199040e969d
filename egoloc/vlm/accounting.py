"""Call and token accounting, and the price table behind the cost estimate.

Prices are USD per 1M tokens (prompt, completion), list prices of the OpenAI API as published in
2025. They are ESTIMATES: providers change prices, image tokens depend on `detail` and size, and
Azure or proxy pricing differs. Unknown models (local servers, hf) cost 0 in the estimate.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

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


def price_for(model: str) -> tuple[float, float] | None:
    """Longest table prefix of the model name ("gpt-4o-2024-08-06" -> gpt-4o), else None."""
    m = (model or "").lower()
    best = None
    for name in PRICES_PER_MTOK:
        if m == name or m.startswith(name + "-"):
            if best is None or len(name) > len(best):
                best = name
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
