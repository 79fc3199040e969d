"""Read what a report needs out of a result.json dict.

The localizer's result schema (docs/formats.md) fixes the top-level keys; the per-round records
are extras that may grow. Reading them in one place keeps the HTML code free of key guessing and
lets an older result.json still render (a missing field shows as "-", never as a crash).
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any


def _first(d: dict, *keys: str, default: Any = None) -> Any:
    for k in keys:
        if isinstance(d, dict) and d.get(k) is not None:
            return d[k]
    return default


def _int_or_none(v: Any) -> int | None:
    if isinstance(v, bool) or v is None:
        return None
    try:
        return int(v)
    except (TypeError, ValueError):
        return None


def _ints(v: Any) -> list[int]:
    if not isinstance(v, (list, tuple)):
        return []
    out = []
    for x in v:
        i = _int_or_none(x)
        if i is not None:
            out.append(i)
    return out


def trials(result: dict) -> list[dict]:
    t = result.get("trials")
    return [x for x in t if isinstance(x, dict)] if isinstance(t, list) else []


def rounds(trial: dict) -> list[dict]:
    """A trial's rounds in order. Accepts a flat list or one list per event."""
    r = trial.get("rounds")
    if isinstance(r, list):
        return [x for x in r if isinstance(x, dict)]
    out: list[dict] = []
    for ev in ("contact", "separation"):
        sub = trial.get(ev)
        if isinstance(sub, dict) and isinstance(sub.get("rounds"), list):
            for x in sub["rounds"]:
                if isinstance(x, dict):
                    out.append({"event": ev, **x})
    return out


def round_event(r: dict) -> str:
    return str(_first(r, "event", "stage", default="?"))


def round_index(r: dict) -> Any:
    return _first(r, "round", "index", "iteration", default="")


def round_keyframes(r: dict) -> list[int]:
    return _ints(_first(r, "keyframes", "key_frames", default=[]))


def round_anchor(r: dict) -> int | None:
    return _int_or_none(_first(r, "anchor", "anchor_frame"))


def round_grid_frames(r: dict) -> list[int]:
    return _ints(_first(r, "grid_frames", "frames", "tiles", default=[]))


def round_grid_image(r: dict) -> str | None:
    return _first(r, "grid_image", "grid_path", "image")


def round_answer_tile(r: dict) -> int | None:
    if r.get("answer_none"):
        return None
    return _int_or_none(_first(r, "answer_tile", "tile", "answer"))


def round_answer_frame(r: dict) -> int | None:
    if r.get("answer_none"):
        return None
    f = _int_or_none(_first(r, "answer_frame", "frame"))
    if f is not None:
        return f
    tile, frames = round_answer_tile(r), round_grid_frames(r)
    if tile is not None and 1 <= tile <= len(frames):  # tiles are numbered from 1
        return frames[tile - 1]
    return None


def round_raw(r: dict) -> str | None:
    v = _first(r, "raw", "raw_answer", "reply", "text")
    return None if v is None else str(v)


def round_vlm_raw(r: dict) -> str | None:
    v = r.get("vlm_raw")
    return None if v is None else str(v)


def round_verdicts(r: dict) -> tuple[Any, Any]:
    """(VLM discriminator, speed discriminator) verdicts; None = not asked."""
    d = r.get("discriminators") if isinstance(r.get("discriminators"), dict) else {}
    vlm = _first(r, "vlm_verdict", "vlm_discriminator", "visual_verdict", default=_first(d, "vlm", "visual"))
    spd = _first(r, "speed_verdict", "speed_discriminator", default=_first(d, "speed"))
    return vlm, spd


def round_outcome(r: dict) -> str:
    v = _first(r, "outcome", "decision")
    if v is not None:
        return str(v)
    acc = r.get("accepted")
    return "accepted" if acc is True else "rejected: re-sampled" if acc is False else "-"


def speed_curve(result: dict, out_dir: Path) -> tuple[list[float | None] | None, str | None]:
    """The speed curve from the result, or from the track.json saved beside it."""
    sp = result.get("speed")
    unit = result.get("speed_unit")
    if isinstance(sp, dict):
        unit = sp.get("unit", unit)
        sp = sp.get("values", sp.get("speed"))
    tr = result.get("track") if isinstance(result.get("track"), dict) else None
    if sp is None and tr is not None:
        sp, unit = tr.get("speed"), tr.get("speed_unit", unit)
    if sp is None:
        p = Path(out_dir) / "track.json"
        if p.exists():
            try:
                from ..cache import read_json

                d = read_json(p)
                if isinstance(d, dict):   # anything else is not a track: no curve
                    sp, unit = d.get("speed"), d.get("speed_unit", unit)
            except (OSError, ValueError):
                sp = None
    if not isinstance(sp, list):
        return None, unit
    clean = []
    for v in sp:
        clean.append(float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) else None)
    return clean, unit


def mode(result: dict) -> str:
    p = (result.get("provenance") or {}).get("params") or {}
    return str(_first(result, "mode", default=_first(p, "mode", default="-")))


def ground_truth(result: dict) -> dict:
    """True frames when the result records them (evaluation runs); {} otherwise."""
    gt = _first(result, "ground_truth", "annotation", default={})
    if not isinstance(gt, dict):
        return {}
    out = {}
    for ev in ("contact", "separation"):
        v = _int_or_none(_first(gt, f"{ev}_frame", ev))
        if v is not None:
            out[ev] = v
    return out


def warnings(result: dict) -> list[str]:
    w = result.get("warnings")
    return [str(x) for x in w] if isinstance(w, list) else []


def vlm_stats(result: dict) -> dict:
    s = _first(result, "vlm_stats", "stats", default={})
    return s if isinstance(s, dict) else {}


def cost(result: dict) -> float | None:
    v = _first(result, "cost_usd", default=vlm_stats(result).get("cost_usd"))
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else None


def seconds(result: dict) -> float | None:
    t = result.get("timings")
    v = t.get("total_s", t.get("seconds")) if isinstance(t, dict) else result.get("seconds")
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else None


def found_frame_images(result: dict) -> list[tuple[str, str]]:
    """[(event, image path)] of the frames at the found timestamps."""
    imgs = _first(result, "frame_images", "found_frames", "images", default={})
    out = []
    if isinstance(imgs, dict):
        for ev in ("contact", "separation"):
            v = imgs.get(ev)
            if isinstance(v, dict):
                v = v.get("path") or v.get("image")
            if isinstance(v, str):
                out.append((ev, v))
    return out


def event_frame_pairs(result: dict) -> list[tuple[str, int | None, str | None, str | None]]:
    """[(event, found frame, image of the frame before it, image of the found frame)]: the pair a
    reader checks each event against (the frame before may be missing: frame 0, older results)."""
    imgs = result.get("frame_images") if isinstance(result.get("frame_images"), dict) else {}
    found = dict(found_frame_images(result))
    out = []
    for ev in ("contact", "separation"):
        before, at = imgs.get(f"{ev}_before"), found.get(ev)
        if before is None and at is None:
            continue
        f = result.get(f"{ev}_frame")
        out.append((ev, f if isinstance(f, int) else None, before if isinstance(before, str) else None, at))
    return out


def consensus_note(result: dict) -> str:
    c = (result.get("provenance") or {}).get("consensus") or result.get("consensus")
    return str(c) if c else "consensus of the trials"
