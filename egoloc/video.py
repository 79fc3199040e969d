"""Video decoding with PyAV: one indexing pass, sequential streaming, and random access by
presentation timestamps (docs/formats.md §7).

`index_video` decodes the file once (no colour conversion) and keeps each frame's presentation
timestamp (PTS) and keyframe flag, in presentation order: frame i of the clip is the i-th frame
that decodes. `VideoReader.read(indices)` seeks to the keyframe before each wanted frame by its
PTS, decodes forward and identifies every decoded frame by its PTS, so a frame at position f of
an hour-long recording costs one group of pictures, not f frames, and a container whose seek
lands elsewhere is caught (and read from an earlier keyframe) instead of returning the wrong
picture. A container's frame-number seek is never used.

Pixels are converted with the same YUV->RGB matrix as OpenCV's FFmpeg backend (BT.601), so the
frames do not depend on the access path or on which library decoded them.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import Iterable, Iterator

import numpy as np

from .errors import InputError


@dataclass(frozen=True)
class VideoIndex:
    """What one decoding pass learns about a video stream."""

    fps: float
    width: int
    height: int
    pts: np.ndarray | None        # (N,) int64 presentation timestamps in `time_base`; None: the container has none
    keyframe: np.ndarray          # (N,) bool
    time_base: Fraction
    container_frames: int         # what the container claims (may differ from what decodes)
    rotation: int                 # clockwise degrees (0/90/180/270) that make the picture upright
    warnings: list[str] = field(default_factory=list)   # what the clip's warnings should say about the stream

    @property
    def turns(self) -> int:
        """np.rot90 turns (counterclockwise) that apply `rotation`."""
        return {90: -1, 180: 2, 270: 1}.get(self.rotation, 0)

    @property
    def num_frames(self) -> int:
        return int(len(self.keyframe))

    def times_s(self) -> np.ndarray | None:
        """Seconds of each frame from the first frame's timestamp, or None without timestamps."""
        if self.pts is None:
            return None
        return ((self.pts - self.pts[0]).astype(np.float64) * float(self.time_base))


def _open(path: Path):
    import av

    try:
        container = av.open(str(path))
    except (av.error.FFmpegError, OSError, UnicodeDecodeError) as e:
        raise InputError(f"{path}: not a readable video (corrupt or unsupported container: {_why(e)})") from None
    if not container.streams.video:
        container.close()
        raise InputError(f"{path}: not a readable video (no video stream)")
    stream = container.streams.video[0]
    stream.codec_context.thread_type = "AUTO"   # frame threads: decoding a GOP in parallel
    return container, stream


def _why(e: BaseException) -> str:
    return " ".join(str(e).split())[:120]


def _rgb(frame, turns: int = 0) -> np.ndarray:
    """RGB pixels, turned upright as the container's display matrix says (as players and OpenCV
    do: a phone video shot in portrait is decoded in portrait)."""
    rgb = frame.reformat(format="rgb24", src_colorspace="ITU601").to_ndarray()
    return np.ascontiguousarray(np.rot90(rgb, turns)) if turns else rgb


def index_video(path: Path) -> VideoIndex:
    """Decode every frame once (no colour conversion) and record timestamps and keyframes."""
    import av

    from .inputs import check_regular_file

    if check_regular_file(path).st_size == 0:
        raise InputError(f"{path}: empty file")
    container, stream = _open(path)
    pts: list[int | None] = []
    key: list[bool] = []
    w = h = 0
    rotation = 0
    try:
        try:
            for frame in container.decode(stream):
                if not pts:
                    # display matrix: counterclockwise degrees; upright needs the same clockwise
                    rotation = int(round(-float(getattr(frame, "rotation", 0) or 0) / 90.0)) * 90 % 360
                    w, h = (frame.height, frame.width) if rotation in (90, 270) else (frame.width, frame.height)
                pts.append(frame.pts)
                key.append(bool(frame.key_frame))
        except av.error.FFmpegError:   # a damaged tail: the frames before it are the clip
            pass
        rate = stream.average_rate or stream.guessed_rate or stream.base_rate
        fps = float(rate) if rate else 0.0
        time_base = stream.time_base or Fraction(1, 1)
        claimed = int(stream.frames or 0)
    finally:
        container.close()
    if not pts:
        raise InputError(f"{path}: video has no decodable frames")
    if not math.isfinite(fps) or fps <= 0 or fps > 1000:
        raise InputError(f"{path}: video reports an invalid frame rate ({fps})")
    p = None
    warnings: list[str] = []
    if all(t is not None for t in pts):
        arr = np.array(pts, dtype=np.int64)
        if len(arr) == 1 or np.all(np.diff(arr) > 0):   # unique and increasing: usable as frame identities
            p = arr
        else:
            fps = _rate_despite_repeats(arr, fps, Fraction(time_base), warnings)
    k = np.array(key, dtype=bool)
    k[0] = True
    return VideoIndex(fps=fps, width=w, height=h, pts=p, keyframe=k, time_base=Fraction(time_base),
                      container_frames=claimed, rotation=rotation, warnings=warnings)


def _rate_despite_repeats(pts: np.ndarray, fps: float, time_base: Fraction, warnings: list[str]) -> float:
    """Timestamps that repeat cannot time the frames (times are frame / fps). When the
    container's rate is then just its time base's tick rate (Matroska's 1000), the average rate
    over the timestamps' span is the frame rate (with a warning)."""
    if not (time_base and abs(fps * float(time_base) - 1.0) < 1e-6):
        return fps
    distinct = len(np.unique(pts))
    repeats = int(len(pts) - distinct)
    # the frames over the time they cover: the span plus one step between distinct timestamps
    span = float(pts.max() - pts.min()) * float(time_base)
    avg = len(pts) * (distinct - 1) / (span * distinct) if span > 0 else 0.0
    what = (f"{repeats} of {len(pts)} frame timestamps repeat and the container's rate, {fps:g} fps, is its "
            "time base")
    if 0 < avg <= 1000:
        warnings.append(f"{what}: using the average rate over the timestamps, {avg:.4g} fps (times are frame / fps)")
        return avg
    warnings.append(f"{what}; no other rate is known, so times are frame / {fps:g}")
    return fps


class VideoReader:
    """Frames of one video by position, decoded with PyAV. `decoded` counts the frames that the
    last `read` decoded (what random access costs)."""

    def __init__(self, path: Path, index: VideoIndex):
        self.path, self.index = Path(path), index
        self.decoded = 0
        self._pos = ({int(t): i for i, t in enumerate(index.pts)} if index.pts is not None else None)
        self._keys = np.flatnonzero(index.keyframe)

    def iter(self, start: int = 0, stop: int | None = None) -> Iterator[tuple[int, np.ndarray]]:
        """(index, HxWx3 uint8 RGB) for frames start..stop-1, decoding forward from the keyframe
        before `start`."""
        n = self.index.num_frames
        stop = n if stop is None else min(stop, n)
        if start >= stop:
            return
        container, stream = _open(self.path)
        try:
            for i, frame in self._frames_from(container, stream, self._keyframe_before(start), [False]):
                if i >= stop:
                    return
                if i >= start:
                    yield i, _rgb(frame, self.index.turns)
        finally:
            container.close()

    def read(self, indices: Iterable[int]) -> dict[int, np.ndarray]:
        """Frames at the given positions; each run of wanted frames is decoded from the keyframe
        before it, and a gap that holds a keyframe is skipped by seeking again."""
        want = sorted({int(i) for i in indices})
        n = self.index.num_frames
        for i in want:
            if not 0 <= i < n:
                raise IndexError(f"frame {i} out of range 0..{n - 1}")
        self.decoded = 0
        out: dict[int, np.ndarray] = {}
        container, stream = _open(self.path)
        try:
            j, started = 0, [False]
            while j < len(want):
                k = self._keyframe_before(want[j])
                for i, frame in self._frames_from(container, stream, k, started):
                    if i == want[j]:
                        out[i] = _rgb(frame, self.index.turns)
                        j += 1
                        if j == len(want) or self._keyframe_before(want[j]) > i:
                            break        # done, or the next wanted frame is nearer from a later keyframe
                    elif i > want[j]:
                        raise InputError(f"{self.path}: frame {want[j]} did not decode")
                else:
                    raise InputError(f"{self.path}: frame {want[j]} did not decode")
        finally:
            container.close()
        return out

    # ---- helpers ------------------------------------------------------------------------------
    def _keyframe_before(self, i: int) -> int:
        """The last keyframe at or before position i (0 without timestamps: no seeking then)."""
        if self._pos is None or i <= 0:
            return 0
        return int(self._keys[np.searchsorted(self._keys, i, side="right") - 1])

    def _frames_from(self, container, stream, k: int, started: list[bool]) -> Iterator[tuple[int, object]]:
        """(position, av frame) from keyframe k on, each identified by its timestamp. A seek that
        lands after keyframe k (an inexact container index) is redone from an earlier keyframe."""
        while True:
            if k > 0:
                container.seek(int(self.index.pts[k]), stream=stream, backward=True, any_frame=False)
            elif started[0]:          # a just-opened file starts at frame 0 anyway
                container.seek(int(self.index.pts[0]) if self._pos is not None else 0, stream=stream,
                               backward=True, any_frame=False)
            started[0] = True
            prev, restart = -1, False
            for frame in _decode(container, stream):
                self.decoded += 1
                if self._pos is None:
                    i = prev + 1
                else:
                    i = self._pos.get(frame.pts)
                    if i is None:
                        raise InputError(f"{self.path}: decoded a frame whose timestamp {frame.pts} is not in "
                                         "the index (the file changed?)")
                    if prev < 0 and i > k:   # started too late: the wanted frames are behind us
                        if k == 0:
                            raise InputError(f"{self.path}: cannot seek back to the first frame")
                        earlier = self._keys[self._keys < k]
                        k, restart = int(earlier[-1]), True
                        break
                    if i <= prev or i < k:   # a leading frame of an open GOP: not ours
                        continue
                prev = i
                yield i, frame
            if not restart:
                return


def _decode(container, stream):
    """Frames in presentation order; a damaged tail ends the stream instead of raising."""
    import av

    it = container.decode(stream)
    while True:
        try:
            frame = next(it)
        except StopIteration:
            return
        except av.error.FFmpegError:
            return
        yield frame
