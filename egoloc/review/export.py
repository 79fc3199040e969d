"""Reviewed output -> annotated clip directories that `egoloc evaluate` reads directly.

Each clip becomes `DIR/<clip>/` holding symbolic links to the original clip's frames, video,
depth, masks and clip.json (never copies) and a new `annotation.json`: the reviewed frames where the
clip was reviewed, the result's otherwise, with `"source": "review" | "result"` saying which (per
clip and per interaction). A clip or interaction marked "no interaction" is left out of
`interactions`; a clip with none left has `"interactions": []` and null top-level frames
(docs/formats.md §8). `DIR/interactions.csv` lists every interaction of every clip. A clip whose result found
nothing and that nobody reviewed has no annotation to give and is skipped (listed on stderr and in
`DIR/export.json`).
"""
from __future__ import annotations

import csv
import io
import os
from dataclasses import dataclass, field
from pathlib import Path

from ..cache import atomic_write_json, atomic_write_text
from ..clip import VIDEO_EXTS
from ..errors import InputError
from .store import EVENTS, ReviewItem, inside

LINKED = ("color", "depth", "masks", "masks_right", "masks_left", "clip.json")
CSV_FIELDS = ("clip", "interaction", "hand", "object", "contact_frame", "separation_frame", "contact_time_s",
              "separation_time_s", "source", "decision", "reviewer", "reviewed_at", "note")


@dataclass
class ExportReport:
    out: Path
    clips: list[str] = field(default_factory=list)
    skipped: list[tuple[str, str]] = field(default_factory=list)
    interactions: int = 0
    reviewed: int = 0


def annotation(item: ReviewItem) -> dict | None:
    """The clip-format annotation of one clip (None: nothing to annotate)."""
    rv = item.review or {}
    rows = item.current()
    reviewed_any = any(r.decision for r in rows)
    inters = []
    for k, r in enumerate(rows):
        src = "review" if r.decision else "result"
        if r.rejected:
            continue
        c, s = r.contact_frame, r.separation_frame
        if c is None or s is None:
            if src == "result":
                continue            # the result found no complete interaction here, nobody said otherwise
            return None
        inters.append({"hand": r.hand, "object": r.object, "contact_frame": int(c),
                       "separation_frame": int(s), "source": src, "decision": r.decision, "index": k})
    if not inters and not reviewed_any and not all(o.rejected for o in item.original):
        return None
    inters.sort(key=lambda x: x["contact_frame"])
    first = inters[0] if inters else None
    ann = {"contact_frame": first["contact_frame"] if first else None,
           "separation_frame": first["separation_frame"] if first else None,
           "interactions": inters, "source": "review" if reviewed_any else "result",
           "generator": "egoloc review --export",
           "result": {"method": item.result.method, "vlm": item.result.vlm, "simulated": bool(item.result.simulated)}}
    if reviewed_any:
        ann["review"] = {"reviewer": rv.get("reviewer"), "time": rv.get("time"), "note": item.note,
                         "reviewed": bool(rv.get("reviewed"))}
    return ann


def _link(target: Path, link: Path) -> None:
    if link.is_symlink():
        link.unlink()
    elif link.exists():
        raise InputError(f"{link} exists and is not a link (not an earlier export); refusing to replace it")
    os.symlink(target, link, target_is_directory=target.is_dir())


def _link_clip(src: Path, dest: Path) -> None:
    src = src.resolve()
    if src.is_dir():
        for name in LINKED:
            if (src / name).exists():
                _link(src / name, dest / name)
        for v in src.glob("color.*"):
            if v.suffix.lower() in VIDEO_EXTS:
                _link(v, dest / v.name)
    else:
        _link(src, dest / f"color{src.suffix.lower()}")


def export(items: list[ReviewItem], out_root: Path, dest: str | Path) -> ExportReport:
    dest = Path(dest)
    if dest.resolve() == Path(out_root).resolve() or inside(out_root, dest):
        raise InputError(f"--export {dest}: must not be inside the output folder under review")
    if dest.exists() and not dest.is_dir():
        raise InputError(f"--export {dest}: exists and is not a folder")
    names = [it.name for it in items]
    dup = next((n for n in names if names.count(n) > 1), None)
    if dup:
        raise InputError(f"two clips are both named '{dup}'; cannot export them into one folder")
    rep = ExportReport(dest)
    rows: list[dict] = []
    dest.mkdir(parents=True, exist_ok=True)
    for it in sorted(items, key=lambda x: x.name):
        if it.source is None:
            rep.skipped.append((it.name, "its clip was not found (pass --data DIR)"))
            continue
        if "/" in it.name or it.name in ("", ".", "..") or "\x00" in it.name:
            rep.skipped.append((it.name, "its name cannot be a folder name"))
            continue
        ann = annotation(it)
        if ann is None:
            rep.skipped.append((it.name, "no frames in the result and no review"))
            continue
        d = dest / it.name
        if it.source.is_dir() and inside(it.source, d):
            raise InputError(f"--export {dest}: would write into the original clip {it.source}")
        d.mkdir(exist_ok=True)
        _link_clip(it.source, d)
        atomic_write_json(d / "annotation.json", ann)
        rep.clips.append(it.name)
        rep.reviewed += ann["source"] == "review"
        fps = it.fps
        rv = it.review or {}
        for k, x in enumerate(ann["interactions"]):
            rows.append({"clip": it.name, "interaction": k, "hand": x["hand"] or "", "object": x["object"] or "",
                         "contact_frame": x["contact_frame"], "separation_frame": x["separation_frame"],
                         "contact_time_s": f"{x['contact_frame'] / fps:.4f}" if fps else "",
                         "separation_time_s": f"{x['separation_frame'] / fps:.4f}" if fps else "",
                         "source": x["source"], "decision": x["decision"] or "",
                         "reviewer": rv.get("reviewer", "") if x["source"] == "review" else "",
                         "reviewed_at": rv.get("time", "") if x["source"] == "review" else "",
                         "note": it.note if x["source"] == "review" else ""})
        rep.interactions += len(ann["interactions"])
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(CSV_FIELDS), lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    atomic_write_text(dest / "interactions.csv", buf.getvalue())
    atomic_write_json(dest / "export.json", {"clips": rep.clips, "skipped": [{"clip": n, "why": why} for n, why in rep.skipped],
                                             "interactions": rep.interactions, "reviewed_clips": rep.reviewed,
                                             "events": list(EVENTS)})
    return rep
