"""Reference renders of old synth versions, stored in tests/data/synth_refs/ (one .npz each),
and the tolerant comparison that any x86-64 CPU meets.

The renders go through numpy and Open3D, whose SIMD paths differ between CPUs in the last bits,
so a byte digest of a clip fails on another CPU. What is compared instead: the annotation exactly
(frames and the truth's contacts), every other JSON number and ground-truth array to 1e-6,
the camera poses to 1e-6, >= 99.5 % of colour and mask pixels equal, depth within 1 mm where both
are valid.

Regenerate after an intended change to an OLD version's renders (there should be none):
``python -m tests.synth_refs`` from the repository root.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

REFS = Path(__file__).parent / "data" / "synth_refs"

#: name -> render_clip keywords: version-2 clips from before the multi-interaction generator, and
#: version-3 clips from before version 4 (one with several interactions by both hands).
CASES = {
    "v2_strong": dict(version=2, seed=11, size=(64, 48), fps=10.0, clutter="medium", ego_motion="strong"),
    "v2_short": dict(version=2, seed=3, size=(96, 72), fps=5.0, duration_s=3.0),
    "v3_both": dict(version=3, seed=2, interactions=3, hand="both", size=(64, 48), fps=5.0),
    "v3_strong": dict(version=3, seed=5, size=(64, 48), fps=5.0, clutter="medium", ego_motion="strong"),
}
PIXELS_EQUAL = 0.995
DEPTH_TOL_M = 0.001
FLOAT_TOL = 1e-6


def pack(clip_dir: Path) -> dict[str, np.ndarray]:
    """A rendered clip folder -> arrays: every PNG stacked per folder, every .npy, every JSON as text."""
    import cv2

    root = Path(clip_dir)
    out: dict[str, np.ndarray] = {}
    for sub in sorted(p for p in root.iterdir() if p.is_dir() and any(p.glob("*.png"))):
        files = sorted(sub.glob("*.png"))
        out[f"png/{sub.name}"] = np.stack([cv2.imread(str(f), cv2.IMREAD_UNCHANGED) for f in files])
        out[f"names/{sub.name}"] = np.array([f.name for f in files])
    for f in sorted(root.rglob("*.npy")):
        out[f"npy/{f.relative_to(root).as_posix()}"] = np.load(f)
    for f in sorted(root.rglob("*.json")):
        out[f"json/{f.relative_to(root).as_posix()}"] = np.array(f.read_text())
    return out


def _json_close(a, b, where: str, out: list[str]) -> None:
    if isinstance(a, dict) and isinstance(b, dict):
        if set(a) != set(b):
            out.append(f"{where}: keys {sorted(set(a) ^ set(b))}")
        for k in set(a) & set(b):
            _json_close(a[k], b[k], f"{where}.{k}", out)
    elif isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            out.append(f"{where}: length {len(a)} != {len(b)}")
        for i, (x, y) in enumerate(zip(a, b)):
            _json_close(x, y, f"{where}[{i}]", out)
    elif isinstance(a, float) or isinstance(b, float):
        if not (isinstance(a, (int, float)) and isinstance(b, (int, float))
                and math.isclose(a, b, rel_tol=FLOAT_TOL, abs_tol=FLOAT_TOL)):
            out.append(f"{where}: {a!r} != {b!r}")
    elif a != b:
        out.append(f"{where}: {a!r} != {b!r}")


def differences(got: dict[str, np.ndarray], ref: dict[str, np.ndarray]) -> list[str]:
    """What makes a render another clip than its reference (empty: the same clip)."""
    out: list[str] = []
    if set(got) != set(ref):
        return [f"files differ: {sorted(set(got) ^ set(ref))}"]
    for k in sorted(ref):
        a, b = got[k], ref[k]
        if k.startswith("names/"):
            if a.tolist() != b.tolist():
                out.append(f"{k}: frame files differ")
        elif k.startswith("json/"):
            ja, jb = json.loads(str(a)), json.loads(str(b))
            if k.endswith("annotation.json"):
                if ja != jb:                       # frames and the truth's contacts: exactly
                    out.append(f"{k}: {ja} != {jb}")
            else:
                _json_close(ja, jb, k, out)
        elif k.startswith("npy/"):
            if a.shape != b.shape or not np.allclose(a, b, rtol=FLOAT_TOL, atol=FLOAT_TOL, equal_nan=True):
                out.append(f"{k}: max difference {np.nanmax(np.abs(a - b)) if a.shape == b.shape else a.shape}")
        elif k == "png/depth":
            if a.shape != b.shape:
                out.append(f"{k}: shape {a.shape} != {b.shape}")
                continue
            va, vb = a > 0, b > 0
            if (va == vb).mean() < PIXELS_EQUAL:
                out.append(f"{k}: valid pixels agree on {(va == vb).mean():.4f}")
            both = va & vb
            scale = 0.001   # the synthetic clips' depth_scale: uint16 millimetres
            err = np.abs(a[both].astype(np.int64) - b[both].astype(np.int64)) * scale
            if both.any() and err.max() > DEPTH_TOL_M:
                out.append(f"{k}: depth differs by up to {err.max() * 1000:.1f} mm")
        else:
            if a.shape != b.shape:
                out.append(f"{k}: shape {a.shape} != {b.shape}")
                continue
            px = a.reshape(a.shape[0], a.shape[1], a.shape[2], -1)
            pb = b.reshape(px.shape)
            eq = np.all(px == pb, axis=-1).mean()
            if eq < PIXELS_EQUAL:
                out.append(f"{k}: {eq:.4f} of pixels equal")
    return out


def load(name: str) -> dict[str, np.ndarray]:
    with np.load(REFS / f"{name}.npz", allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def main() -> None:
    import tempfile

    from egoloc.synth import render_clip

    REFS.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as d:
        for name, kw in CASES.items():
            arrays = pack(render_clip(Path(d) / name, **kw))
            np.savez_compressed(REFS / f"{name}.npz", **arrays)
            print(f"wrote {REFS / name}.npz ({(REFS / f'{name}.npz').stat().st_size // 1024} KB)")


if __name__ == "__main__":
    main()
