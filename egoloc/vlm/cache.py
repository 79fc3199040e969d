"""The one VLM response cache. One JSON file per answered question, in sharded folders, written
atomically: a rerun replays every answer and a killed batch resumes without paying twice.

The key covers everything that can change an answer: backend name, model, the prompt text, the
sha256 of the image bytes, the frames shown, sampling parameters, trial index and the backend's
cache scope (clip identity for sim/heuristic, weights fingerprint for hf). The file stores the
parsed answer (`answer`, in the parser's own words: "3", "-1", "Yes", "No", "contact"...), a short
scrubbed excerpt of the reply (`text`, at most redact.KEPT_CHARS characters) and token counts, never
the key material, and never an API key.
Only answers that parsed are stored; failures are retried on the next run. Entries of format 1
(the whole reply text, no parsed answer) are read once more: the client parses and scrubs their
text and writes them again in the current format.
"""
from __future__ import annotations

import hashlib
import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from ..cache import atomic_write_json, cache_root
from .base import Backend, VLMRequest

FORMAT = 2                 # of an entry file
KEY_FORMAT = 1             # of the key material (unchanged: entries of format 1 are still found)


@dataclass
class CacheEntry:
    text: str                  # format 2: a scrubbed excerpt of the reply; format 1: the whole reply
    answer: str | None = None  # the parsed answer as the parser reads it back (format 2)
    prompt_tokens: int | None = None
    completion_tokens: int | None = None
    latency_s: float | None = None
    reasked: bool = False
    created: float = 0.0


def request_key(backend: Backend, req: VLMRequest) -> str:
    material = {
        "format": KEY_FORMAT,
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
        """The entry stored under `key`, or None: absent, unreadable, or JSON of another shape
        (a list, a string, a dict without the fields or with fields of the wrong type) is a miss,
        rewritten by the next answer. An entry of format 1 comes back with `answer` None."""
        try:
            with open(self.path(key), "r", encoding="utf-8") as f:
                d = json.load(f)
        except (OSError, ValueError, RecursionError):
            return None
        return _entry(d)

    def put(self, key: str, entry: CacheEntry) -> None:
        if not entry.created:
            entry.created = time.time()
        atomic_write_json(self.path(key), {"format": FORMAT, **asdict(entry)})


def _entry(d) -> CacheEntry | None:
    if not isinstance(d, dict) or d.get("format") not in (1, FORMAT) or not isinstance(d.get("text"), str):
        return None
    if d["format"] == FORMAT and not isinstance(d.get("answer"), str):
        return None
    if d["format"] == 1:
        d = {k: v for k, v in d.items() if k != "answer"}
    num = (int, float)
    for k, types in (("prompt_tokens", (int,)), ("completion_tokens", (int,)), ("latency_s", num),
                     ("created", num)):
        v = d.get(k)
        if v is not None and (isinstance(v, bool) or not isinstance(v, types)):
            return None
    if not isinstance(d.get("reasked", False), bool):
        return None
    return CacheEntry(**{k: d[k] for k in CacheEntry.__dataclass_fields__ if k in d and d[k] is not None})
