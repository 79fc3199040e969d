"""The offline judge: pure geometry/kinematics helpers, its answers, and that it never needs
(or reads) ground truth."""
import shutil

import numpy as np
import pytest

from egoloc.vlm import VLMClient, make_backend
from egoloc.vlm.base import ClipContext, VLMRequest
from egoloc.vlm import heuristic as H


def test_plane_fit_and_gap():
    rng = np.random.default_rng(0)
    xy = rng.uniform(-1, 1, (500, 2))
    P = np.c_[xy, 0.5 + 0.1 * xy[:, 0]]
    P[:50, 2] += 0.2                       # outliers
    nv, d = H.fit_plane(P, rng)
    assert np.mean(np.abs(P[50:] @ nv + d) < 1e-6) > 0.99
    a = np.zeros((1, 3))
    b = np.array([[0.0, 0.0, 0.03], [1.0, 0.0, 0.0]])
    assert H.gap(a, b, q=0) == pytest.approx(0.03)
    assert np.isnan(H.gap(np.empty((0, 3)), b))


def test_settle_and_departure():
    # gap closing from 100 mm to a 20 mm plateau at frame 5, opening again from frame 12
    g = np.array([100, 80, 60, 40, 25, 20, 21, 20, 19, 20, 21, 20, 30, 50, 80, 100], float) / 1000
    assert H.settle_start(g, 0.004, 0.045, 3) == 5
    assert H.settle_end(g, 0.004, 0.045, 3) == 11
    speed = np.r_[np.full(12, 0.05), np.full(4, 1.0)]
    assert H.departure(g, speed, 5, 0.015, 3, run=2) == 12
    assert H.departure(g, np.full(16, 0.05), 5, 0.015, 3) is None
    assert H.gap_opens(g, 5, 0.008) == 12         # 30 mm > 20 mm plateau + 8 mm, and stays
    assert H.gap_opens(g[:13], 5, 0.008) is None  # one frame is not enough


def test_arrival_ends_at_the_knee_not_when_the_fingers_stop_closing():
    # fast approach, then the slow closing of the fingers (the visible gap still shrinks)
    g = np.array([120, 100, 80, 60, 40, 20, 19, 18, 17, 15, 13, 11, 9, 8, 7, 7, 7, 7, 7, 7], float) / 1000
    assert H.settle_start(g, 0.004, 0.045, 9) > 5          # "stops closing altogether": late
    assert H.arrival(g, 0.045, 9, 0.015, 3, 0.004) == 5    # the end of the fast closing
    # a pause on the way (hover) is not the arrival: a further approach follows
    h = np.array([120, 80, 42, 42, 42, 42, 25, 12, 11, 10, 9, 8, 8, 8], float) / 1000
    assert H.arrival(h, 0.045, 5, 0.015, 2, 0.004) == 7


def test_a_pass_close_by_is_not_an_arrival():
    # the hand sweeps past the object (30 mm visible gap, then away), comes back and touches it
    g = np.array([90, 60, 30, 45, 60, 66, 66, 60, 45, 35, 28, 26, 26, 26, 26, 26, 26], float) / 1000
    assert H.arrival(g, 0.045, 5, 0.020, 3, 0.004) == 2              # without the stay rule: the pass
    assert H.arrival(g, 0.045, 5, 0.020, 3, 0.004, stay=0.015) == 10  # the hand stays: the touch


def test_separation_after_the_last_settled_frame_not_a_wobble():
    # on the placed object (~5 mm), a wobble of the plateau (ego-motion error), back on it, then
    # the hand leaves for good: the first opening is the wobble, the last settled frame + 1 is right
    g = np.array([5, 5, 6, 5, 30, 35, 8, 6, 5, 5, 6, 5, 5, 40, 70, 90, 95, 95], float) / 1000
    assert H.gap_opens(g, 0, 0.015) == 4
    assert H.settle_end(g, 0.004, 0.045, 3) + 1 == 13


def test_kinematic_events():
    s = np.r_[np.full(5, 0.01), np.full(10, 1.0), np.full(6, 0.02), np.full(10, 1.0), np.full(6, 0.02),
              np.full(10, 1.0), np.full(5, 0.01)]
    c, sep = H.kinematic_events(s)
    assert (c, sep) == (15, 37)   # first dwell after the hand first moves; the frame after the last dwell before it last moves
    assert H.kinematic_events(np.full(10, np.nan)) == (None, None)


def _bound(clip_path):
    from egoloc.clip import load_clip
    from egoloc.motion import compute_track

    clip = load_clip(clip_path)
    b = H.HeuristicBackend()
    b.bind(ClipContext(clip, compute_track(clip, mode="3d")))
    return clip, b


def test_geometry_finds_contact_and_separation_without_ground_truth(synth_factory, tmp_path):
    src = synth_factory(seed=0)
    blind = tmp_path / "blind"
    shutil.copytree(src, blind)
    (blind / "annotation.json").unlink()
    shutil.rmtree(blind / "gt")
    from egoloc.clip import load_annotation

    truth = load_annotation(src)
    clip, b = _bound(blind)
    e = b.estimate()
    assert e.source == "geometry"
    # measured accuracy on this clip: contact within 1 frame, separation 4 early (fingers open
    # before the last touch); a regression beyond these bounds fails
    assert abs(e.contact - truth.contact_frame) <= 3 and abs(e.separation - truth.separation_frame) <= 6
    # the same answers with the ground truth files present: it does not read them
    _, b2 = _bound(src)
    assert (b2.estimate().contact, b2.estimate().separation) == (e.contact, e.separation)

    # answers: first tile judged after the event, -1 when none; yes/no for a frame
    c = e.contact
    req = lambda frames, kind="tile", ev="contact": VLMRequest(kind, ev, "q", b"", tuple(frames))
    assert b.complete(req([c - 2, c - 1, c, c + 1])).text == "3"
    assert b.complete(req([c - 4, c - 3, c - 2, c - 1])).text == "-1"
    assert b.complete(req([c], "state")).text == "yes"
    assert b.complete(req([e.separation - 1], "state", "separation")).text == "no"
    # through the client (parser, cache) like any VLM
    client = VLMClient(b)
    ans = client.choose_tile("contact", b"png", [c - 1, c, c + 1, c + 2])
    assert ans.ok and ans.frame == c and not client.simulated


def test_estimate_holds_under_ego_motion_drift(synth_factory):
    """The ego-motion of a whole clip drifts; the judge re-finds the object near each event, so a
    drift growing to 3 cm by the clip's end (added to the track's poses) moves the events by at most 2
    frames (measured: contact 34 -> 32, separation unchanged) --
    without the snapshots the separation moves 6 frames."""
    import dataclasses

    from egoloc.clip import load_clip
    from egoloc.motion import compute_track

    clip = load_clip(synth_factory(seed=0))
    tr = compute_track(clip, mode="3d")
    n = clip.num_frames
    drift = np.tile(np.eye(4), (n, 1, 1))
    drift[:, 0, 3] = np.linspace(0.0, 0.03, n)               # sideways, in frame-0 coordinates
    bad = dataclasses.replace(tr, cam0_from_cam=drift @ tr.cam0_from_cam)

    def est(track, **kw):
        b = H.HeuristicBackend(**kw)
        b.bind(ClipContext(clip, track))
        e = b.estimate()
        return e.contact, e.separation

    c, s = est(tr)
    c2, s2 = est(bad)
    assert abs(c2 - c) <= 2 and abs(s2 - s) <= 2
    c3, s3 = est(bad, snapshot_mm=0)                          # off: the gaps are measured to frames 0 and N-1
    assert abs(c3 - c) + abs(s3 - s) > abs(c2 - c) + abs(s2 - s)


def test_registry_default_and_options():
    b = make_backend("heuristic:plateau_mm=5")
    assert b.name == "heuristic" and b.params()["plateau_mm"] == 5 and b.simulated is False
    from egoloc.errors import InputError

    with pytest.raises(InputError):
        make_backend("heuristic:nonsense=1")


def test_rgb_only_falls_back_to_kinematics(tmp_path):
    from test_localize_helpers import make_clip, make_track

    clip_dir = make_clip(tmp_path / "rgb", 60, 20, 40)
    from egoloc.clip import load_clip

    s = np.r_[np.full(5, 0.01), np.full(15, 50.0), np.full(8, 1.0), np.full(12, 60.0), np.full(8, 1.0),
              np.full(12, 50.0)]
    b = H.HeuristicBackend()
    b.bind(ClipContext(load_clip(clip_dir), make_track(s)))
    e = b.estimate()
    assert e.source == "kinematics" and (e.contact, e.separation) == (20, 48)


def _scene():
    """A desk 0.5 m away (fronto-parallel), a 4 cm box, a forearm from the image border lying
    across the box's top 8 cm above the desk, and the hand at its end just above the box."""
    from types import SimpleNamespace

    K = SimpleNamespace(fx=100.0, fy=100.0, cx=40.0, cy=30.0)
    D = np.full((60, 80), 0.5)
    D[20:40, 30:50] = 0.46                   # the box
    D[0:30, 36:44] = 0.42                    # the forearm, entering from the top border, over the box
    hand = np.zeros((60, 80), bool)
    hand[30:36, 34:46] = True                # the hand at the forearm's end, 5 mm above the box's top
    D[hand] = 0.455
    return D, K, hand


def test_frame_gap_cuts_an_object_from_the_forearm_over_it():
    D, K, hand = _scene()
    rng = np.random.default_rng(0)
    g, lifted = H.frame_gap(D, K, hand, hand, rng, step_m=0.02, touch_m=0.008, touch_px=2.0)
    assert g <= 0.0                          # touching: the box is a thing of its own
    merged, _ = H.frame_gap(D, K, hand, hand, np.random.default_rng(0), step_m=0.0)
    assert not merged <= 0.0                 # without the depth split the box goes with the forearm


def test_frame_gap_ignores_depth_specks_at_the_hand():
    D, K, hand = _scene()
    D[20:40, 30:50] = 0.5                    # no box: the hand hovers over the bare desk
    D[0:30, 36:44] = 0.42
    D[hand] = 0.455
    D[37, 40:42] = 0.46                      # two flying pixels just below the hand
    rng = np.random.default_rng(0)
    assert np.isnan(H.frame_gap(D, K, hand, hand, rng, min_px=6)[0])
    assert H.frame_gap(D, K, hand, hand, np.random.default_rng(0), min_px=0)[0] <= 0.0


def test_touch_and_hold_spans():
    fps = 10.0
    g = np.full(100, 0.08)
    g[10:20] = -0.002                        # a touch of 1 s, with a one-frame break
    g[14] = 0.01
    g[40:45] = 0.03                          # approach ...
    g[45:70] = 0.01                          # ... a steady hold 1 cm beyond the tolerance for 2.5 s
    g[70:73] = 0.03
    g[85:88] = -0.001                        # 0.3 s: a touch; 0.1 s would be noise
    touches = H.touch_spans(g, fps, 0.2)
    assert touches == [(10, 20), (85, 88)]
    assert H.hold_spans(g, fps, touches, 0.015, 1.5, 0.02) == [(40, 73)]
    assert H.hold_spans(g, fps, touches, 0.015, 3.0, 0.02) == []        # too short to be a hold
    hover = np.where(np.arange(100) % 2, 0.05, 0.06)                    # several cm off: no hold
    assert H.hold_spans(hover, fps, [], 0.015, 1.5, 0.02) == []


def test_a_touch_lasts_while_the_gap_stays_in_its_band():
    # the gap reaches the tolerance only in the middle of the grasp; before and after it the
    # visible points are 5-10 mm off (a grasp from the side), with a 2-frame spike of depth noise
    g = np.full(60, 0.05)
    g[20:40] = 0.007
    g[26:32] = -0.002
    g[23:25] = 0.03
    assert H.touch_spans(g, 15.0, 0.2) == [(26, 32)]
    assert H.extend_spans([(26, 32)], g, 0.012) == [(20, 40)]
    assert H.extend_spans([(26, 32)], g, 0.012, bridge=1) == [(25, 40)]     # the spike stops it
    assert H.extend_spans([(26, 32)], g, 0.005) == [(26, 32)]               # outside the band


def test_a_thing_in_the_air_next_to_the_hand_is_carried():
    fps = 15.0
    g = np.full(80, 0.06)
    lifted = np.full(80, 0.02)               # the nearest thing stands on the desk ...
    lifted[30:50] = 0.12                     # ... then hangs 12 cm up in the air
    g[30:50] = 0.03                          # 3 cm from the sliver of it the hand leaves visible
    g[40] = 0.05                             # one frame farther: still carried
    assert H.lifted_spans(g, lifted, fps) == [(30, 50)]
    far = g.copy()
    far[30:50] = 0.08                        # the hand 8 cm from a thing in the air: not its hold
    assert H.lifted_spans(far, lifted, fps) == []
    assert H.lifted_spans(g, np.full(80, 0.02), fps) == []   # on the desk: nothing is carried


def test_hidden_edges_are_placed_by_the_hands_dwell():
    fps = 10.0
    pos = np.zeros((60, 3))
    pos[:10, 2] = np.linspace(0.2, 0.0, 10)  # the hand comes down (2 cm a frame) ...
    # ... rests 10-19 on the thing it hides, lifts it 20-39 (carried), sets it down and rests
    # 40-49, then moves off
    pos[20:40, 1] = np.linspace(0.0, 0.6, 20)                    # 0.3 m/s
    pos[40:50, 1] = 0.6
    pos[50:, 1] = 0.6 + np.linspace(0.03, 0.3, 10)
    runs = H.still_runs(pos, fps, 0.15, 0.3)
    assert runs[0][0] in (9, 10, 11) and runs[-1][1] in (49, 50, 51)
    g = np.full(60, 0.06)                    # the gap never sees the hidden thing ...
    g[22:38] = 0.03                          # ... only the sliver in the air
    c, s = H.dwell_edges([(22, 38)], g, pos, fps)[0]
    assert abs(c - 10) <= 1 and abs(s - 50) <= 1
    seen = g.copy()
    seen[22] = seen[37] = 0.005              # edges the gap does see are kept
    assert H.dwell_edges([(22, 38)], seen, pos, fps) == [(22, 38)]


def test_hand_spans_puts_the_rules_together():
    fps = 15.0
    n = 120
    g, lifted, pos = np.full(n, 0.06), np.full(n, 0.01), np.zeros((n, 3))
    g[10:30] = 0.006                         # a side grasp: the band ...
    g[15:25] = -0.003                        # ... around a touch
    g[60:80] = 0.03                          # a carried thing, its edges hidden under a still hand
    lifted[60:80] = 0.1
    pos[:50, 0] = np.linspace(0.0, 1.0, 50)  # moving fast (0.3 m/s) except while resting 50-59
    pos[50:60, 0] = 1.0
    pos[60:, 0] = 1.0 + np.linspace(0.0, 1.2, 60)
    spans = H.hand_spans(g, lifted, pos, fps)
    assert spans[0] == (10, 30)
    assert len(spans) == 2 and abs(spans[1][0] - 50) <= 1 and spans[1][1] == 80
    assert H.hand_spans(g, lifted, None, fps)[1] == (60, 80)
    # a thing in the air that the hand also touches: the touch places the edges, not the
    # approach to it (another hand may carry the thing towards this one)
    lifted[5:30] = 0.2
    g[5:10] = 0.03
    assert H.hand_spans(g, lifted, pos, fps)[0] == (10, 30)
    # a dwell ending more than 0.3 s before the span is not the one it came down in
    assert H.dwell_edges([(62, 80)], g, pos, fps)[0][0] == 50
    assert H.dwell_edges([(66, 80)], g, pos, fps) == [(66, 80)]
