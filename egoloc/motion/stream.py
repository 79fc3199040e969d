"""The per-frame pass of the track stage, shared by every mode: read -> detect -> register.

Three stages, in frame order:
1. read: decode colour (when needed), read depth and the detector's read-ahead input (masks/
   PNGs), and run the picture checks that need nothing else: scene cuts (motion/cuts.py) and
   repeated frames (motion/repeats.py);
2. detect: the hand detector, then each candidate's 3D point (`lift`: depth, apparent size);
3. register: the camera-motion chain (`Motion`), which needs the frame's hand masks.

With `threads` >= 2 each stage runs in its own thread, connected by short queues: decoding,
MediaPipe, OpenCV, small_gicp and PNG reading release the GIL, so on two cores the detector of
frame t runs while frame t-1 is registered and frame t+1 decoded. The stages keep their order
and their state, so the result is the same as with `threads=1` (all in the calling thread).
A batch that runs several clips at once sets one thread per clip (`EGOLOC_TRACK_THREADS=1` in
its workers), so the clips, not the stages, share the cores.
"""
from __future__ import annotations

import contextlib
import dataclasses
import os
import queue
import threading
import time
from dataclasses import dataclass, field
from typing import Callable, Iterator, Protocol

import numpy as np

from ..errors import InputError
from ..hands.base import HandObservation
from .cuts import CutConfig, CutDetector, depth_picture
from .repeats import RepeatConfig, RepeatDetector

THREADS_ENV = "EGOLOC_TRACK_THREADS"
Progress = Callable[[str, int, int], None]


@dataclass
class StageTimes:
    """Seconds per stage (bench.json). Each stage's time is the wall time its own thread spent
    on it; with a threaded pass the stages overlap, so they can add up to more than `total`."""

    decode: float = 0.0      # reading inputs: colour frames, depth PNGs, the detector's masks/ PNGs
    depth_io: float = 0.0    # kept for bench.json's schema: depth reading is part of `decode`
    hands: float = 0.0       # detection and the whole-clip hand choice
    lift: float = 0.0        # each candidate's 3D point
    register: float = 0.0    # 3D registration or 2D homographies
    prepare: float = 0.0     # the registration's per-frame part, in the detect stage
    repeats: float = 0.0     # scene-cut and repeated-frame checks
    speed: float = 0.0
    total: float = 0.0
    read_cpu: float = 0.0      # CPU seconds of each stage's own thread (helper threads of the
    detect_cpu: float = 0.0    # decoder and of MediaPipe are not in these: they are the rest of
    register_cpu: float = 0.0  # the process's CPU time)

    def to_dict(self) -> dict:
        return {k: round(v, 4) for k, v in self.__dict__.items()}


class Motion(Protocol):
    """A camera-motion chain (EgoMotion, PlanarMotion, behind RestartingMotion)."""

    def restart(self) -> None: ...

    poses: list


Register = Callable[["Frame", "np.ndarray | None"], None]
Lift = Callable[["Frame", HandObservation], object]
Prepare = Callable[["Frame", "np.ndarray | None"], object]


@dataclass
class Frame:
    """One frame on its way through the pass."""

    index: int
    rgb: np.ndarray | None
    depth: np.ndarray | None
    pre: object = None           # the detector's read-ahead input
    cut: bool = False            # the first frame of a new scene
    repeat: bool = False         # the same picture as the frame before


@dataclass
class StreamResult:
    observations: list[HandObservation]
    lifted: list[dict[int, object]]     # per frame: id(candidate) -> what `lift` returned
    cuts: list[int]
    repeated: np.ndarray                # (N,) bool
    repeats: RepeatDetector
    cutter: CutDetector
    times: StageTimes = field(default_factory=StageTimes)


def track_threads(threads: int | None = None) -> int:
    """Threads for one clip's pass: `threads`, else $EGOLOC_TRACK_THREADS, else 2 where the
    machine has two cores or more."""
    if threads is None:
        env = os.environ.get(THREADS_ENV, "").strip()
        if env:
            try:
                threads = int(env)
            except ValueError:
                raise InputError(f"{THREADS_ENV} must be a whole number (got {env!r})") from None
        else:
            threads = 2 if (os.cpu_count() or 1) >= 2 else 1
    if threads < 1:
        raise InputError(f"track threads must be at least 1 (got {threads})")
    return int(threads)


@contextlib.contextmanager
def one_blas_thread():
    """BLAS (numpy's matrix products) on one thread while a clip is tracked: the pass's stages
    are its threads, and OpenBLAS's own pool, spinning between the registration's small
    products, cost a fifth of the 3D pass's CPU on two cores (BENCHMARKS.md, the track stage)."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:   # an install without it runs as before
        yield
        return
    with threadpool_limits(limits=1, user_api="blas"):
        yield


def copy_observation(obs: HandObservation) -> HandObservation:
    """A maskless copy of a frame's observation (candidates copied too, `obs` itself kept in them)."""
    cands = [dataclasses.replace(c, mask=None, candidates=[]) for c in obs.candidates if c is not obs]
    new = dataclasses.replace(obs, mask=None, candidates=[])
    new.candidates = [new if c is obs else cands.pop(0) for c in obs.candidates]
    return new


def hand_union(obs: HandObservation) -> np.ndarray | None:
    """Every hand the detector saw in this frame (kept out of the camera-motion estimate)."""
    ms = [c.mask for c in (obs.candidates or [obs]) if c.mask is not None]
    if not ms:
        return None
    return np.logical_or.reduce(ms) if len(ms) > 1 else ms[0]


def run_stream(clip, detector, *, need_rgb: bool, need_depth: bool, lift: Lift | None,
               motion: Motion | None, register: Register | None, repeat_cfg: RepeatConfig,
               cut_cfg: CutConfig, skip_repeats: bool, threads: int = 1,
               progress: Progress | None = None, times: StageTimes | None = None,
               prepare: Prepare | None = None) -> StreamResult:
    """One pass over the clip (see module doc). `register(frame, excluded)` adds a frame to
    `motion` (which `restart()`s at each cut); `excluded` is the union of the frame's hands, or
    what `prepare(frame, union)` makes of it (the forearm joined to it, the frame's features):
    the per-frame part of the registration runs in the detect stage, beside the detector, so
    that the register stage, a sequential chain, does only what needs the frame before.
    `skip_repeats`: a repeated picture copies the previous frame's detection (and `register`
    sees frame.repeat) instead of detecting again."""
    times = times or StageTimes()
    n = clip.num_frames
    repeats, cutter = RepeatDetector(repeat_cfg), CutDetector(cut_cfg)
    observations: list[HandObservation] = []
    lifted: list[dict[int, object]] = []
    read_ahead = getattr(detector, "read_ahead", None)
    rt = StageTimes()   # the read stage's own (it may run in another thread)

    def read() -> Iterator[Frame]:
        frames = clip.iter_frames() if need_rgb else ((i, None) for i in range(n))
        while True:
            t0, c0 = time.perf_counter(), time.thread_time()
            try:
                i, rgb = next(frames)
            except StopIteration:
                return
            depth = clip.depth(i) if need_depth else None
            pre = read_ahead(i) if read_ahead is not None else None
            t2 = time.perf_counter()
            # a new scene (pictures: colour if decoded, else depth); repeats: colour only
            cut = cutter.add(rgb if rgb is not None else depth_picture(depth))
            rep = repeats.add(rgb)
            t3 = time.perf_counter()
            rt.decode += t2 - t0
            rt.repeats += t3 - t2
            rt.read_cpu += time.thread_time() - c0
            yield Frame(i, rgb, depth, pre, cut, rep)

    chunk = chunk_frames(detector)

    def analyse(det, f: Frame, warm: Frame | None, st: StageTimes):
        """What one detector makes of frame f, alone: (observation, lifted points, excluded
        region), or None for a repeated picture (settled from the frame before). With chunks,
        `det` starts afresh at each chunk's first frame, after seeing the frame before it
        (`warm`), so that any detector instance can take any chunk."""
        t0, c0 = time.perf_counter(), time.thread_time()
        if f.cut or (chunk and f.index % chunk == 0 and f.index > 0):
            det.new_scene()
            if warm is not None and not f.cut:
                _detect(det, warm)
        if f.repeat and skip_repeats and f.index > 0:
            st.hands += time.perf_counter() - t0
            st.detect_cpu += time.thread_time() - c0
            return None
        obs = _detect(det, f)
        excl, pts = hand_union(obs), {}
        t1 = time.perf_counter()
        st.hands += t1 - t0
        if lift is not None:
            for c in (obs.candidates or ([obs] if obs.detected else [])):
                pts[id(c)] = lift(f, c)
        t2 = time.perf_counter()
        st.lift += t2 - t1
        if prepare is not None and motion is not None:
            excl = prepare(f, excl)
            st.prepare += time.perf_counter() - t2
        for c in [obs, *obs.candidates]:   # masks are consumed: never hold a clip's masks in memory
            c.mask = None
        st.detect_cpu += time.thread_time() - c0
        return obs, pts, excl

    def settle(f: Frame, res) -> tuple[Frame, np.ndarray | None]:
        """Frame f's analysis joins the clip's, in frame order."""
        if res is None:
            # the same picture again: its detection (and its motion) are the previous frame's
            prev = observations[-1]
            obs = copy_observation(prev)
            old = lifted[-1]
            pts = {id(b): old[id(a)] for a, b in zip([prev, *prev.candidates], [obs, *obs.candidates])
                   if id(a) in old}
            excl = None
        else:
            f.repeat = False
            obs, pts, excl = res
        observations.append(obs)
        lifted.append(pts)
        if progress is not None:
            progress("track", f.index + 1, n)
        return f, excl

    def reg(f: Frame, excl) -> None:
        if motion is None:
            return
        t0, c0 = time.perf_counter(), time.thread_time()
        if f.cut:
            motion.restart()
        register(f, excl)
        times.register += time.perf_counter() - t0
        times.register_cpu += time.thread_time() - c0

    seen = 0
    if threads <= 1:
        prev = None
        for f in read():
            seen += 1
            reg(*settle(f, analyse(detector, f, prev, times)))
            prev = f
    elif not chunk:
        with _Stage(read(), "egoloc-read") as frames, _Sink(reg, "egoloc-register") as sink:
            prev = None
            for f in frames:
                seen += 1
                sink.put(settle(f, analyse(detector, f, prev, times)))
                prev = f
    else:   # chunks of frames go to `threads` detector instances in turn, settled in frame order
        with _Stage(read(), "egoloc-read") as frames, _Sink(reg, "egoloc-register") as sink, \
                _Chunks(detector, threads, chunk, analyse) as pool:
            for f in frames:
                seen += 1
                pool.submit(f)
                for item in pool.ready():
                    sink.put(settle(*item))
            for item in pool.ready(wait=True):
                sink.put(settle(*item))
        for st in pool.times:
            for k in ("hands", "lift", "prepare", "detect_cpu"):
                setattr(times, k, getattr(times, k) + getattr(st, k))
    if seen != n:
        raise InputError(f"{clip.path}: only {seen} of {n} frames decoded")
    times.decode += rt.decode
    times.repeats += rt.repeats
    times.read_cpu += rt.read_cpu
    return StreamResult(observations=observations, lifted=lifted, cuts=list(cutter.cuts),
                        repeated=repeats.repeated(), repeats=repeats, cutter=cutter, times=times)


_DONE = object()


def chunk_frames(detector) -> int | None:
    """Frames per chunk for a detector that can be split over threads (`chunk_frames` and
    `fork()`), else None. Its result depends on the chunks, not on the threads."""
    c = getattr(detector, "chunk_frames", None)
    return int(c) if c and hasattr(detector, "fork") else None


def _detect(det, f: Frame) -> HandObservation:
    return det.detect(f.rgb, f.index) if f.pre is None else det.detect(f.rgb, f.index, pre=f.pre)


class _Chunks:
    """Frame i goes to detector instance (i // chunk) % k (the detector itself and k-1 forks),
    each in its own thread, with the chunk's first frame preceded by the frame before it (the
    warm-up of `analyse`). `ready()` yields (frame, analysis) in frame order as far as done.
    At most about k chunks of frames are in flight: memory does not grow with the clip."""

    def __init__(self, detector, k: int, chunk: int, analyse):
        self.dets = [detector] + [detector.fork() for _ in range(k - 1)]
        self.chunk, self.analyse = chunk, analyse
        self.times = [StageTimes() for _ in self.dets]
        self._in = [queue.Queue(maxsize=chunk + 2) for _ in self.dets]
        self._done: dict[int, tuple] = {}
        self._cv = threading.Condition()
        self._next = 0          # the next frame to hand out in order
        self._sent = 0
        self._prev: Frame | None = None
        self._stop = threading.Event()
        self._ths = [threading.Thread(target=self._work, args=(w,), name=f"egoloc-detect-{w}", daemon=True)
                     for w in range(len(self.dets))]

    def _work(self, w: int) -> None:
        q, det, st = self._in[w], self.dets[w], self.times[w]
        while True:
            item = q.get()
            if item is _DONE:
                return
            f, warm = item
            res = None   # once stopping, the queued frames are only drained
            if not self._stop.is_set():
                try:
                    res = self.analyse(det, f, warm, st)
                except BaseException as e:   # re-raised in frame order by ready()
                    res = e
            with self._cv:
                self._done[f.index] = (f, res)
                self._cv.notify_all()

    def submit(self, f: Frame) -> None:
        w = (f.index // self.chunk) % len(self.dets)
        warm = self._prev if f.index % self.chunk == 0 else None
        self._in[w].put((f, warm))   # blocks while that instance is a chunk behind: memory stays bounded
        self._prev = f
        self._sent += 1

    def ready(self, wait: bool = False):
        while self._next < self._sent:
            with self._cv:
                while wait and self._next not in self._done:
                    self._cv.wait(timeout=0.1)
                item = self._done.pop(self._next, None)
            if item is None:
                return
            self._next += 1
            if isinstance(item[1], BaseException):
                raise item[1]
            yield item

    def __enter__(self):
        for th in self._ths:
            th.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        for q in self._in:
            q.put(_DONE)
        for th in self._ths:
            th.join(timeout=30)
        for det in self.dets[1:]:
            det.close()


class _Stage:
    """Iterates `source` in a thread, a few items ahead; its exceptions re-raise in the consumer."""

    def __init__(self, source: Iterator, name: str, ahead: int = 3):
        self._q: queue.Queue = queue.Queue(maxsize=ahead)
        self._stop = threading.Event()
        self._src = source
        self._th = threading.Thread(target=self._work, name=name, daemon=True)

    def _put(self, item) -> bool:
        while not self._stop.is_set():
            try:
                self._q.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def _work(self) -> None:
        try:
            for item in self._src:
                if not self._put(item):
                    return
            self._put(_DONE)
        except BaseException as e:   # re-raised in the consumer (InputError stays an InputError)
            self._put(e)

    def __enter__(self):
        self._th.start()
        return self._iter()

    def _iter(self):
        while True:
            item = self._q.get()
            if item is _DONE:
                return
            if isinstance(item, BaseException):
                raise item
            yield item

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._th.join(timeout=10)


class _Sink:
    """Calls `fn(*item)` for each `put` item in a thread, in order. Leaving the block waits for
    the queued items; an exception of `fn` is raised by the next `put` or on leaving."""

    def __init__(self, fn, name: str, ahead: int = 3):
        self._q: queue.Queue = queue.Queue(maxsize=ahead)
        self._fn = fn
        self._err: BaseException | None = None
        self._th = threading.Thread(target=self._work, name=name, daemon=True)

    def _work(self) -> None:
        while True:
            item = self._q.get()
            if item is _DONE:
                return
            if self._err is None:
                try:
                    self._fn(*item)
                except BaseException as e:
                    self._err = e

    def put(self, item) -> None:
        if self._err is not None:
            raise self._err
        self._q.put(item)

    def __enter__(self):
        self._th.start()
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self._q.put(_DONE)
        self._th.join()
        if exc_type is None and self._err is not None:
            raise self._err
