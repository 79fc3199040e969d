"""Named synthetic scenes (`egoloc synth --scene NAME`) and the third-person camera (`--view third`).

Each named scene reproduces one way real footage breaks a search that expects one change of
state between two tracked stretches (docs/formats-synth.md, "Named scenes"):

- `switch`: one hand puts an object back and takes another one with no free frame between (the
  release, the reach and the grasp happen between two frames, as at a low frame rate);
- `handover`: an object passes from one hand to the other (both hold it for a moment);
- `repeated`: 10 FPS with every picture shown twice (a clip whose frames repeat in pairs);
- `lost`: stretches, each over an annotated event, where the detector loses the hand (the
  clip's masks are empty there while the hand is in view);
- `fingertip`: a fingertip touch and a fingertip push that slides an object, without a grasp.

In a named scene the objects are named by colour and shape ("red box", "blue cup"), in colours
far apart (egoloc.colors), and the annotation names them so. The third-person camera stands
across the desk, still, about a metre from the hands, so the hands are small and far; the
person's torso and a back wall are in the picture. It combines with any scene.

A scene's own plan runs on the same Planner and checks as the random recordings (multi.py).
"""
from __future__ import annotations

import colorsys
from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..colors import hue_of
from .geometry import Body, Shape, inv_rigid, rigid, rot_x, rot_z
from .scene import HandState, hand_bodies

VIEWS = ("ego", "third")


@dataclass(frozen=True)
class NamedScene:
    """What `--scene NAME` changes: its plan (None: the random plan of --interactions), its hands,
    its default interactions and frame rate, and what the render does to the pictures."""

    name: str
    about: str
    hand: str = "right"              # the hand mode the scene needs
    interactions: int = 2            # how many interactions it holds (a random plan: the default K)
    fps: float | None = None         # its frame rate unless --fps is given
    repeat: int = 1                  # each picture is shown this many times
    lost: bool = False               # the masks are dropped over stretches that cover events
    plan: Callable | None = None     # (planner, tryout, t, hands, episodes, seed, attempt) -> (t, squeezes)


def _rng(seed: int, attempt: int, salt: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([int(seed), 0x5CE7E, int(attempt), salt]))


# ---------------------------------------------------------------------------------------------
# object names
# ---------------------------------------------------------------------------------------------

NAME_COLORS = ("red", "blue", "yellow", "green", "purple", "orange", "cyan", "pink")
SHAPE_WORDS = {"box": "box", "cylinder": "cup", "ellipsoid": "ball"}


def name_objects(objects, seed: int, attempt: int) -> None:
    """Give each object a colour of its own (the middle hue of a colour word) and the name
    "<colour> <shape>"; the draws are the scene's own, so the layout does not change."""
    rng = _rng(seed, attempt, 1)
    words = [NAME_COLORS[i] for i in rng.permutation(len(NAME_COLORS))]
    for o, w in zip(objects, words):
        o.color = tuple(float(x) for x in colorsys.hsv_to_rgb(hue_of(w), rng.uniform(0.65, 0.85),
                                                               rng.uniform(0.7, 0.9)))
        o.name = f"{w} {SHAPE_WORDS.get(o.shape.kind, 'object')}"


# ---------------------------------------------------------------------------------------------
# plans
# ---------------------------------------------------------------------------------------------

def _episode(pl, tryout, t, episodes, key: int, plan, who: tuple[str, ...], tries: int = 25):
    """Try plan(t0) -> (kind, end, n) up to `tries` times; append the episode; -> its end."""
    from .multi import PlanError

    for k in range(tries):
        got = tryout((0x5C, key, k), plan)
        if got:
            episodes.append((got[0], t, got[1], who))
            return got[1]
    raise PlanError(f"the scene's episode {key} could not be drawn")


def _settle_all(pl, t: float) -> None:
    for tr in pl.tracks.values():   # one thing at a time: the other hand waits too
        tr.until(t)


def _plan_switch(pl, tryout, t, hands, episodes, seed, attempt):
    """Pick an object and put it back, then take the nearest other one without a free frame."""
    h = hands[0]
    box: dict = {}

    def plan(t0):
        box.clear()
        return "switch", switch(pl, h, t0, box), 2

    t1 = _episode(pl, tryout, t, episodes, 1, plan, (h,))
    return t1 + float(_rng(seed, attempt, 2).uniform(0.5, 1.2)), [box["squeeze"]]


def switch(pl, hand: str, t0: float, box: dict) -> float:
    """`hand` takes an object, lifts it, puts it back, lets go and takes the nearest other free
    object, which it then lifts or carries. box["squeeze"] = the plan-time stretch from the
    first object settled back (still held) to the second one closed on, which the clip shows
    between two frames (`squeeze_warp`)."""
    from .multi import REACH_X, Planned, PlanError, flip_pt

    tr = pl.tracks[hand]
    a, _, R, p, G, t_touch = pl.reach_and_take(hand, t0)
    pl.move_held(hand, a, R, p, G, "pick_back", t0)
    t_sq0 = tr.t
    others = [o for o in pl.objects if o is not a and o.held_by(tr.t) is None
              and pl.obj_pose(o, tr.t)[2, 3] <= 1e-6 and REACH_X[0] <= flip_pt(hand, pl.obj_pose(o, tr.t)[:3, 3])[0] <= REACH_X[1]]
    if not others:
        raise PlanError("no second object within reach")
    pa = pl.obj_pose(a, tr.t)[:2, 3]
    b = min(others, key=lambda o: float(np.linalg.norm(pl.obj_pose(o, tr.t)[:2, 3] - pa)))
    Rs, ps = tr.state.rot, tr.state.pos
    tr.go("release", pl.u(0.25, 0.45), HandState(ps, Rs, 0.0))
    t_leave = tr.t
    tr.go("retreat", pl.u(0.2, 0.35), HandState(pl.off(Rs, ps), Rs, 0.1))
    pl.planned.append(Planned(hand, a.name, t_touch, t_leave, "switch_from"))
    Pb = pl.obj_pose(b, tr.t)
    pl.focus.append((tr.t, Pb[:2, 3].copy()))
    Rb, pb, Gb, t_touch_b = pl.take(hand, b, Pb)
    t_sq1 = tr.t
    pl.move_held(hand, b, Rb, pb, Gb, str(pl.rng.choice(["pick_place", "pick_back"])), t0)
    t_leave_b = pl.let_go(hand)
    pl.planned.append(Planned(hand, b.name, t_touch_b, t_leave_b, "switch_to"))
    box["squeeze"] = (t_sq0, t_sq1)
    return tr.t


def _plan_handover(pl, tryout, t, hands, episodes, seed, attempt):
    r = _rng(seed, attempt, 3)
    giver = str(r.choice(["right", "left"]))
    taker = "left" if giver == "right" else "right"
    t1 = _episode(pl, tryout, t, episodes, 1, lambda t0: ("handover", pl.handover(giver, taker, t0), 2),
                  (giver, taker))
    return t1 + float(r.uniform(0.5, 1.2)), []


def _plan_fingertip(pl, tryout, t, hands, episodes, seed, attempt):
    """A fingertip touch, an idle stretch, then a fingertip push."""
    h = hands[0]
    r = _rng(seed, attempt, 4)
    t1 = _episode(pl, tryout, t, episodes, 1, lambda t0: ("touch", fingertip(pl, h, t0, push=False), 1), (h,))
    t = t1 + float(r.uniform(0.5, 1.0))
    _settle_all(pl, t)
    t2 = _episode(pl, tryout, t, episodes, 2, lambda t0: ("push", fingertip(pl, h, t0, push=True), 1), (h,))
    return t2 + float(r.uniform(0.5, 1.2)), []


FINGERTIP_GAP_M = 0.001      # how far the fingertip stays from the surface while it touches (contact is 3 mm)


def _hand_world(pl, hand: str, R: np.ndarray, p: np.ndarray) -> list[Body]:
    from dataclasses import replace

    from .multi import REST_GRIP, flip

    return [replace(b, pose=flip(hand, b.pose)) for b in hand_bodies(pl.hm, rigid(R, p), 0.0, REST_GRIP)]


def fingertip(pl, hand: str, t0: float, push: bool) -> float:
    """The open hand, fingers straight and tilted down, moves its fingertips to an object's near
    side until they touch it (FINGERTIP_GAP_M), rests there (a touch) or slides the object 2-4 cm
    along the desk (a push), and withdraws; the hand never closes."""
    from .multi import REST_GRIP, Hold, Planned, PlanError, flip, flip_pt

    tr = pl.tracks[hand]
    tr.until(t0)
    o = pl.pick_free(hand, t0, "nothing to touch")
    Pw = pl.obj_pose(o, t0)
    P = flip(hand, Pw)
    c = P[:3, 3]
    home = pl.home[hand]
    head = float(np.arctan2(-(c[0] - home[0]), c[1] - home[1])) + pl.u(-0.1, 0.1)
    pitch = pl.u(0.12, 0.3)
    R = rot_z(head) @ rot_x(-pitch)
    fwd = rot_z(head) @ np.array([0.0, 1.0, 0.0])
    tip_h = pl.u(0.3, 0.5) * o.shape.height
    far = o.radius + 0.2
    start = c - far * fwd + np.array([0.0, 0.0, max(tip_h, 0.03) + 0.11 * np.sin(pitch)])
    dist = pl.dist[o.name]

    def gap(s: float) -> float:
        return dist.between(_hand_world(pl, hand, R, start + s * fwd), Pw)

    lo, hi = 0.0, far
    if gap(lo) <= FINGERTIP_GAP_M or gap(hi) > FINGERTIP_GAP_M:
        raise PlanError("no fingertip approach")
    for _ in range(18):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if gap(mid) > FINGERTIP_GAP_M else (lo, mid)
    p_touch = start + lo * fwd
    pre = p_touch - pl.u(0.04, 0.06) * fwd + np.array([0.0, 0.0, pl.u(0.005, 0.015)])
    pl.focus.append((t0, flip_pt(hand, c)[:2].copy()))
    tr.go("reach", pl.reach_time(tr.state.pos, pre), HandState(pre, R, 0.0), lift=pl.u(0.03, 0.06), grip=REST_GRIP)
    tr.go("approach", pl.u(0.4, 0.6), HandState(p_touch, R, 0.0))
    t_touch = tr.t
    if push:
        G = inv_rigid(rigid(R, p_touch)) @ P
        t_push = tr.t
        tr.go("push", pl.u(0.5, 0.8), HandState(p_touch + pl.u(0.02, 0.04) * fwd, R, 0.0))
        o.holds.append(Hold(hand, t_push, tr.t, G))
        tr.go("rest", pl.u(0.15, 0.3))
    else:
        tr.go("touch", pl.u(0.5, 0.9))
    t_leave = tr.t
    tr.go("retreat", pl.u(0.25, 0.4), HandState(tr.state.pos - pl.u(0.04, 0.06) * fwd + np.array([0, 0, 0.015]),
                                                  R, 0.05))
    rest = pl.rest_state(hand)
    tr.go("withdraw", pl.reach_time(tr.state.pos, rest.pos), rest, lift=pl.u(0.02, 0.05), grip=REST_GRIP)
    pl.planned.append(Planned(hand, o.name, t_touch, t_leave, "push" if push else "touch"))
    return tr.t


# ---------------------------------------------------------------------------------------------
# the table
# ---------------------------------------------------------------------------------------------

SCENES: dict[str, NamedScene] = {s.name: s for s in (
    NamedScene("switch", "one hand puts an object back and takes another with no free frame between",
               plan=_plan_switch),
    NamedScene("handover", "an object passes from one hand to the other", hand="both", plan=_plan_handover),
    NamedScene("repeated", "10 FPS, every picture shown twice", fps=10.0, repeat=2),
    NamedScene("lost", "the detector loses the hand over stretches that cover events", lost=True),
    NamedScene("fingertip", "a fingertip touch and a fingertip push, no grasp", plan=_plan_fingertip),
)}


@dataclass(frozen=True)
class Staging:
    """What the recording generator (multi.make_multi_scene) takes from a named scene and a view:
    the hooks it calls, so that it does not depend on this module."""

    scene: str | None = None
    view: str = "ego"

    @property
    def plan(self):
        return scene_plan(self.scene)

    @staticmethod
    def name_objects(objects, seed: int, attempt: int) -> None:
        name_objects(objects, seed, attempt)

    @staticmethod
    def squeeze_warp(warp, squeezes, fps: float):
        return squeeze_warp(warp, squeezes, fps)

    @staticmethod
    def third_person(seed: int, attempt: int):
        return third_person(seed, attempt)


def staging(scene: str | None = None, view: str = "ego") -> Staging | None:
    """The Staging of a scene name and a view; None for the random plan seen from the head."""
    if view not in VIEWS:
        raise ValueError(f"view must be one of {', '.join(VIEWS)} (got {view!r})")
    named(scene)
    return None if scene is None and view == "ego" else Staging(scene, view)


def named(scene: str | None) -> NamedScene | None:
    if scene is None:
        return None
    try:
        return SCENES[scene]
    except KeyError:
        raise ValueError(f"scene must be one of {', '.join(SCENES)} (got {scene!r})") from None


def scene_plan(scene: str | None):
    """The named scene's own plan, None for a scene on the random plan."""
    s = named(scene)
    return None if s is None else s.plan


# ---------------------------------------------------------------------------------------------
# the clip clock: a stretch of the plan between two frames
# ---------------------------------------------------------------------------------------------

def squeeze_warp(warp, squeezes, fps: float):
    """`warp` with each plan stretch (a, b) in `squeezes` shown in half a frame interval that
    starts a quarter interval after a frame: no frame falls inside it, so the frame before it
    shows the plan at a and the frame after it the plan at b or later. Later clip times move
    earlier by what the stretch took."""
    from .multi import TimeWarp

    ck, pk = list(warp.clip_knots), list(warp.plan_knots)
    for a, b in sorted(squeezes):
        ca, cb = float(np.interp(a, pk, ck)), float(np.interp(b, pk, ck))
        start = (np.floor(ca * fps) + 0.25) / fps
        end = start + 0.5 / fps
        shift = end - cb
        before = [(c, p) for c, p in zip(ck, pk) if p < a and c < start - 1e-9]
        after = [(c + shift, p) for c, p in zip(ck, pk) if p > b]
        knots = before + [(start, a), (end, b)] + after
        ck, pk = [c for c, _ in knots], [p for _, p in knots]
    return TimeWarp(tuple(ck), tuple(pk))


def repeated_times(n: int, fps: float, repeat: int) -> np.ndarray:
    """Frame times when each picture is shown `repeat` times: frames k*repeat .. k*repeat+repeat-1
    show the moment k*repeat/fps."""
    i = np.arange(n)
    return (i // repeat * repeat) / float(fps)


def lost_frames(events: list[dict], n: int, fps: float, seed: int) -> np.ndarray:
    """(n,) bool: the frames whose masks the detector 'lost': per interaction, one stretch of
    0.8-1.6 s that covers its contact or its separation (which one alternates, from a random
    first), starting 20-80 % of its length before that event."""
    r = np.random.default_rng(np.random.SeedSequence([int(seed), 0x1057]))
    out = np.zeros(n, bool)
    which = int(r.integers(2))
    for k, e in enumerate(events):
        f = e["contact_frame"] if (k + which) % 2 == 0 else e["separation_frame"]
        length = max(2, int(round(r.uniform(0.8, 1.6) * fps)))
        a = max(0, f - int(round(r.uniform(0.2, 0.8) * length)))
        out[a:min(n, a + length)] = True
    return out


# ---------------------------------------------------------------------------------------------
# the third-person camera
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class StaticCamera:
    """A camera on a stand: the same pose at every time (world_from_cam as CameraPath's)."""

    pose: np.ndarray

    def world_from_cam(self, t: float, target_pos: np.ndarray) -> np.ndarray:
        return self.pose


def look_at(pos: np.ndarray, at: np.ndarray) -> np.ndarray:
    """world_from_cam of an OpenCV camera (x right, y down, z forward) at `pos` looking at `at`."""
    f = at - pos
    f = f / np.linalg.norm(f)
    x = np.cross(f, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(f, x)
    return rigid(np.stack([x, y, f], axis=1), pos)


def third_person(seed: int, attempt: int) -> tuple[StaticCamera, list[Body]]:
    """The camera across the desk (1.0-1.15 m in front of the person, 0.55-0.75 m above the desk,
    a little to one side) looking at the hands' workspace, and what it sees behind them: the
    person's torso and a wall behind the person."""
    r = _rng(seed, attempt, 5)
    pos = np.array([r.uniform(-0.25, 0.25), r.uniform(1.0, 1.15), r.uniform(0.55, 0.75)])
    at = np.array([r.uniform(-0.05, 0.05), r.uniform(0.12, 0.22), r.uniform(0.0, 0.05)])
    shirt = tuple(float(x) for x in colorsys.hsv_to_rgb(r.random(), r.uniform(0.2, 0.6), r.uniform(0.35, 0.75)))
    back = tuple(float(x) for x in colorsys.hsv_to_rgb(r.random(), r.uniform(0.0, 0.2), r.uniform(0.6, 0.85)))
    person = [Body("torso", Shape("box", (0.42, 0.22, 0.62)), rigid(None, (0.0, -0.48, -0.1)), shirt, "room"),
              Body("wall_back", Shape("box", (6.0, 0.02, 3.0)), rigid(None, (0.0, -1.4, -0.75)), back, "room")]
    return StaticCamera(look_at(pos, at)), person
