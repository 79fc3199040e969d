"""A contact sheet: for each clip, a row of frames (RGB, with depth and hand mask below) around the
true contact and separation, so a person can check at a glance that the benchmark looks right."""
from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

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
    return _write_sheet(blocks, out_png, gap=8)



HAND_RGB = {"right": (220, 40, 40), "left": (30, 120, 220)}


def _hand_mask(clip_dir: Path, hand: str, i: int) -> np.ndarray | None:
    import cv2

    p = clip_dir / f"masks_{hand}" / f"{i:06d}.png"
    m = cv2.imread(str(p), cv2.IMREAD_UNCHANGED) if p.exists() else None
    return None if m is None else m > 0


def timeline_sheet(clips: Sequence[str | os.PathLike], out_png: str | os.PathLike, *, tile_width: int = 128,
                   max_tiles: int = 8) -> Path:
    """A PNG with one block per clip of several interactions: a timeline per hand (each
    interaction a bar from its contact, green tick, to its separation, red tick, labelled with
    its object; non-contact gestures from gt/scene.json as grey spans), then the frames at the
    events (up to `max_tiles`, in time order) with each hand's mask outlined in its colour."""
    import json

    import cv2

    from egoloc.clip import load_clip

    blocks = []
    for c in clips:
        clip = load_clip(c)
        base = Path(c)
        ann = json.loads((base / "annotation.json").read_text())
        inter = ann.get("interactions") or []
        scene = json.loads((base / "gt" / "scene.json").read_text()) if (base / "gt" / "scene.json").exists() else {}
        n, fps = clip.num_frames, clip.fps
        events = sorted([(e["contact_frame"], "contact", e) for e in inter] +
                        [(e["separation_frame"], "separation", e) for e in inter], key=lambda x: x[0])[:max_tiles]
        th = int(round(clip.height * tile_width / clip.width))
        width = max(len(events), 1) * (tile_width + 8)
        width = max(width, 640)
        # ---- timelines
        lane_h, left_pad = 26, 60
        hands = [h for h in ("right", "left") if h in scene.get("hands", ("right", "left"))
                 and (base / f"masks_{h}").is_dir()]
        tl = np.full((lane_h * len(hands) + 30, width, 3), 255, np.uint8)

        def x_of(f, left_pad=left_pad, width=width, n=n):
            return round(left_pad + (width - left_pad - 10) * f / max(n - 1, 1))
        for k, h in enumerate(hands):
            y0 = 4 + k * lane_h
            cv2.putText(tl, h, (4, y0 + 17), cv2.FONT_HERSHEY_SIMPLEX, 0.5, HAND_RGB[h], 1, cv2.LINE_AA)
            cv2.line(tl, (left_pad, y0 + 12), (width - 10, y0 + 12), (200, 200, 200), 1)
            for ep in scene.get("episodes_s", []):
                if ep["kind"] in ("hover", "rest_beside", "point") and h in ep.get("hands", [h]):
                    f0, f1 = ep["start"] * fps, ep["end"] * fps
                    cv2.rectangle(tl, (x_of(f0), y0 + 16), (x_of(f1), y0 + 20), (170, 170, 170), -1)
                    cv2.putText(tl, ep["kind"].replace("_", " "), (x_of(f0), y0 + 12), cv2.FONT_HERSHEY_SIMPLEX, 0.33,
                                (120, 120, 120), 1, cv2.LINE_AA)
            for e in inter:
                if e["hand"] != h:
                    continue
                a, b = x_of(e["contact_frame"]), x_of(e["separation_frame"])
                cv2.rectangle(tl, (a, y0 + 6), (b, y0 + 18), HAND_RGB[h], -1)
                cv2.line(tl, (a, y0 + 2), (a, y0 + 22), (0, 170, 0), 2)
                cv2.line(tl, (b, y0 + 2), (b, y0 + 22), (230, 0, 0), 2)
                cv2.putText(tl, e["object"].replace("object", "o"), (a + 3, y0 + 16), cv2.FONT_HERSHEY_SIMPLEX, 0.33,
                            (255, 255, 255), 1, cv2.LINE_AA)
        ya = 4 + len(hands) * lane_h
        for s in range(0, int(n / fps) + 1, 5 if n / fps > 20 else 2):   # seconds axis
            x = x_of(s * fps)
            cv2.line(tl, (x, ya), (x, ya + 4), (0, 0, 0), 1)
            cv2.putText(tl, f"{s}s", (x - 6, ya + 16), cv2.FONT_HERSHEY_SIMPLEX, 0.33, (0, 0, 0), 1, cv2.LINE_AA)
        # ---- frames at the events
        tiles = []
        rgbs = clip.read_frames(sorted({f for f, _, _ in events})) if events else {}
        for f, kind, e in events:
            rgb = cv2.resize(rgbs[f], (tile_width, th), interpolation=cv2.INTER_AREA)
            for h in hands:
                m = _hand_mask(base, h, f)
                if m is None or not m.any():
                    continue
                mm = cv2.resize(m.astype(np.uint8), (tile_width, th), interpolation=cv2.INTER_NEAREST)
                cnts, _ = cv2.findContours(mm, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
                cv2.drawContours(rgb, cnts, -1, HAND_RGB[h], 1)
            colr = (0, 170, 0) if kind == "contact" else (230, 0, 0)
            tile = cv2.copyMakeBorder(rgb, 16, 4, 4, 4, cv2.BORDER_CONSTANT, value=colr)
            cv2.putText(tile, f"f{f} {e['hand'][0].upper()} {kind[:3]} {e['object'].replace('object', 'o')}", (5, 12),
                        cv2.FONT_HERSHEY_SIMPLEX, 0.36, (255, 255, 255), 1, cv2.LINE_AA)
            tiles.append(tile)
            cv2.line(tl, (x_of(f), ya - 2), (x_of(f), ya + 2), colr, 1)
        row = np.concatenate(tiles, axis=1) if tiles else np.full((th + 20, 10, 3), 255, np.uint8)
        row = cv2.copyMakeBorder(row, 0, 0, 0, max(0, width - row.shape[1]), cv2.BORDER_CONSTANT, value=(255, 255, 255))
        meta = clip.meta.get("synth", {})
        title = (f"{clip.name}: {n} frames @ {fps:g} fps, {len(inter)} interactions, hand {meta.get('hand', '?')}; "
                 f"bars: contact (green) to separation (red); grey: gestures without contact")
        bar = np.full((22, width, 3), 255, np.uint8)
        cv2.putText(bar, title, (4, 15), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (0, 0, 0), 1, cv2.LINE_AA)
        blocks.append(np.concatenate([bar, tl, row[:, :width]], axis=0))
    return _write_sheet(blocks, out_png, gap=10)


def _write_sheet(blocks: list[np.ndarray], out_png, gap: int) -> Path:
    """Stack RGB blocks of any widths (padded white on the right, `gap` px below each) into one PNG."""
    import cv2

    width = max(b.shape[1] for b in blocks)
    blocks = [cv2.copyMakeBorder(b, 0, gap, 0, width - b.shape[1], cv2.BORDER_CONSTANT, value=(255, 255, 255))
              for b in blocks]
    img = np.concatenate(blocks, axis=0)
    out = Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out), cv2.cvtColor(img, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 9]):
        raise OSError(f"{out}: cannot write PNG")
    return out
