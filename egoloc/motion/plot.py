"""Pictures of a track: the speed curve (`egoloc track` writes it as speed.png) and a sheet of
frames with the track drawn on them (docs/tracks_real.png)."""
from __future__ import annotations

from pathlib import Path

import numpy as np


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _speed_axes(ax, track, title: str | None = None) -> None:
    t = np.arange(track.num_frames)
    v = np.asarray(track.speed, dtype=float)
    if getattr(track, "hands", None):
        for (h, ht), col in zip(sorted(track.hands.items()), ("tab:purple", "tab:red")):
            ax.plot(t, ht.speed, "-", color=col, lw=1.0, alpha=0.8, label=f"{h} hand")
    ax.plot(t, v, "-", color="tab:blue", lw=1.5, label=f"speed ({track.speed_unit})")
    for k, c in enumerate(getattr(track, "cuts", None) or []):
        ax.axvline(c - 0.5, color="black", ls="--", lw=0.8, label="scene cut" if k == 0 else None)
    if track.interpolated is not None and track.interpolated.any():
        rep = np.zeros(len(v), bool)
        rep[[i for i in (track.diagnostics or {}).get("repeated_frames", []) if 0 <= i < len(v)]] = True
        ii = np.flatnonzero(track.interpolated & ~rep)
        if ii.size:
            ax.plot(ii, v[ii], "o", ms=3, color="tab:orange", label="across a filled gap")
        ii = np.flatnonzero(track.interpolated & rep)
        if ii.size:
            ax.plot(ii, v[ii], ".", ms=3, color="tab:green", label="repeated frame (interpolated)")
    miss = ~np.asarray(track.hand_detected, dtype=bool)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], miss.view(np.int8), [0]])))
    for a, b in zip(edges[::2], edges[1::2]):      # one shaded span per run of missed frames
        ax.axvspan(a - 0.5, b - 0.5, color="0.85", lw=0)
    if miss.any():
        ax.axvspan(-1, -1, color="0.85", label="no hand detected")
    ax.set_xlim(-0.5, track.num_frames - 0.5)
    ax.set_xlabel("frame")
    ax.set_ylabel(track.speed_unit)
    ax.grid(alpha=0.3)
    if title:
        ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7, loc="upper right")


def _save(plt, fig, path: str | Path) -> Path:
    """Lay out, write (creating the folder) and close a figure."""
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def speed_png(track, path: str | Path, title: str | None = None) -> Path:
    """The speed curve; undetected frames shaded, unknown speed left as gaps (never zero)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 3), dpi=110)
    _speed_axes(ax, track, title or f"hand speed ({track.mode}, {track.params.get('hands', '?')})")
    return _save(plt, fig, path)


def tracks_sheet(items: list[tuple[str, object, object]], path: str | Path, frames_per_clip: int = 4) -> Path:
    """items: (name, clip, track). One row per clip: a few frames with the hand mask outline, the
    centroid and its trail, then the speed curve."""
    import cv2

    from ..hands import frame_mask

    plt = _plt()
    rows = len(items)
    fig, axes = plt.subplots(rows, frames_per_clip + 1, figsize=(3.2 * (frames_per_clip + 1.6), 2.3 * rows),
                             dpi=100, gridspec_kw={"width_ratios": [1] * frames_per_clip + [2.2]}, squeeze=False)
    for r, (name, clip, track) in enumerate(items):
        picks = np.linspace(0, track.num_frames - 1, frames_per_clip).round().astype(int)
        imgs = clip.read_frames(picks)
        for k, i in enumerate(picks):
            rgb = imgs[i].copy()
            m = frame_mask(clip, track, int(i), rgb)
            if m is not None:
                cs, _ = cv2.findContours(m.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
                cv2.drawContours(rgb, cs, -1, (0, 255, 0), max(1, clip.width // 320))
            trail = track.hand_px[: i + 1]
            ok = np.all(np.isfinite(trail), axis=1)
            ax = axes[r, k]
            ax.imshow(rgb)
            if ok.any():
                ax.plot(trail[ok, 0], trail[ok, 1], "-", color="yellow", lw=1)
            if np.all(np.isfinite(track.hand_px[i])):
                ax.plot(*track.hand_px[i], "o", color="red", ms=5)
            ax.set_title(f"{name} frame {i}" + ("" if track.hand_detected[i] else " (no hand)"), fontsize=8)
            ax.axis("off")
        rate = float(np.mean(track.hand_detected))
        _speed_axes(axes[r, -1], track, f"{name}: {track.mode} speed, hand in {rate:.0%} of frames")
    return _save(plt, fig, path)
