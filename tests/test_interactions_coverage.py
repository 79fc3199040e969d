"""The every-interaction search asks each hand's state at least every `max_gap_s`, brackets
changes of the per-frame state (a change of object included) and places each event with a grid
that reaches past its bracket (egoloc.localize.coverage, interactions.find_events)."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from egoloc.localize import coverage as V
from egoloc.localize import interactions as I
from egoloc.localize.methods import EgoLocConfig
from egoloc.errors import InputError as ConfigError


class PerfectSession:
    """The few Session members find_events uses, answered by the perfect observer's rules
    (DESIGN section 9 and 6): a frame's state is the object held, a grid's answer the first tile
    at or after the true event (the nearest of its kind to the grid's middle)."""

    def __init__(self, n: int, fps: float, truth: list[tuple[int, int, str]]):
        self.truth, self.n = truth, n
        self.clip = SimpleNamespace(num_frames=n, fps=fps, width=640, height=480)
        self.pictures = np.arange(n)
        self.fps, self.num_frames = fps, n
        self.hand, self.slot, self.speed_curve = "right", "i0", None
        self.asked_states: list[list[int]] = []
        self.grids: list[list[int]] = []

    @property
    def speed(self):
        return np.asarray(self.speed_curve, dtype=np.float64)

    def clip_frame(self, p):
        return int(p)

    def event_to_clip_frames(self, r):
        return r

    def image(self, *a, **k):
        return None

    def held(self, f):
        return next((o for c, s, o in self.truth if c <= f < s), None)

    def ask_frame_states(self, frames, trial, name=None):
        self.asked_states.append(list(frames))
        states = tuple(SimpleNamespace(frame=f, state="free" if self.held(f) is None else "holding",
                                       object=self.held(f)) for f in frames)
        return SimpleNamespace(ok=True, states=states), {"frames": list(frames), "answers": []}

    def ask_tile(self, event, frames, trial, rnd):
        self.grids.append(list(frames))
        evs = [c if event == "contact" else s for c, s, _ in self.truth]
        mid = (frames[0] + frames[-1]) / 2
        t = min(evs, key=lambda e: (abs(e - mid), e))
        tile = next((i for i, f in enumerate(frames) if f >= t), None)
        rnd.answer_ok = True
        if tile is None:
            rnd.answer_none = True
        else:
            rnd.answer_tile, rnd.answer_frame = tile + 1, frames[tile]


TILES = 18                           # frames per state question of a 640x480 clip (grid.crop_grid_tiles)


def run(ss, speed, max_gap_s=1.0):
    det = np.isfinite(speed)
    return I.find_events(ss, speed, det, 1, 0, max_gap_s=max_gap_s)


def test_untracked_hand_is_observed_across_the_recording():
    """No detection at all (speed unknown everywhere): the state is still asked at both ends and
    never more than max_gap_s apart, and the interaction is found."""
    fps, n = 15.0, 300
    ss = PerfectSession(n, fps, [(100, 190, "mug")])
    events, _, cov = run(ss, np.full(n, np.nan))
    obs = cov["observed_frames"]
    assert obs[0] == 0 and obs[-1] == n - 1
    assert max(np.diff(obs)) <= 1.0 * fps
    assert cov["longest_unobserved_s"] <= 1.0 + 1e-9
    found = sorted((e.event, e.frame) for e in events)
    assert [e for e, _ in found] == ["contact", "separation"]
    assert all(0 <= f - t < I.MAX_STRIDE for (_, f), t in zip(found, (100, 190)))   # a grid at stride <= 2


@pytest.mark.parametrize("gap", [0.3, 0.7, 1.0])
def test_coverage_frames_hold_the_gap_with_a_flat_speed_and_cuts(gap):
    fps, n = 20.0, 517
    fs = V.coverage_frames(n, fps, gap, 16, cuts=(200,), points=(13, 150, 151, 400))
    assert fs[0] == 0 and fs[-1] == n - 1 and 199 in fs and 200 in fs
    assert max(np.diff(fs)) <= gap * fps
    assert len(fs) % 16 == 0 or len(fs) >= 16      # the questions' tiles are used, not left empty


def test_a_long_neither_is_not_no_event():
    """Free at both ends of a long stretch with an interaction inside it: the coverage sees it."""
    fps, n = 15.0, 600
    ss = PerfectSession(n, fps, [(240, 262, "cube")])       # 1.5 s held, inside a 40 s rest
    events, _, _ = run(ss, np.zeros(n))
    assert sorted((e.event, e.frame) for e in events) == [("contact", 240), ("separation", 262)]


def test_an_object_switch_gives_a_separation_and_a_contact():
    """Holding A, then B, with no free frame between: A's separation and B's contact, paired as
    two interactions."""
    fps, n = 15.0, 300
    ss = PerfectSession(n, fps, [(40, 150, "red cube"), (150, 250, "blue mug")])
    events, _, _ = run(ss, np.zeros(n))
    assert [(e.event, e.frame) for e in events] == [("contact", 40), ("separation", 150), ("contact", 150),
                                                     ("separation", 250)]
    pairs = I.pair_events(events)
    assert [(c.frame, s.frame) for c, s in pairs] == [(40, 150), (150, 250)]


def test_a_start_in_contact_is_a_contact_at_frame_0():
    fps, n = 15.0, 120
    ss = PerfectSession(n, fps, [(0, 60, "cup")])
    events, _, _ = run(ss, np.zeros(n))
    assert [(e.event, e.frame, e.source) for e in events] == [("contact", 0, "start state"), ("separation", 60, "state")]


@pytest.mark.parametrize("k", [1, 3])
def test_the_grid_reaches_past_its_bracket(k):
    """The bracket [a, b] says the change is inside it, but the event is k frames past b (a
    misperceived state near it): the grid's window reaches it, and the perfect observer picks it."""
    fps, n, a, b = 15.0, 400, 100, 110
    frames, stride = V.grid_window(a, b, n, fps, 16, 0.2)
    margin = max(0.2 * fps, stride)
    assert frames[0] <= a - margin and frames[-1] >= b + margin
    ss = PerfectSession(n, fps, [(b + k, 300, "cup")])
    r = I._grid_event(ss, "contact", frames, 0, (a, b))
    assert r.frame is not None and 0 <= r.frame - (b + k) < stride


def test_the_grid_window_is_clipped_at_cuts_and_ends():
    fps, n = 15.0, 200
    frames, _ = V.grid_window(2, 8, n, fps, 16, 0.2)
    assert frames[0] == 0
    frames, _ = V.grid_window(190, 198, n, fps, 16, 0.2)
    assert frames[-1] == n - 1
    frames, _ = V.grid_window(101, 106, n, fps, 16, 0.2, cuts=(100,))
    assert frames[0] == 100
    frames, _ = V.grid_window(93, 99, n, fps, 16, 0.2, cuts=(100,))
    assert frames[-1] == 99


def test_changes_skip_not_visible_frames():
    obs = [V.Observation(0, "free"), V.Observation(10, "not_visible"), V.Observation(20, "holding", "a"),
           V.Observation(30, "holding", "b"), V.Observation(40, "not_visible"), V.Observation(50, "holding", "b")]
    assert [(c.a, c.b, c.events) for c in V.changes(obs)] == [(0, 20, ("contact",)),
                                                               (20, 30, ("separation", "contact"))]


def test_max_gap_s_is_a_checked_option():
    assert EgoLocConfig().max_gap_s <= 1.0
    with pytest.raises(ConfigError):
        EgoLocConfig(max_gap_s=0).validate()


class MisreadOnce(PerfectSession):
    """The perfect observer, except that the first question showing frame `at` answers it as
    holding `seen` (None: free) -- one misread tile, as a lapse gives."""

    def __init__(self, n, fps, truth, at, seen):
        super().__init__(n, fps, truth)
        self.at, self.seen, self.done = at, seen, False

    def ask_frame_states(self, frames, trial, name=None):
        ans, rec = super().ask_frame_states(frames, trial, name)
        if self.at in frames and not self.done:
            self.done = True
            states = tuple(SimpleNamespace(frame=s.frame, state="free" if self.seen is None else "holding",
                                           object=self.seen) if s.frame == self.at else s for s in ans.states)
            ans = SimpleNamespace(ok=True, states=states)
        return ans, rec


def _coverage_frame(n, fps, away_from=()):
    """A first-pass coverage frame (flat speed) at least 2 s from every frame in `away_from`."""
    fs = V.coverage_frames(n, fps, 1.0, TILES)
    return next(f for f in fs[1:-1] if all(abs(f - t) > 2 * fps for t in away_from))


@pytest.mark.parametrize("truth, seen", [([], "mug"),                        # free, holding, free
                                         ([(30, 250, "mug")], None),         # holding, free, holding
                                         ([(30, 250, "mug")], "cup")])       # mug, cup, mug
def test_a_blip_of_one_misread_tile_is_rejected(truth, seen):
    """One tile misread between two that agree would open a change and a change back: its
    nearest frames are asked too, contradict it, and it brackets nothing."""
    fps, n = 15.0, 300
    at = _coverage_frame(n, fps, [t for c, s, _ in truth for t in (c, s)])
    ss = MisreadOnce(n, fps, truth, at, seen)
    events, _, cov = run(ss, np.zeros(n))
    assert sorted((e.event, e.frame) for e in events) == sorted(
        (ev, f) for c, s, _ in truth for ev, f in (("contact", c), ("separation", s)))
    [check] = cov["confirmations"]
    assert check["frame"] == at and not check["kept"] and at - 2 <= min(check["frames"]) < at < max(check["frames"]) <= at + 2
    assert next(s for s in cov["states"] if s["frame"] == at)["rejected"]
    assert at in cov["observed_frames"]                     # still observed: coverage holds
    first = -(-len(V.coverage_frames(n, fps, 1.0, TILES)) // TILES)
    assert len(ss.asked_states) == first + 1                # the confirmation is one extra question


@pytest.mark.parametrize("length", [2, 4, 7])
def test_a_real_short_interaction_seen_once_is_kept(length):
    """A short interaction that one coverage frame falls in looks like a blip; its nearest frames
    agree with it, so it stands and both its events are found."""
    fps, n = 15.0, 300
    fs = V.coverage_frames(n, fps, 1.0, TILES)
    at = _coverage_frame(n, fps)
    i = fs.index(at)
    for c in (at - length + 1, at):                         # the coverage frame at its end, at its start
        assert fs[i - 1] < c and c + length <= fs[i + 1]    # seen at `at` only
        ss = PerfectSession(n, fps, [(c, c + length, "cube")])
        events, _, cov = run(ss, np.zeros(n))
        assert sorted((e.event, e.frame) for e in events) == [("contact", c), ("separation", c + length)]
        assert [ch["kept"] for ch in cov["confirmations"]] == [True]
        assert not any(s["rejected"] for s in cov["states"])


def test_lone_leaves_the_ends_and_agreeing_neighbours_alone():
    o = V.Observation
    obs = [o(0, "holding", "a"), o(10, "free"), o(20, "holding", "b"), o(30, "holding", "b"), o(40, "not_visible"),
           o(50, "free"), o(60, "free"), o(70, "holding", "c")]
    assert [x.frame for x in V.lone(obs)] == [10]
    assert V.confirm_frames(10, obs, {0, 10, 20, 11}) == [8, 9, 12]
    assert V.confirmed(o(10, "free"), [o(9, "holding", "a"), o(11, "free")]) is True
    assert V.confirmed(o(10, "free"), [o(9, "holding", "a"), o(11, "not_visible")]) is False
    assert V.confirmed(o(10, "free"), [o(9, "not_visible")]) is None


def test_a_one_second_bracket_is_shown_frame_by_frame():
    """With 18 tiles an event grid holds a bracket of max_gap_s = 1 s at 15 FPS frame by frame
    (plus a margin tile a side), so the perfect observer places each event on its frame, not a
    stride late."""
    fps, n = 15.0, 300
    a, b = 100, 115                                          # the widest bracket 1 s coverage leaves
    frames, _ = V.grid_window(a, b, n, fps, TILES, 0.2)
    assert set(range(a, b + 1)) <= set(frames) and len(frames) <= TILES
    ss = PerfectSession(n, fps, [(40, 80, "cup"), (130, 200, "box"), (231, 290, "mug")])
    assert I.question_tiles(ss) == TILES                     # a 640x480 clip's crops fit 6x3 at 320 px
    events, _, _ = run(ss, np.zeros(n))
    assert sorted((e.event, e.frame) for e in events) == sorted(
        [("contact", 40), ("separation", 80), ("contact", 130), ("separation", 200), ("contact", 231),
         ("separation", 290)])
