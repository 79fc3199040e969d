import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from egoloc import sampling as S


def test_keyframes_are_slowest_known_frames_in_segment():
    speed = np.array([0.0, 5, 1, np.nan, 0.5, 3, 0.2, 9, 0.1, 7])
    kf = S.keyframes(speed, 1, 9, n_key=3)
    assert kf.frames == (4, 6, 8) and kf.fallback is None
    # frame 0 (speed 0) is outside the segment, frame 3 is unknown and never slow
    kf = S.keyframes(speed, 0, 5, n_key=2)
    assert kf.frames == (0, 4)


def test_unknown_speed_is_never_slow_and_falls_back_to_uniform():
    speed = np.full(20, np.nan)
    kf = S.keyframes(speed, 0, 10, n_key=4)
    assert kf.fallback.startswith("uniform") and kf.frames == (0, 3, 6, 9)
    assert not S.is_slow(speed, 3, 0.3)
    assert np.isnan(S.slow_threshold(speed, 0.3))


def test_slower_than_and_exclude():
    speed = np.array([1.0, 0.5, 0.4, 0.9, 0.1, 2.0])
    kf = S.keyframes(speed, 0, 6, n_key=4, slower_than=0.5)
    assert kf.frames == (2, 4)
    kf = S.keyframes(speed, 0, 6, n_key=4, slower_than=0.05)
    assert kf.fallback == "uniform: none slower"
    kf = S.keyframes(speed, 0, 6, n_key=2, exclude=(4,))
    assert kf.frames == (1, 2)


def test_segments():
    assert S.contact_segment(10) == (0, 5)
    assert S.contact_segment(11) == (0, 6)
    assert S.contact_segment(1) == (0, 1)
    assert S.separation_segment(10, 4) == (5, 10)
    assert S.separation_segment(10, 9) == (10, 10)
    assert S.after_segment(3, 0, 5, 10) == (4, 5)
    assert S.after_segment(4, 0, 5, 10) == (5, 10)   # nothing left in the half: go on to the end


def test_adjacent_layout_documented():
    assert S.adjacent_frames(10, 2, 0, 100) == [9, 10, 11, 12]          # anchor = tile 2
    assert S.adjacent_frames(10, 3, 0, 100).index(10) == 4              # anchor = tile 5 (paper)
    assert S.adjacent_frames(10, 4, 0, 100) == list(range(3, 19))       # 7 before, 8 after
    assert S.adjacent_frames(0, 2, 0, 100) == [0, 1, 2, 3]
    assert S.adjacent_frames(99, 2, 0, 100) == [96, 97, 98, 99]
    assert S.adjacent_frames(1, 4, 0, 5) == [0, 1, 2, 3, 4]
    with pytest.raises(ValueError):
        S.adjacent_frames(3, 5, 0, 100)


def test_speed_discriminator():
    speed = np.arange(10, dtype=float)
    assert S.is_slow(speed, 2, 0.3) and not S.is_slow(speed, 3, 0.3)


@settings(max_examples=200, deadline=None)
@given(n=st.integers(1, 60), n_adj=st.integers(2, 4), data=st.data())
def test_adjacent_properties(n, n_adj, data):
    lo = data.draw(st.integers(0, n - 1))
    hi = data.draw(st.integers(lo + 1, n))
    anchor = data.draw(st.integers(lo, hi - 1))
    fr = S.adjacent_frames(anchor, n_adj, lo, hi)
    assert all(lo <= f < hi for f in fr)
    assert fr == sorted(set(fr))
    assert anchor in fr
    assert len(fr) == min(n_adj * n_adj, hi - lo)
    assert fr == list(range(fr[0], fr[0] + len(fr)))          # consecutive


@settings(max_examples=200, deadline=None)
@given(speeds=st.lists(st.one_of(st.floats(0, 10), st.just(float("nan"))), min_size=1, max_size=50),
       n_key=st.integers(1, 6), data=st.data(), seed=st.integers(0, 1000))
def test_keyframe_properties(speeds, n_key, data, seed):
    s = np.array(speeds)
    n = len(s)
    lo = data.draw(st.integers(0, n - 1))
    hi = data.draw(st.integers(lo + 1, n))
    kf = S.keyframes(s, lo, hi, n_key)
    assert kf.frames and list(kf.frames) == sorted(set(kf.frames))
    assert all(lo <= f < hi for f in kf.frames) and len(kf.frames) <= n_key
    valid = [f for f in range(lo, hi) if np.isfinite(s[f])]
    if valid:
        assert kf.fallback is None and all(np.isfinite(s[f]) for f in kf.frames)
        assert len(kf.frames) == min(n_key, len(valid))
        worst_kept = max(s[f] for f in kf.frames)
        assert all(s[f] >= worst_kept for f in valid if f not in kf.frames)
    a = S.draw_anchor(kf, np.random.default_rng(seed))
    assert a in kf.frames


def test_anchor_is_uniform_over_keyframes():
    kf = S.Keyframes((1, 5, 9, 13), 0, 20)
    rng = np.random.default_rng(0)
    counts = {f: 0 for f in kf.frames}
    for _ in range(4000):
        counts[S.draw_anchor(kf, rng)] += 1
    assert all(800 < c < 1200 for c in counts.values())


def test_uniform_frames():
    assert S.uniform_frames(0, 100, 4) == [0, 33, 66, 99]
    assert S.uniform_frames(5, 8, 4) == [5, 6, 7]
    assert S.uniform_frames(5, 5, 4) == []


def test_past_contact_valley():
    speed = np.array([9, 9, 1, 0.5, 0.6, 0.7, 9, 9, 9, 0.2, 0.3, 9.0])
    # threshold (30 % slowest, lower) = 0.6; from contact 3 the hand is slow until frame 6
    assert S.past_contact_valley(speed, 3, 0.3) == 5        # 0.7 > 0.6 is already "not slow"
    assert S.past_contact_valley(speed, 3, 0.5) == 6
    assert S.past_contact_valley(np.zeros(5), 1, 0.3) == 2   # never speeds up: right after contact
    assert S.past_contact_valley(np.full(5, np.nan), 1, 0.3) == 2


# ---- adaptive sampling helpers ------------------------------------------------------------------

def test_grid_stride_scales_with_fps():
    assert S.grid_stride(30, 4, 0.4) == 4
    assert S.grid_stride(5, 4, 0.4) == 1          # the paper's consecutive frames
    assert S.grid_stride(30, 9, 0.4) == 2
    assert S.grid_stride(30, 16, 0.4) == 1
    assert S.grid_stride(60, 4, 0.4) == 8
    assert S.grid_stride(30, 4, 0) == 1 and S.grid_stride(float("nan"), 4, 0.4) == 1


def test_strided_frames_layout_and_clamping():
    assert S.strided_frames(20, 4, 4, 0, 100) == [16, 20, 24, 28]                # anchor = tile 2
    assert S.strided_frames(20, 4, 4, 0, 100, before=3) == [8, 12, 16, 20]       # ends at the anchor
    assert S.strided_frames(20, 4, 4, 0, 100, before=0) == [20, 24, 28, 32]
    assert S.strided_frames(1, 4, 4, 0, 100) == [0, 4, 8, 12]                    # slid inside
    assert S.strided_frames(99, 4, 4, 0, 100) == [87, 91, 95, 99]
    assert S.strided_frames(5, 4, 4, 0, 8) == [1, 3, 5, 7]                       # stride shrinks to fit
    assert S.strided_frames(5, 4, 4, 3, 6) == [3, 4, 5]
    assert S.strided_frames(5, 4, 1, 0, 100) == S.adjacent_frames(5, 2, 0, 100)


@given(st.integers(0, 200), st.integers(2, 16), st.integers(1, 10), st.integers(0, 150), st.integers(1, 80))
@settings(max_examples=200, deadline=None)
def test_strided_frames_properties(anchor, k, stride, lo, length):
    hi = lo + length
    f = S.strided_frames(anchor, k, stride, lo, hi)
    assert f == sorted(set(f)) and all(lo <= x < hi for x in f)
    assert len(f) == min(k, hi - lo)


def test_slow_run_edge():
    s = np.array([5, 5, 1, 1, 1, 5, 1, 1, 5, 5, np.nan, 1, 1], dtype=float)
    assert S.slow_run_edge(s, 3, 2.0, "start") == 2
    assert S.slow_run_edge(s, 3, 2.0, "end") == 4
    assert S.slow_run_edge(s, 3, 2.0, "end", gap=1) == 7       # one fast frame inside the dwell
    assert S.slow_run_edge(s, 0, 2.0, "start") == 0            # not slow: its own run
    assert S.slow_run_edge(s, 11, 2.0, "start", gap=3) == 11   # NaN ends a run
    assert S.slow_run_edge(s, 3, 2.0, "start", lo=3) == 3


def test_valley_keyframes_are_distinct_valleys():
    s = np.array([9, 1.0, 1.1, 1.2, 9, 9, 9, 2.0, 9, 9], dtype=float)
    assert S.keyframes(s, 0, 10, 2).frames == (1, 2)
    assert S.valley_keyframes(s, 0, 10, 2, min_gap=3).frames == (1, 7)
    assert S.valley_keyframes(s, 0, 10, 2, min_gap=1) == S.keyframes(s, 0, 10, 2)
    assert S.valley_keyframes(np.full(10, np.nan), 0, 10, 2, min_gap=3).fallback.startswith("uniform")
