"""`human`: a person answers in the terminal. The image is written to a file (its path is shown,
since a terminal cannot show a PNG), the question goes to stderr, the answer is read from stdin.
End of input is a recorded failure, not a crash. Answers are cached like any backend's."""
from __future__ import annotations

import hashlib
import sys
from pathlib import Path

from ..cache import atomic_write_bytes, cache_root
from .base import Backend, VLMReply, VLMRequest
from .errors import PermanentError


class HumanBackend(Backend):
    name = "human"
    model = "human"

    def __init__(self, image_dir: str | Path | None = None, stdin=None, stderr=None):
        self.image_dir = Path(image_dir) if image_dir else cache_root() / "human-images"
        self._stdin, self._stderr = stdin, stderr

    def complete(self, req: VLMRequest) -> VLMReply:
        stdin = self._stdin or sys.stdin
        err = self._stderr or sys.stderr
        path = self.image_dir / f"{hashlib.sha256(req.image_png).hexdigest()[:16]}.png"
        if not path.exists():
            atomic_write_bytes(path, req.image_png)
        hint = {"tile": f"a number 1..{len(req.frames)} or -1", "pair": "contact, separation or neither"}.get(
            req.kind, "y or n")
        where = f"frames {list(req.frames)}" if req.kind in ("tile", "pair") else f"frame {req.frames[0]}"
        print(f"\n[egoloc human] {req.event}, {where}\n  image: {path}\n  {req.prompt}\n  answer ({hint})> ",
              end="", file=err, flush=True)
        line = stdin.readline()
        if not line:
            raise PermanentError("no answer: standard input is closed")
        return VLMReply(text=line.strip())
