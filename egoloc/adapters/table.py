"""A plain interaction table: a CSV (or JSON/TXT, as for egopat3d) with a row per interaction,
naming recordings by path (docs/datasets.md):

    TABLE.csv   sequence,hand,contact,separation[,object]
                kitchen/take01.mp4,right,12,40
                kitchen/take01.mp4,left,30,75
                desk_frames,right,5,22          # a folder of colour frames
                idle.mp4,,,                     # annotated, holds no interaction

A sequence is a video file or a folder of colour frames, relative to the table's folder (or
absolute); its clip is OUT/<path without extension, '/' -> '__'>. Several rows of a sequence
are several interactions, each with its hand; one row without a hand keeps the one-interaction
annotation. The frame rate is --fps, else the camera file's, else the video container's; frame
folders need one of the first two.
"""
from __future__ import annotations

from pathlib import Path

from ..clip import Clip, VIDEO_EXTS
from ..errors import InputError
from .common import ADAPTERS, Adapter, annotation_json, find_camera_info, list_frames, read_annotation_table, read_camera_file, write_clip


def convert(src: Path, out: Path, *, annotations: Path | None = None, fps: float | None = None,
            intrinsics: Path | None = None, depth_scale: float | None = None, link: bool = False) -> list[Clip]:
    """Every sequence of the table SRC -> OUT/<sequence>/ in clip format v1 with annotation.json."""
    src, out = Path(src), Path(out)
    if annotations is not None:
        raise InputError("--annotations is for egopat3d; with --from csv, SRC is the table itself")
    if not src.is_file():
        raise InputError(f"{src}: no such annotation table")
    table = read_annotation_table(src)
    cam = read_camera_file(Path(intrinsics)) if intrinsics else (find_camera_info(src.parent) or (None, None))[0]
    jobs = []
    for seq, rows in table.items():
        p = Path(seq) if Path(seq).is_absolute() else src.parent / seq
        video = p if p.is_file() and p.suffix.lower() in VIDEO_EXTS else None
        frames = list_frames(p) if p.is_dir() else None
        if video is None and not frames:
            raise InputError(f"{src}: sequence '{seq}': {p} is neither a video file nor a folder of frames")
        rate = fps if fps is not None else (cam.fps if cam is not None else None)
        if rate is None and video is None:
            raise InputError(f"{src}: sequence '{seq}' is a frame folder: give its frame rate with --fps")
        name = (Path(seq).with_suffix("") if video is not None else Path(seq)).as_posix().strip("/").replace("/", "__")
        jobs.append((seq, video, frames, rate, name, annotation_json(rows, f"{src}: sequence '{seq}'"),
                     f"{src}: sequence '{seq}'"))
    names = [j[4] for j in jobs]
    dup = next((n for n in names if names.count(n) > 1), None)
    if dup:
        raise InputError(f"{src}: two sequences would both be written to {out / dup}")
    clips = []
    for seq, video, frames, rate, name, ann, ann_src in jobs:
        if rate is None:
            from ..clip import probe_video
            rate = probe_video(video).fps
        clips.append(write_clip(out / name, color_files=frames, video=video, depth_files=None, fps=rate,
                                intrinsics=cam.intrinsics if cam is not None else None,
                                depth_scale=depth_scale, annotation=ann, annotation_source=ann_src,
                                source={"format": ADAPTER.name, "table": str(src), "sequence": seq}, link=link))
    return clips


ADAPTER = ADAPTERS.register(Adapter(name="csv", label="a table of interactions naming videos or frame folders (SRC is the table)", run=convert, annotations=False,
                          annotations_hint="with --from csv, SRC is the table itself"))
