"""Property-based tests (hypothesis) for the answer parser, the sampling functions and the metrics.

They complement tests/test_vlm_parse.py, tests/test_sampling.py and tests/test_metrics.py (which
check that parsing never raises, the bounds of the adjacent window and keyframes, and the metric
bounds): here, answers wrapped in the shapes real models use, bounded parse time on huge replies,
yes/no decorations and the symmetry of stated contact; speed-scale invariance, exclusion and
thresholds of keyframes, the slow-frame count of the speed discriminator and the segment helpers;
the metrics against a brute-force oracle, monotonicity in the error, and aggregation.
"""
from __future__ import annotations

import math
import time

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from egoloc import sampling as S
from egoloc.evaluate import metrics as M
from egoloc.vlm.parse import parse_state, parse_tile

FAST = settings(max_examples=150, deadline=None)

# ---- the answer parser ----------------------------------------------------------------------

WRAPPERS = [
    "{v}", " {v} ", "{v}.", "**{v}**", "Tile {v}", "The answer is {v}.", "Answer: {v}", "answer = {v}",
    '{{"answer": {v}}}', '```json\n{{"tile": {v}}}\n```', '{{"number": "{v}"}}', "<think>frames 1, 2 and 3 "
    "look alike; maybe 4</think>{v}", "{v}\nBecause the hand first touches the cup there.",
    "I choose number {v}.", "Final answer: {v}", "The frame is #{v}",
]


@FAST
@given(n=st.integers(1, 16), data=st.data(), wrapper=st.sampled_from(WRAPPERS))
def test_a_wrapped_tile_number_is_read_exactly(n, data, wrapper):
    v = data.draw(st.integers(1, n))
    p = parse_tile(wrapper.format(v=v), n)
    assert p.ok and p.tile == v and not p.none, (wrapper, v, p)


@FAST
@given(n=st.integers(1, 16), data=st.data(), wrapper=st.sampled_from(WRAPPERS))
def test_a_wrapped_out_of_range_number_is_never_a_tile(n, data, wrapper):
    v = data.draw(st.one_of(st.integers(n + 1, 999_999), st.integers(-999_999, -2), st.just(0)))
    p = parse_tile(wrapper.format(v=v), n)
    assert not p.ok and p.tile is None and p.error, (wrapper, v, p)


@FAST
@given(n=st.integers(1, 16), wrapper=st.sampled_from(WRAPPERS))
def test_minus_one_in_any_wrapper_means_none(n, wrapper):
    p = parse_tile(wrapper.format(v=-1), n)
    assert p.ok and p.none and p.tile is None


@settings(max_examples=25, deadline=None)
@given(chunk=st.text(min_size=1, max_size=40), reps=st.integers(1_000, 5_000), n=st.integers(1, 16),
       event=st.sampled_from(["contact", "separation"]))
def test_huge_replies_parse_quickly(chunk, reps, n, event):
    """A rambling or hostile model (40 kB - 200 kB replies) cannot make parsing slow."""
    text = chunk * reps
    t0 = time.perf_counter()
    p, q = parse_tile(text, n), parse_state(text, event)
    assert time.perf_counter() - t0 < 10.0   # milliseconds when linear; a backtracking regex takes minutes
    assert (p.ok and (p.none or 1 <= p.tile <= n)) or (not p.ok and p.error)
    assert (q.ok and isinstance(q.value, bool)) or (not q.ok and q.error)


def _decorate(word: str, draw) -> str:
    cased = "".join(c.upper() if draw(st.booleans()) else c for c in word)
    pre = draw(st.sampled_from(["", " ", "**", "Answer: ", "answer - ", "\n"]))
    post = draw(st.sampled_from(["", ".", "!", "**", ".\n", ", the hand is clearly visible."]))
    return pre + cased + post


@FAST
@given(data=st.data(), yes=st.booleans(), event=st.sampled_from(["contact", "separation"]))
def test_decorated_yes_and_no(data, yes, event):
    word = data.draw(st.sampled_from(["yes", "yeah", "yep", "true"] if yes else ["no", "nope", "false"]))
    p = parse_state(_decorate(word, data.draw), event)
    assert p.ok and p.value is yes, p


CONTACT_PHRASES = ["in contact with", "touching", "holding", "grasping", "in obvious contact with",
                   "not separated from", "gripping"]
SEPARATED_PHRASES = ["separated from", "not touching", "not in contact with", "apart from", "not holding",
                     "in clear separation from", "not in obvious contact with"]


@FAST
@given(in_contact=st.booleans(), data=st.data(),
       subject=st.sampled_from(["The hand is", "The hand and fingers are", "Here the hand is", "Hand is"]))
def test_a_stated_state_answers_both_questions_consistently(in_contact, data, subject):
    """"The hand is touching the cup" is a yes to "in contact?" and a no to "separated?"."""
    phrase = data.draw(st.sampled_from(CONTACT_PHRASES if in_contact else SEPARATED_PHRASES))
    text = f"{subject} {phrase} the object."
    c, s = parse_state(text, "contact"), parse_state(text, "separation")
    assert c.ok and s.ok, (text, c, s)
    assert c.value is in_contact and s.value is (not in_contact), text


# ---- sampling -------------------------------------------------------------------------------

speeds = st.lists(st.one_of(st.floats(0, 10, allow_subnormal=False), st.just(float("nan"))), min_size=1, max_size=60)


@FAST
@given(s=speeds, n_key=st.integers(1, 6), k=st.integers(-6, 6), data=st.data())
def test_keyframes_and_discriminator_ignore_the_speed_unit(s, n_key, k, data):
    """px/s or m/s, any scale: a power-of-two rescaling (exact in floating point) changes nothing."""
    a = np.array(s)
    b = a * (2.0 ** k)
    n = len(a)
    lo = data.draw(st.integers(0, n - 1))
    hi = data.draw(st.integers(lo + 1, n))
    assert S.keyframes(a, lo, hi, n_key) == S.keyframes(b, lo, hi, n_key)
    mu = data.draw(st.sampled_from([0.1, 0.3, 0.5, 1.0]))
    assert [S.is_slow(a, f, mu) for f in range(n)] == [S.is_slow(b, f, mu) for f in range(n)]


@FAST
@given(s=speeds, n_key=st.integers(1, 6), data=st.data())
def test_keyframes_honour_exclude_and_slower_than(s, n_key, data):
    a = np.array(s)
    n = len(a)
    lo = data.draw(st.integers(0, n - 1))
    hi = data.draw(st.integers(lo + 1, n))
    exclude = tuple(sorted(set(data.draw(st.lists(st.integers(lo, hi - 1), max_size=4)))))
    thr = data.draw(st.one_of(st.none(), st.floats(0, 10)))
    kf = S.keyframes(a, lo, hi, n_key, slower_than=thr, exclude=exclude)
    assert all(lo <= f < hi for f in kf.frames) and list(kf.frames) == sorted(set(kf.frames))
    assert 1 <= len(kf.frames) <= n_key
    qualifying = [f for f in range(lo, hi) if np.isfinite(a[f]) and f not in exclude
                  and (thr is None or a[f] < thr)]
    if qualifying:
        assert kf.fallback is None and set(kf.frames) <= set(qualifying)
        assert len(kf.frames) == min(n_key, len(qualifying))
        worst = max(a[f] for f in kf.frames)
        assert all(a[f] >= worst for f in qualifying if f not in kf.frames)
    else:
        assert kf.fallback and kf.fallback.startswith("uniform")


@FAST
@given(s=speeds, mu=st.floats(0.0, 1.0))
def test_speed_discriminator_admits_at_least_the_slowest_fraction(s, mu):
    a = np.array(s)
    finite = a[np.isfinite(a)]
    slow = [S.is_slow(a, f, mu) for f in range(len(a))]
    assert not any(slow[f] for f in range(len(a)) if not np.isfinite(a[f]))    # unknown is never slow
    if finite.size:
        assert sum(slow) >= math.floor(mu * (finite.size - 1)) + 1
        assert S.is_slow(a, int(np.nanargmin(a)), mu)                        # the slowest frame always is
    else:
        assert not any(slow) and math.isnan(S.slow_threshold(a, mu))


@FAST
@given(s=speeds, mu=st.sampled_from([0.1, 0.3, 0.5]), data=st.data())
def test_past_contact_valley_skips_only_slow_or_unknown_frames(s, mu, data):
    a = np.array(s)
    n = len(a)
    c = data.draw(st.integers(0, n - 1))
    v = S.past_contact_valley(a, c, mu)
    assert c + 1 <= v <= n or (c == n - 1 and v == n)
    thr = S.slow_threshold(a, mu)
    for f in range(c + 1, v):
        assert not np.isfinite(a[f]) or a[f] <= thr
    if v < n and v > c + 1:
        assert np.isfinite(a[v]) and a[v] > thr


@FAST
@given(n=st.integers(1, 500), data=st.data())
def test_segments_cover_the_clip_in_order(n, data):
    lo, hi = S.contact_segment(n)
    assert 0 == lo < hi <= n and hi >= n / 2
    c = data.draw(st.integers(0, n - 1))
    slo, shi = S.separation_segment(n, c)
    assert slo == c + 1 and shi == n
    seg_lo = data.draw(st.integers(0, n - 1))
    seg_hi = data.draw(st.integers(seg_lo + 1, n))
    e = data.draw(st.integers(seg_lo, seg_hi - 1))
    alo, ahi = S.after_segment(e, seg_lo, seg_hi, n)
    assert alo == e + 1 and ahi <= n                # re-sampling after a "no" looks strictly later
    assert ahi == seg_hi or (alo >= seg_hi and ahi == n)


@FAST
@given(lo=st.integers(0, 300), length=st.integers(0, 300), k=st.integers(1, 20))
def test_uniform_frames_span_the_range(lo, length, k):
    hi = lo + length
    fr = S.uniform_frames(lo, hi, k)
    assert fr == sorted(set(fr)) and len(fr) == min(k, length)
    if length:
        assert fr[0] == lo and all(lo <= f < hi for f in fr)
        if k >= 2 and length >= 2:
            assert fr[-1] == hi - 1


@FAST
@given(s=speeds)
def test_active_span_holds_every_moving_frame(s):
    a = np.array(s)
    lo, hi = S.active_span(a)
    assert 0 <= lo < hi <= len(a)
    finite = a[np.isfinite(a)]
    if finite.size:
        med = np.median(finite)
        assert all(not (np.isfinite(a[f]) and a[f] > med) for f in (*range(0, lo), *range(hi, len(a))))


# ---- metrics --------------------------------------------------------------------------------

def _oracle_stage(f: int, c, s, n: int) -> int:
    if c is None or f < c:
        return M.PRE
    if f < (n if s is None else s):
        return M.IN
    return M.POST


@st.composite
def cases(draw):
    n = draw(st.integers(2, 150))
    gc = draw(st.integers(0, n - 2))
    gs = draw(st.integers(gc + 1, n - 1))
    est = st.one_of(st.none(), st.integers(0, n - 1))
    return n, gc, gs, draw(est), draw(est)


@FAST
@given(cases())
def test_metrics_match_a_brute_force_oracle(case):
    n, gc, gs, ec, es = case
    v = M.score_video(ec, es, gc, gs, n, 30.0)
    est = [_oracle_stage(f, ec, es, n) for f in range(n)]
    tru = [_oracle_stage(f, gc, gs, n) for f in range(n)]
    assert v.mof == pytest.approx(sum(a == b for a, b in zip(est, tru)) / n)
    a = {f for f in range(n) if est[f] == M.IN}
    b = {f for f in range(n) if tru[f] == M.IN}
    assert v.iou == pytest.approx(len(a & b) / len(a | b))
    errs = [n if e is None else abs(e - g) for e, g in ((ec, gc), (es, gs))]
    assert v.mae == pytest.approx(sum(errs) / 2)
    for g in (1, 2, 3):
        assert v.sr[g] == pytest.approx(sum(e is not None and abs(e - t) <= g for e, t in ((ec, gc), (es, gs))) / 2)
    assert v.missing == (ec is None) + (es is None)


@FAST
@given(cases(), st.data())
def test_a_closer_estimate_never_scores_worse(case, data):
    n, gc, gs, ec, es = case
    assume(ec is not None)
    closer = data.draw(st.integers(min(ec, gc), max(ec, gc)))      # between the estimate and the truth
    far, near = M.score_video(ec, es, gc, gs, n, 30.0), M.score_video(closer, es, gc, gs, n, 30.0)
    assert near.mae <= far.mae
    assert all(near.sr[g] >= far.sr[g] for g in far.sr)
    missing = M.score_video(None, es, gc, gs, n, 30.0)             # leaving it out is never better
    assert missing.mae >= far.mae and all(missing.sr[g] <= far.sr[g] for g in far.sr)


@FAST
@given(st.lists(st.dictionaries(st.sampled_from(["SR@1", "MAE", "IoU"]), st.floats(0, 100), min_size=3, max_size=3),
                min_size=1, max_size=8), st.randoms())
def test_aggregation_is_order_free_and_bounded(rows, rnd):
    keys = rows[0].keys()
    rows = [{k: r.get(k, 0.0) for k in keys} for r in rows]
    mv = M.mean_over_videos(rows)
    shuffled = list(rows)
    rnd.shuffle(shuffled)
    assert mv == pytest.approx(M.mean_over_videos(shuffled))
    for k in keys:
        vals = [r[k] for r in rows]
        assert min(vals) - 1e-9 <= mv[k] <= max(vals) + 1e-9
    ms = M.mean_std_over_trials(rows)
    for k in keys:
        assert ms[k].mean == pytest.approx(mv[k]) and ms[k].std >= 0
    same = M.mean_std_over_trials([rows[0]] * 5)
    assert all(same[k].std == pytest.approx(0.0, abs=1e-9) for k in keys)


@FAST
@given(st.lists(st.integers(0, 300), max_size=16), st.integers(0, 300), st.integers(0, 5))
def test_grid_hit_is_a_distance_test(frames, truth, gamma):
    assert M.grid_hit(frames, truth, gamma) == any(abs(f - truth) <= gamma for f in frames)
