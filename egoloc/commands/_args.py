"""Argument checks shared by the commands: image sizes and frame rates of synthetic clips, and
bounded integers (seeds, trial counts)."""
from __future__ import annotations

import argparse

from ..errors import InputError


def size(s: str) -> tuple[int, int]:
    """argparse type for WxH image sizes, 16x16 to 4096x4096."""
    try:
        w, h = (int(x) for x in s.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--size must look like 640x480 (got {s!r})")
    if not (16 <= w <= 4096 and 16 <= h <= 4096):
        raise argparse.ArgumentTypeError(f"--size must be between 16x16 and 4096x4096 (got {s!r})")
    return w, h


def check_fps(fps: float) -> None:
    if not (0 < fps <= 240):
        raise InputError(f"--fps must be in (0, 240] (got {fps})")



def bounded_int(lo: int, hi: int):
    """argparse type for an integer in lo..hi: anything else is a one-line usage error (exit 2)
    before any work starts."""
    def parse(s: str) -> int:
        try:
            v = int(s.strip())
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a whole number in {lo}..{hi} (got {s!r})")
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"must be in {lo}..{hi} (got {v})")
        return v
    return parse
