"""`human`: a person answers in the terminal. A terminal cannot show a PNG, so each image is
written to a file under the clip's output folder (`OUT/human/`, or a temporary folder for a
caller without one; never the response cache, so --no-cache changes nothing here) and its path
is shown with the question, the same text a VLM gets. What a VLM is not told (frame numbers) is
not shown either: the person answers from the image alone. End of input is a recorded failure,
not a crash. Answers are cached like any backend's.

A per-frame state question (kind "frames") is answered one tile at a time: after the image and
the question, each tile's line is read ("free", "holding <object>", "not visible"; "=" repeats
the tile before), and the lines go to the parser as "1: ...", "2: ...", like a VLM's answer.
The objects named before are in the question."""
from __future__ import annotations

import hashlib
import sys
import tempfile
from pathlib import Path

from ..cache import atomic_write_bytes
from .base import Backend, ClipContext, VLMReply, VLMRequest
from .errors import PermanentError

IMAGE_FOLDER = "human"   # under the clip's output folder


class HumanBackend(Backend):
    name = "human"
    model = "human"
    person = True

    def __init__(self, image_dir: str | Path | None = None, stdin=None, stderr=None):
        self._fixed_dir = Path(image_dir) if image_dir else None
        self.image_dir: Path | None = self._fixed_dir
        self._stdin, self._stderr = stdin, stderr
        self._asked = 0
        self._expected: int | None = None

    def use_folder(self, folder: str | Path) -> None:
        """Where images go for a caller with no output folder of its own (an evaluation's job)."""
        self._fixed_dir = self.image_dir = Path(folder)

    def bind(self, ctx: ClipContext) -> None:
        super().bind(ctx)
        self._asked = 0
        self._expected = getattr(ctx, "questions", None)
        out = getattr(ctx, "out_dir", None)
        if self._fixed_dir is None:
            self.image_dir = Path(out) / IMAGE_FOLDER if out is not None else None

    def _dir(self) -> Path:
        if self.image_dir is None:   # no output folder (the Python API without out_dir)
            self.image_dir = Path(tempfile.mkdtemp(prefix="egoloc-human-"))
        return self.image_dir

    def complete(self, req: VLMRequest) -> VLMReply:
        stdin = self._stdin or sys.stdin
        err = self._stderr or sys.stderr
        name = f"{req.kind}_{req.event}_{hashlib.sha256(req.image_png).hexdigest()[:12]}.png"
        path = self._dir() / name
        if not path.exists():
            atomic_write_bytes(path, req.image_png)
        self._asked += 1
        # a bound, never a guess: without one (every interaction: the events are what the
        # questions find) or past it (a re-asked question) only the count
        n = self._expected
        count = f"question {self._asked}" + (f" of at most {n}" if n and self._asked <= n else "")
        if req.kind == "frames":
            return self._frames(req, path, count, stdin, err)
        what = {"tile": f"{req.event}, a grid of {len(req.frames)} frames",
                "pair": f"{req.event}, a pair of frames (before, after)"}.get(req.kind, f"{req.event}, one frame")
        hint = {"tile": f"a number 1..{len(req.frames)}, or -1",
                "pair": "contact, separation or neither"}.get(req.kind, "yes or no")
        print(f"\n[egoloc human] {count}: {what}\n  image: {path}\n  {req.prompt}\n  answer ({hint})> ",
              end="", file=err, flush=True)
        line = stdin.readline()
        if not line:
            raise PermanentError("no answer: standard input is closed")
        return VLMReply(text=line.strip())

    def _frames(self, req: VLMRequest, path: Path, count: str, stdin, err) -> VLMReply:
        n = len(req.frames)
        print(f"\n[egoloc human] {count}: the state of each of {n} frames\n  image: {path}\n  {req.prompt}\n"
              "  answer each frame: free, holding <object> or not visible ('=' repeats the frame before)",
              file=err, flush=True)
        lines: list[str] = []
        for k in range(1, n + 1):
            print(f"  frame {k} of {n}> ", end="", file=err, flush=True)
            line = stdin.readline()
            if not line:
                raise PermanentError("no answer: standard input is closed")
            ans = line.strip()
            if ans == "=" and lines:
                ans = lines[-1]
            lines.append(ans)
        return VLMReply(text="\n".join(f"{k}: {a}" for k, a in enumerate(lines, 1)))
