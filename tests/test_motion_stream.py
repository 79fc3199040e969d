"""The shared per-frame pass (motion/stream.py): threaded and one-thread passes give the same
track in every mode, a failing stage surfaces as its own error without hanging, the thread
policy (EGOLOC_TRACK_THREADS, one thread per batch worker), and the 3d-rgb mode's repeated frames."""
from __future__ import annotations

import threading

import numpy as np
import pytest

from egoloc.clip import load_clip
from egoloc.errors import InputError
from egoloc.motion import compute_track
from egoloc.motion.stream import THREADS_ENV, track_threads
from test_motion_repeats import repeated_clip

ARRAYS = ("hand_detected", "hand_px", "speed", "hand_cam", "hand_world", "hand_plane", "cam0_from_cam", "interpolated")


def _same(a, b) -> None:
    for k in ARRAYS:
        x, y = getattr(a, k), getattr(b, k)
        assert (x is None) == (y is None), k
        if x is not None:
            assert np.array_equal(x, y, equal_nan=True), k
    assert a.cuts == b.cuts and a.diagnostics.get("repeated_frames") == b.diagnostics.get("repeated_frames")


@pytest.mark.parametrize("mode", ["3d", "2d", "3d-rgb"])
def test_threaded_pass_gives_the_same_track_as_one_thread(synth_factory, mode):
    clip = load_clip(synth_factory(seed=2, ego_motion="strong", duration_s=1.5))
    one = compute_track(clip, mode=mode, use_cache=False, threads=1)
    three = compute_track(clip, mode=mode, use_cache=False, threads=3)
    assert one.diagnostics["track_threads"] == 1 and three.diagnostics["track_threads"] == 3
    assert np.isfinite(one.speed).sum() > 30
    _same(one, three)


def test_threaded_and_one_thread_runs_share_the_cache_entry(synth_factory, tmp_path, monkeypatch):
    monkeypatch.setenv("EGOLOC_CACHE", str(tmp_path / "cache"))
    clip = load_clip(synth_factory(seed=2, ego_motion="strong", duration_s=1.5))
    a = compute_track(clip, mode="2d", threads=2)
    b = compute_track(clip, mode="2d", threads=1)
    assert a.diagnostics["cache"] == "miss" and b.diagnostics["cache"] == "hit"


class _Boom(RuntimeError):
    pass


@pytest.mark.parametrize("threads", [1, 2])
@pytest.mark.parametrize("where", ["detect", "register", "read"])
def test_a_failing_stage_raises_its_own_error_and_stops_the_threads(synth_factory, monkeypatch, threads, where):
    clip = load_clip(synth_factory(seed=2, ego_motion="strong", duration_s=1.5))
    before = threading.active_count()
    if where == "detect":
        from egoloc.hands.masks import MasksDetector

        orig = MasksDetector.detect

        def detect(self, rgb, index, pre=None):
            if index == 20:
                raise _Boom("detector failed")
            return orig(self, rgb, index, pre=pre)

        monkeypatch.setattr(MasksDetector, "detect", detect)
    elif where == "register":
        from egoloc.motion.planar import PlanarMotion

        orig_add = PlanarMotion.add

        def add(self, rgb, mask=None, **kw):
            if len(self.poses) == 20:
                raise _Boom("registration failed")
            return orig_add(self, rgb, mask, **kw)

        monkeypatch.setattr(PlanarMotion, "add", add)
    else:
        orig_depth = type(clip).depth

        def depth(self, i):
            if i == 20:
                raise InputError("depth/000020.png: unreadable")
            return orig_depth(self, i)

        monkeypatch.setattr(type(clip), "depth", depth)
    err = InputError if where == "read" else _Boom
    with pytest.raises(err):
        compute_track(clip, mode="2d" if where != "read" else "3d", use_cache=False, threads=threads)
    for th in threading.enumerate():
        if th.name.startswith("egoloc-"):
            th.join(timeout=10)
    assert threading.active_count() <= before


def test_thread_policy_from_the_environment(monkeypatch):
    monkeypatch.setenv(THREADS_ENV, "1")
    assert track_threads() == 1 and track_threads(3) == 3
    monkeypatch.setenv(THREADS_ENV, "two")
    with pytest.raises(InputError, match=THREADS_ENV):
        track_threads()
    monkeypatch.delenv(THREADS_ENV)
    assert track_threads() in (1, 2)
    with pytest.raises(InputError):
        track_threads(0)


def test_batch_workers_track_each_clip_in_one_thread(monkeypatch):
    import signal

    from egoloc import pool

    monkeypatch.delenv(THREADS_ENV, raising=False)
    old = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    try:
        pool._worker_init()
        import os

        assert os.environ[THREADS_ENV] == "1" and track_threads() == 1
    finally:
        signal.signal(signal.SIGINT, old[0])
        signal.signal(signal.SIGTERM, old[1])


def test_3d_rgb_finds_repeated_frames_and_interpolates_them(synth_factory, tmp_path):
    src = synth_factory(seed=1, ego_motion="strong", duration_s=2.0)
    clip = load_clip(repeated_clip(src, tmp_path / "rep", n=45, depth=False))
    tr = compute_track(clip, mode="3d-rgb", use_cache=False)
    expect = [i for i in range(clip.num_frames) if i % 3]
    assert tr.diagnostics["repeated_frames"] == expect
    assert [i for i, s in enumerate(tr.diagnostics["planar"]["status"]) if s == "repeat"] == expect
    assert tr.interpolated[expect[:-2]].all() and not tr.interpolated[::3].any()
    v = tr.speed[np.isfinite(tr.speed)]
    assert len(v) >= 40 and np.median(v) > 0.2 * np.max(v)      # no "still on 2 frames of 3" pattern
    assert tr.params["repeats"]["enabled"] and "cuts" in tr.params


class _Chunked:
    """A masks detector split into chunks of 7 frames, recording its instances' calls."""

    made: list = []

    @staticmethod
    def patch(monkeypatch, fail_at: int | None = None):
        from egoloc.hands.masks import MasksDetector

        _Chunked.made = []
        orig_init, orig_detect = MasksDetector.__init__, MasksDetector.detect

        def init(self, *a, **kw):
            orig_init(self, *a, **kw)
            self.calls, self._a = [], (a, kw)
            _Chunked.made.append(self)

        def detect(self, rgb, index, pre=None):
            self.calls.append(index)
            if index == fail_at:
                raise _Boom("detector failed")
            return orig_detect(self, rgb, index, pre=pre)

        monkeypatch.setattr(MasksDetector, "__init__", init)
        monkeypatch.setattr(MasksDetector, "detect", detect)
        monkeypatch.setattr(MasksDetector, "chunk_frames", 7, raising=False)
        monkeypatch.setattr(MasksDetector, "fork", lambda self: MasksDetector(*self._a[0], **self._a[1]),
                            raising=False)


@pytest.mark.parametrize("mode", ["3d", "2d"])
def test_chunked_detector_instances_take_alternate_chunks_and_the_track_is_the_same(synth_factory, monkeypatch, mode):
    clip = load_clip(synth_factory(seed=2, ego_motion="strong", duration_s=1.5))
    plain = compute_track(clip, mode=mode, use_cache=False, threads=1)
    _Chunked.patch(monkeypatch)
    one = compute_track(clip, mode=mode, use_cache=False, threads=1)
    assert len(_Chunked.made) == 1
    calls = _Chunked.made[0].calls   # each chunk after the first starts with the frame before it
    assert calls[:8] == list(range(7)) + [6] and calls.count(13) == 2
    three = compute_track(clip, mode=mode, use_cache=False, threads=3)
    insts = _Chunked.made[1:]
    assert len(insts) == 3
    n = clip.num_frames
    for w, det in enumerate(insts):   # instance w: chunks w, w+3, ... (each after its warm-up frame)
        mine = [i for i in range(n) if (i // 7) % 3 == w]
        assert sorted(set(det.calls)) == sorted(set(mine) | {c * 7 - 1 for c in range(1, n // 7 + 1)
                                                            if c % 3 == w and c * 7 < n})
    _same(one, three)
    _same(plain, one)   # masks do not depend on the chunks


@pytest.mark.parametrize("fail_at", [3, 12])
def test_a_failing_chunked_detector_raises_and_stops_every_thread(synth_factory, monkeypatch, fail_at):
    clip = load_clip(synth_factory(seed=2, ego_motion="strong", duration_s=1.5))
    before = threading.active_count()
    _Chunked.patch(monkeypatch, fail_at=fail_at)
    with pytest.raises(_Boom):
        compute_track(clip, mode="2d", use_cache=False, threads=2)
    for th in threading.enumerate():
        if th.name.startswith("egoloc-"):
            th.join(timeout=10)
    assert threading.active_count() <= before


def test_mediapipe_tracks_in_chunks_with_the_same_result_on_one_or_two_threads(synth_factory):
    pytest.importorskip("mediapipe")
    from egoloc.hands.mediapipe_hands import MediapipeDetector

    det = MediapipeDetector(palm_every=5)
    assert det.chunk_frames == 20 and det.fork().palm_every == 5 and det.params()["chunk_frames"] == 20
    clip = load_clip(synth_factory(seed=1, size=(320, 240), duration_s=2.0))
    one = compute_track(clip, mode="2d", hands="mediapipe", use_cache=False, threads=1)
    two = compute_track(clip, mode="2d", hands="mediapipe", use_cache=False, threads=2)
    assert clip.num_frames > 2 * det.chunk_frames and one.hand_detected.sum() > 10
    _same(one, two)
    assert np.array_equal(one.hand_landmarks, two.hand_landmarks, equal_nan=True)


def test_mediapipe_3d_rgb_variant_forks_into_its_own_class():
    pytest.importorskip("mediapipe")
    from egoloc.hands.mediapipe_hands import MediapipeDetector
    from egoloc.motion.rgb3d import MediapipeWorldDetector, adapt_detector

    world = adapt_detector(MediapipeDetector(palm_every=4))
    twin = world.fork()
    assert type(twin) is MediapipeWorldDetector and twin.params() == world.params()
