"""Dataset adapters: other recording layouts -> clip format v1 (docs/formats.md).

`convert(fmt, src, out, **options)` dispatches on the format name; the layouts are documented in
docs/datasets.md and in each module's docstring.
"""
from __future__ import annotations

import os
import shutil
import uuid
from pathlib import Path

from ..clip import Clip, load_clip
from ..errors import InputError
from . import egopat3d, realsense, table
from .common import ADAPTERS, Adapter


def convert(fmt: str, src: str | Path, out: str | Path, **options) -> list[Clip]:
    """Convert SRC (layout `fmt`) into clip directories under OUT; returns the loaded clips.

    All or nothing: the clips are written into a hidden folder beside OUT and moved into place
    only when every one of them is whole, so a failed conversion leaves nothing that blocks
    (or is mistaken for) a finished one."""
    entry = ADAPTERS.find(fmt)
    if entry is None:
        raise InputError(f"unknown dataset format '{fmt}' (choose from {', '.join(ADAPTERS.names())})")
    if not entry.annotations and options.get("annotations") is not None:
        takes = ", ".join(a.name for a in ADAPTERS if a.annotations)
        raise InputError(f"--annotations is for {takes}" + (f"; {entry.annotations_hint}" if entry.annotations_hint
                                                             else ""))
    if not entry.annotations:
        options.pop("annotations", None)
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a folder")
    out.parent.mkdir(parents=True, exist_ok=True)
    stage = out.parent / f".{out.name}.converting-{os.getpid()}-{uuid.uuid4().hex[:8]}"
    try:
        try:
            made = [c.path for c in entry.run(Path(src), stage, **options)]
        except InputError as e:   # name the output the user asked for, not the hidden folder
            raise InputError(str(e).replace(str(stage), str(out))) from None
        final = _move_into_place(stage, out, made)
    finally:
        shutil.rmtree(stage, ignore_errors=True)
    return [load_clip(p) for p in final]


def _move_into_place(stage: Path, out: Path, made: list[Path]) -> list[Path]:
    """Rename the staged clips to their places under OUT (checking every target first)."""
    pairs = [(p, out / p.relative_to(stage)) if p != stage else (p, out) for p in made]
    for _, dst in pairs:
        if dst.exists() and (not dst.is_dir() or any(dst.iterdir())):
            raise InputError(f"{dst}: output folder exists and is not empty")
    for src, dst in pairs:
        dst.parent.mkdir(parents=True, exist_ok=True)
        if dst.is_dir():
            dst.rmdir()
        os.replace(src, dst)
    return [dst for _, dst in pairs]


__all__ = ["ADAPTERS", "Adapter", "convert"]
