"""The write stage: the images beside result.json, the speed plot and result.json itself (last,
atomically: a folder holding result.json holds a finished clip)."""
from __future__ import annotations

from pathlib import Path

from ..cache import atomic_write_bytes, atomic_write_json
from ..clip import Clip
from ..localize.records import AllInteractions
from ..result import LocateResult


def write_frames(clip: Clip, out: Path, found: dict[str, int | None], found_all: AllInteractions | None) -> dict:
    """frames/: each found frame and the frame before it (the pair a reader checks the event
    against) and every event of a search of every interaction; returns {key: relative path}."""
    from .. import grid as G

    shown: dict[str, int] = {}
    for ev, f in found.items():
        if f is not None:
            shown[ev] = f
            if f > 0:
                shown[f"{ev}_before"] = f - 1
    if found_all is not None:
        _event_images(clip, out, found_all)
    images: dict[str, str] = {}
    if shown:
        imgs = clip.read_frames(sorted(set(shown.values())))
        for key, f in shown.items():
            rel = f"frames/{key}_{f:06d}.png"
            atomic_write_bytes(out / rel, G.encode_png(imgs[f]))
            images[key] = rel
    return images


def _event_images(clip: Clip, out: Path, found: AllInteractions) -> None:
    """frames/<hand>_<event>_<frame>.png for every event found (the report shows them)."""
    from .. import grid as G

    frames = sorted({e.frame for e in found.events if e.frame is not None})
    for chunk in range(0, len(frames), 64):       # bounded memory on long recordings
        imgs = clip.read_frames(frames[chunk:chunk + 64])
        for e in found.events:
            if e.frame in imgs:
                rel = f"frames/{e.hand or 'hand'}_{e.event}_{e.frame:06d}.png"
                atomic_write_bytes(out / rel, G.encode_png(imgs[e.frame]))
                e.image = rel
    for it in found.interactions:
        for ev in it.events.values():
            match = next((e for e in found.events if e.hand == ev.hand and e.event == ev.event
                          and e.frame == ev.frame), None)
            if match and match.image:
                ev.image = match.image


def write_speed_plot(res: LocateResult, out: Path) -> None:
    from ..report.plot import speed_curve, speed_plot_png

    png = speed_plot_png(res, *speed_curve(res))
    if png is not None:
        atomic_write_bytes(out / "speed.png", png)


def write_result(res: LocateResult, out: Path, every: bool) -> None:
    """interactions.csv (`every`: a search of every interaction) and result.json, last."""
    if every:
        from ..localize.outputs import write_interactions_csv

        write_interactions_csv(out / "interactions.csv", [res])
    atomic_write_json(out / "result.json", res.to_dict())
