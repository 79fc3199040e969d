"""On-disk caches: stage outputs (hloc-style, keyed by clip content + parameters) and atomic writes.

Every cache file is written to a temporary name in the same directory and renamed into place, so a
process killed at any moment leaves each file either whole or absent; it gets the mode the umask
gives a new file (0644 under umask 022), not the temporary file's private 0600.
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import os
import secrets
import tempfile
import threading
from pathlib import Path
from typing import Any, Iterator

import numpy as np


def cache_root() -> Path:
    """Root of all EgoLoc caches: $EGOLOC_CACHE, else ~/.cache/egoloc."""
    env = os.environ.get("EGOLOC_CACHE")
    root = Path(env) if env else Path.home() / ".cache" / "egoloc"
    return root


def check_cache_root() -> Path:
    """The cache root, made if needed, if it is a directory this process can write; else
    InputError naming $EGOLOC_CACHE (or the default place), before any work starts."""
    from .errors import InputError

    root = cache_root()
    what = f"EGOLOC_CACHE={str(root)!r}" if os.environ.get("EGOLOC_CACHE") else f"the cache directory {root}"
    if root.exists() and not root.is_dir():
        raise InputError(f"{what}: not a directory")
    try:
        root.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=root, prefix=".write-check.", suffix=".tmp")
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        raise InputError(f"{what}: cannot write there ({e.strerror or e}); point EGOLOC_CACHE at a writable "
                         f"directory") from None
    return root


def key_hash(obj: Any, n: int = 16) -> str:
    """A stable short hash of a JSON-serializable object (dict keys sorted)."""
    data = json.dumps(obj, sort_keys=True, default=str, separators=(",", ":")).encode()
    return hashlib.sha256(data).hexdigest()[:n]


_UMASK_LOCK = threading.Lock()


def current_umask() -> int:
    """The process umask (read without a race where Linux reports it, else set-and-restore)."""
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    with _UMASK_LOCK:
        m = os.umask(0o022)
        os.umask(m)
    return m


def default_mode(directory: bool = False) -> int:
    """The mode open() or mkdir() would give a new file (0o666) or folder (0o777) under the umask:
    what a temporary file from mkstemp (0o600) or mkdtemp (0o700) must be set to before it is
    renamed into place, so that colleagues on a shared disk can read results and caches."""
    return (0o777 if directory else 0o666) & ~current_umask()


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str = ".tmp") -> Iterator[Path]:
    """Yield a hidden temporary path beside `path` for the caller to write; on success it gets the
    umask's mode and is renamed onto `path` (whole or absent at any kill), on failure it is
    removed. The one place outputs and caches are made: every writer goes through here."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # named before it is created: an interrupt (Ctrl-C, SIGTERM) at any point, even just after
    # the file appears, finds the name here and removes it
    tmp = str(path.parent / f".{path.name}.{secrets.token_hex(6)}{suffix}")
    try:
        os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600))
        yield Path(tmp)
        os.chmod(tmp, default_mode())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """UTF-8 text; a file name in it that is not UTF-8 is escaped (errors.displayable)."""
    from .errors import displayable

    atomic_write_bytes(path, displayable(text).encode("utf-8"))


def _json_default(o: Any):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serializable: {type(o).__name__}")


def to_json(obj: Any, indent: int | None = 2) -> str:
    """JSON with numpy scalars/arrays converted and NaN written as null."""
    return json.dumps(_nan_to_none(obj), indent=indent, default=_json_default, allow_nan=False)


def _nan_to_none(o: Any):
    if isinstance(o, float) and o != o:
        return None
    if isinstance(o, np.ndarray):
        return _nan_to_none(o.tolist())
    if isinstance(o, np.floating):
        v = float(o)
        return None if v != v else v
    if isinstance(o, dict):
        return {k: _nan_to_none(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_nan_to_none(v) for v in o]
    return o


def atomic_write_json(path: str | os.PathLike, obj: Any, indent: int | None = 2) -> None:
    atomic_write_text(path, to_json(obj, indent=indent) + "\n")


def read_json(path: str | os.PathLike) -> Any:
    """One of EgoLoc's own JSON files. Every way it can be unreadable as JSON is a ValueError
    (a RecursionError too), which callers treat as a missing or stale file."""
    with open(path, "r", encoding="utf-8") as f:
        try:
            return json.load(f)
        except RecursionError:
            raise ValueError(f"{path}: JSON nested too deeply") from None


def atomic_save_npz(path: str | os.PathLike, **arrays: np.ndarray) -> None:
    import io

    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    atomic_write_bytes(path, buf.getvalue())
