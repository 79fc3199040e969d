"""Clip format v1 (docs/formats.md) and plain video files, behind one `Clip` type.

Frames are streamed: `iter_frames()` decodes sequentially, so a 10,000-frame clip never needs all
its frames in memory; `read_frames()` is random access by presentation timestamps (a frame costs
the decoding of its group of pictures, egoloc/video.py), and image folders read the one file. Depth and masks are per-frame PNGs
and are read on demand. Every problem with the input raises `InputError` with one line that
names the file and the problem.

Nothing that localizes or tracks may call `load_annotation()` or read `gt/`: only evaluation and
the simulated observer do.
"""
from __future__ import annotations

import hashlib
import json
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Iterator, Sequence

import numpy as np

from .errors import InputError, displayable
from .inputs import read_json_input
from .video import VideoIndex, VideoReader, index_video

VIDEO_EXTS = (".mp4", ".mov", ".avi", ".mkv", ".m4v", ".webm")
IMAGE_EXTS = (".png", ".jpg", ".jpeg")
AUX_DIRS = ("depth", "masks", "masks_right", "masks_left")   # per-frame folders paired with the colour frames
# a pinhole focal length in pixels: below 1 px or above 1e6 px no real camera made the image
# (and the 3D lifting divides by it, so absurd values only turn into overflow)
FOCAL_RANGE = (1.0, 1e6)


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels."""

    fx: float
    fy: float
    cx: float
    cy: float

    def matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1]], dtype=np.float64)

    def to_dict(self) -> dict:
        return {"fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy}

    @staticmethod
    def from_dict(d: dict, source: str = "intrinsics") -> "Intrinsics":
        if not isinstance(d, dict):
            raise InputError(f"{source}: intrinsics must be an object with fx, fy, cx, cy")
        vals = {}
        for k in ("fx", "fy", "cx", "cy"):
            if k not in d:
                raise InputError(f"{source}: intrinsics is missing '{k}'")
            v = _number(d[k], f"{source}: intrinsics.{k}")
            vals[k] = v
        if vals["fx"] <= 0 or vals["fy"] <= 0:
            raise InputError(f"{source}: intrinsics fx and fy must be positive (got {vals['fx']}, {vals['fy']})")
        lo, hi = FOCAL_RANGE
        for k in ("fx", "fy"):
            if not lo <= vals[k] <= hi:
                raise InputError(f"{source}: intrinsics {k}={vals[k]:g} is not a focal length in pixels "
                                 f"({lo:g} to {hi:g})")
        for k in ("cx", "cy"):
            if abs(vals[k]) > hi:
                raise InputError(f"{source}: intrinsics {k}={vals[k]:g} is not a principal point in pixels")
        return Intrinsics(**vals)


HANDS: tuple[str, ...] = ("right", "left")   # named from the wearer's point of view


@dataclass(frozen=True)
class Interaction:
    """One true interaction: the hand's contact frame and its separation frame (0-based)."""

    hand: str | None               # "right" | "left"; None when the annotation does not say
    contact_frame: int
    separation_frame: int
    object: str | None = None


@dataclass(frozen=True)
class Annotation:
    """Ground truth. The top-level frames are the first interaction's (None when the clip holds
    none); `interactions` is None when the file gives only the top-level pair (one interaction,
    hand unknown) -- use `all_interactions()` for the list in either case."""

    contact_frame: int | None
    separation_frame: int | None
    interactions: tuple[Interaction, ...] | None = None

    def all_interactions(self) -> tuple[Interaction, ...]:
        if self.interactions is not None:
            return self.interactions
        if self.contact_frame is None or self.separation_frame is None:
            return ()
        return (Interaction(None, self.contact_frame, self.separation_frame),)


def _number(v, what: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise InputError(f"{what} must be a number (got {v!r})")
    if not math.isfinite(float(v)):
        raise InputError(f"{what} must be finite (got {v!r})")
    return float(v)


_LAST_NUMBER = re.compile(r"(\d+)(?!.*\d)")


@dataclass(frozen=True)
class FrameFiles:
    """An image folder's frames in frame order: ordered by the number in each file name (the
    last run of digits: `12.png`, `000012.png`, `frame_12.png`), never as text, so `%d.png`
    names as ffmpeg writes them keep their order. `numbers[i]` is the number of `files[i]`."""

    folder: Path
    files: tuple[Path, ...]
    numbers: tuple[int, ...]

    def __len__(self) -> int:
        return len(self.files)

    def gaps(self) -> list[tuple[int, int]]:
        """Missing number ranges (first, last) between the lowest and the highest number."""
        return [(a + 1, b - 1) for a, b in zip(self.numbers, self.numbers[1:]) if b - a > 1]


def list_frames(folder: Path, what: str = "frames") -> FrameFiles:
    """The image files of `folder` ordered by frame number; a name without a number, or two
    files with the same number, is an InputError (the frame order would be a guess)."""
    try:
        files = [p for p in folder.iterdir() if p.suffix.lower() in IMAGE_EXTS and not p.name.startswith(".")
                 and not p.is_dir()]
    except OSError as e:
        raise InputError(f"{folder}: cannot list folder ({e.strerror or e})")
    numbered: dict[int, Path] = {}
    for p in sorted(files):
        m = _LAST_NUMBER.search(p.stem)
        if m is None:
            raise InputError(f"{p}: {what} file name has no frame number (name frames 0.png, 1.png, ... "
                             "or 000000.png, ...)")
        n = int(m.group(1))
        if n in numbered:
            raise InputError(f"{p}: two {what} files are frame number {n} (also {numbered[n].name})")
        numbered[n] = p
    order = sorted(numbered)
    return FrameFiles(folder, tuple(numbered[n] for n in order), tuple(order))


def _ranges(spans: list[tuple[int, int]], limit: int = 4) -> str:
    txt = [str(a) if a == b else f"{a}-{b}" for a, b in spans[:limit]]
    return ", ".join(txt) + (f" and {len(spans) - limit} more" if len(spans) > limit else "")


def _number_spans(nums: Sequence[int]) -> list[tuple[int, int]]:
    out: list[tuple[int, int]] = []
    for n in sorted(nums):
        if out and n == out[-1][1] + 1:
            out[-1] = (out[-1][0], n)
        else:
            out.append((n, n))
    return out


def pair_frames(color: FrameFiles | int, aux: FrameFiles, what: str) -> list[Path]:
    """`aux`'s files in colour-frame order. With a colour folder, frames pair by the number in
    their names; with a video (`color` = its frame count), by order, and the numbers must run
    without gaps. Anything that does not pair up is one InputError line."""
    if isinstance(color, int):
        n = color
        if aux.gaps():
            raise InputError(f"{aux.folder}: {what} frame numbers skip {_ranges(aux.gaps())}; "
                             f"a video's {what} frames must be numbered without gaps")
        if len(aux) != n:
            raise InputError(f"{aux.folder}: {len(aux)} {what} frames but {n} color frames")
        return list(aux.files)
    by_num = dict(zip(aux.numbers, aux.files))
    missing = [k for k in color.numbers if k not in by_num]
    extra = sorted(set(aux.numbers) - set(color.numbers))
    if missing or extra:
        count = f"{len(aux)} {what} frames but {len(color)} color frames"
        if missing:
            why = f"no {what} frame numbered {_ranges(_number_spans(missing))}"
        else:
            why = f"{what} frame numbered {_ranges(_number_spans(extra))} has no color frame"
        raise InputError(f"{aux.folder}: {count} ({why}; {what} and color frames pair by the number in "
                         "their file names)" if len(aux) != len(color) else
                         f"{aux.folder}: {why} ({what} and color frames pair by the number in their file names)")
    return [by_num[k] for k in color.numbers]


def _list_images(folder: Path) -> list[Path]:
    return list(list_frames(folder).files)


def _to_rgb8(img: np.ndarray, path: object) -> np.ndarray:
    """Any decoded colour image (gray, BGRA, 16-bit) -> HxWx3 uint8 RGB."""
    import cv2

    if img is None or img.size == 0:
        raise InputError(f"{path}: unreadable image")
    if img.dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)
    elif img.dtype != np.uint8:
        img = np.clip(img, 0, 255).astype(np.uint8)
    if img.ndim == 2:
        return cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)
    if img.shape[2] == 4:
        return cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
    if img.shape[2] == 1:
        return cv2.cvtColor(img[:, :, 0], cv2.COLOR_GRAY2RGB)
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def read_image(path: Path) -> np.ndarray | None:
    """An image file decoded as cv2.imread would (IMREAD_UNCHANGED), but read as bytes and given
    to cv2.imdecode: only a regular file is read (a FIFO is refused, never waited on) and any
    file name the OS allows works (OpenCV's own file opening takes only names it can encode).
    OpenCV's refusals (an image header claiming more pixels than CV_IO_MAX_IMAGE_PIXELS, a
    decoder assertion) are an InputError naming the file, not a crash."""
    import cv2

    from .inputs import read_input_bytes

    data = read_input_bytes(path)
    if not data:
        return None
    try:
        return cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    except cv2.error as e:
        why = " ".join(str(e).split())
        why = why.split("error: ")[-1][:160]
        raise InputError(f"{path}: unreadable image file ({why})") from None


def read_image_rgb(path: Path) -> np.ndarray:
    img = read_image(path)
    if img is None:
        raise InputError(f"{path}: unreadable image file")
    return _to_rgb8(img, path)


_IMAGE_MAGIC = ((b"\x89PNG\r\n\x1a\n", "PNG"), (b"\xff\xd8\xff", "JPEG"), (b"GIF8", "GIF"), (b"BM", "BMP"),
                (b"II*\x00", "TIFF"), (b"MM\x00*", "TIFF"), (b"\x00\x00\x00\x0cjP  ", "JPEG 2000"))


def _image_kind(path: Path) -> str | None:
    """The still-image format `path` holds by its first bytes (whatever its name says), or None."""
    from .inputs import check_regular_file

    check_regular_file(path)
    try:
        with open(path, "rb") as f:
            head = f.read(16)
    except OSError:
        return None
    if head[:4] == b"RIFF" and head[8:12] == b"WEBP":
        return "WebP"
    return next((k for magic, k in _IMAGE_MAGIC if head.startswith(magic)), None)


def probe_video(path: Path) -> VideoIndex:
    """Open a video and index the frames that actually decode (egoloc/video.py): frame rate,
    size, each frame's presentation timestamp and keyframe flag. A still image under a video's
    name is refused by its content first (FFmpeg would open it as a one-frame "video")."""
    from .inputs import check_regular_file

    if check_regular_file(path).st_size == 0:
        raise InputError(f"{path}: empty file")
    kind = _image_kind(path)
    if kind:
        raise InputError(f"{path}: is a {kind} image, not a video (put image frames in a clip's color/ folder)")
    return index_video(path)


@dataclass
class Clip:
    """One egocentric clip: RGB frames, optional aligned depth, intrinsics and hand masks.

    Build it with `load_clip(path)`. Frame access is streamed (`iter_frames`) or random access
    (`read_frames`, by timestamps); depth and masks are random access (one PNG per frame).
    `times_s` holds each frame's time in seconds: the container's presentation timestamps when it
    has them (variable-frame-rate video), else frame / fps.
    """

    path: Path
    name: str
    fps: float
    width: int
    height: int
    num_frames: int
    intrinsics: Intrinsics | None = None
    depth_scale: float = 0.001
    video_path: Path | None = None            # color.mp4 or the plain video file
    color_files: list[Path] | None = None     # color/ frame folder, in frame order
    depth_files: list[Path] | None = None     # paired with the colour frames (same positions)
    mask_files: list[Path] | None = None
    hand_mask_files: dict[str, list[Path]] = field(default_factory=dict)   # "right"/"left" -> masks_<hand>/
    video_index: VideoIndex | None = None
    is_dir: bool = False
    meta: dict = field(default_factory=dict)   # raw clip.json (extra keys kept)
    warnings: list[str] = field(default_factory=list)

    # ---- properties -------------------------------------------------------------------------
    @property
    def has_depth(self) -> bool:
        return bool(self.depth_files) and self.intrinsics is not None

    @property
    def has_masks(self) -> bool:
        return bool(self.mask_files)

    @property
    def times_s(self) -> np.ndarray:
        """(N,) seconds of each frame from the first: presentation timestamps, else frame / fps."""
        t = self.video_index.times_s() if self.video_index is not None else None
        if t is None or len(t) != self.num_frames:
            return np.arange(self.num_frames, dtype=np.float64) / self.fps
        return t

    @property
    def variable_rate(self) -> bool:
        """Frame durations differ from 1/fps by more than 1 % somewhere (variable-frame-rate video)."""
        t = self.times_s
        return len(t) >= 2 and bool(np.max(np.abs(np.diff(t) * self.fps - 1.0)) > 0.01)

    @property
    def duration_s(self) -> float:
        t = self.times_s
        if self.num_frames >= 2 and self.video_index is not None and self.video_index.pts is not None:
            return float(t[-1] + (t[-1] - t[-2]))   # the last frame lasts as long as the one before
        return self.num_frames / self.fps

    def time_of(self, frame: int | None) -> float | None:
        """Seconds of a frame (None stays None); frames past the end extrapolate at fps."""
        if frame is None:
            return None
        f = int(frame)
        if 0 <= f < self.num_frames:
            return float(self.times_s[f])
        return f / self.fps

    def frame_name(self, frame: int | None) -> str | None:
        """The colour file of frame position `frame` (None for a video, where the position is the
        frame): outputs name it beside every reported frame, so 0-based positions and the user's
        file numbering never get confused."""
        if frame is None or self.color_files is None or not 0 <= int(frame) < len(self.color_files):
            return None
        return displayable(self.color_files[int(frame)].name)

    # ---- colour -----------------------------------------------------------------------------
    def iter_frames(self, start: int = 0, stop: int | None = None) -> Iterator[tuple[int, np.ndarray]]:
        """Yield (index, HxWx3 uint8 RGB) for frames start..stop-1, decoding sequentially (from
        the keyframe before `start`)."""
        stop = self.num_frames if stop is None else min(stop, self.num_frames)
        if self.color_files is not None:
            for i in range(start, stop):
                yield i, self._check_size(read_image_rgb(self.color_files[i]), self.color_files[i])
            return
        for i, rgb in self.reader().iter(start, stop):
            yield i, self._check_size(rgb, self.video_path)

    def reader(self) -> VideoReader:
        """The random-access reader of the colour video (PyAV, by presentation timestamps)."""
        if self.video_index is None:
            self.video_index = index_video(self.video_path)
        return VideoReader(self.video_path, self.video_index)

    def read_frames(self, indices: Iterable[int]) -> dict[int, np.ndarray]:
        """Frames at the given indices by random access: a video decodes from the keyframe before
        each wanted run of frames (located and checked by timestamps), an image folder reads the
        one file per frame."""
        want = sorted({int(i) for i in indices})
        for i in want:
            if not 0 <= i < self.num_frames:
                raise IndexError(f"frame {i} out of range 0..{self.num_frames - 1}")
        if not want:
            return {}
        if self.color_files is not None:
            return {i: self._check_size(read_image_rgb(self.color_files[i]), self.color_files[i]) for i in want}
        return {i: self._check_size(rgb, self.video_path) for i, rgb in self.reader().read(want).items()}

    def frame(self, i: int) -> np.ndarray:
        return self.read_frames([i])[i]

    def _check_size(self, rgb: np.ndarray, src) -> np.ndarray:
        if rgb.shape[0] != self.height or rgb.shape[1] != self.width:
            raise InputError(
                f"{src}: frame size {rgb.shape[1]}x{rgb.shape[0]} differs from the clip's {self.width}x{self.height}")
        return rgb

    # ---- depth and masks --------------------------------------------------------------------
    def depth(self, i: int) -> np.ndarray:
        """Depth of frame i in metres, float32 HxW, NaN where invalid (0 in the PNG)."""

        if not self.depth_files:
            raise InputError(f"{self.path}: clip has no depth")
        p = self.depth_files[i]
        d = read_image(p)
        if d is None:
            raise InputError(f"{p}: unreadable depth PNG")
        check_depth_image(d, p, (self.height, self.width))
        scale = np.float32(self.depth_scale)
        m = np.multiply(d, scale, dtype=np.float32)   # one pass: the same values as astype, then multiply
        if d.dtype == np.uint16 and np.isfinite(scale * np.float32(65535)):
            np.copyto(m, np.float32(np.nan), where=d == 0)   # every product is finite: only 0 is "no data"
        else:
            m[(d == 0) | ~np.isfinite(m)] = np.nan
        return m

    def mask(self, i: int, hand: str | None = None) -> np.ndarray | None:
        """Hand mask of frame i (bool HxW) from masks/ (or masks_<hand>/ for one hand's own), or
        None if the clip has no such masks."""
        files = self.mask_files if hand is None else self.hand_mask_files.get(hand)
        if not files:
            return None
        p = files[i]
        m = read_image(p)
        if m is None:
            raise InputError(f"{p}: unreadable mask PNG")
        if m.ndim == 3:
            m = m[:, :, 0]
        if m.shape != (self.height, self.width):
            raise InputError(f"{p}: mask size {m.shape[1]}x{m.shape[0]} differs from color {self.width}x{self.height}")
        return m > 127

    # ---- identity ---------------------------------------------------------------------------
    def content_key(self) -> str:
        """A hash that changes when the clip's content changes (names, sizes, clip.json bytes and
        a sample of the colour data); cheap even for 10,000-frame clips. Used by stage caches."""
        h = hashlib.sha256()
        h.update(json.dumps(self.meta, sort_keys=True, default=str).encode())
        h.update(f"{self.num_frames}:{self.width}x{self.height}@{self.fps}".encode())
        for group in (self.color_files, self.depth_files, self.mask_files, *self.hand_mask_files.values()):
            if group:
                for p in group:
                    name = os.fsencode(p.name)     # the name's bytes: any name the OS allows
                    try:
                        h.update(name + f":{p.stat().st_size}".encode())
                    except OSError:
                        h.update(name)
                for p in (group[0], group[len(group) // 2], group[-1]):
                    h.update(_file_digest(p, 1 << 16))
        if self.video_path is not None:
            h.update(_file_digest(self.video_path, None))
        return h.hexdigest()[:20]


def check_depth_image(d: np.ndarray, p: Path, shape: tuple[int, int] | None) -> None:
    """A decoded depth frame must be one channel of 16-bit integers (docs/formats.md §3; float32 metres
    are also read), of the colour frames' size. 8-bit depth has no useful range: refused."""
    if d.ndim != 2:
        raise InputError(f"{p}: depth must be a single-channel 16-bit PNG (got {d.shape[2]} channels, {d.dtype})")
    if d.dtype not in (np.uint16, np.float32):
        bits = f"{d.dtype.itemsize * 8}-bit" if d.dtype.kind in "ui" else str(d.dtype)
        raise InputError(f"{p}: depth must be a single-channel 16-bit PNG (got {bits} grey)")
    if shape is not None and d.shape != shape:
        raise InputError(f"{p}: depth size {d.shape[1]}x{d.shape[0]} differs from color {shape[1]}x{shape[0]}")


def _file_digest(p: Path, limit: int | None) -> bytes:
    import stat

    h = hashlib.sha256()
    try:
        if not stat.S_ISREG(os.stat(p).st_mode):    # a FIFO would block: only regular files are read
            return h.digest()
        with open(p, "rb") as f:
            if limit is None:
                for chunk in iter(lambda: f.read(1 << 20), b""):
                    h.update(chunk)
            else:
                h.update(f.read(limit))
    except OSError:
        pass
    return h.digest()


def _clip_name(path: Path) -> str:
    """The clip's name, shown in every output: a name that is not UTF-8 is escaped (displayable)."""
    return displayable(path.name if path.is_dir() else path.stem)


def load_clip(path: str | os.PathLike, *, depth_dir: str | os.PathLike | None = None,
              intrinsics: Intrinsics | str | os.PathLike | None = None,
              depth_scale: float | None = None) -> Clip:
    """Open a clip directory (format v1) or a plain video file, validating what can be checked
    cheaply: existence, clip.json fields, frame counts, sizes of the first depth/mask frames.

    `depth_dir` and `intrinsics` (a file or an Intrinsics) add depth to a plain video."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such file or directory")
    if path.is_dir():
        clip = _load_clip_dir(path)
    elif path.suffix.lower() in VIDEO_EXTS:
        info = probe_video(path)
        clip = Clip(path=path, name=_clip_name(path), fps=info.fps, width=info.width, height=info.height,
                    num_frames=info.num_frames, video_path=path, meta={"rotation": info.rotation},
                    video_index=info)
        clip.warnings.extend(info.warnings)
        if info.container_frames and abs(info.container_frames - info.num_frames) > 1:
            clip.warnings.append(f"container claims {info.container_frames} frames, {info.num_frames} decode")
    else:
        raise InputError(f"{path}: not a clip directory or a video file ({', '.join(VIDEO_EXTS)})")
    if depth_scale is not None:
        if not (depth_scale > 0 and math.isfinite(depth_scale)):
            raise InputError(f"--depth-scale must be positive (got {depth_scale})")
        clip.depth_scale = float(depth_scale)
    if intrinsics is not None:
        clip.intrinsics = intrinsics if isinstance(intrinsics, Intrinsics) else load_intrinsics_file(Path(intrinsics))
    if depth_dir is not None:
        d = Path(depth_dir)
        if not d.is_dir():
            raise InputError(f"{d}: depth folder does not exist")
        clip.depth_files = _aux_files(clip, None, d, "depth")
    if clip.depth_files and clip.intrinsics is None:
        raise InputError(f"{path}: clip has depth but no intrinsics (add them to clip.json or pass --intrinsics)")
    return clip


def load_intrinsics_file(p: Path) -> Intrinsics:
    if not p.exists():
        raise InputError(f"{p}: no such intrinsics file")
    d = read_json_input(p)
    if "intrinsics" in d:
        d = d["intrinsics"]
    return Intrinsics.from_dict(d, str(p))


def _load_clip_dir(path: Path) -> Clip:
    cj = path / "clip.json"
    meta: dict = read_json_input(cj) if cj.exists() else {}
    video = path / "color.mp4"
    color_dir = path / "color"
    if not video.exists():
        vids = [p for p in path.glob("color.*") if p.suffix.lower() in VIDEO_EXTS]
        video = vids[0] if vids else video
    color_files = None
    frames: FrameFiles | None = None
    warn_both = None
    if color_dir.is_dir():
        frames = list_frames(color_dir, "color")
        color_files = list(frames.files)
        if not color_files:
            raise InputError(f"{color_dir}: no PNG/JPEG frames")
        first = read_image_rgb(color_files[0])
        h, w = first.shape[:2]
        n = len(color_files)
        fps_container = None
        if video.exists():
            warn_both = (f"has both {video.name} and {color_dir.name}/: the frames are read from "
                         f"{color_dir.name}/ ({video.name} is not used)")
        video = None
        info = None
    elif video.exists():
        info = probe_video(video)
        w, h, n, fps_container = info.width, info.height, info.num_frames, info.fps
    else:
        raise InputError(f"{path}: no color.mp4 and no color/ frame folder")

    fps = meta.get("fps", fps_container)
    if fps is None:
        raise InputError(f"{cj}: missing 'fps' (required for a color/ frame folder)")
    fps = _number(fps, f"{cj}: fps")
    if not 0 < fps <= 1000:
        raise InputError(f"{cj}: fps must be in (0, 1000] (got {fps})")
    for key, actual in (("width", w), ("height", h)):
        if key in meta:
            v = _number(meta[key], f"{cj}: {key}")
            if v != int(v) or v <= 0:
                raise InputError(f"{cj}: {key} must be a positive integer (got {meta[key]!r})")
            if int(v) != actual:
                raise InputError(f"{cj}: {key} is {int(v)} but the color frames are {w}x{h}")
    intr = Intrinsics.from_dict(meta["intrinsics"], str(cj)) if meta.get("intrinsics") is not None else None
    scale = meta.get("depth_scale", 0.001)
    scale = _number(scale, f"{cj}: depth_scale")
    if scale <= 0:
        raise InputError(f"{cj}: depth_scale must be positive (got {scale})")
    clip = Clip(path=path, name=_clip_name(path), fps=fps, width=w, height=h, num_frames=n, intrinsics=intr,
                depth_scale=scale, video_path=video, color_files=color_files, is_dir=True, meta=meta,
                video_index=info)
    if warn_both:
        clip.warnings.append(warn_both)
    if info is not None and "fps" not in meta:     # the rate came from the container
        clip.warnings.extend(info.warnings)
    if frames is not None and frames.gaps():
        clip.warnings.append(f"{color_dir.name}/ frame numbers skip {_ranges(frames.gaps())} ({len(frames)} frames "
                             f"numbered {frames.numbers[0]}-{frames.numbers[-1]}); frame indices are positions "
                             "in number order")
    for sub in AUX_DIRS:
        folder = path / sub
        if not folder.is_dir():
            continue
        files = _aux_files(clip, frames, folder, sub)
        if sub == "depth":
            clip.depth_files = files
        elif sub == "masks":
            clip.mask_files = files
        else:
            clip.hand_mask_files[sub.split("_", 1)[1]] = files
    return clip


def _aux_files(clip: Clip, color: FrameFiles | None, folder: Path, what: str) -> list[Path]:
    """A depth or mask folder's files in colour-frame order, its first frame checked (type, size)."""
    files = pair_frames(color if color is not None else clip.num_frames, list_frames(folder, what), what)
    img = read_image(files[0]) if files else None
    if img is None:
        raise InputError(f"{files[0] if files else folder}: unreadable {what} PNG")
    if what == "depth":
        check_depth_image(img, files[0], None)
    if img.shape[:2] != (clip.height, clip.width):
        raise InputError(f"{files[0]}: {what} size {img.shape[1]}x{img.shape[0]} differs from color {clip.width}x{clip.height}")
    return files


def load_annotation(clip_or_path: Clip | str | os.PathLike, num_frames: int | None = None) -> Annotation | None:
    """Ground truth from annotation.json, or None. For evaluation and the simulated observer only;
    the one place that reads and validates annotations."""
    if isinstance(clip_or_path, Clip):
        base, num_frames = clip_or_path.path, clip_or_path.num_frames
    else:
        base = Path(clip_or_path)
    p = base / "annotation.json" if base.is_dir() else base.with_name(base.stem + ".annotation.json")
    if not p.exists():
        return None
    d = read_json_input(p)
    return parse_annotation(d, str(p), num_frames)


def parse_annotation(d: object, where: str, num_frames: int | None = None) -> Annotation:
    """Validate an annotation object (docs/formats.md §3 and s8); every problem is one InputError line."""
    if not isinstance(d, dict):
        raise InputError(f"{where}: the annotation must be a JSON object")
    if "interactions" not in d:
        if "contact_frame" not in d or "separation_frame" not in d:
            raise InputError(f"{where}: needs integer contact_frame and separation_frame (or an interactions list)")
        c = _frame(d["contact_frame"], f"{where}: contact_frame", num_frames)
        s = _frame(d["separation_frame"], f"{where}: separation_frame", num_frames)
        if s <= c:
            raise InputError(f"{where}: separation_frame ({s}) must come after contact_frame ({c})")
        return Annotation(c, s)
    items = d["interactions"]
    if not isinstance(items, list):
        raise InputError(f"{where}: interactions must be a list (got {type(items).__name__})")
    out: list[Interaction] = []
    for i, it in enumerate(items):
        what = f"{where}: interactions[{i}]"
        if not isinstance(it, dict):
            raise InputError(f"{what} must be an object with hand, contact_frame and separation_frame")
        for k in ("contact_frame", "separation_frame"):
            if k not in it:
                raise InputError(f"{what} is missing '{k}'")
        hand = it.get("hand")              # null or absent: the annotation does not say which hand
        if hand is not None and hand not in HANDS:
            raise InputError(f"{what}: unknown hand {hand!r} (choose from {', '.join(HANDS)})")
        c = _frame(it["contact_frame"], f"{what}.contact_frame", num_frames)
        s = _frame(it["separation_frame"], f"{what}.separation_frame", num_frames)
        if s <= c:
            raise InputError(f"{what}: separation_frame ({s}) must come after contact_frame ({c})")
        obj = it.get("object")
        if obj is not None and not isinstance(obj, str):
            raise InputError(f"{what}: object must be a string (got {obj!r})")
        out.append(Interaction(hand, c, s, obj))
    out.sort(key=lambda x: x.contact_frame)   # stable: the file's order breaks ties
    for h in HANDS:                 # one hand holds one interaction at a time: [contact, separation) disjoint
        mine = [x for x in out if x.hand == h]
        for a, b in zip(mine, mine[1:]):
            if b.contact_frame < a.separation_frame:
                raise InputError(f"{where}: two interactions of the {h} hand overlap "
                                 f"(contact {b.contact_frame} before separation {a.separation_frame})")
    # an interaction of a hand not named may be either hand's, so it may overlap another; but the
    # same frames twice (both hands touching and letting go on the same frames) is one listed twice
    seen: dict[tuple[int, int], str | None] = {}
    for x in out:
        k = (x.contact_frame, x.separation_frame)
        if k in seen and None in (seen[k], x.hand):
            raise InputError(f"{where}: the interaction of contact {k[0]} and separation {k[1]} is listed twice "
                             "(no hand named)")
        seen.setdefault(k, x.hand)
    first = out[0] if out else None
    for k in ("contact_frame", "separation_frame"):
        if k in d:
            want = getattr(first, k) if first else None
            got = d[k] if d[k] is None else _frame(d[k], f"{where}: {k}", num_frames)
            if got != want:
                raise InputError(f"{where}: top-level {k} is {got} but must be the first interaction's ({want})")
    return Annotation(first.contact_frame if first else None, first.separation_frame if first else None, tuple(out))


def _frame(v: object, what: str, num_frames: int | None) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise InputError(f"{what} must be an integer frame (got {v!r})")
    if v < 0 or (num_frames is not None and v >= num_frames):
        raise InputError(f"{what}={v} is outside the clip's frames 0..{(num_frames or 1) - 1}")
    return int(v)


def find_clips(inputs: Sequence[str | os.PathLike]) -> list[Path]:
    """Expand CLIP arguments: clip directories, video files, folders of them, and globs."""
    import glob

    out: list[Path] = []
    for arg in inputs:
        s = str(arg)
        matches = [Path(m) for m in sorted(glob.glob(s))] if any(ch in s for ch in "*?[") else [Path(s)]
        if not matches:
            raise InputError(f"{s}: no files match")
        for p in matches:
            if not p.exists():
                raise InputError(f"{p}: no such file or directory")
            if p.is_dir() and not is_clip_dir(p):
                # a video name that is not a regular file (a FIFO) is listed, so that its clip
                # fails with a line naming it instead of vanishing from the batch
                kids = sorted(k for k in p.iterdir() if not k.name.startswith(".") and
                              (is_clip_dir(k) or (k.exists() and not k.is_dir() and
                                                  k.suffix.lower() in VIDEO_EXTS)))
                if not kids:
                    raise InputError(f"{p}: folder holds no clips or videos")
                out.extend(kids)
            else:
                out.append(p)
    seen, uniq = set(), []
    for p in out:
        r = p.resolve()
        if r not in seen:
            seen.add(r)
            uniq.append(p)
    return uniq


def is_clip_dir(p: Path) -> bool:
    return p.is_dir() and ((p / "clip.json").exists() or (p / "color").is_dir() or
                           any(q.suffix.lower() in VIDEO_EXTS for q in p.glob("color.*")))
