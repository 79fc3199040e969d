"""Shared pieces of the dataset adapters: camera-info parsing, annotation files, natural frame
order and writing a clip directory in format v1 (docs/formats.md).

Adapters only reshape files; every check that `load_clip` already does (frame counts, sizes,
clip.json fields) is reused by loading the written clip at the end, so a converted clip is valid
by construction or the conversion fails with one `InputError` line.
"""
from __future__ import annotations

import csv
import io
import os
import re
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..cache import atomic_write_json
from ..registry import Entry, Registry
from ..clip import (IMAGE_EXTS, VIDEO_EXTS, Clip, Interaction, Intrinsics, load_annotation, load_clip,
                    parse_annotation, probe_video, read_image)
from ..errors import InputError
from ..inputs import check_regular_file, parse_json_input, read_text_input


@dataclass(frozen=True)
class Adapter(Entry):
    """A dataset layout `egoloc convert --from NAME` reads: `run(src, out, **options) -> [Clip]`
    writes clip format v1 directories under `out`. `annotations`: it takes an annotation table
    (--annotations); `annotations_hint`: where the annotations of this layout come from instead."""

    annotations: bool = False
    annotations_hint: str = ""


ADAPTERS: Registry[Adapter] = Registry("dataset format", "--from", package=__package__)

_NUM = re.compile(r"(\d+)")


def natural_key(p: Path) -> tuple:
    """Sort key that orders frame_2.png before frame_10.png (realsense-viewer names carry numbers)."""
    parts = _NUM.split(p.name)
    return tuple(int(t) if t.isdigit() else t.lower() for t in parts)


def list_frames(folder: Path) -> list[Path]:
    # not only regular files: a FIFO named like a frame is listed, and refused by name when read
    files = [p for p in folder.iterdir() if not p.is_dir() and p.suffix.lower() in IMAGE_EXTS
             and not p.name.startswith(".")]
    return sorted(files, key=natural_key)


@dataclass(frozen=True)
class CameraInfo:
    """What a recording's camera file says: colour intrinsics (the aligned depth shares them),
    optional image size, depth scale (metres per unit) and frame rate."""

    intrinsics: Intrinsics | None
    width: int | None = None
    height: int | None = None
    depth_scale: float | None = None
    fps: float | None = None


def _read_structured(path: Path) -> Any:
    text = read_text_input(path)
    if path.suffix.lower() in (".yaml", ".yml"):
        try:
            import yaml
        except ImportError:  # pragma: no cover - pyyaml is usually present
            raise InputError(f"{path}: reading YAML needs PyYAML (pip install pyyaml), or save it as JSON")
        if text.startswith("%YAML"):        # OpenCV FileStorage header, not YAML 1.1
            text = text.split("\n", 1)[1] if "\n" in text else ""
        try:
            return yaml.safe_load(text)
        except yaml.YAMLError as e:
            raise InputError(f"{path}: not valid YAML ({str(e).splitlines()[0]})")
    return parse_json_input(text, str(path))


def _num(d: dict, *keys: str) -> float | None:
    for k in keys:
        if k in d and d[k] is not None:
            v = d[k]
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise InputError(f"camera info field '{k}' must be a number (got {v!r})")
            return float(v)
    return None


def parse_camera_info(data: Any, source: str) -> CameraInfo:
    """Read the camera files RealSense tools commonly write.

    Accepted forms (colour stream): flat `fx fy cx cy` or pyrealsense2's `fx fy ppx ppy`
    (`rs.intrinsics` fields, with `width height`), optionally nested under `color`,
    `color_intrinsics` or `intrinsics`; a ROS CameraInfo (`K`/`k`: 9 numbers, `width`,
    `height`); a ROS calibration YAML (`camera_matrix: {data: [...]}`, `image_width`,
    `image_height`). `depth_scale` (or `depth_units`) and `fps` (or `frame_rate`) may sit at
    the top level or beside the intrinsics.
    """
    if not isinstance(data, dict):
        raise InputError(f"{source}: camera info must be a mapping")
    top = data
    inner = data
    for key in ("color", "color_intrinsics", "intrinsics", "rgb"):
        if isinstance(data.get(key), dict):
            inner = data[key]
            break
    fx = _num(inner, "fx")
    fy = _num(inner, "fy")
    cx = _num(inner, "cx", "ppx")
    cy = _num(inner, "cy", "ppy")
    k = inner.get("K", inner.get("k"))
    if k is None and isinstance(inner.get("camera_matrix"), dict):
        k = inner["camera_matrix"].get("data")
    if fx is None and k is not None:
        arr = np.asarray(k, dtype=float).ravel() if isinstance(k, (list, tuple)) else np.array([])
        if arr.size != 9:
            raise InputError(f"{source}: camera matrix must have 9 numbers (got {arr.size})")
        fx, fy, cx, cy = arr[0], arr[4], arr[2], arr[5]
    intr = None
    if fx is not None:
        if None in (fy, cx, cy):
            raise InputError(f"{source}: intrinsics need fx, fy, cx (ppx) and cy (ppy)")
        intr = Intrinsics.from_dict({"fx": float(fx), "fy": float(fy), "cx": float(cx), "cy": float(cy)}, source)
    w = _num(inner, "width", "image_width") or _num(top, "width", "image_width")
    h = _num(inner, "height", "image_height") or _num(top, "height", "image_height")
    scale = _num(top, "depth_scale", "depth_units") or _num(inner, "depth_scale", "depth_units")
    fps = _num(top, "fps", "frame_rate") or _num(inner, "fps", "frame_rate")
    if scale is not None and scale <= 0:
        raise InputError(f"{source}: depth_scale must be positive (got {scale})")
    if fps is not None and not 0 < fps <= 1000:
        raise InputError(f"{source}: fps must be in (0, 1000] (got {fps})")
    return CameraInfo(intr, None if w is None else int(w), None if h is None else int(h), scale, fps)


CAMERA_FILES = ("intrinsics.json", "camera_info.json", "camera_info.yaml", "camera_info.yml",
                "intrinsics.yaml", "intrinsics.yml", "camera.json", "camera.yaml")


def find_camera_info(*folders: Path) -> tuple[CameraInfo, Path] | None:
    """The first camera file found in the folders, in order (so a per-sequence file wins)."""
    for folder in folders:
        for name in CAMERA_FILES:
            p = folder / name
            if p.is_file():
                return parse_camera_info(_read_structured(p), str(p)), p
    return None


def read_camera_file(path: Path) -> CameraInfo:
    if not path.is_file():
        raise InputError(f"{path}: no such camera/intrinsics file")
    return parse_camera_info(_read_structured(path), str(path))


def parse_annotation_pair(text: str, source: str) -> tuple[int, int]:
    """A contact/separation pair from a small annotation file: JSON with contact_frame and
    separation_frame, 'key: value' / 'key=value' lines, or two integers."""
    s = text.strip()
    if s[:1] in ("{", "["):
        d = parse_json_input(s, source)
        if isinstance(d, list) and len(d) == 2:
            return _pair(d[0], d[1], source)
        if not isinstance(d, dict):
            raise InputError(f"{source}: expected a JSON object with contact_frame and separation_frame")
        return _pair(d.get("contact_frame", d.get("contact")), d.get("separation_frame", d.get("separation")), source)
    kv = dict(re.findall(r"(contact|separation)(?:_frame)?\s*[:=]\s*(-?\d+)", s))
    if len(kv) == 2:
        return _pair(int(kv["contact"]), int(kv["separation"]), source)
    nums = [t for t in re.split(r"[\s,;]+", "\n".join(ln.split("#")[0] for ln in s.splitlines())) if t]
    if len(nums) == 2 and all(re.fullmatch(r"-?\d+", t) for t in nums):
        return _pair(int(nums[0]), int(nums[1]), source)
    raise InputError(f"{source}: expected contact and separation frame indices")


def _pair(c: Any, s: Any, source: str) -> tuple[int, int]:
    for name, v in (("contact", c), ("separation", s)):
        if isinstance(v, bool) or not isinstance(v, int):
            if isinstance(v, str) and re.fullmatch(r"-?\d+", v.strip()):
                continue
            raise InputError(f"{source}: {name} frame must be an integer (got {v!r})")
    return int(c), int(s)


def read_annotation_table(path: Path) -> dict[str, list[Interaction]]:
    """A dataset-level annotation file -> {sequence id: [interaction, ...]} (several rows of a
    sequence are several interactions; a row with empty contact and separation says the sequence
    holds none). A row's hand is None when the table has no hand column.

    - CSV with a header naming a sequence column (`sequence`, `clip`, `video` or `name`),
      `contact_frame`/`contact` and `separation_frame`/`separation` columns, and optionally
      `hand` and `object`;
    - JSON: {"seq": {"contact_frame": .., "separation_frame": .., "hand": ..}}, {"seq": [c, s]},
      {"seq": [{...}, {...}]} (several interactions), or a list of objects with a sequence key;
    - TXT: one `sequence contact separation [hand]` per line (whitespace or commas), '#' comments.
    """
    if not path.is_file():
        raise InputError(f"{path}: no such annotation file")
    src = str(path)
    ext = path.suffix.lower()
    out: dict[str, list[Interaction]] = {}

    def add(seq: str, c: Any, s: Any, hand: Any, obj: Any, where: str) -> None:
        rows = out.setdefault(str(seq), [])
        if c in (None, "") and s in (None, ""):
            return                      # annotated, no interaction
        c, s = _pair(c, s, where)
        rows.append(Interaction(_hand(hand), c, s, None if obj in (None, "") else str(obj)))

    if ext == ".json":
        data = _read_structured(path)
        items = data.items() if isinstance(data, dict) else (
            ((_seq_of(r, src), r) for r in data) if isinstance(data, list) else None)
        if items is None:
            raise InputError(f"{src}: expected an object or a list")
        for seq, v in items:
            where = f"{src}: {seq}"
            if isinstance(v, (list, tuple)) and len(v) == 2 and not any(isinstance(x, dict) for x in v):
                add(seq, v[0], v[1], None, None, where)
                continue
            for it in (v if isinstance(v, list) else [v]):
                if not isinstance(it, dict):
                    raise InputError(f"{src}: entry {seq!r} needs contact_frame and separation_frame")
                add(seq, it.get("contact_frame", it.get("contact")), it.get("separation_frame", it.get("separation")),
                    it.get("hand"), it.get("object"), where)
            if isinstance(v, list) and not v:
                out.setdefault(str(seq), [])
    elif ext == ".csv":
        rows = list(csv.DictReader(io.StringIO(read_text_input(path), newline="")))
        for i, r in enumerate(rows, start=2):
            r = {(k or "").strip().lower(): (v or "").strip() for k, v in r.items()}
            seq = _seq_of(r, f"{src}:{i}")
            c = r.get("contact_frame", r.get("contact"))
            s = r.get("separation_frame", r.get("separation"))
            if c is None or s is None:
                raise InputError(f"{src}: needs contact_frame and separation_frame columns")
            add(seq, c, s, r.get("hand"), r.get("object"), f"{src}:{i}")
    else:
        for i, line in enumerate(read_text_input(path).splitlines(), start=1):
            line = line.split("#")[0].strip()
            if not line:
                continue
            toks = [t for t in re.split(r"[\s,;]+", line) if t]
            if len(toks) not in (3, 4):
                raise InputError(f"{src}:{i}: expected 'sequence contact separation [hand]'")
            add(toks[0], toks[1], toks[2], toks[3] if len(toks) == 4 else None, None, f"{src}:{i}")
    if not out:
        raise InputError(f"{src}: no annotations")
    return out


def _hand(v: Any) -> str | None:
    """A table's hand name: right/left in any case, or R/L; anything else is passed on for the
    annotation check to refuse."""
    if v in (None, ""):
        return None
    w = str(v).strip().lower()
    return {"r": "right", "l": "left"}.get(w, w)


def annotation_json(ann: tuple[int, int] | list[Interaction] | dict, where: str = "annotation") -> dict:
    """annotation.json for a clip (docs/formats.md §3, s8): a (contact, separation) pair or one hand-less
    interaction keeps the one-interaction form; several interactions (or any with a hand) give an
    `interactions` list, each with its hand; an empty list says the clip holds none."""
    if isinstance(ann, dict):
        return ann
    if isinstance(ann, tuple):
        return {"contact_frame": int(ann[0]), "separation_frame": int(ann[1])}
    items = sorted(ann, key=lambda x: x.contact_frame)
    if len(items) == 1 and items[0].hand is None:
        return {"contact_frame": items[0].contact_frame, "separation_frame": items[0].separation_frame}
    if any(x.hand is None for x in items):
        raise InputError(f"{where}: {len(items)} interactions, so each needs a hand (right or left)")
    first = items[0] if items else None
    return {"contact_frame": first.contact_frame if first else None,
            "separation_frame": first.separation_frame if first else None,
            "interactions": [{"hand": x.hand, **({"object": x.object} if x.object else {}),
                              "contact_frame": x.contact_frame, "separation_frame": x.separation_frame}
                             for x in items]}


def _seq_of(r: Any, src: str) -> str:
    if isinstance(r, dict):
        for k in ("sequence", "clip", "video", "name", "id"):
            if r.get(k) not in (None, ""):
                return str(r[k]).strip().strip("/")
    raise InputError(f"{src}: annotation row has no sequence/clip/video/name column")


def _place(src: Path, dst: Path, link: bool) -> None:
    """Hard-link when asked and possible (no copy of large frame sets), else copy. Only a regular
    file is placed: a FIFO is refused by name, never copied (a copy would wait on it)."""
    check_regular_file(src)
    dst.parent.mkdir(parents=True, exist_ok=True)
    if dst.exists():
        dst.unlink()
    if link:
        try:
            os.link(src, dst)
            return
        except OSError:
            pass
    shutil.copy2(src, dst)


def check_depth_png(path: Path) -> tuple[int, int]:
    """Aligned depth must be single-channel uint16; returns (width, height)."""
    img = read_image(path)
    if img is None:
        raise InputError(f"{path}: unreadable depth image")
    if img.dtype != np.uint16 or img.ndim != 2:
        raise InputError(f"{path}: depth must be a single-channel uint16 PNG (got {img.dtype}, "
                         f"{1 if img.ndim == 2 else img.shape[2]} channels)")
    return img.shape[1], img.shape[0]


def color_size(color_files: list[Path] | None, video: Path | None) -> tuple[int, int, int, float | None]:
    """(width, height, frames, container fps) of the colour source."""
    if color_files:
        img = read_image(color_files[0])
        if img is None:
            raise InputError(f"{color_files[0]}: unreadable colour image")
        return img.shape[1], img.shape[0], len(color_files), None
    assert video is not None
    info = probe_video(video)
    return info.width, info.height, info.num_frames, info.fps


def write_clip(out: Path, *, color_files: list[Path] | None = None, video: Path | None = None,
               depth_files: list[Path] | None = None, fps: float, intrinsics: Intrinsics | None,
               depth_scale: float | None, annotation: tuple[int, int] | list[Interaction] | dict | None, source: dict,
               link: bool = False, annotation_source: object = "annotation") -> Clip:
    """Write clip format v1 into OUT (frames renumbered 000000..), then load and return it.
    Everything that can be checked on the sources is checked before the first write, so an
    error names the user's file (`annotation_source` for the annotation), never the copy."""
    if (color_files is None) == (video is None):
        raise ValueError("exactly one of color_files and video")
    if out.exists() and any(out.iterdir()):
        raise InputError(f"{out}: output folder exists and is not empty")
    w, h, n, _ = color_size(color_files, video)
    if annotation is not None:
        where = str(annotation_source)
        parse_annotation(annotation_json(annotation, where), where, n)
    if depth_files:
        if len(depth_files) != n:
            raise InputError(f"{depth_files[0].parent}: {len(depth_files)} depth frames but {n} colour frames")
        dw, dh = check_depth_png(depth_files[0])
        if (dw, dh) != (w, h):
            raise InputError(f"{depth_files[0]}: depth is {dw}x{dh} but colour is {w}x{h}; "
                             "save depth aligned to colour (rs.align(rs.stream.color))")
        if intrinsics is None:
            raise InputError(f"{depth_files[0].parent}: depth without colour intrinsics "
                             "(add intrinsics.json with fx fy cx cy, or pass --intrinsics)")
    out.mkdir(parents=True, exist_ok=True)
    if video is not None:
        _place(video, out / ("color" + video.suffix.lower()), link)
    else:
        for i, p in enumerate(color_files or []):
            _place(p, out / "color" / f"{i:06d}{p.suffix.lower()}", link)
    for i, p in enumerate(depth_files or []):
        _place(p, out / "depth" / f"{i:06d}.png", link)
    meta: dict[str, Any] = {"fps": float(fps), "width": w, "height": h}
    if intrinsics is not None:
        meta["intrinsics"] = intrinsics.to_dict()
    if depth_files:
        meta["depth_scale"] = float(depth_scale if depth_scale is not None else 0.001)
    meta["source"] = source
    atomic_write_json(out / "clip.json", meta)
    if annotation is not None:
        atomic_write_json(out / "annotation.json", annotation_json(annotation, str(out / "annotation.json")))
    clip = load_clip(out)
    if annotation is not None:
        load_annotation(clip)  # validates frames, hands and overlaps against the written clip
    return clip


def find_color_source(folder: Path, dirs: tuple[str, ...], videos: tuple[str, ...]) -> tuple[list[Path] | None, Path | None]:
    """A colour frame folder (first of `dirs` that holds images) or a video (first of `videos`)."""
    for d in dirs:
        p = folder / d
        if p.is_dir():
            files = list_frames(p)
            if files:
                return files, None
    for v in videos:
        p = folder / v
        if p.is_file():
            return None, p
    return None, None


def is_video(p: Path) -> bool:
    return p.suffix.lower() in VIDEO_EXTS
