"""Local Hugging Face model directories: the helpers every learned backend shares (the hand
detector hands/grounded_sam.py, the pseudo-depth of motion/pseudodepth.py, the VLM backend
vlm/hf.py). Weights are only ever loaded from a local directory, never downloaded."""
from __future__ import annotations

import hashlib
from pathlib import Path

from .errors import InputError


def require_hf(what: str = "this option") -> None:
    """torch and transformers importable, or a one-line InputError naming the extra."""
    try:
        import torch  # noqa: F401
        import transformers  # noqa: F401
    except ImportError as e:
        raise InputError(f"{what} needs the hf extra (pip install 'egoloc[hf]'): {e}") from None


def model_dir(path: str | Path, what: str) -> Path:
    """A local model directory that exists and has a config.json, or a one-line InputError."""
    p = Path(str(path)).expanduser()
    if not str(path).strip():
        raise InputError(f"{what}: empty model directory")
    if not p.exists():
        raise InputError(f"{p}: {what} model directory does not exist (weights are never downloaded)")
    if not p.is_dir():
        raise InputError(f"{p}: {what} model path is not a directory")
    if not (p / "config.json").exists():
        raise InputError(f"{p}: {what} model directory has no config.json (save it with save_pretrained)")
    return p


def torch_device(device: str | None = None) -> str:
    """`device` when given, else the first GPU when there is one, else the CPU."""
    import torch

    if device:
        return device
    return "cuda" if torch.cuda.is_available() else "cpu"


def dir_fingerprint(p: Path) -> str:
    """Names, sizes and mtimes of a model directory's files (cache keys change with the weights)."""
    h = hashlib.sha256(str(p.resolve()).encode())
    for f in sorted(p.rglob("*")):
        if f.is_file():
            st = f.stat()
            h.update(f"{f.relative_to(p)}:{st.st_size}:{int(st.st_mtime)}".encode())
    return h.hexdigest()[:16]


def dtype_kw() -> str:
    """from_pretrained's dtype argument: `dtype` since transformers 4.56, `torch_dtype` before."""
    try:
        import transformers

        major, minor = (int(x) for x in transformers.__version__.split(".")[:2])
        return "dtype" if (major, minor) >= (4, 56) else "torch_dtype"
    except (ImportError, ValueError):
        return "torch_dtype"


def first_line(e: BaseException) -> str:
    """An exception as one short line (for an InputError about a model that does not load)."""
    s = " ".join(str(e).split())
    return f"{type(e).__name__}: {s[:240]}"
