"""Pseudo-depth for RGB-only clips: Depth Anything (`DepthAnythingForDepthEstimation`, through
`transformers`, from a local directory: `--depth-model hf:DIR`, the `hf` extra).

The network's output is turned into a depth clip that `--mode 3d` then treats like RGB-D:
cached uint16 millimetre PNGs (cache_root()/pseudodepth/<key>/depth/) plus intrinsics, keyed by
the clip's content, the model directory's files and every parameter below (hloc-style: written
once, reused by track, locate and evaluate).

**Scale is explicit, because relative depth is not metric.** A *relative* Depth Anything model
(V1/V2 small/base/large; `config.depth_estimation_type == "relative"`) predicts affine-invariant
*inverse* depth (disparity) with an unknown scale and shift that may change from frame to frame.
We take depth = 1 / disparity (pixels whose disparity is below `min_disparity_frac` of the
frame's 99th percentile are invalid: sky, far walls, or a dead network; the shift is assumed
zero, which bends depth along the view) and fix the scale with `scale=`:

- `"chain"` (default): frame 0 is scaled so that its median scene depth is `median_depth_m`
  (0.6 m: a tabletop seen from the head); every later frame takes the factor that matches it,
  pixel by pixel (median of ratios), to the previous scaled frame, pulled 1 % (`chain_leak`)
  toward its own median-depth factor so that it cannot drift far over a long clip. A network
  whose scale wobbles from frame to frame is cancelled, and the scene keeps its depth when the
  hand or the view changes what is in the picture;
- `"frame"`: every frame's median scene depth is `median_depth_m` (also wobble-proof, but the
  median moves with the content: a hand entering the view rescales the scene, seen as motion);
- `"clip"`: one factor for the clip (the median of the per-frame ones): right only if the
  network's scale is stable across frames, which relative models do not promise.

So speeds here are "m/s if the scene's median depth (at frame 0) is `median_depth_m`": their
scale is as wrong as that assumption (a scene really at 0.9 m gives speeds 1.5x too small).
Measured with an oracle "network" (true inverse depth of the synthetic clips times a random
20 % per-frame scale, strong ego-motion, 320x240): speed correlation with ground truth 0.74-0.98
with "chain", 0.56-0.97 with "frame", about 0 with "clip" (0.93-0.97 without the wobble), against
0.92-0.99 with the real depth. A *metric* model (`depth_estimation_type == "metric"`, e.g. the V2
Metric Indoor/Outdoor checkpoints) gives metres directly; its output is used as is
(`scale="none"`, the default for such a model) unless another scale is asked for.

Intrinsics: the clip's own (clip.json, or --intrinsics), else guessed from a horizontal field of
view of `hfov_deg` (default 65 degrees, see motion/rgb3d.py), recorded in clip.json's
"pseudo_depth" entry and the track's provenance.

Inference is batched (`batch_size` frames per forward pass) on CUDA when torch sees a GPU, else
on the CPU; the prediction is resized back to the frame size (bicubic) by the processor.
"""
from __future__ import annotations

import dataclasses
import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..cache import cache_root, key_hash
from ..errors import InputError
from ..hfmodels import dir_fingerprint, model_dir, require_hf, torch_device
from .rgb3d import DEFAULT_HFOV_DEG, clip_intrinsics

CACHE_VERSION = 1
SCALES = ("frame", "chain", "clip", "none")


@dataclass(frozen=True)
class PseudoDepthConfig:
    median_depth_m: float = 0.6        # assumed median scene depth (relative models)
    scale: str | None = None           # "chain" | "frame" | "clip" | "none"; None: chain (relative), none (metric)
    chain_leak: float = 0.01           # "chain": weight of the frame's own median scale (against drift)
    hfov_deg: float = DEFAULT_HFOV_DEG  # intrinsics guess when the clip has none
    min_disparity_frac: float = 0.02   # below this share of the 99th percentile: invalid
    max_depth_m: float = 10.0          # deeper is invalid (0 in the PNG)
    batch_size: int = 4
    device: str | None = None          # None: cuda if available, else cpu

    def validate(self) -> None:
        if not self.median_depth_m > 0:
            raise InputError(f"pseudo-depth median depth must be positive (got {self.median_depth_m})")
        if self.scale is not None and self.scale not in SCALES:
            raise InputError(f"pseudo-depth scale must be one of {', '.join(SCALES)} (got {self.scale!r})")
        if int(self.batch_size) < 1:
            raise InputError(f"pseudo-depth batch size must be at least 1 (got {self.batch_size})")

    def to_dict(self) -> dict:
        d = asdict(self)
        d.pop("device")     # where it runs does not change what it computes (beyond float noise)
        d.pop("batch_size")
        return d


def parse_depth_model(spec: str) -> Path:
    """`hf:DIR` -> the directory (checked)."""
    s = str(spec or "")
    if not s.startswith("hf:"):
        raise InputError(f"--depth-model must be hf:DIR, a local Depth Anything directory (got {spec!r})")
    return model_dir(s[3:], "Depth Anything")


def check_options(hands: str | None = None, depth_model: str | None = None) -> None:
    """Fail fast (before any clip starts) on a bad grounded-sam spec or depth-model directory."""
    if hands:
        from ..hands import check_spec

        check_spec(hands)
    if depth_model:
        parse_depth_model(depth_model)


class DepthModel:
    """A loaded Depth Anything model: `predict(frames)` -> per-frame raw output at frame size."""

    def __init__(self, path: Path, device: str | None = None):
        require_hf()
        from transformers import AutoImageProcessor, DepthAnythingForDepthEstimation

        self.path = path
        self.device = torch_device(device)
        try:
            self.model = DepthAnythingForDepthEstimation.from_pretrained(path, local_files_only=True).to(self.device).eval()
            self.processor = AutoImageProcessor.from_pretrained(path, local_files_only=True, use_fast=False)
        except (OSError, ValueError) as e:
            raise InputError(f"{path}: cannot load Depth Anything ({' '.join(str(e).split())[:200]})")
        self.kind = getattr(self.model.config, "depth_estimation_type", "relative") or "relative"

    def predict(self, frames: list[np.ndarray]) -> list[np.ndarray]:
        import torch

        inp = self.processor(images=list(frames), return_tensors="pt").to(self.device)
        with torch.no_grad():
            out = self.model(**inp)
        pp = self.processor.post_process_depth_estimation(out, target_sizes=[f.shape[:2] for f in frames])
        return [r["predicted_depth"].float().cpu().numpy() for r in pp]


def relative_to_depth(disp: np.ndarray, min_frac: float = 0.02) -> np.ndarray:
    """Relative inverse depth -> depth up to scale (NaN where invalid)."""
    d = np.asarray(disp, dtype=np.float64)
    ok = np.isfinite(d) & (d > 0)
    if not ok.any():
        return np.full(d.shape, np.nan, np.float32)
    hi = float(np.percentile(d[ok], 99))
    ok &= d > max(min_frac * hi, 1e-12)
    out = np.full(d.shape, np.nan, np.float32)
    out[ok] = (1.0 / d[ok]).astype(np.float32)
    return out


def frame_scale(depth_rel: np.ndarray, median_depth_m: float) -> float:
    ok = np.isfinite(depth_rel)
    if not ok.any():
        return float("nan")
    return float(median_depth_m / np.median(depth_rel[ok]))


def chain_scale(prev_scaled: np.ndarray, rel: np.ndarray, min_pixels: int = 64) -> float:
    """The factor that best matches this frame's relative depth to the previous frame's scaled
    depth, pixel by pixel: the median of the per-pixel ratios (the hand, edges and the small
    camera motion between frames are a minority of pixels)."""
    ok = np.isfinite(prev_scaled) & np.isfinite(rel) & (rel > 0)
    if ok.sum() < min_pixels:
        return float("nan")
    return float(np.median(prev_scaled[ok] / rel[ok]))


def _write_png(path: Path, depth_m: np.ndarray, max_depth_m: float) -> None:
    import cv2

    mm = np.where(np.isfinite(depth_m) & (depth_m > 0) & (depth_m <= max_depth_m), np.round(depth_m * 1000.0), 0)
    cv2.imwrite(str(path), np.clip(mm, 0, 65535).astype(np.uint16))


def with_pseudo_depth(clip, spec: str, cfg: PseudoDepthConfig | None = None, progress=None, model=None):
    """`clip` with depth from the network (cached PNGs) and intrinsics (its own or guessed)."""
    cfg = cfg or PseudoDepthConfig()
    cfg.validate()
    path = parse_depth_model(spec)
    K, k_source = clip_intrinsics(clip, cfg.hfov_deg)
    key = key_hash({"clip": clip.content_key(), "model": dir_fingerprint(path), "cfg": cfg.to_dict(),
                    "intrinsics": K.to_dict(), "v": CACHE_VERSION})
    root = cache_root() / "pseudodepth" / key
    info_path = root / "info.json"
    files = [root / "depth" / f"{i:06d}.png" for i in range(clip.num_frames)]
    if info_path.exists() and all(f.exists() for f in files):
        info = json.loads(info_path.read_text())
    else:
        info = _compute(clip, path, cfg, root, files, progress, model)
        info.update({"model": str(path), "intrinsics": {**K.to_dict(), "source": k_source}, "config": cfg.to_dict()})
        tmp = info_path.with_suffix(".tmp")
        tmp.write_text(json.dumps(info, indent=1))
        tmp.replace(info_path)   # written last: its presence means the PNGs are complete
    meta = {**clip.meta, "pseudo_depth": {k: info[k] for k in ("model", "kind", "scale", "intrinsics", "config",
                                                                "valid_frames", "median_scale")}}
    return dataclasses.replace(clip, depth_files=files, intrinsics=K, depth_scale=0.001, meta=meta,
                               warnings=[*clip.warnings, f"depth is Depth Anything pseudo-depth ({info['scale']} scale)"])


def _compute(clip, path: Path, cfg: PseudoDepthConfig, root: Path, files: list[Path], progress, model) -> dict:
    model = model or DepthModel(path, cfg.device)
    scale_mode = cfg.scale or ("none" if model.kind == "metric" else "chain")
    (root / "depth").mkdir(parents=True, exist_ok=True)
    scales: list[float] = []
    n = clip.num_frames

    prev: list = [None]   # the previous frame's scaled depth ("chain")

    def flush(batch, idx):
        for i, raw in zip(idx, model.predict(batch)):
            if model.kind == "metric":
                d = np.where(np.isfinite(raw) & (raw > 0), raw, np.nan).astype(np.float32)
            else:
                d = relative_to_depth(raw, cfg.min_disparity_frac)
            if scale_mode == "none":
                s = 1.0
            elif scale_mode == "chain" and prev[0] is not None:
                s, f = chain_scale(prev[0], d), frame_scale(d, cfg.median_depth_m)
                if not np.isfinite(s):
                    s = f
                elif np.isfinite(f) and cfg.chain_leak > 0:   # a slow pull back to the median assumption
                    s = float(np.exp((1 - cfg.chain_leak) * np.log(s) + cfg.chain_leak * np.log(f)))
            else:
                s = frame_scale(d, cfg.median_depth_m)
            prev[0] = d * s if np.isfinite(s) else None
            scales.append(s)
            _write_png(files[i], d * s if np.isfinite(s) else d * np.nan, cfg.max_depth_m)
            if progress is not None:
                progress("pseudo-depth", i + 1, n)

    batch, idx = [], []
    for i, rgb in clip.iter_frames():
        batch.append(rgb)
        idx.append(i)
        if len(batch) >= cfg.batch_size:
            flush(batch, idx)
            batch, idx = [], []
    if batch:
        flush(batch, idx)
    if len(scales) != n:
        raise InputError(f"{clip.path}: only {len(scales)} of {n} frames decoded")
    ok = [s for s in scales if np.isfinite(s)]
    med = float(np.median(ok)) if ok else None
    final = list(scales)
    if scale_mode == "clip" and med is not None:   # per-frame factors -> one factor for the clip
        final = [med if np.isfinite(s) else s for s in scales]
    if final != scales:
        import cv2

        for f, s, t in zip(files, scales, final):
            if np.isfinite(s) and np.isfinite(t) and t != s:
                d = cv2.imread(str(f), cv2.IMREAD_UNCHANGED).astype(np.float64) / 1000.0
                d[d == 0] = np.nan
                _write_png(f, d * (t / s), cfg.max_depth_m)
        scales = final
    return {"kind": model.kind, "scale": scale_mode, "valid_frames": len(ok), "median_scale": med,
            "frame_scales": [None if not np.isfinite(s) else round(s, 6) for s in scales]}
