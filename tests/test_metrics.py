"""The paper's metrics (Section IV-C) on small cases computed by hand, plus property tests."""
from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from egoloc.evaluate import metrics as M

# Truth used by the hand cases: 10 frames, contact at 3, separation at 7.
# stages: f0-2 pre | f3-6 in | f7-9 post
N, GC, GS = 10, 3, 7


def test_stage_convention_boundaries():
    lab = M.stages(GC, GS, N)
    assert list(lab) == [M.PRE] * 3 + [M.IN] * 4 + [M.POST] * 3
    assert list(M.stages(None, None, 4)) == [M.PRE] * 4          # no contact at all
    assert list(M.stages(2, None, 4)) == [M.PRE, M.PRE, M.IN, M.IN]  # contact to the end
    assert list(M.stages(3, 1, 5)) == [M.PRE] * 3 + [M.POST] * 2     # separation before contact


def test_one_frame_late_contact():
    s = M.score_video(4, 7, GC, GS, N, fps=5.0)
    assert s.sr == {1: 1.0, 2: 1.0, 3: 1.0}
    assert s.mae == 0.5 and s.mae_s == pytest.approx(0.1)
    assert s.mof == pytest.approx(0.9)          # only frame 3 mislabelled
    assert s.iou == pytest.approx(3 / 4)        # {4,5,6} vs {3,4,5,6}
    assert (s.err_contact, s.err_separation, s.missing) == (1, 0, 0)


def test_missing_separation():
    s = M.score_video(5, None, GC, GS, N, fps=30.0)
    assert s.sr == {1: 0.0, 2: 0.5, 3: 0.5}     # missing estimate is a failure
    assert s.sr_contact == {1: 0.0, 2: 1.0, 3: 1.0} and s.sr_separation == {1: 0.0, 2: 0.0, 3: 0.0}
    assert s.mae == (2 + N) / 2                  # missing costs num_frames
    assert s.mof == pytest.approx(0.5)           # f0-2 and f5-6 right
    assert s.iou == pytest.approx(2 / 7)         # {5..9} vs {3..6}
    assert s.missing == 1 and s.err_separation is None


def test_separation_before_contact():
    s = M.score_video(6, 2, GC, GS, N, fps=30.0)
    assert s.iou == 0.0                          # empty in-contact set
    assert s.mof == pytest.approx(0.6)           # f0-2 pre and f7-9 post right
    assert s.sr == {1: 0.0, 2: 0.0, 3: 0.5}
    assert s.mae == 4.0


def test_both_missing():
    s = M.score_video(None, None, GC, GS, N, fps=30.0)
    assert s.sr == {1: 0.0, 2: 0.0, 3: 0.0}
    assert s.mae == N and s.missing == 2
    assert s.mof == pytest.approx(0.3) and s.iou == 0.0


def test_bad_truth_rejected():
    with pytest.raises(ValueError):
        M.score_video(1, 2, 5, 5, N, fps=30.0)
    with pytest.raises(ValueError):
        M.score_video(1, 2, 3, 12, N, fps=30.0)


def test_aggregation_videos_then_trials():
    t1 = M.mean_over_videos([M.score_video(3, 7, GC, GS, N, 30.0).flat(),      # SR@1 = 1
                             M.score_video(None, None, GC, GS, N, 30.0).flat()])  # SR@1 = 0
    t2 = M.mean_over_videos([M.score_video(3, 7, GC, GS, N, 30.0).flat(),
                             M.score_video(4, 8, GC, GS, N, 30.0).flat()])
    assert t1["SR@1"] == 0.5 and t2["SR@1"] == 1.0
    assert t1["MAE"] == (0 + 10) / 2
    agg = M.mean_std_over_trials([t1, t2])
    assert agg["SR@1"].mean == pytest.approx(0.75) and agg["SR@1"].std == pytest.approx(0.25)
    assert t2["MAE"] == (0 + 1) / 2
    assert agg["MAE"].mean == pytest.approx((5.0 + 0.5) / 2) and agg["MAE"].std == pytest.approx(2.25)
    assert agg["missing"].mean == pytest.approx(0.5)


def test_grid_hit():
    assert M.grid_hit([0, 10, 20], truth=12, gamma=2)
    assert not M.grid_hit([0, 10, 20], truth=13, gamma=2)


@st.composite
def _case(draw):
    n = draw(st.integers(2, 200))
    gc = draw(st.integers(0, n - 2))
    gs = draw(st.integers(gc + 1, n - 1))
    est = st.one_of(st.none(), st.integers(0, n - 1))
    return n, gc, gs, draw(est), draw(est), draw(st.sampled_from([5.0, 30.0]))


@settings(max_examples=150, deadline=None)
@given(_case())
def test_bounds(case):
    n, gc, gs, ec, es, fps = case
    s = M.score_video(ec, es, gc, gs, n, fps)
    for v in (*s.sr.values(), s.mof, s.iou):
        assert 0.0 <= v <= 1.0
    assert 0.0 <= s.mae <= n and math.isclose(s.mae_s, s.mae / fps)
    assert s.sr[1] <= s.sr[2] <= s.sr[3]               # wider tolerance never hurts
    if ec is None or es is None:
        assert s.sr[3] <= 0.5 and s.mae >= n / 2


@settings(max_examples=100, deadline=None)
@given(_case())
def test_perfect_estimate(case):
    n, gc, gs, _, _, fps = case
    s = M.score_video(gc, gs, gc, gs, n, fps)
    assert s.sr == {1: 1.0, 2: 1.0, 3: 1.0}
    assert (s.mae, s.mof, s.iou, s.missing) == (0.0, 1.0, 1.0, 0)
