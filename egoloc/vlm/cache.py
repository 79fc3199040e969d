"""The one VLM response cache. One JSON file per answered question, in sharded folders, written
atomically: a rerun replays every answer and a killed batch resumes without paying twice.

The key covers everything that can change an answer: backend name, model, the prompt text, the
sha256 of the image bytes, the frames shown, sampling parameters, trial index and the backend's
cache scope (clip identity for sim/heuristic, weights fingerprint for hf). The file stores the
raw reply text and token counts, never the key material, and never an API key.
Only answers that parsed are stored; failures are retried on the next run.
"""
from __future__ import annotations

import hashlib
import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from ..cache import atomic_write_json, cache_root
from .base import Backend, VLMRequest

FORMAT = 1


@dataclass
class CacheEntry:
    text: str
    prompt_tokens: int | None = None
    completion_tokens: int | None = None
    latency_s: float | None = None
    reasked: bool = False
    created: float = 0.0


def request_key(backend: Backend, req: VLMRequest) -> str:
    material = {
        "format": FORMAT,
        "backend": backend.name,
        "model": backend.model,
        "params": backend.params(),
        "scope": backend.cache_scope(),
        "kind": req.kind,
        "event": req.event,
        "prompt": req.prompt,
        "image_sha256": hashlib.sha256(req.image_png).hexdigest(),
        "frames": list(req.frames),
        "trial": req.trial,
    }
    if getattr(req, "hand", None) is not None:     # absent for one-hand questions: their keys stay as they were
        material["hand"] = req.hand
    data = json.dumps(material, sort_keys=True, default=str, separators=(",", ":")).encode()
    return hashlib.sha256(data).hexdigest()


class ResponseCache:
    def __init__(self, root: str | Path | None = None):
        self.root = Path(root) if root is not None else cache_root() / "vlm"

    def path(self, key: str) -> Path:
        return self.root / key[:2] / f"{key[2:]}.json"

    def get(self, key: str) -> CacheEntry | None:
        try:
            with open(self.path(key), "r", encoding="utf-8") as f:
                d = json.load(f)
            if d.get("format") != FORMAT or not isinstance(d.get("text"), str):
                return None
            return CacheEntry(**{k: d.get(k) for k in CacheEntry.__dataclass_fields__ if k in d})
        except (OSError, ValueError, TypeError):
            return None          # absent or damaged: treated as a miss and rewritten

    def put(self, key: str, entry: CacheEntry) -> None:
        if not entry.created:
            entry.created = time.time()
        atomic_write_json(self.path(key), {"format": FORMAT, **asdict(entry)})
