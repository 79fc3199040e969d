"""EgoPAT3D-DT-style datasets: many HOI sequences plus one annotation table (a row per interaction).

EgoPAT3D ships each recording as `rgb_video.mp4` (Azure Kinect, 30 FPS) with extracted colour
frames; the DT subset the paper uses cuts it into single-interaction sequences. The layout read
here (docs/datasets.md):

    SRC/
      annotations.csv | annotations.json | annotations.txt   contact/separation frames: a row per interaction
      intrinsics.json                                        optional, shared by all sequences
      <sequence>/  (may be nested: <scene>/<recording>/<clip>/)
        rgb_video.mp4 | rgb.mp4 | color.mp4 | rgb/ | color/ | color_frames/   colour (video or frames)
        depth/*.png                                          optional uint16, aligned to colour
        intrinsics.json                                      optional, overrides the shared one
        annotation.json | annotation.txt                     optional, overrides the table

A sequence's id is its path relative to SRC ('1/bathroomCabinet_1/clip_003'); the converted clip
is OUT/<id with '/' -> '__'>. Every sequence needs an annotation (this layout exists to be
evaluated); the frame rate is taken from the video, the camera file, --fps, or EgoPAT3D's 30 FPS.
A sequence with one row and no hand keeps the one-interaction annotation.json; several rows (each
with a hand) give an `interactions` list (docs/formats.md §8).
"""
from __future__ import annotations

from pathlib import Path

from ..clip import Clip
from ..errors import InputError
from ..inputs import parse_json_input, read_text_input
from .common import (ADAPTERS, Adapter, CameraInfo, annotation_json, find_camera_info, find_color_source, list_frames,
                     parse_annotation_pair, read_annotation_table, read_camera_file, write_clip)

COLOR_DIRS = ("rgb", "color", "color_frames", "frames")
VIDEOS = ("rgb_video.mp4", "rgb.mp4", "color.mp4", "video.mp4")
TABLES = ("annotations.csv", "annotations.json", "annotations.txt", "annotation.csv", "labels.csv")
DEFAULT_FPS = 30.0


def _is_sequence(p: Path) -> bool:
    c, v = find_color_source(p, COLOR_DIRS, VIDEOS)
    return c is not None or v is not None


def find_sequences(src: Path) -> list[Path]:
    """Sequence folders under SRC (depth-first, natural order); a sequence's children are not searched."""
    out: list[Path] = []

    def walk(d: Path, depth: int) -> None:
        if depth > 6:
            return
        for k in sorted((k for k in d.iterdir() if k.is_dir() and not k.name.startswith(".")), key=lambda p: p.name):
            if k.name in COLOR_DIRS or k.name == "depth":
                continue
            if _is_sequence(k):
                out.append(k)
            else:
                walk(k, depth + 1)

    walk(src, 0)
    return out


def convert(src: Path, out: Path, *, annotations: Path | None = None, fps: float | None = None,
            intrinsics: Path | None = None, depth_scale: float | None = None, link: bool = False) -> list[Clip]:
    """Every sequence under SRC -> OUT/<sequence id>/ in clip format v1 with annotation.json."""
    src, out = Path(src), Path(out)
    if not src.is_dir():
        raise InputError(f"{src}: no such folder")
    table_path = Path(annotations) if annotations else next((src / t for t in TABLES if (src / t).is_file()), None)
    table = read_annotation_table(table_path) if table_path else {}
    seqs = find_sequences(src)
    if not seqs:
        raise InputError(f"{src}: no sequences (folders with rgb_video.mp4, rgb.mp4 or rgb/ frames)")
    shared = read_camera_file(Path(intrinsics)) if intrinsics else None
    jobs = []
    for seq in seqs:
        sid = seq.relative_to(src).as_posix()
        ann, ann_src = None, None
        for name in ("annotation.json", "annotation.txt"):
            if (seq / name).is_file():
                ann, ann_src = own_annotation(seq / name), seq / name
                break
        if ann is None:
            rows = table.get(sid, table.get(seq.name))
            ann_src = f"{table_path}: sequence '{sid}'"
            ann = None if rows is None else annotation_json(rows, ann_src)
        if ann is None:
            where = table_path or f"{src}/annotations.csv"
            raise InputError(f"{seq}: no contact/separation annotation (no entry '{sid}' in {where})")
        jobs.append((seq, sid, ann, ann_src))
    known = {j[1] for j in jobs} | {j[0].name for j in jobs}
    unknown = sorted(set(table) - known)
    if unknown:
        raise InputError(f"{table_path}: annotation for missing sequence '{unknown[0]}' ({len(unknown)} in all)")
    clips = []
    for seq, sid, ann, ann_src in jobs:
        color_files, video = find_color_source(seq, COLOR_DIRS, VIDEOS)
        depth_files = list_frames(seq / "depth") if (seq / "depth").is_dir() else None
        if depth_files == []:
            raise InputError(f"{seq / 'depth'}: no depth PNGs")
        found = find_camera_info(seq)
        cam = found[0] if found else (shared or (find_camera_info(src) or (CameraInfo(None), None))[0])
        if video is not None and fps is None and cam.fps is None:
            rate = None  # the container's rate
        else:
            rate = fps if fps is not None else (cam.fps if cam.fps is not None else DEFAULT_FPS)
        if rate is None:
            from ..clip import probe_video
            rate = probe_video(video).fps
        name = sid.replace("/", "__")
        clips.append(write_clip(out / name, color_files=color_files, video=video, depth_files=depth_files,
                                fps=rate, intrinsics=cam.intrinsics,
                                depth_scale=depth_scale if depth_scale is not None else cam.depth_scale,
                                annotation=ann, annotation_source=ann_src,
                                source={"format": ADAPTER.name, "path": str(seq), "sequence": sid},
                                link=link))
    return clips


def own_annotation(path: Path) -> tuple[int, int] | dict:
    """A sequence's own annotation file: an annotation.json with an `interactions` list as it is
    (checked once the clip is written), else a contact/separation pair."""
    text = read_text_input(path)
    if text.lstrip().startswith("{"):
        d = parse_json_input(text, str(path))
        if isinstance(d, dict) and "interactions" in d:
            return d
    return parse_annotation_pair(text, str(path))


ADAPTER = ADAPTERS.register(Adapter(name="egopat3d", label="an EgoPAT3D-DT-style dataset root with an annotation table", run=convert, annotations=True,
                          annotations_hint=""))
