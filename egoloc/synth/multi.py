"""Recordings with several interactions, by one hand or both: a plan of episodes on a shared desk.

Each hand is planned in its own "hand space": the world itself for the right hand, the world
mirrored in x (MIRROR) for the left one, so one set of right-hand grasp and motion rules serves
both (the primitives are symmetric in x, so a mirrored pose draws the mirrored shape).

An episode is one of: a pick by one hand (pick and place, pick and put back, lift and hold), a
handover (one hand picks, the other takes it in the air and places it: two interactions), a hold
while the other hand acts (two interactions), or a slow motion that is no contact (hovering over
an object, resting the hand on the desk beside it, pointing at it). Episodes are drawn one after
another with idle stretches between them; each is checked for penetrations and unplanned touches
before the next is drawn, and redrawn from its own random stream if it fails.

Everything is planned on a "plan clock"; a clip of a requested duration stretches or shrinks only
the idle stretches (`TimeWarp`), so the motions keep their natural speed.

Named scenes and the third-person camera (egoloc.synth.scenes) come in as a `Staging`: its own
plan on the same Planner and checks, its object names, a stretch of the plan shown between two
frames, and a still camera.
"""
from __future__ import annotations

import bisect
import colorsys
from dataclasses import dataclass, field, replace

import numpy as np

from .contact import TargetDistance, surface_points
from .geometry import Body, Shape, apply, inv_rigid, rigid, rot_x, rot_z
from .scene import (CLUTTER_OBJECTS, EGO_LEVELS, LIFELIKE_SLEEVE_FROM_M, CameraPath, Grip, HandModel, HandState,
                    Lighting, Segment, _color, _random_shape, _seg_dist, grasp_geometry, hand_bodies, min_jerk)

HANDS = ("right", "left")
HAND_MODES = ("right", "left", "both")
MIRROR = np.diag([-1.0, 1.0, 1.0, 1.0])
REST_GRIP = Grip(np.radians(55), np.radians(25), np.radians(20), 0.0)
REACH_X = (-0.08, 0.13)   # hand space: objects a hand picks lie left of its resting place, not straight ahead
GAP_M = 0.07    # between objects on the desk: room for a hand to open between them
CLEAR_M = 0.005            # a hand that is not meant to touch an object stays this far from it


def flip(hand: str, T: np.ndarray) -> np.ndarray:
    """world <-> hand space (its own inverse)."""
    return T if hand == "right" else MIRROR @ T @ MIRROR


def flip_pt(hand: str, p: np.ndarray) -> np.ndarray:
    return p if hand == "right" else p * np.array([-1.0, 1.0, 1.0])


# ---------------------------------------------------------------------------------------------
# hand and object tracks
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Move:
    """A segment of one hand's motion (hand space) with its grip targets interpolated alongside."""

    seg: Segment
    grip_a: Grip
    grip_b: Grip

    def at(self, t: float) -> tuple[HandState, Grip]:
        s0 = self.seg
        u = 0.0 if s0.t1 <= s0.t0 else (t - s0.t0) / (s0.t1 - s0.t0)
        s = float(min_jerk(u))
        g = Grip(*((1 - s) * a + s * b for a, b in zip(
            (self.grip_a.finger1, self.grip_a.finger2, self.grip_a.thumb, self.grip_a.thumb_root_y),
            (self.grip_b.finger1, self.grip_b.finger2, self.grip_b.thumb, self.grip_b.thumb_root_y))))
        return s0.at(t), g


@dataclass
class HandTrack:
    """One hand's motion as a chain of moves from t=0; it pauses after its last move."""

    hand: str
    state: HandState
    grip: Grip
    moves: list[Move] = field(default_factory=list)
    t: float = 0.0

    def go(self, name: str, dur: float, to: HandState | None = None, lift: float = 0.0,
           grip: Grip | None = None) -> None:
        to = self.state if to is None else to
        g = self.grip if grip is None else grip
        self.moves.append(Move(Segment(self.t, self.t + dur, self.state, to, lift, name), self.grip, g))
        self.t += dur
        self.state, self.grip = to, g

    def until(self, t: float, name: str = "idle") -> None:
        if t > self.t + 1e-9:
            self.go(name, t - self.t)

    def at(self, t: float) -> tuple[HandState, Grip]:
        if not self.moves or t >= self.t:
            return self.state, self.grip
        k = bisect.bisect_right([m.seg.t1 for m in self.moves], t)
        return self.moves[min(k, len(self.moves) - 1)].at(t)

    def H(self, t: float) -> np.ndarray:
        """hand-space pose of the hand frame at t."""
        s, _ = self.at(t)
        return rigid(s.rot, s.pos)

    def snapshot(self):
        return (len(self.moves), self.t, self.state, self.grip)

    def restore(self, snap) -> None:
        n, self.t, self.state, self.grip = snap
        del self.moves[n:]


@dataclass(frozen=True)
class Hold:
    hand: str
    t0: float              # the object starts moving with the hand
    t1: float              # it is put down (or handed over); it stays where it is until the next hold
    G: np.ndarray          # hand-space grasp_from_object: object (hand space) = H(t) @ G


@dataclass
class ObjectTrack:
    name: str
    shape: Shape
    pose0: np.ndarray      # world_from_shape at rest, before any hold
    color: tuple[float, float, float]
    holds: list[Hold] = field(default_factory=list)

    @property
    def radius(self) -> float:
        w, d, _ = self.shape.size
        return float(np.hypot(w, d) / 2) if self.shape.kind == "box" else float(max(w, d))

    def pose(self, t: float, tracks: dict[str, HandTrack]) -> np.ndarray:
        pose = self.pose0
        for h in self.holds:
            if t < h.t0:
                break
            pose = flip(h.hand, tracks[h.hand].H(min(t, h.t1)) @ h.G)
        return pose

    def held_by(self, t: float) -> str | None:
        for h in self.holds:
            if h.t0 <= t <= h.t1:
                return h.hand
        return None


@dataclass(frozen=True)
class Planned:
    """A planned contact of a hand with an object (plan clock): touch at about t_touch, leave at about
    t_leave; the geometry decides the exact frames."""

    hand: str
    obj: str
    t_touch: float
    t_leave: float
    kind: str


@dataclass(frozen=True)
class TimeWarp:
    """clip time -> plan time, piecewise linear: slope 1 inside episodes, `gap_scale` in idle gaps."""

    clip_knots: tuple[float, ...]
    plan_knots: tuple[float, ...]

    def __call__(self, t: float) -> float:
        return float(np.interp(t, self.clip_knots, self.plan_knots))


# ---------------------------------------------------------------------------------------------
# the scene
# ---------------------------------------------------------------------------------------------

@dataclass
class MultiScene:
    seed: int
    hand_mode: str
    ego_motion: str
    duration: float                    # clip seconds
    room: list[Body]
    objects: list[ObjectTrack]
    hand: HandModel
    tracks: dict[str, HandTrack]       # the hands in the scene (hand space)
    planned: list[Planned]
    episodes: list[tuple[str, float, float, tuple[str, ...]]]   # (kind, t0, t1, hands) on the plan clock
    focus: list[tuple[float, np.ndarray]]      # (plan time, world xy) the gaze turns toward
    warp: TimeWarp
    camera: CameraPath
    lighting: Lighting
    meta: dict = field(default_factory=dict)

    @property
    def hands(self) -> list[str]:
        return [h for h in HANDS if h in self.tracks]

    def plan_time(self, t: float) -> float:
        return self.warp(t)

    def hand_bodies_of(self, hand: str, t: float) -> list[Body]:
        """World bodies of one hand at clip time t."""
        return self._hand_bodies_plan(hand, self.plan_time(t))

    def _hand_bodies_plan(self, hand: str, tp: float) -> list[Body]:
        s, g = self.tracks[hand].at(tp)
        bodies = hand_bodies(self.hand, rigid(s.rot, s.pos), s.closure, g)
        return [replace(b, pose=flip(hand, b.pose), owner=hand) for b in bodies]

    def object_pose(self, i: int, t: float) -> np.ndarray:
        return self.objects[i].pose(self.plan_time(t), self.tracks)

    def _focus_at(self, tp: float) -> np.ndarray:
        ts = [f[0] for f in self.focus]
        k = bisect.bisect_right(ts, tp)
        if k == 0:
            return self.focus[0][1]
        if k == len(ts):
            return self.focus[-1][1]
        (ta, a), (tb, b) = self.focus[k - 1], self.focus[k]
        s = float(min_jerk((tp - ta) / max(tb - ta, 1e-6)))
        return (1 - s) * a + s * b

    def world_from_cam(self, t: float) -> np.ndarray:
        f = self._focus_at(self.plan_time(t))
        return self.camera.world_from_cam(t, np.array([f[0], f[1], 0.0]))

    def bodies(self, t: float) -> list[Body]:
        tp = self.plan_time(t)
        out = list(self.room)
        out += [Body(o.name, o.shape, o.pose(tp, self.tracks), o.color, "object") for o in self.objects]
        for h in self.hands:
            out += self._hand_bodies_plan(h, tp)
        return out


# ---------------------------------------------------------------------------------------------
# planning
# ---------------------------------------------------------------------------------------------

HAND_REACH_M = 0.14   # no hand surface point is farther than this from the hand frame's origin


def reach_bound(origin: np.ndarray, o: ObjectTrack, P: np.ndarray) -> float:
    """A lower bound of the distance between a hand whose frame origin is at `origin` (world) and
    object o posed at P: the hand's reach against the object's bounding sphere."""
    half = o.shape.height / 2
    c = P[:3, 3] + P[:3, 2] * half
    return float(np.linalg.norm(origin - c)) - HAND_REACH_M - float(np.hypot(o.radius, half))


class PlanError(Exception):
    """An episode draw that is not physically plausible (redrawn)."""


class DurationTooShort(ValueError):
    """The requested duration cannot hold the requested interactions."""


class Planner:
    def __init__(self, rng: np.random.Generator, hm: HandModel, objects: list[ObjectTrack], hands: list[str]):
        self.rng = rng
        self.hm = hm
        self.objects = objects
        self.tracks: dict[str, HandTrack] = {}
        self.home: dict[str, np.ndarray] = {}
        for h in hands:
            home = np.array([rng.uniform(0.18, 0.27), rng.uniform(0.02, 0.10), rng.uniform(0.05, 0.10)])
            self.home[h] = home
            self.tracks[h] = HandTrack(h, HandState(home, self._rest_rot(), 0.2), REST_GRIP)
        self.planned: list[Planned] = []
        self.focus: list[tuple[float, np.ndarray]] = []
        self.dist = {o.name: TargetDistance(o.shape) for o in objects}

    # ---- small draws ----------------------------------------------------------------------
    def u(self, a: float, b: float) -> float:
        return float(self.rng.uniform(a, b))

    def _rest_rot(self) -> np.ndarray:
        return rot_z(self.u(0.1, 0.6)) @ rot_x(self.u(-0.45, -0.15))

    def rest_state(self, hand: str) -> HandState:
        p = self.home[hand] + np.array([self.u(-0.03, 0.03), self.u(-0.02, 0.02), self.u(-0.015, 0.015)])
        return HandState(p, self._rest_rot(), 0.2)

    def reach_time(self, a: np.ndarray, b: np.ndarray) -> float:
        return float(np.clip(0.45 + 1.6 * np.linalg.norm(a - b), 0.55, 1.3)) * self.u(0.9, 1.1)

    # ---- objects --------------------------------------------------------------------------
    def obj_pose(self, o: ObjectTrack, t: float) -> np.ndarray:
        return o.pose(t, self.tracks)

    def free(self, hand: str, t: float) -> list[ObjectTrack]:
        """Objects at rest on the desk on this hand's side at time t that the hand can reach
        without sweeping over another object."""
        at = flip_pt(hand, self.tracks[hand].at(t)[0].pos)
        out = []
        for o in self.objects:
            if o.held_by(t) is not None:
                continue
            P = self.obj_pose(o, t)
            if P[2, 3] > 1e-6:    # in the air (put down later by a hand that is holding it)
                continue
            if not REACH_X[0] <= flip_pt(hand, P[:3, 3])[0] <= REACH_X[1]:
                continue
            if self.path_clear(at, P[:3, 3], t, (o.name,), 0.05):
                out.append(o)
        return out

    def pick_free(self, hand: str, t: float, why: str) -> ObjectTrack:
        """A random free object for this hand at t (any of them, unlike `choose`); `why` names the
        motion in the planning error when none is free."""
        cand = self.free(hand, t)
        if not cand:
            raise PlanError(why)
        return cand[int(self.rng.integers(len(cand)))]

    def choose(self, hand: str, t: float) -> ObjectTrack:
        """A random free object for this hand, another one than it last handled where it can."""
        cand = self.free(hand, t)
        if not cand:
            raise PlanError(f"no object within reach of the {hand} hand")
        last = [p.obj for p in self.planned if p.hand == hand][-1:]
        fresh = [o for o in cand if o.name not in last]
        cand = fresh or cand
        return cand[int(self.rng.integers(len(cand)))]

    def path_clear(self, a: np.ndarray, b: np.ndarray, t: float, skip: tuple[str, ...], margin: float) -> bool:
        """No object at rest at time t (other than `skip`) within `margin` of the xy segment a-b."""
        for q in self.objects:
            if q.name in skip:
                continue
            qp = self.obj_pose(q, t)[:3, 3]
            if _seg_dist(qp[:2], a[:2], b[:2]) < q.radius + margin:
                return False
        return True

    def place_spot(self, hand: str, o: ObjectTrack, t: float, others_t: float) -> np.ndarray:
        """A free desk spot (world) on this hand's side for o, away from every other object's
        position now, at `others_t` and where it started (a lifted object goes back there)."""
        cur = self.obj_pose(o, t)[:3, 3]
        for _ in range(60):
            p = flip_pt(hand, np.array([self.u(*REACH_X), self.u(0.22, 0.46), 0.0]))
            if not 0.06 <= np.linalg.norm(p[:2] - cur[:2]) <= 0.30:
                continue
            ok = cur[2] > 0.01 or self.path_clear(cur, p, t, (o.name,), o.radius + 0.02)   # from the air: over them
            for q in self.objects:
                if q is o:
                    continue
                starts = [q.pose0] + [self.obj_pose(q, hd.t0) for hd in q.holds]
                if any(np.linalg.norm(p[:2] - P[:2, 3]) < o.radius + q.radius + GAP_M for P in starts):
                    ok = False
                for tt in (t, others_t):
                    qp = self.obj_pose(q, tt)[:3, 3]
                    if np.linalg.norm(p[:2] - qp[:2]) < o.radius + q.radius + GAP_M:
                        ok = False
            if ok:
                return p
        raise PlanError("no free place on the desk")

    # ---- grasps ---------------------------------------------------------------------------
    def grasp(self, hand: str, P_world: np.ndarray, shape: Shape, side: bool | None = None):
        """(rotation, position, grip, grasp_from_object) in hand space for an upright object."""
        P = flip(hand, P_world)
        yaw = float(np.arctan2(P[1, 0], P[0, 0]))
        center = np.radians(-5)
        turned = False
        if shape.kind == "box":
            k = int(np.round((center - yaw) / (np.pi / 2)))
            psi = yaw + k * np.pi / 2
            turned = k % 2 == 1
        else:
            psi = self.u(np.radians(-25), np.radians(15))
        side = bool(self.rng.random() < 0.75) if side is None else side
        R, p, grip = grasp_geometry(self.hm, shape, P[:3, 3], psi, side, turned)
        G = inv_rigid(rigid(R, p)) @ P
        return R, p, grip, G, side

    def pre(self, R: np.ndarray, p: np.ndarray, side: bool) -> np.ndarray:
        return p + R @ np.array([0.0, -self.u(0.02, 0.05), self.u(0.04, 0.07)]) \
            + np.array([0, 0, self.u(0.0, 0.02) if side else 0.0])

    def off(self, R: np.ndarray, p: np.ndarray) -> np.ndarray:
        return p + R @ np.array([0.0, -self.u(0.0, 0.015), self.u(0.04, 0.06)]) + np.array([0, 0, self.u(0.0, 0.02)])

    # ---- episode pieces (each appends to the hand's track) ----------------------------------
    def take(self, hand: str, o: ObjectTrack, P_world: np.ndarray, side: bool | None = None):
        """Reach, approach and close the hand on o (posed at P_world); returns the grasp and the
        time of the touch."""
        tr = self.tracks[hand]
        R, p, grip, G, side = self.grasp(hand, P_world, o.shape, side)
        pp = self.pre(R, p, side)
        tr.go("reach", self.reach_time(tr.state.pos, pp), HandState(pp, R, 0.0), lift=self.u(0.05, 0.09), grip=grip)
        tr.go("hover", self.u(0.0, 0.25))
        tr.go("approach", self.u(0.35, 0.6), HandState(p, R, 0.0))
        t_touch = tr.t
        tr.go("grasp", self.u(0.15, 0.3), HandState(p, R, 1.0))
        return R, p, G, t_touch

    def let_go(self, hand: str) -> float:
        """Open the hand, back off and return to rest; returns the time the hand starts backing off."""
        tr = self.tracks[hand]
        R, p = tr.state.rot, tr.state.pos
        tr.go("release", self.u(0.25, 0.45), HandState(p, R, 0.0))
        t_leave = tr.t
        tr.go("retreat", self.u(0.2, 0.35), HandState(self.off(R, p), R, 0.1))
        rest = self.rest_state(hand)
        tr.go("withdraw", self.reach_time(tr.state.pos, rest.pos), rest, lift=self.u(0.03, 0.06), grip=REST_GRIP)
        return t_leave

    def carry_to(self, hand: str, G: np.ndarray, dest_world: np.ndarray, R: np.ndarray) -> None:
        """Carry the held object (grasp G) so that its base centre lands on dest_world."""
        tr = self.tracks[hand]
        dest = flip_pt(hand, dest_world)
        p_place = dest - (rigid(R, np.zeros(3)) @ G)[:3, 3]
        above = p_place + np.array([0, 0, self.u(0.02, 0.035)])
        tr.go("carry", self.u(0.5, 0.9), HandState(above, R, 1.0), lift=self.u(0.05, 0.1))
        tr.go("place", self.u(0.25, 0.45), HandState(p_place, R, 1.0))

    # ---- episodes -------------------------------------------------------------------------
    def reach_and_take(self, hand: str, t0: float):
        """The opening of every episode that grasps: from t0, `hand` picks an object, reaches it
        and closes on it; returns (object, its pose at t0, hand rotation, hand position, grasp,
        touch time)."""
        self.tracks[hand].until(t0)
        o = self.choose(hand, t0)
        P0 = self.obj_pose(o, t0)
        self.focus.append((t0, P0[:2, 3].copy()))
        R, p, G, t_touch = self.take(hand, o, P0)
        return o, P0, R, p, G, t_touch

    def pick(self, hand: str, t0: float, kind: str) -> tuple[ObjectTrack, float]:
        """pick_place | pick_back | lift_hold by one hand, starting at t0; returns the object and
        the time its lift ends (where a hold begins)."""
        tr = self.tracks[hand]
        o, _, R, p, G, t_touch = self.reach_and_take(hand, t0)
        self.move_held(hand, o, R, p, G, kind, t0)
        t_leave = self.let_go(hand)
        self.planned.append(Planned(hand, o.name, t_touch, t_leave, kind))
        return o, tr.t

    def move_held(self, hand: str, o: ObjectTrack, R: np.ndarray, p: np.ndarray, G: np.ndarray, kind: str,
                  t0: float) -> None:
        """What a hand that has just closed on o does with it (pick_place: carry it elsewhere;
        pick_back, lift_hold: lift, hold, put it back), until it has settled; `t0` is when the
        episode began."""
        tr = self.tracks[hand]
        tr.go("hold", self.u(0.05, 0.45))
        t_lift = tr.t
        if kind == "pick_place":
            dest = self.place_spot(hand, o, t0, t0 + 4.0)
            self.carry_to(hand, G, dest, R)
        else:
            up = p + np.array([self.u(-0.03, 0.03), self.u(-0.06, -0.01), self.u(0.06, 0.12)])
            Rup = rot_z(self.u(-0.35, 0.35)) @ R
            tr.go("lift", self.u(0.45, 0.75), HandState(up, Rup, 1.0))
            tr.go("hold", self.u(0.3, 0.9) if kind == "pick_back" else self.u(1.0, 2.2))
            self.lower_back(hand, p, R)
        o.holds.append(Hold(hand, t_lift, tr.t, G))
        tr.go("settle", self.u(0.05, 0.35))

    def lower_back(self, hand: str, p: np.ndarray, R: np.ndarray) -> None:
        tr = self.tracks[hand]
        tr.go("lower", self.u(0.45, 0.7), HandState(p + np.array([0, 0, self.u(0.015, 0.03)]), R, 1.0))
        tr.go("place", self.u(0.2, 0.35), HandState(p, R, 1.0))

    def hold_while_other_acts(self, hand: str, other: str, t0: float) -> float:
        """`hand` lifts an object and holds it while `other` picks and places another one."""
        tr = self.tracks[hand]
        o, P0, R, p, G, t_touch = self.reach_and_take(hand, t0)
        tr.go("hold", self.u(0.05, 0.3))
        t_lift = tr.t
        o.holds.append(Hold(hand, t_lift, np.inf, G))   # held until further notice: the other hand leaves it
        up = p + np.array([self.u(-0.03, 0.0), self.u(-0.08, -0.03), self.u(0.08, 0.14)])
        tr.go("lift", self.u(0.45, 0.75), HandState(up, R, 1.0))
        t_other = tr.t + self.u(-0.3, 0.4)
        _, t_end = self.pick(other, t_other, str(self.rng.choice(["pick_place", "pick_back"])))
        tr.until(max(tr.t, t_end - self.u(0.8, 1.5)), "hold")
        self.focus.append((tr.t, P0[:2, 3].copy()))
        self.lower_back(hand, p, R)
        o.holds[-1] = Hold(hand, t_lift, tr.t, G)
        tr.go("settle", self.u(0.05, 0.3))
        t_leave = self.let_go(hand)
        self.planned.append(Planned(hand, o.name, t_touch, t_leave, "lift_hold"))
        return max(tr.t, self.tracks[other].t)

    def handover(self, giver: str, taker: str, t0: float) -> float:
        """`giver` picks an object, lifts it to the middle, `taker` takes it and places it on its side."""
        ga, tk = self.tracks[giver], self.tracks[taker]
        ga.until(t0)
        o = self.choose(giver, t0)
        P0 = self.obj_pose(o, t0)
        self.focus.append((t0, P0[:2, 3].copy()))
        R, p, G, t_touch = self.take(giver, o, P0, side=True)
        ga.go("hold", self.u(0.05, 0.3))
        t_lift = ga.t
        mid = np.array([self.u(-0.03, 0.03), self.u(0.12, 0.17), self.u(0.13, 0.18)])   # object base, world
        shift = flip_pt(giver, mid) - flip(giver, P0)[:3, 3]
        ga.go("carry", self.u(0.6, 0.95), HandState(p + shift, R, 1.0), lift=self.u(0.02, 0.05))
        t_mid = ga.t
        o.holds.append(Hold(giver, t_lift, t_mid, G))
        self.focus.append((t_mid, mid[:2].copy()))
        P_mid = self.obj_pose(o, t_mid)
        # the taker reaches so that it arrives just after the object has stopped
        Rt, pt, gt, Gt, _ = self.grasp(taker, P_mid, o.shape, side=True)
        pp = self.pre(Rt, pt, True)
        d_reach = self.reach_time(tk.state.pos, pp)
        tk.until(max(tk.t, t_mid - d_reach + self.u(0.1, 0.3)))
        tk.go("reach", d_reach, HandState(pp, Rt, 0.0), lift=self.u(0.02, 0.05), grip=gt)
        tk.go("approach", self.u(0.35, 0.55), HandState(pt, Rt, 0.0))
        t_touch_t = tk.t
        tk.go("grasp", self.u(0.15, 0.3), HandState(pt, Rt, 1.0))
        ga.until(tk.t + self.u(0.05, 0.2), "pass")
        t_leave_g = self.let_go(giver)
        self.planned.append(Planned(giver, o.name, t_touch, t_leave_g, "handover_give"))
        tk.until(t_leave_g + self.u(0.25, 0.45), "hold")
        t_lift_t = tk.t
        dest = self.place_spot(taker, o, t_lift_t, t_lift_t + 3.0)
        self.focus.append((t_lift_t, dest[:2].copy()))
        self.carry_to(taker, Gt, dest, Rt)
        o.holds.append(Hold(taker, t_lift_t, tk.t, Gt))
        tk.go("settle", self.u(0.05, 0.3))
        t_leave_t = self.let_go(taker)
        self.planned.append(Planned(taker, o.name, t_touch_t, t_leave_t, "handover_take"))
        return max(ga.t, tk.t)

    def gesture(self, hand: str, t0: float, kind: str) -> float:
        """A slow motion near an object that is no contact: hover | rest_beside | point."""
        tr = self.tracks[hand]
        tr.until(t0)
        o = self.pick_free(hand, t0, "nothing to gesture at")
        P = flip(hand, self.obj_pose(o, t0))
        c = P[:3, 3]
        top = o.shape.height
        self.focus.append((t0, flip_pt(hand, c)[:2].copy()))
        if kind == "hover":
            R = rot_z(self.u(-0.3, 0.3)) @ rot_x(self.u(-0.15, 0.1))
            H0 = HandState(c + np.array([self.u(-0.02, 0.02), self.u(-0.07, -0.03), top + self.u(0.06, 0.09)]), R, 0.1)
            H1 = HandState(H0.pos + np.array([self.u(-0.02, 0.02), self.u(-0.015, 0.015), self.u(-0.01, 0.01)]), R, 0.15)
        elif kind == "rest_beside":
            R = rot_z(self.u(-0.2, 0.3)) @ rot_x(self.u(-0.08, 0.05))
            p = c + np.array([o.radius + self.u(0.07, 0.10), self.u(-0.09, -0.05), 0.0])
            p[2] = self._desk_height(p, R, 0.15)
            H0 = HandState(p, R, 0.15)
            H1 = HandState(p + np.array([self.u(-0.005, 0.005), self.u(-0.005, 0.005), 0.0]), R, 0.2)
        else:  # point: the fingers aimed at the object from in front of it and above
            head = np.arctan2(-(c[0] - self.home[hand][0]), c[1] - self.home[hand][1])
            R = rot_z(float(head) + self.u(-0.1, 0.1)) @ rot_x(-self.u(0.15, 0.35))
            far = o.radius + self.u(0.13, 0.17)
            p = c + rot_z(float(head)) @ np.array([0.0, -far, 0.0]) + np.array([0, 0, top + self.u(0.03, 0.06)])
            H0 = HandState(p, R, 0.5)
            H1 = HandState(p + np.array([0, self.u(0.005, 0.015), self.u(-0.005, 0.005)]), R, 0.55)
        tr.go("reach", self.reach_time(tr.state.pos, H0.pos) * self.u(1.1, 1.4), H0, lift=self.u(0.02, 0.05))
        tr.go(kind, self.u(0.5, 1.3), H1)
        rest = self.rest_state(hand)
        tr.go("withdraw", self.reach_time(tr.state.pos, rest.pos) * self.u(1.0, 1.3), rest, lift=self.u(0.01, 0.04),
              grip=REST_GRIP)
        return tr.t

    def _desk_height(self, p: np.ndarray, R: np.ndarray, closure: float) -> float:
        """H origin height at which the hand's lowest point is 1 mm above the desk."""
        bodies = hand_bodies(self.hm, rigid(R, np.array([p[0], p[1], 0.2])), closure, REST_GRIP)
        low = surface_points(bodies, ("hand",), 0.003)[:, 2].min()
        return 0.2 - low + 0.001

    # ---- checks ---------------------------------------------------------------------------
    def check(self, t0: float, t1: float, rate: float = 12.0) -> None:
        """PlanError if in [t0, t1] a hand goes below the desk, a hand or arm passes through an
        object, a carried object passes through another, or a hand touches an object outside a
        planned contact."""
        for t in np.arange(t0, t1, 1.0 / rate):
            poses = {o.name: self.obj_pose(o, t) for o in self.objects}
            for o in self.objects:   # carried objects vs the others and the desk
                holder = o.held_by(t)
                if holder is None:
                    continue
                pts = surface_points([Body("x", o.shape, poses[o.name], (0, 0, 0), "x")], ("x",), 0.01)
                if pts[:, 2].min() < -0.002:
                    raise PlanError(f"{o.name} below the desk at t={t:.2f}")
                for q in self.objects:
                    if q is not o and q.shape.contains(apply(inv_rigid(poses[q.name]), pts)).any():
                        raise PlanError(f"{o.name} passes through {q.name} at t={t:.2f}")
            for h, tr in self.tracks.items():
                s, g = tr.at(t)
                bodies = [replace(b, pose=flip(h, b.pose)) for b in hand_bodies(self.hm, rigid(s.rot, s.pos), s.closure, g)]
                hand = surface_points(bodies, ("hand",))
                if hand[:, 2].min() < -0.003:
                    raise PlanError(f"{h} hand below the desk at t={t:.2f}")
                arm = surface_points(bodies, ("arm",))
                origin = flip_pt(h, s.pos)
                for o in self.objects:
                    P = poses[o.name]
                    if reach_bound(origin, o, P) > 0.02 and _seg_dist(P[:2, 3], origin[:2], arm[:, :2].mean(axis=0)) \
                            > o.radius + 0.12:
                        continue
                    inv = inv_rigid(P)
                    if o.shape.contains(apply(inv, arm)).any():
                        raise PlanError(f"{h} forearm passes through {o.name} at t={t:.2f}")
                    if reach_bound(origin, o, P) > 0.02:
                        continue
                    planned = any(pl.hand == h and pl.obj == o.name and pl.t_touch - 0.7 <= t <= pl.t_leave + 0.5
                                  for pl in self.planned) or self._open_contact(h, o.name, t)
                    d = self.dist[o.name].between(bodies, P, spacing=0.004)
                    if d < -0.0015:
                        raise PlanError(f"{h} hand passes through {o.name} at t={t:.2f}")
                    if not planned and d < CLEAR_M:
                        raise PlanError(f"{h} hand grazes {o.name} at t={t:.2f} ({d * 1000:.1f} mm)")

    def _open_contact(self, hand: str, obj: str, t: float) -> bool:
        """A hold that has begun but is not yet in `planned` (a hold-while-other-acts in progress)."""
        o = next(x for x in self.objects if x.name == obj)
        return any(hd.hand == hand and hd.t0 - 1.5 <= t <= hd.t1 + 1.0 for hd in o.holds)


# ---------------------------------------------------------------------------------------------
# the random scene
# ---------------------------------------------------------------------------------------------

EPISODE_KINDS = {"pick_place": 0.5, "pick_back": 0.3, "lift_hold": 0.2}
GESTURES = ("hover", "rest_beside", "point")


def _layout(rng: np.random.Generator, n: int, hand_mode: str) -> list[ObjectTrack]:
    """n objects (fewer if they do not fit) within reach of the acting hand(s), apart enough for a
    hand to pass between them."""
    xr = {"right": REACH_X, "left": (-REACH_X[1], -REACH_X[0]), "both": (-REACH_X[1], REACH_X[1])}[hand_mode]
    objs: list[ObjectTrack] = []
    for _ in range(400):
        if len(objs) == n:
            break
        sh = _random_shape(rng, target=True)
        p = np.array([rng.uniform(*xr), rng.uniform(0.26, 0.45), 0.0])
        yaw = float(rng.uniform(np.radians(-30), np.radians(30)))
        o = ObjectTrack(f"object{len(objs)}", sh, rigid(rot_z(yaw), p), _color(rng, (0.6, 0.95), (0.55, 0.95)))
        if all(np.linalg.norm(p[:2] - q.pose0[:2, 3]) > o.radius + q.radius + GAP_M for q in objs):
            objs.append(o)
    if len(objs) < 2:
        raise PlanError("could not lay out the desk")
    return objs


def make_multi_scene(seed: int, *, interactions: int, hand_mode: str = "right", fps: float = 30.0,
                     clutter: str = "low", ego_motion: str = "mild", duration_s: float | None = None,
                     first_attempt: int = 0, lifelike: bool = False, staging=None) -> MultiScene:
    """A random recording with `interactions` contacts (a handover or a hold-while-the-other-acts
    counts two). Deterministic for its arguments; `first_attempt` skips the draws before it (the
    caller found them wanting at its frame rate). `lifelike`: the hands of version 4
    (HandModel.lifelike). `staging`: a named scene and the camera (egoloc.synth.scenes.Staging;
    None: the random plan, a head-mounted camera); `fps` matters only to a scene whose hand
    changes objects between two frames."""
    if hand_mode not in HAND_MODES:
        raise ValueError(f"hand must be one of {HAND_MODES}")
    if clutter not in CLUTTER_OBJECTS:
        raise ValueError(f"clutter must be one of {sorted(CLUTTER_OBJECTS)}")
    if ego_motion not in EGO_LEVELS:
        raise ValueError(f"ego_motion must be one of {EGO_LEVELS}")
    why = ""
    for attempt in range(first_attempt, first_attempt + 12):
        rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x3A17, attempt]))
        try:
            sc = _draw(rng, seed, attempt, interactions, hand_mode, clutter, ego_motion, duration_s, lifelike,
                       staging, fps)
        except PlanError as e:
            why = str(e)
            continue
        sc.meta["attempt"] = attempt
        return sc
    raise RuntimeError(f"no plausible multi-interaction scene for seed {seed} ({why})")


def _draw(rng, seed, attempt, K, hand_mode, clutter, ego_motion, duration_s, lifelike=False,
          staging=None, fps: float = 30.0) -> MultiScene:

    u = rng.uniform
    desk_color = rng.choice([(0.62, 0.45, 0.30), (0.75, 0.6, 0.42), (0.55, 0.38, 0.25), (0.8, 0.8, 0.78),
                             (0.45, 0.46, 0.48)])
    desk_color = tuple(float(x) * u(0.9, 1.1) for x in desk_color)
    wood = bool(rng.random() < 0.8)
    room = [Body("desk", Shape("box", (1.6, 1.05, 0.03)), rigid(None, (0, 0.38, -0.03)), desk_color, "desk",
                 "wood" if wood else "speckle"),
            Body("floor", Shape("box", (6.0, 6.0, 0.02)), rigid(None, (0, 1.0, -0.75)), _color(rng, (0, 0.2), (0.3, 0.5)), "room"),
            Body("wall", Shape("box", (6.0, 0.02, 3.0)), rigid(None, (0, 1.25, -0.75)), _color(rng, (0.0, 0.25), (0.65, 0.9)), "room")]
    skin = tuple(float(x) for x in colorsys.hsv_to_rgb(u(0.03, 0.08), u(0.3, 0.55), u(0.55, 0.92)))
    sleeve = _color(rng, (0.2, 0.6), (0.45, 0.85))
    bare = bool(rng.random() < 0.5)
    if bare:
        sleeve = tuple(0.93 * c for c in skin)
    hm = HandModel(scale=float(u(0.94, 1.06)), skin=skin, sleeve=sleeve, lifelike=lifelike,
                   sleeve_from_m=None if bare or not lifelike else LIFELIKE_SLEEVE_FROM_M)
    n_obj = int(np.clip(2 + (hand_mode == "both") + K // 4, 2, 4)) + CLUTTER_OBJECTS[clutter] - 1
    objects = _layout(rng, n_obj, hand_mode)
    if staging is not None:   # named scenes name their objects by colour and shape
        staging.name_objects(objects, seed, attempt)
    hands = list(HANDS) if hand_mode == "both" else [hand_mode]
    pl = Planner(rng, hm, objects, hands)

    episodes: list[tuple[str, float, float]] = []
    t = float(u(0.4, 1.2))
    done = 0
    k_ep = 0
    def tryout(key: tuple, plan) -> tuple[str, float, int] | None:
        """Run plan(t0) -> (kind, end, interactions) on its own random stream and keep it if it
        passes the checks; else undo it."""
        pl.rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0xE915, attempt, *key]))
        snaps = {h: tr.snapshot() for h, tr in pl.tracks.items()}
        hold_n = {o.name: len(o.holds) for o in objects}
        n_pl, n_fc = len(pl.planned), len(pl.focus)
        try:
            kind, t1, n = plan(t)
            t1 = max(t1, *(tr.t for tr in pl.tracks.values()))
            pl.check(t, t1)
            return kind, t1, n
        except PlanError:
            for h, tr in pl.tracks.items():
                tr.restore(snaps[h])
            for o in objects:
                del o.holds[hold_n[o.name]:]
            del pl.planned[n_pl:], pl.focus[n_fc:]
            return None

    def single(h: str, kind: str):
        return lambda t0: (kind, pl.pick(h, t0, kind)[1], 1)

    squeezes: list = []
    if staging is not None and staging.plan is not None:   # a named scene's own episodes
        t, squeezes = staging.plan(pl, tryout, t, hands, episodes, seed, attempt)
    else:
        while done < K:
            k_ep += 1
            cr = np.random.default_rng(np.random.SeedSequence([int(seed), 0xC401, attempt, k_ep]))
            if cr.random() < 0.45:   # a slow motion near an object first (skipped if none fits)
                gh, gk = hands[int(cr.integers(len(hands)))], str(cr.choice(GESTURES))
                for tries in range(10):
                    got = tryout((k_ep, 0, tries), lambda t0, gh=gh, gk=gk: (gk, pl.gesture(gh, t0, gk), 0))
                    if got:
                        episodes.append((got[0], t, got[1], (gh,)))
                        t = got[1] + float(cr.uniform(0.2, 0.8))
                        for tr in pl.tracks.values():   # one thing at a time: the other hand waits too
                            tr.until(t)
                        break
            h = hands[int(cr.integers(len(hands)))]
            other = "left" if h == "right" else "right"
            kind = str(cr.choice(list(EPISODE_KINDS), p=list(EPISODE_KINDS.values())))
            plans = []
            if hand_mode == "both" and K - done >= 2 and cr.random() < 0.5:
                if cr.random() < 0.5:
                    plans.append((lambda t0, a=h, b=other: ("handover", pl.handover(a, b, t0), 2), (h, other)))
                else:
                    plans.append((lambda t0, a=h, b=other: ("hold_while_other_acts", pl.hold_while_other_acts(a, b, t0), 2),
                                  (h, other)))
            plans += [(single(h, kind), (h,)), (single(h, "pick_place"), (h,))]
            got = None
            for k_plan, (plan, who) in enumerate(plans):
                for tries in range(25):
                    got = tryout((k_ep, 1 + k_plan, tries), plan)
                    if got:
                        break
                if got:
                    break
            if not got:
                raise PlanError(f"episode {k_ep} could not be drawn")
            episodes.append((got[0], t, got[1], who))
            done += got[2]
            t = got[1] + float(cr.uniform(0.4, 1.5))
    pl.rng = rng
    for tr in pl.tracks.values():
        tr.until(t)
    plan_total = t

    # the clip clock: idle gaps stretch (or shrink) to fill the requested duration
    busy = sum(b - a for _, a, b, _ in episodes)
    idle = plan_total - busy
    duration = plan_total if duration_s is None else float(duration_s)
    scale = (duration - busy) / idle
    if scale < 0.15:
        raise DurationTooShort(f"a duration of {duration:g} s is too short for {K} interactions "
                               f"(this draw needs at least {busy + 0.15 * idle:.1f} s)")
    cut = [0.0]
    for _, a, b, _ in episodes:
        cut += [a, b]
    cut.append(plan_total)
    clip_knots, plan_knots, tc = [0.0], [0.0], 0.0
    for i in range(1, len(cut)):
        d = cut[i] - cut[i - 1]
        tc += d * (scale if i % 2 == 1 else 1.0)
        clip_knots.append(tc)
        plan_knots.append(cut[i])
    warp = TimeWarp(tuple(clip_knots), tuple(plan_knots))
    if squeezes:
        warp = staging.squeeze_warp(warp, squeezes, fps)
        duration = warp.clip_knots[-1]

    amp = {"none": (0.0, 0.0, 0.0, (0.1, 0.5)), "mild": (0.012, np.radians(1.5), 0.35, (0.15, 0.7)),
           "strong": (0.035, np.radians(4.5), 0.8, (0.3, 1.4))}[ego_motion]
    head0 = np.array([u(-0.03, 0.03), u(-0.14, -0.07), u(0.44, 0.52)])
    gaze0 = np.array([u(-0.03, 0.03), u(0.24, 0.30), 0.0])
    cam = CameraPath(head0=head0, gaze0=gaze0, turn=amp[2] * 0.6,
                     trans_amp=amp[0] * np.array([1.0, 0.8, 0.6]), rot_amp=amp[1] * np.array([1.0, 1.0, 0.6]),
                     freqs=u(*amp[3], size=(6, 3)), phases=u(0, 2 * np.pi, size=(6, 3)), t_turn=(-2.0, -1.0))
    focus = sorted([(0.0, gaze0[:2].copy())] + pl.focus, key=lambda f: f[0])
    smooth = [focus[0]]
    for tf, xy in focus[1:]:   # each turn takes 0.8 s from where the gaze was
        tf = max(tf, smooth[-1][0])
        smooth.append((tf, smooth[-1][1]))
        smooth.append((tf + 0.8, xy))
    el, az = u(np.radians(45), np.radians(75)), u(np.radians(200), np.radians(340))
    d = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    warm = u(-0.08, 0.08)
    lighting = Lighting(d, u(0.6, 0.9) * np.array([1 + warm, 1.0, 1 - warm]),
                        u(0.3, 0.45) * np.array([1 - warm / 2, 1.0, 1 + warm / 2]))
    if staging is not None and staging.view == "third":   # a camera on a stand (its own draws: the rest is the same)
        cam, person = staging.third_person(seed, attempt)
        room = room + person
    return MultiScene(seed=int(seed), hand_mode=hand_mode, ego_motion=ego_motion, duration=duration, room=room,
                      objects=objects, hand=hm, tracks=pl.tracks, planned=pl.planned, episodes=episodes,
                      focus=smooth, warp=warp, camera=cam, lighting=lighting,
                      meta={"view": "ego" if staging is None else staging.view,
                            "scene": None if staging is None else staging.scene, "squeezes": squeezes})
