"""Clip folders that `egoloc evaluate` reads, from the by-eye annotations of real clips.

    python benchmarks/real_dev.py BUILD_DIR [--shared DIR] [--annotations FILE]

For each clip of benchmarks/real_dev/annotations.json: BUILD_DIR/<clip>/color.mp4 (a symbolic
link to the video under ../shared, never a copy), clip.json (fps and size from the container) and
annotation.json (docs/formats.md, several interactions). An interaction already in contact at
frame 0 gets contact_frame 0 and one still in contact at the last frame gets the last frame as its
separation (annotation.json needs both frames); one held throughout gets both, frame 0 and the last
frame (evaluation scores a prediction the same way: an interaction still open at the clip's end
separates at its last frame, docs/metrics.md).
Clips whose video is absent are skipped with a line on stderr; with no ../shared at all the script
says so and exits 0. Then:

    egoloc evaluate BUILD_DIR --out OUT --interactions all --methods egoloc --vlm heuristic
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ANNOTATIONS = ROOT / "benchmarks" / "real_dev" / "annotations.json"
SHARED = ROOT.parent / "shared"


def load(path: Path = ANNOTATIONS) -> dict:
    """The annotation file's clips: name -> entry (video, num_frames, view, interactions)."""
    return json.loads(Path(path).read_text())["clips"]


def video_path(entry: dict, shared: Path = SHARED) -> Path:
    """Where an entry's video lies: its path is written relative to the project's root, under ../shared."""
    rel = Path(entry["video"])
    parts = rel.parts
    if parts[:2] != ("..", "shared"):
        raise ValueError(f"{entry['video']}: videos are named under ../shared")
    return Path(shared, *parts[2:])


def to_annotation(entry: dict) -> dict:
    """annotation.json for one clip: clip-boundary frames filled in (a hold throughout the clip is
    0..last), sorted by contact frame (the top-level frames are the first interaction's)."""
    last = int(entry["num_frames"]) - 1
    out = []
    for it in entry["interactions"]:
        c, s = it["contact_frame"], it["separation_frame"]
        out.append({"hand": it["hand"], "object": it["object"],
                    "contact_frame": 0 if c is None else int(c),
                    "separation_frame": last if s is None else int(s)})
    out.sort(key=lambda x: x["contact_frame"])
    first = out[0] if out else {"contact_frame": None, "separation_frame": None}
    return {"contact_frame": first["contact_frame"], "separation_frame": first["separation_frame"],
            "interactions": out}


def events(entry: dict) -> tuple[int, int]:
    """(events seen in the clip, boundary frames filled in) for one entry."""
    seen = filled = 0
    for it in entry["interactions"]:
        c, s = it["contact_frame"], it["separation_frame"]
        for f in (c, s):
            seen += f is not None
            filled += f is None
    return seen, filled


def build(out: Path, shared: Path = SHARED, annotations: Path = ANNOTATIONS) -> list[Path]:
    """Write the clip folders; returns those written (clips whose video is absent are skipped)."""
    from egoloc.clip import probe_video

    out = Path(out)
    made = []
    for name, entry in load(annotations).items():
        src = video_path(entry, shared)
        if not src.is_file():
            print(f"{name}: {src} is absent, skipped", file=sys.stderr)
            continue
        info = probe_video(src)
        if info.num_frames != entry["num_frames"]:
            raise SystemExit(f"{name}: the annotation is for {entry['num_frames']} frames but {src} decodes to "
                             f"{info.num_frames}")
        d = out / name
        d.mkdir(parents=True, exist_ok=True)
        link = d / "color.mp4"
        if link.is_symlink() or link.exists():
            link.unlink()
        os.symlink(src.resolve(), link)
        (d / "clip.json").write_text(json.dumps({"fps": info.fps, "width": info.width, "height": info.height}) + "\n")
        (d / "annotation.json").write_text(json.dumps(to_annotation(entry), indent=1) + "\n")
        made.append(d)
    return made


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--shared", type=Path, default=SHARED)
    ap.add_argument("--annotations", type=Path, default=ANNOTATIONS)
    a = ap.parse_args()
    if not a.shared.is_dir():
        print(f"{a.shared} is absent: no real clips to build", file=sys.stderr)
        return
    made = build(a.out, a.shared, a.annotations)
    clips = load(a.annotations)
    seen = sum(events(clips[d.name])[0] for d in made)
    filled = sum(events(clips[d.name])[1] for d in made)
    print(f"wrote {len(made)} clips to {a.out}: {seen} events seen in the clips, {filled} clip-boundary frames filled in")


if __name__ == "__main__":
    main()
