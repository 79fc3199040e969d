"""RealSense D435i recordings (the paper's DeskTIL was recorded with a head-mounted D435i).

Layout read (docs/datasets.md), as realsense-viewer's PNG export or a pyrealsense2 script with
`rs.align(rs.stream.color)` saves it:

    REC/
      color/ (or rgb/)        *.png|*.jpg colour frames, ordered by the number in the name
      depth/ (or aligned_depth/, depth_aligned/)   uint16 PNGs aligned to colour, same count
      intrinsics.json | camera_info.json | camera_info.yaml   colour intrinsics (+ depth_scale, fps)
      annotation.json | annotation.txt                         optional contact/separation frames

A folder of such recordings converts to one clip per recording. The depth scale defaults to the
D435i's 0.001 m per unit; the frame rate must be given (file or --fps) because DeskTIL-style
recordings are often downsampled (5 FPS) and a guessed rate would silently scale every speed.
"""
from __future__ import annotations

from pathlib import Path

from ..clip import Clip
from ..errors import InputError
from ..inputs import read_text_input
from .common import (ADAPTERS, Adapter, CameraInfo, find_camera_info, find_color_source, list_frames, parse_annotation_pair,
                     read_camera_file, write_clip)

COLOR_DIRS = ("color", "rgb", "Color")
DEPTH_DIRS = ("depth", "aligned_depth", "depth_aligned", "Depth")
VIDEOS = ("color.mp4", "rgb.mp4", "color.avi")


def is_recording(p: Path) -> bool:
    return p.is_dir() and any((p / d).is_dir() for d in COLOR_DIRS + DEPTH_DIRS)


def _annotation(rec: Path) -> tuple[tuple[int, int] | None, Path | None]:
    for name in ("annotation.json", "annotation.txt", "annotations.txt"):
        p = rec / name
        if p.is_file():
            return parse_annotation_pair(read_text_input(p), str(p)), p
    return None, None


def _camera(rec: Path, intrinsics: Path | None) -> CameraInfo:
    if intrinsics is not None:
        return read_camera_file(intrinsics)
    found = find_camera_info(rec, rec.parent)
    return found[0] if found else CameraInfo(None)


def convert_recording(rec: Path, out: Path, *, fps: float | None = None, intrinsics: Path | None = None,
                      depth_scale: float | None = None, link: bool = False) -> Clip:
    """One RealSense recording folder -> clip format v1 in OUT."""
    rec = Path(rec)
    if not rec.is_dir():
        raise InputError(f"{rec}: no such recording folder")
    color_files, video = find_color_source(rec, COLOR_DIRS, VIDEOS)
    if color_files is None and video is None:
        raise InputError(f"{rec}: no colour frames (expected color/*.png or rgb/*.png)")
    depth_files = None
    for d in DEPTH_DIRS:
        if (rec / d).is_dir():
            depth_files = list_frames(rec / d)
            if not depth_files:
                raise InputError(f"{rec / d}: no depth PNGs")
            break
    cam = _camera(rec, Path(intrinsics) if intrinsics else None)
    rate = fps if fps is not None else cam.fps
    if rate is None and video is None:
        raise InputError(f"{rec}: frame rate unknown (add \"fps\" to intrinsics.json or pass --fps)")
    if rate is None:
        from ..clip import probe_video
        rate = probe_video(video).fps
    if cam.width and cam.height and color_files:
        from ..clip import read_image
        img = read_image(color_files[0])
        if img is not None and (img.shape[1], img.shape[0]) != (cam.width, cam.height):
            raise InputError(f"{rec}: camera info is for {cam.width}x{cam.height} but colour frames are "
                             f"{img.shape[1]}x{img.shape[0]}")
    ann, ann_src = _annotation(rec)
    return write_clip(Path(out), color_files=color_files, video=video, depth_files=depth_files, fps=rate,
                      intrinsics=cam.intrinsics, depth_scale=depth_scale if depth_scale is not None else cam.depth_scale,
                      annotation=ann, annotation_source=ann_src, source={"format": ADAPTER.name, "path": str(rec)},
                      link=link)


def convert(src: Path, out: Path, **kw) -> list[Clip]:
    """A recording, or a folder of recordings (-> OUT/<recording name>/)."""
    src = Path(src)
    if not src.is_dir():
        raise InputError(f"{src}: no such folder")
    if is_recording(src):
        return [convert_recording(src, out, **kw)]
    recs = sorted(p for p in src.iterdir() if is_recording(p))
    if not recs:
        raise InputError(f"{src}: not a RealSense recording (no color/ or rgb/ folder) and holds none")
    return [convert_recording(r, Path(out) / r.name, **kw) for r in recs]


def load_in_place(rec: Path, *, fps: float | None = None, intrinsics: Path | None = None,
                  depth_scale: float | None = None) -> Clip:
    """Read a recording without copying: a Clip over the original files (for track/locate)."""
    import math

    rec = Path(rec)
    if not rec.is_dir():
        raise InputError(f"{rec}: no such recording folder")
    color_files, video = find_color_source(rec, COLOR_DIRS, ())
    if color_files is None:
        raise InputError(f"{rec}: no colour frames (expected color/*.png or rgb/*.png)")
    from .common import check_depth_png, color_size
    w, h, n, _ = color_size(color_files, None)
    cam = _camera(rec, Path(intrinsics) if intrinsics else None)
    rate = fps if fps is not None else cam.fps
    if rate is None or not (rate > 0 and math.isfinite(rate)):
        raise InputError(f"{rec}: frame rate unknown (add \"fps\" to intrinsics.json or pass --fps)")
    clip = Clip(path=rec, name=rec.name, fps=float(rate), width=w, height=h, num_frames=n,
                intrinsics=cam.intrinsics, depth_scale=depth_scale or cam.depth_scale or 0.001,
                color_files=color_files, is_dir=True, meta={"source": {"format": ADAPTER.name, "path": str(rec)}})
    for d in DEPTH_DIRS:
        if (rec / d).is_dir():
            files = list_frames(rec / d)
            if len(files) != n:
                raise InputError(f"{rec / d}: {len(files)} depth frames but {n} colour frames")
            if check_depth_png(files[0]) != (w, h):
                raise InputError(f"{files[0]}: depth size differs from colour {w}x{h} (not aligned to colour)")
            if cam.intrinsics is None:
                raise InputError(f"{rec}: depth without colour intrinsics (add intrinsics.json)")
            clip.depth_files = files
            break
    return clip


ADAPTER = ADAPTERS.register(Adapter(name="realsense", label="a RealSense recording (or a folder of them)", run=convert, annotations=False,
                          annotations_hint="put annotation.json in each RealSense recording"))
