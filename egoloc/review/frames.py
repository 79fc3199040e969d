"""Frames of a clip on demand, as small JPEGs, for the review page's strips.

An image folder is random access already. A video is read by timestamps (DESIGN s7): seek to a
time before the wanted frame (the decoder lands on the keyframe before it), decode forward and
number each decoded frame by its presentation timestamp, so a strip at frame f of an hour-long
recording costs a GOP, not f frames; a window of frames around the wanted one is decoded at once
(a strip asks for its neighbours next). Where the timestamps cannot be trusted (the seek lands
after the frame, or no timestamp is reported) it falls back to decoding forward from frame 0.
JPEGs are cached under OUT/.review/frames/.
"""
from __future__ import annotations

import threading
from collections import OrderedDict
from pathlib import Path

import numpy as np

from ..cache import atomic_write_bytes, key_hash
from ..clip import Clip, load_clip

WIDTHS = (160, 320, 640)   # the sizes served; others are rounded up to one of these
WINDOW = 12                # frames decoded on each side of a wanted video frame


def _jpeg(rgb: np.ndarray, width: int) -> bytes:
    import cv2

    h, w = rgb.shape[:2]
    if w > width:
        rgb = cv2.resize(rgb, (width, max(1, round(h * width / w))), interpolation=cv2.INTER_AREA)
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 85])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return buf.tobytes()


def serve_width(w: int | None) -> int:
    w = int(w or WIDTHS[1])
    return next((x for x in WIDTHS if x >= w), WIDTHS[-1])


class VideoSeeker:
    """Random access to a video's frames by presentation timestamp (cv2), one reader at a time."""

    def __init__(self, path: Path, fps: float, num_frames: int):
        self.path, self.fps, self.n = Path(path), float(fps), int(num_frames)
        self._t0: float | None = None       # timestamp (ms) of frame 0

    def _open(self):
        import cv2

        cap = cv2.VideoCapture(str(self.path))
        if not cap.isOpened():
            raise ValueError(f"{self.path}: cannot open video")
        return cap

    def _first_ts(self) -> float | None:
        if self._t0 is None:
            import cv2

            cap = self._open()
            try:
                ok = cap.grab()
                self._t0 = float(cap.get(cv2.CAP_PROP_POS_MSEC)) if ok else 0.0
            finally:
                cap.release()
        return self._t0

    def frames(self, lo: int, hi: int) -> dict[int, np.ndarray]:
        """RGB frames lo..hi (inclusive, clipped to the clip) keyed by frame index."""
        lo, hi = max(0, lo), min(self.n - 1, hi)
        if hi < lo:
            return {}
        out = self._by_timestamp(lo, hi)
        if out is None or any(i not in out for i in range(lo, hi + 1)):
            out = self._sequential(lo, hi)
        return out

    def _by_timestamp(self, lo: int, hi: int) -> dict[int, np.ndarray] | None:
        import cv2

        t0 = self._first_ts()
        if lo == 0:
            return None
        cap = self._open()
        try:
            target_ms = t0 + lo * 1000.0 / self.fps
            for back_s in (0.5, 3.0, 10.0):
                cap.set(cv2.CAP_PROP_POS_MSEC, max(0.0, target_ms - t0 - back_s * 1000.0))
                ok, bgr = cap.read()
                if not ok:
                    return None
                ts = float(cap.get(cv2.CAP_PROP_POS_MSEC))
                idx = round((ts - t0) * self.fps / 1000.0)
                if idx <= lo:
                    break
            else:
                return None
            out: dict[int, np.ndarray] = {}
            last = idx
            while True:
                if lo <= idx <= hi:
                    out[idx] = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
                if idx >= hi:
                    break
                ok, bgr = cap.read()
                if not ok:
                    break
                ts = float(cap.get(cv2.CAP_PROP_POS_MSEC))
                idx = round((ts - t0) * self.fps / 1000.0)
                if idx <= last:                # timestamps that do not advance: not to be trusted
                    return None
                last = idx
            return out
        finally:
            cap.release()

    def _sequential(self, lo: int, hi: int) -> dict[int, np.ndarray]:
        import cv2

        cap = self._open()
        out: dict[int, np.ndarray] = {}
        try:
            i = 0
            while i <= hi:
                if i < lo:
                    if not cap.grab():
                        break
                else:
                    ok, bgr = cap.read()
                    if not ok:
                        break
                    out[i] = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
                i += 1
        finally:
            cap.release()
        return out


class FrameSource:
    """JPEG frames of one clip, cached on disk (`cache_dir`) and in memory."""

    def __init__(self, clip_path: Path, cache_dir: Path | None = None):
        self.clip_path = Path(clip_path)
        self._clip: Clip | None = None
        self._seeker: VideoSeeker | None = None
        self._lock = threading.Lock()
        self._mem: OrderedDict[tuple[int, int], bytes] = OrderedDict()
        self.cache_dir = cache_dir / key_hash(str(self.clip_path.resolve())) if cache_dir else None

    @property
    def clip(self) -> Clip:
        if self._clip is None:
            self._clip = load_clip(self.clip_path)
            if self._clip.color_files is None:
                self._seeker = VideoSeeker(self._clip.video_path, self._clip.fps, self._clip.num_frames)
        return self._clip

    def _remember(self, key: tuple[int, int], data: bytes) -> None:
        self._mem[key] = data
        self._mem.move_to_end(key)
        while len(self._mem) > 512:
            self._mem.popitem(last=False)

    def jpeg(self, frame: int, width: int | None = None) -> bytes:
        w = serve_width(width)
        key = (int(frame), w)
        with self._lock:
            if key in self._mem:
                return self._mem[key]
            clip = self.clip
            if not 0 <= frame < clip.num_frames:
                raise IndexError(f"frame {frame} outside 0..{clip.num_frames - 1}")
            disk = self.cache_dir / str(w) / f"{frame:07d}.jpg" if self.cache_dir else None
            if disk is not None and disk.is_file():
                data = disk.read_bytes()
                self._remember(key, data)
                return data
            if self._seeker is None:
                rgbs = {frame: clip.frame(frame)}
            else:
                rgbs = self._seeker.frames(frame - WINDOW, frame + WINDOW)
                if frame not in rgbs:
                    raise ValueError(f"{clip.video_path}: frame {frame} did not decode")
            for i, rgb in rgbs.items():
                data = _jpeg(rgb, w)
                self._remember((i, w), data)
                if disk is not None:
                    atomic_write_bytes(disk.parent / f"{i:07d}.jpg", data)
            return self._mem[key]
