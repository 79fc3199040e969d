"""The `egoloc` command of the interpreter that runs the tests, wherever its virtualenv lives
(a copy of the tree with its environment elsewhere works too): the console script next to
sys.executable, else `python -m egoloc`."""
from __future__ import annotations

import sys
from pathlib import Path


def egoloc_command() -> list[str]:
    exe = Path(sys.executable).parent / "egoloc"
    return [str(exe)] if exe.is_file() else [sys.executable, "-m", "egoloc"]


EGOLOC = egoloc_command()
