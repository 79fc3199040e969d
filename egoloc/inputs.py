"""Reading the small text and JSON files a user hands in (clip.json, annotation.json, camera
files, evaluation list files, a track.json read back): one place that turns every way such a file
can be wrong -- unreadable, huge, not UTF-8, not JSON, nested absurdly deep, the wrong shape --
into one `InputError` line naming the file, so no caller meets a RecursionError or a
UnicodeDecodeError.
"""
from __future__ import annotations

import json
import os
import stat
from pathlib import Path
from typing import Any

from .errors import InputError

MAX_TEXT_BYTES = 64 << 20      # a list of 100,000 clip paths is a few MB; clip.json is a few hundred bytes
MAX_JSON_DEPTH = 64            # the project's own files nest 5 levels at most


_NOT_REGULAR = ((stat.S_ISFIFO, "a FIFO (named pipe)"), (stat.S_ISCHR, "a character device"),
                (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"))


def check_regular_file(path: str | os.PathLike) -> os.stat_result:
    """InputError unless `path` is a regular file (symbolic links followed). A FIFO, a device or a
    socket is refused before it is opened: reading one can block forever or never end."""
    p = Path(path)
    try:
        st = os.stat(p)
    except FileNotFoundError:
        raise InputError(f"{p}: no such file")
    except OSError as e:
        raise InputError(f"{p}: cannot read ({e.strerror or e})")
    if stat.S_ISDIR(st.st_mode):
        raise InputError(f"{p}: is a folder, not a file")
    if not stat.S_ISREG(st.st_mode):
        kind = next((k for test, k in _NOT_REGULAR if test(st.st_mode)), "not a file")
        raise InputError(f"{p}: is {kind}, not a regular file (EgoLoc reads only regular files)")
    return st


def read_input_bytes(path: str | os.PathLike, max_bytes: int | None = None) -> bytes:
    """The bytes of a user's regular file (`check_regular_file`), at most `max_bytes` + 1 of
    them. Opened by its name as the OS holds it, so any name the OS allows can be read."""
    p = Path(path)
    check_regular_file(p)
    try:
        with open(p, "rb") as f:
            return f.read() if max_bytes is None else f.read(max_bytes + 1)
    except IsADirectoryError:
        raise InputError(f"{p}: is a folder, not a file")
    except OSError as e:
        raise InputError(f"{p}: cannot read ({e.strerror or e})")


def read_text_input(path: str | os.PathLike, *, max_bytes: int = MAX_TEXT_BYTES) -> str:
    """The UTF-8 text of a user's file (a leading byte-order mark is dropped)."""
    p = Path(path)
    data = read_input_bytes(p, max_bytes)
    if len(data) > max_bytes:
        raise InputError(f"{p}: larger than {max_bytes >> 20} MB, too big for this kind of file")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise InputError(f"{p}: not UTF-8 text (byte 0x{data[e.start]:02x} at offset {e.start})")
    return text[1:] if text.startswith("\ufeff") else text


def parse_json_input(text: str, source: str) -> Any:
    """`json.loads` whose every failure is one InputError line about `source`."""
    try:
        obj = json.loads(text)
    except RecursionError:
        raise InputError(f"{source}: not valid JSON (nested more than {MAX_JSON_DEPTH} levels deep)")
    except ValueError as e:
        raise InputError(f"{source}: not valid JSON ({e})")
    if _depth(obj) > MAX_JSON_DEPTH:
        raise InputError(f"{source}: not valid JSON for EgoLoc (nested more than {MAX_JSON_DEPTH} levels deep)")
    return obj


def read_json_input(path: str | os.PathLike, *, expect: type | None = dict,
                    max_bytes: int = MAX_TEXT_BYTES) -> Any:
    """A user's JSON file, checked for size, encoding, syntax, depth and (with `expect`) the
    type of its top level."""
    obj = parse_json_input(read_text_input(path, max_bytes=max_bytes), str(path))
    if expect is not None and not isinstance(obj, expect):
        what = {dict: "a JSON object", list: "a JSON array"}.get(expect, expect.__name__)
        raise InputError(f"{path}: must be {what} (got {_kind(obj)})")
    return obj


def _kind(obj: Any) -> str:
    return {dict: "an object", list: "an array", str: "a string", bool: "true/false", type(None): "null"}.get(
        type(obj), "a number")


def _depth(obj: Any) -> int:
    """Nesting depth without recursion (a parsed document can be deeper than Python's stack)."""
    best, stack = 0, [(obj, 1)]
    while stack:
        o, d = stack.pop()
        if isinstance(o, dict):
            o = list(o.values())
        if isinstance(o, list):
            best = max(best, d)
            if d > MAX_JSON_DEPTH:
                return d
            stack.extend((v, d + 1) for v in o if isinstance(v, (dict, list)))
    return best
