"""A contact sheet: for each clip, a row of frames (RGB, with depth and hand mask below) around the
true contact and separation, so a person can check at a glance that the benchmark looks right."""
from __future__ import annotations

import os
from pathlib import Path
from typing import Sequence

import numpy as np


def _depth_color(d: np.ndarray) -> np.ndarray:
    import cv2

    valid = np.isfinite(d)
    out = np.zeros(d.shape + (3,), np.uint8)
    if valid.any():
        lo, hi = np.percentile(d[valid], [2, 98])
        u = np.clip((d - lo) / max(hi - lo, 1e-6), 0, 1)
        cm = cv2.applyColorMap((np.nan_to_num(u) * 255).astype(np.uint8), cv2.COLORMAP_TURBO)[:, :, ::-1]
        out[valid] = cm[valid]
    return out


def contact_sheet(clips: Sequence[str | os.PathLike], out_png: str | os.PathLike, *, tile_width: int = 240,
                  frames_per_clip: int = 6) -> Path:
    """Write a PNG with one block per clip: `frames_per_clip` frames spread over the clip, always
    including the true contact (green border) and separation (red border); under each RGB frame
    its depth (turbo colour map, black = invalid) and its hand mask overlaid on the image."""
    import cv2

    from egoloc.clip import load_annotation, load_clip

    blocks = []
    for c in clips:
        clip = load_clip(c)
        ann = load_annotation(clip)
        n = clip.num_frames
        events = {ann.contact_frame, ann.separation_frame} if ann else set()
        picks = set(events)
        for f in np.linspace(0, n - 1, max(2, frames_per_clip - len(events))).round().astype(int):
            f = int(f)
            while f in picks and f + 1 < n:   # keep every row the same length
                f += 1
            picks.add(f)
        picks = sorted(picks)
        rgbs = clip.read_frames(picks)
        scale = tile_width / clip.width
        th = int(round(clip.height * scale))
        cols = []
        for i in picks:
            rgb = cv2.resize(rgbs[i], (tile_width, th), interpolation=cv2.INTER_AREA)
            dep = cv2.resize(_depth_color(clip.depth(i)), (tile_width, th), interpolation=cv2.INTER_NEAREST) \
                if clip.depth_files else np.zeros_like(rgb)
            m = clip.mask(i)
            over = rgb.copy()
            if m is not None:
                mm = cv2.resize(m.astype(np.uint8), (tile_width, th), interpolation=cv2.INTER_NEAREST) > 0
                over[mm] = (0.45 * over[mm] + 0.55 * np.array([255, 0, 255])).astype(np.uint8)
            tile = np.concatenate([rgb, dep, over], axis=0)
            colr, label = (90, 90, 90), f"f{i}"
            if ann and i == ann.contact_frame:
                colr, label = (0, 200, 0), f"f{i} CONTACT"
            elif ann and i == ann.separation_frame:
                colr, label = (230, 0, 0), f"f{i} SEPARATION"
            tile = cv2.copyMakeBorder(tile, 4, 4, 4, 4, cv2.BORDER_CONSTANT, value=colr)
            cv2.putText(tile, label, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 2, cv2.LINE_AA)
            cv2.putText(tile, label, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, colr, 1, cv2.LINE_AA)
            cols.append(tile)
        row = np.concatenate(cols, axis=1)
        meta = clip.meta.get("synth", {})
        title = (f"{clip.name}: {n} frames @ {clip.fps:g} fps, clutter {meta.get('clutter', '?')}, "
                 f"ego-motion {meta.get('ego_motion', '?')}; rows: RGB / depth / hand mask")
        bar = np.full((28, row.shape[1], 3), 255, np.uint8)
        cv2.putText(bar, title, (6, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 1, cv2.LINE_AA)
        blocks.append(np.concatenate([bar, row], axis=0))
    width = max(b.shape[1] for b in blocks)
    blocks = [cv2.copyMakeBorder(b, 0, 8, 0, width - b.shape[1], cv2.BORDER_CONSTANT, value=(255, 255, 255))
              for b in blocks]
    img = np.concatenate(blocks, axis=0)
    out = Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out), cv2.cvtColor(img, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 9]):
        raise OSError(f"{out}: cannot write PNG")
    return out
