"""Dataset adapters: other recording layouts -> clip format v1 (docs/formats.md).

`convert(fmt, src, out, **options)` dispatches on the format name; the layouts are documented in
docs/datasets.md and in each module's docstring.
"""
from __future__ import annotations

from pathlib import Path

from ..clip import Clip
from ..errors import InputError
from . import egopat3d, realsense, table

FORMATS = {"realsense": realsense.convert, "egopat3d": egopat3d.convert, "csv": table.convert}


def convert(fmt: str, src: str | Path, out: str | Path, **options) -> list[Clip]:
    """Convert SRC (layout `fmt`) into clip directories under OUT; returns the loaded clips."""
    if fmt not in FORMATS:
        raise InputError(f"unknown dataset format '{fmt}' (choose from {', '.join(FORMATS)})")
    if fmt == "realsense" and options.pop("annotations", None) is not None:
        raise InputError("--annotations is for egopat3d; put annotation.json in each RealSense recording")
    return FORMATS[fmt](Path(src), Path(out), **options)


__all__ = ["FORMATS", "convert", "realsense", "egopat3d", "table"]
