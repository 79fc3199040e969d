"""A randomized desk scene with a reaching, grasping, carrying hand and a head-mounted camera.

World frame: metres, desk top at z=0, z up, the person sits at y<0 looking along +y. Everything
is a function of time, so frames at any fps sample the same continuous motion.

The hand frame H: origin at the centre of the palm surface, x across the hand, y along the
fingers, z out of the back of the hand. In a grasp the palm surface rests on one face of the
target (its top, or more often its right flank), the four fingers curl over the far face and the
thumb over the near face.
"""
from __future__ import annotations

import colorsys
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from scipy.spatial.transform import Rotation

from .geometry import Body, Shape, apply, inv_rigid, rigid, rot_x, rot_y, rot_z

CLUTTER_OBJECTS = {"low": 1, "medium": 3, "high": 6}  # objects on the desk, target included
EGO_LEVELS = ("none", "mild", "strong")


def min_jerk(s):
    """Minimum-jerk position profile on [0, 1]: zero velocity and acceleration at both ends."""
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10 - 15 * s + 6 * s**2)


@dataclass(frozen=True)
class HandState:
    pos: np.ndarray       # world position of H's origin
    rot: np.ndarray       # world_from_H rotation (3x3)
    closure: float        # 0 open .. 1 closed around the target


@dataclass(frozen=True)
class Segment:
    """A minimum-jerk move between two hand states (a pause when they are equal); `lift` adds an
    arc of that height (sin profile) so reaches and carries go over rather than through things."""

    t0: float
    t1: float
    a: HandState
    b: HandState
    lift: float = 0.0
    name: str = ""

    def at(self, t: float) -> HandState:
        u = 0.0 if self.t1 <= self.t0 else (t - self.t0) / (self.t1 - self.t0)
        s = float(min_jerk(u))
        pos = (1 - s) * self.a.pos + s * self.b.pos + np.array([0, 0, self.lift * np.sin(np.pi * s)])
        return HandState(pos, self.a.rot @ _rodrigues(s * self._rotvec), (1 - s) * self.a.closure + s * self.b.closure)

    @cached_property
    def _rotvec(self) -> np.ndarray:
        """Axis-angle of a.rot^T b.rot: slerp is a.rot @ exp(s * this)."""
        return Rotation.from_matrix(self.a.rot.T @ self.b.rot).as_rotvec()


def _rodrigues(v: np.ndarray) -> np.ndarray:
    th = float(np.linalg.norm(v))
    if th < 1e-12:
        return np.eye(3)
    k = v / th
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * (K @ K)


@dataclass(frozen=True)
class Grip:
    """Joint angles (radians) of the closed hand around this clip's target, and where the thumb
    is rooted (y in H) so that it lies on the near face."""

    finger1: float       # knuckle flexion
    finger2: float       # middle-joint flexion
    thumb: float         # thumb spread back from straight down (0 = on the near face)
    thumb_root_y: float


@dataclass(frozen=True)
class HandModel:
    """Dimensions of the hand (metres), scaled per clip."""

    scale: float = 1.0
    skin: tuple[float, float, float] = (0.85, 0.62, 0.5)
    sleeve: tuple[float, float, float] = (0.2, 0.3, 0.5)
    # False: the forearm of versions 2-3, a round 4.6 cm tube resting on the back of the hand;
    # True (version 4): a flattened wrist as thick as the hand, joined at the palm's heel, so the
    # back of the hand and its knuckles stay in view (see hand_bodies)
    lifelike: bool = False
    # version 4: the sleeve starts this far from the wrist (a pushed-up sleeve; None: a bare arm)
    sleeve_from_m: float | None = None

    @property
    def palm(self) -> tuple[float, float, float]:  # width (x), length (y), thickness (z)
        return (0.082 * self.scale, 0.088 * self.scale, 0.02 * self.scale)

    @property
    def finger_r(self) -> float:
        return 0.0085 * self.scale

    @property
    def thumb_r(self) -> float:
        return 0.0095 * self.scale

    def finger_xs(self) -> np.ndarray:
        pw = self.palm[0]
        return np.linspace(-pw / 2 + 0.011 * self.scale, pw / 2 - 0.011 * self.scale, 4)

    def finger_lengths(self) -> list[tuple[float, float]]:
        base = [(0.040, 0.030), (0.044, 0.033), (0.042, 0.031), (0.035, 0.026)]  # index..little
        return [(a * self.scale, b * self.scale) for a, b in base]

    @property
    def knuckle_y(self) -> float:
        return self.palm[1] / 2 - 0.004 * self.scale

    @property
    def thumb_lengths(self) -> tuple[float, float]:
        return (0.034 * self.scale, 0.028 * self.scale)


@dataclass
class SceneObject:
    name: str
    shape: Shape
    pose0: np.ndarray   # world_from_shape at rest
    color: tuple[float, float, float]

    @property
    def radius(self) -> float:
        w, d, _ = self.shape.size
        return float(np.hypot(w, d) / 2) if self.shape.kind == "box" else float(max(w, d))


@dataclass
class Timeline:
    """Phase boundaries (seconds) of the hand's action."""

    segments: list[Segment]
    t_lift: float        # object starts moving with the hand
    t_placed: float      # object is down at its new place

    def segment(self, t: float) -> Segment:
        for s in self.segments:
            if t < s.t1:
                return s
        return self.segments[-1]

    def hand(self, t: float) -> HandState:
        return self.segment(t).at(t)

    @property
    def duration(self) -> float:
        return self.segments[-1].t1


@dataclass
class Lighting:
    direction: np.ndarray  # unit vector towards the light (world)
    sun: np.ndarray        # RGB intensity of the directional light
    ambient: np.ndarray    # RGB ambient


@dataclass
class CameraPath:
    """Head-mounted camera: a head position plus a gaze point that turns toward the target, with
    smooth random sway (sums of low-frequency sinusoids) whose amplitude is the ego-motion level."""

    head0: np.ndarray
    gaze0: np.ndarray
    turn: float                       # how far the gaze turns toward the target (0..1)
    trans_amp: np.ndarray             # (3,) metres
    rot_amp: np.ndarray               # (3,) radians (pitch, yaw, roll)
    freqs: np.ndarray                 # (6, 3) Hz
    phases: np.ndarray                # (6, 3)
    t_turn: tuple[float, float]       # the gaze turns during this interval

    def world_from_cam(self, t: float, target_pos: np.ndarray) -> np.ndarray:
        w = np.sin(2 * np.pi * self.freqs * t + self.phases)          # (6, 3)
        tr = self.trans_amp * w[:3].mean(axis=0) * np.sqrt(3)
        ang = self.rot_amp * w[3:].mean(axis=0) * np.sqrt(3)
        a, b = self.t_turn
        k = self.turn * float(min_jerk((t - a) / max(b - a, 1e-6)))
        gaze = (1 - k) * self.gaze0 + k * np.array([target_pos[0], target_pos[1], 0.0])
        pos = self.head0 + tr
        f = gaze - pos
        f /= np.linalg.norm(f)
        x = np.cross(f, [0.0, 0.0, 1.0])
        x /= np.linalg.norm(x)
        y = np.cross(f, x)
        R = np.stack([x, y, f], axis=1)  # OpenCV camera: x right, y down, z forward
        R = R @ rot_x(ang[0]) @ rot_y(ang[1]) @ rot_z(ang[2])
        return rigid(R, pos)


@dataclass
class Scene:
    """Everything needed to pose every body and the camera at any time t (seconds)."""

    seed: int
    clutter: str
    ego_motion: str
    duration: float
    room: list[Body]
    target: SceneObject
    distractors: list[SceneObject]
    hand: HandModel
    timeline: Timeline
    grasp_from_target: np.ndarray     # H_grasp^-1 * target pose at rest
    camera: CameraPath
    lighting: Lighting
    grip: Grip
    meta: dict = field(default_factory=dict)

    # ---- poses --------------------------------------------------------------------------
    def hand_pose(self, t: float) -> tuple[np.ndarray, float]:
        s = self.timeline.hand(t)
        return rigid(s.rot, s.pos), s.closure

    def target_pose(self, t: float) -> np.ndarray:
        tl = self.timeline
        tt = min(max(t, tl.t_lift), tl.t_placed)
        if t < tl.t_lift:
            return self.target.pose0
        H, _ = self.hand_pose(tt)
        return H @ self.grasp_from_target

    def world_from_cam(self, t: float) -> np.ndarray:
        return self.camera.world_from_cam(t, self.target_pose(t)[:3, 3])

    # ---- bodies ---------------------------------------------------------------------------
    def hand_bodies(self, t: float) -> list[Body]:
        H, c = self.hand_pose(t)
        return hand_bodies(self.hand, H, c, self.grip)

    def bodies(self, t: float) -> list[Body]:
        out = list(self.room)
        out += [Body(o.name, o.shape, o.pose0, o.color, "object") for o in self.distractors]
        out.append(Body("target", self.target.shape, self.target_pose(t), self.target.color, "target"))
        out += self.hand_bodies(t)
        return out


def _cyl_between(p0: np.ndarray, p1: np.ndarray) -> np.ndarray:
    """world_from_shape for a canonical cylinder whose axis runs from p0 to p1."""
    u = p1 - p0
    u = u / np.linalg.norm(u)
    a = np.array([1.0, 0, 0]) if abs(u[0]) < 0.9 else np.array([0, 1.0, 0])
    x = np.cross(a, u)
    x /= np.linalg.norm(x)
    y = np.cross(u, x)
    return rigid(np.stack([x, y, u], axis=1), p0)


def hand_bodies(hm: HandModel, H: np.ndarray, closure: float, grip: Grip) -> list[Body]:
    """Palm, back-of-hand dome, four two-segment fingers, thumb and forearm at hand pose H.

    closure 0 = open (fingers slightly raised, thumb spread back); 1 = closed to `grip` (computed
    per target so that the fingers lie on its far face and the thumb on its near face)."""
    pw, pl, pt = hm.palm
    skin = hm.skin
    c = float(np.clip(closure, 0.0, 1.0))
    r = hm.finger_r
    if hm.lifelike:
        out = _lifelike_palm(hm, H)
    else:
        out = [Body("palm", Shape("box", (pw, pl, pt)), H, skin, "hand"),
               Body("palm_back", Shape("ellipsoid", (pw / 2 * 0.98, pl / 2 * 0.98, 0.009 * hm.scale)),
                    H @ rigid(None, (0, 0, pt - 0.009 * hm.scale)), skin, "hand")]
    th1 = (1 - c) * np.radians(-12) + c * grip.finger1
    th2 = (1 - c) * np.radians(12) + c * grip.finger2
    to_y = rot_x(-np.pi / 2)  # canonical cylinder axis z -> segment axis y
    for i, (x, (l1, l2)) in enumerate(zip(hm.finger_xs(), hm.finger_lengths())):
        k = H @ rigid(rot_x(-th1), (x, hm.knuckle_y, pt / 2))
        if hm.lifelike:   # the knuckle: a rounded joint, as at the finger's middle
            out.append(Body(f"finger{i}k", Shape("ellipsoid", (r, r, r)), k @ rigid(None, (0, 0, -r)), skin, "hand"))
        out.append(Body(f"finger{i}a", Shape("cylinder", (r, r, l1)), k @ rigid(to_y), skin, "hand"))
        j = k @ rigid(rot_x(-th2), (0, l1, 0))
        out.append(Body(f"finger{i}j", Shape("ellipsoid", (r, r, r)), j @ rigid(None, (0, 0, -r)), skin, "hand"))
        out.append(Body(f"finger{i}b", Shape("cylinder", (r, r, l2)), j @ rigid(to_y), skin, "hand"))
        out.append(Body(f"finger{i}t", Shape("ellipsoid", (r, r, r)),
                        j @ rigid(None, (0, l2, -r)), skin, "hand"))
    # thumb: rooted at the palm's near-left underside; phi = 0 hangs straight down, phi > 0 spreads back
    rt = hm.thumb_r
    phi = (1 - c) * np.radians(60) + c * grip.thumb
    l1, l2 = hm.thumb_lengths
    root = np.array([-pw / 2 + rt * 1.1, grip.thumb_root_y, rt * 0.6])
    k = H @ rigid(rot_x(-(np.pi / 2 + phi)), root)
    out.append(Body("thumb_a", Shape("cylinder", (rt, rt, l1)), k @ rigid(to_y), skin, "hand"))
    j = k @ rigid(None, (0, l1, 0))
    out.append(Body("thumb_j", Shape("ellipsoid", (rt, rt, rt)), j @ rigid(None, (0, 0, -rt)), skin, "hand"))
    out.append(Body("thumb_b", Shape("cylinder", (rt, rt, l2)), j @ rigid(to_y), skin, "hand"))
    out.append(Body("thumb_t", Shape("ellipsoid", (rt, rt, rt)), j @ rigid(None, (0, l2, -rt)), skin, "hand"))
    if hm.lifelike:
        return out + _lifelike_forearm(hm, H)
    # forearm: from the wrist (resting just above the palm's plane, so that it never reaches into
    # what the palm holds) toward a fixed point near the body (the elbow side)
    fr = 0.023 * hm.scale
    wrist = apply(H, np.array([0.0, -pl / 2 + 0.006 * hm.scale, fr + 0.001]))
    body_pt = np.array([0.32, -0.40, -0.04])
    d = body_pt - wrist
    elbow = wrist + 0.45 * d / np.linalg.norm(d)  # long enough to leave the picture, never cut off in view
    out.append(Body("forearm", Shape("cylinder", (fr, fr, 0.45)), _cyl_between(wrist, elbow), hm.sleeve, "arm"))
    out.append(Body("wrist", Shape("ellipsoid", (fr, fr, fr)), rigid(None, wrist - np.array([0, 0, fr])),
                    hm.sleeve, "arm"))
    return out


def _lifelike_palm(hm: HandModel, H: np.ndarray) -> list[Body]:
    """The palm of `hand_bodies` with rounded long edges: a box narrower by its thickness between
    two half-thickness rods, so the palm's surface (z = 0) and its outer extent are those of the
    older box, and the back of the hand (a dome over its whole width) has no sharp rim."""
    pw, pl, pt = hm.palm
    e = pt / 2
    out = [Body("palm", Shape("box", (pw - pt, pl, pt)), H, hm.skin, "hand")]
    for side, x in (("r", pw / 2 - e), ("l", -pw / 2 + e)):
        out.append(Body(f"palm_edge_{side}", Shape("cylinder", (e, e, pl)),
                        H @ rigid(rot_x(np.pi / 2), (x, pl / 2, e)), hm.skin, "hand"))
    out.append(Body("palm_back", Shape("ellipsoid", (pw / 2 - e * 0.4, pl / 2 * 0.98, 0.009 * hm.scale)),
                    H @ rigid(None, (0, 0, pt - 0.009 * hm.scale)), hm.skin, "hand"))
    return out


LIFELIKE_SLEEVE_FROM_M = 0.25   # version 4: a short sleeve, near the elbow
ELBOW_SIDE = np.array([0.32, -0.40, -0.04])   # world point the forearm heads for (the elbow side)


def _lifelike_forearm(hm: HandModel, H: np.ndarray) -> list[Body]:
    """A wrist and forearm with an elliptic cross-section, wide across the palm and as thick as
    the hand (its back flush with the back of the hand), joined at the heel of the palm.

    A round tube thicker than the hand and resting on it (the older look) hides the back of the
    hand from a head-mounted camera in most grasps; a hand detector then sees an arm ending in a
    block, and a hand detector keys on a bare wrist as much as on the hand: a sleeve (when there
    is one) is pushed up to `sleeve_from_m` behind the wrist. The wrist's underside stays just
    above the palm's plane, as before, so that it never reaches into what the palm holds."""
    pw, pl, pt = hm.palm
    top = pt + 0.009 * hm.scale                     # the back-of-hand dome's crest
    ry, rx = top / 2, 0.34 * pw                      # half thickness, half width (5.6 cm wide)
    wrist = apply(H, np.array([0.0, -pl / 2 + 0.006 * hm.scale, ry + 0.001]))
    d = ELBOW_SIDE - wrist
    u = d / np.linalg.norm(d)
    across = H[:3, 0] - (H[:3, 0] @ u) * u           # the palm's width direction, square to the arm
    across /= np.linalg.norm(across)
    R = np.stack([across, np.cross(u, across), u], axis=1)
    skin = tuple(0.93 * c for c in hm.skin)   # a touch darker than the hand (the mask still excludes it)
    cap = Body("wrist", Shape("ellipsoid", (rx, ry, min(rx, ry))), rigid(R, wrist) @ rigid(None, (0, 0, -min(rx, ry))),
               skin, "arm")
    if hm.sleeve_from_m is None:
        return [Body("forearm", Shape("cylinder", (rx, ry, 0.45)), rigid(R, wrist), skin, "arm"), cap]
    s = hm.sleeve_from_m
    return [Body("forearm", Shape("cylinder", (rx, ry, s)), rigid(R, wrist), skin, "arm"), cap,
            Body("sleeve", Shape("cylinder", (1.15 * rx, 1.3 * ry, 0.45 - s)), rigid(R, wrist + s * u), hm.sleeve, "arm")]


def grasp_geometry(hm: HandModel, shape: Shape, pos: np.ndarray, psi: float, side: bool,
                   turned: bool = False) -> tuple[np.ndarray, np.ndarray, Grip]:
    """(world_from_H rotation, H origin, Grip) of a right hand grasping an upright object whose base
    centre is at `pos`, the fingers heading at yaw `psi` (a box's faces must be aligned with it).

    The grasp geometry is in H either way: the object occupies z_H < 0, its far face is at
    y_H = yc + a, its near face at yc - a. Side grasp: palm on the object's right side, fingers and
    thumb closed fully, the palm's lower edge above the desk; top grasp: fingertips and thumb tip
    6 mm above the object's base. `turned`: the box's y axis (not its x axis) runs across the palm."""
    h = shape.height
    if shape.kind == "box":
        a = (shape.size[0] if turned else shape.size[1]) / 2      # half depth along the fingers
    else:
        a = shape.size[0]
    pw, _, pt = hm.palm
    roll = np.pi / 2 if side else 0.0
    Rg = rot_z(psi) @ rot_y(roll)
    squeeze = 0.0005
    yc = hm.knuckle_y - hm.finger_r - a + squeeze       # object axis in H (y)
    near = yc - a
    thumb_root_y = near - hm.thumb_r + squeeze
    if side:
        fin1, thumb = np.pi / 2, 0.0
        zg = max(pw / 2 + 0.006, min(0.55 * h, h - 0.025))
        if shape.kind == "box":
            half = (shape.size[1] if turned else shape.size[0]) / 2
        else:
            half = shape.size[0]
        touch = pos + np.array([0, 0, zg]) + Rg @ np.array([0.0, 0.0, half])
    else:
        l_f = max(l1 + l2 for l1, l2 in hm.finger_lengths()) + hm.finger_r
        fin1 = float(np.arcsin(min(1.0, (h + pt / 2 - 0.006) / l_f)))
        l_t = sum(hm.thumb_lengths) + hm.thumb_r
        thumb = float(np.arccos(min(1.0, (h - 0.006) / l_t)))
        touch = pos + np.array([0, 0, h])
    grip = Grip(float(fin1), 0.0, float(thumb), float(thumb_root_y))
    return Rg, touch - Rg @ np.array([0.0, yc, 0.0]), grip


# ---------------------------------------------------------------------------------------------
# random scene generation
# ---------------------------------------------------------------------------------------------

def _color(rng: np.random.Generator, sat=(0.5, 0.9), val=(0.45, 0.9)) -> tuple[float, float, float]:
    return tuple(float(x) for x in colorsys.hsv_to_rgb(rng.random(), rng.uniform(*sat), rng.uniform(*val)))


def _random_shape(rng: np.random.Generator, target: bool) -> Shape:
    kind = rng.choice(["box", "cylinder", "sphere"], p=[0.45, 0.4, 0.15])
    if target:  # graspable by a hand of this size (see HandModel); no balls: the palm would hide them
        if rng.random() < 0.5:
            return Shape("box", (rng.uniform(0.045, 0.085), rng.uniform(0.04, 0.07), rng.uniform(0.08, 0.13)))
        r = rng.uniform(0.022, 0.036)
        return Shape("cylinder", (r, r, rng.uniform(0.08, 0.14)))
    if kind == "box":
        return Shape("box", (rng.uniform(0.04, 0.18), rng.uniform(0.04, 0.16), rng.uniform(0.02, 0.14)))
    if kind == "cylinder":
        r = rng.uniform(0.02, 0.06)
        return Shape("cylinder", (r, r, rng.uniform(0.03, 0.16)))
    r = rng.uniform(0.025, 0.06)
    return Shape("ellipsoid", (r, r, r))


def _seg_dist(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    ab = b - a
    s = np.clip(np.dot(p - a, ab) / max(np.dot(ab, ab), 1e-12), 0, 1)
    return float(np.linalg.norm(p - (a + s * ab)))


def default_duration(fps: float, rng: np.random.Generator) -> float:
    """EgoPAT3D-DT-like clips (30 FPS) last a few seconds; DeskTIL-like (5 FPS) about 6 s."""
    return float(rng.uniform(3.0, 4.0)) if fps >= 15 else float(rng.uniform(5.6, 6.4))


def make_scene(seed: int, *, fps: float = 30.0, clutter: str = "low", ego_motion: str = "mild",
               duration_s: float | None = None, lifelike: bool = False) -> Scene:
    """A random scene for this seed whose motion is physically plausible (see `implausibility`):
    draws that are not are redrawn, deterministically. `lifelike`: the hand of version 4
    (HandModel.lifelike); the random draws are the same."""
    if clutter not in CLUTTER_OBJECTS:
        raise ValueError(f"clutter must be one of {sorted(CLUTTER_OBJECTS)}")
    if ego_motion not in EGO_LEVELS:
        raise ValueError(f"ego_motion must be one of {EGO_LEVELS}")
    why = ""
    for attempt in range(40):
        sc = _draw_scene(seed, attempt, fps=fps, clutter=clutter, ego_motion=ego_motion, duration_s=duration_s,
                         lifelike=lifelike)
        why = implausibility(sc)
        if not why:
            sc.meta["attempt"] = attempt
            return sc
    raise RuntimeError(f"no plausible scene for seed {seed} in 40 draws (last: {why})")


def implausibility(sc: Scene, rate: float = 20.0) -> str:
    """'' if the hand and arm never pass through the desk, a distractor or (outside the grasp) the
    target, the hand is well clear of the target before the approach and after the retreat, and
    the carried target does not pass through a distractor; else what went wrong."""
    from .contact import TargetDistance, surface_points

    seg = {s.name: s for s in sc.timeline.segments}
    td = TargetDistance(sc.target.shape)
    for t in np.arange(0.0, sc.duration, 1.0 / rate):
        bodies = sc.hand_bodies(t)
        hand = surface_points(bodies, ("hand",))
        if hand[:, 2].min() < -0.003:
            return f"hand below the desk at t={t:.2f}"
        limb = surface_points(bodies, ("hand", "arm"))
        T = sc.target_pose(t)
        carried = surface_points([Body("t", sc.target.shape, T, (0, 0, 0), "target")], ("target",), 0.01) \
            if sc.timeline.t_lift <= t <= sc.timeline.t_placed else np.zeros((0, 3))
        for o in sc.distractors:
            inv = inv_rigid(o.pose0)
            if o.shape.contains(apply(inv, limb)).any() or o.shape.contains(apply(inv, carried)).any():
                return f"hand, arm or target passes through {o.name} at t={t:.2f}"
        if sc.target.shape.contains(apply(inv_rigid(T), surface_points(bodies, ("arm",)))).any():
            return f"forearm passes through the target at t={t:.2f}"
        d = td.between(bodies, T, spacing=0.004)  # coarse: the margins below exceed its error
        if d < -0.0015:
            return f"hand passes through the target at t={t:.2f} ({d * 1000:.1f} mm)"
        if (t < seg["approach"].t0 or t >= seg["retreat"].t1) and d < 0.008:
            return f"hand grazes the target outside the grasp at t={t:.2f}"
    return ""


def _draw_scene(seed: int, attempt: int, *, fps: float, clutter: str, ego_motion: str,
                duration_s: float | None, lifelike: bool = False) -> Scene:
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x5E6D, attempt]))
    duration = float(duration_s) if duration_s is not None else default_duration(fps, rng)

    # ---- room: desk (top at z=0), floor, back wall -----------------------------------------
    desk_color = rng.choice([(0.62, 0.45, 0.30), (0.75, 0.6, 0.42), (0.55, 0.38, 0.25), (0.8, 0.8, 0.78),
                             (0.45, 0.46, 0.48)])
    desk_color = tuple(float(x) * rng.uniform(0.9, 1.1) for x in desk_color)
    wood = bool(rng.random() < 0.8)
    room = [Body("desk", Shape("box", (1.6, 1.05, 0.03)), rigid(None, (0, 0.38, -0.03)), desk_color, "desk",
                 "wood" if wood else "speckle"),
            Body("floor", Shape("box", (6.0, 6.0, 0.02)), rigid(None, (0, 1.0, -0.75)), _color(rng, (0, 0.2), (0.3, 0.5)), "room"),
            Body("wall", Shape("box", (6.0, 0.02, 3.0)), rigid(None, (0, 1.25, -0.75)), _color(rng, (0.0, 0.25), (0.65, 0.9)), "room")]

    # ---- hand and target --------------------------------------------------------------------
    skin = tuple(float(x) for x in colorsys.hsv_to_rgb(rng.uniform(0.03, 0.08), rng.uniform(0.3, 0.55),
                                                       rng.uniform(0.55, 0.92)))
    sleeve = _color(rng, (0.2, 0.6), (0.45, 0.85))
    bare = bool(rng.random() < 0.5)
    if bare:  # a bare forearm: same skin, a touch darker (the mask still excludes it)
        sleeve = tuple(0.93 * c for c in skin)
    hm = HandModel(scale=float(rng.uniform(0.94, 1.06)), skin=skin, sleeve=sleeve, lifelike=lifelike,
                   sleeve_from_m=None if bare or not lifelike else LIFELIKE_SLEEVE_FROM_M)
    psi = float(rng.uniform(np.radians(-25), np.radians(15)))  # grasp yaw (fingers' heading)
    tshape = _random_shape(rng, target=True)
    tpos = np.array([rng.uniform(-0.06, 0.12), rng.uniform(0.27, 0.40), 0.0])
    tyaw = psi if tshape.kind == "box" else float(rng.uniform(0, 2 * np.pi))
    tpose = rigid(rot_z(tyaw), tpos)
    tcolor = _color(rng, (0.6, 0.95), (0.55, 0.95))
    target = SceneObject("target", tshape, tpose, tcolor)
    # A top grasp (palm on the top face, fingers down the far face, thumb down the near face) or,
    # more often, a side grasp: the same hand shape rolled 90 degrees about the fingers' axis, the
    # palm on the object's right side, thumb on top (see grasp_geometry).
    side = bool(rng.random() < 0.75)
    roll = np.pi / 2 if side else 0.0
    Rg, p_grasp, grip = grasp_geometry(hm, tshape, tpos, psi, side)
    H_grasp = rigid(Rg, p_grasp)
    grasp_from_target = inv_rigid(H_grasp) @ tpose

    # place: a short carry across the desk
    ang = rng.uniform(0, 2 * np.pi)
    dist = rng.uniform(0.07, 0.15)
    shift = np.array([np.cos(ang) * dist, 0.6 * np.sin(ang) * dist, 0.0])
    if not 0.24 <= tpos[1] + shift[1] <= 0.45:
        shift[1] = -shift[1]
    p_place = p_grasp + shift
    place_pos = tpos + shift

    rest = np.array([rng.uniform(0.18, 0.28), rng.uniform(0.02, 0.10), rng.uniform(0.05, 0.10)])
    rest2 = rest + np.array([rng.uniform(-0.04, 0.04), rng.uniform(-0.03, 0.03), rng.uniform(-0.02, 0.02)])
    # at rest the palm faces down, more or less; it rolls into the grasp during the reach
    R_rest = rot_z(psi + rng.uniform(0.3, 0.7)) @ rot_y(roll * rng.uniform(0.0, 0.3)) @ rot_x(rng.uniform(-0.45, -0.15))
    R_rest2 = rot_z(psi + rng.uniform(0.3, 0.8)) @ rot_y(roll * rng.uniform(0.0, 0.3)) @ rot_x(rng.uniform(-0.45, -0.15))
    p_pre = p_grasp + Rg @ np.array([0.0, -rng.uniform(0.02, 0.05), rng.uniform(0.04, 0.07)]) \
        + np.array([0, 0, rng.uniform(0.0, 0.02) if side else 0.0])

    # ---- timeline: the action's phases take 55-85 % of the clip (scaled down if their nominal
    # durations do not fit); the rest is idle time split at random between the start and the end,
    # so the events do not sit at the same fraction of every clip
    u = rng.uniform
    active = [("reach", u(0.6, 1.1)), ("hover", u(0.0, 0.25)), ("approach", u(0.35, 0.6)),
              ("grasp", u(0.15, 0.3)), ("hold", u(0.05, 0.45)), ("carry", u(0.5, 0.9)), ("place", u(0.25, 0.45)),
              ("settle", u(0.05, 0.35)), ("release", u(0.25, 0.45)), ("retreat", u(0.2, 0.35)),
              ("withdraw", u(0.5, 0.75))]
    nominal = sum(d for _, d in active)
    k = min(1.0, u(0.55, 0.85) * duration / nominal)
    slack = duration - k * nominal
    head = slack * u(0.15, 0.85)
    phases = [("idle", head / k)] + active + [("end", (slack - head) / k)]
    S = HandState
    s_rest = S(rest, R_rest, 0.2)
    s_pre = S(p_pre, Rg, 0.0)
    s_touch = S(p_grasp, Rg, 0.0)
    s_grip = S(p_grasp, Rg, 1.0)
    s_above = S(p_place + np.array([0, 0, rng.uniform(0.02, 0.035)]), Rg, 1.0)
    s_placed = S(p_place, Rg, 1.0)
    s_open = S(p_place, Rg, 0.0)
    # back off along the palm's normal first, so the opened fingers clear the object before the
    # hand turns toward its resting place
    s_off = S(p_place + Rg @ np.array([0.0, -u(0.0, 0.015), u(0.04, 0.06)]) + np.array([0, 0, u(0.0, 0.02)]), Rg, 0.1)
    s_rest2 = S(rest2, R_rest2, 0.2)
    states = {"idle": (s_rest, s_rest, 0.0), "reach": (s_rest, s_pre, u(0.03, 0.07)), "hover": (s_pre, s_pre, 0.0),
              "approach": (s_pre, s_touch, 0.0), "grasp": (s_touch, s_grip, 0.0), "hold": (s_grip, s_grip, 0.0),
              "carry": (s_grip, s_above, u(0.05, 0.1)), "place": (s_above, s_placed, 0.0),
              "settle": (s_placed, s_placed, 0.0), "release": (s_placed, s_open, 0.0),
              "retreat": (s_open, s_off, 0.0), "withdraw": (s_off, s_rest2, u(0.03, 0.06)),
              "end": (s_rest2, s_rest2, 0.0)}
    segs, t = [], 0.0
    for name, d in phases:
        a_, b_, lift = states[name]
        segs.append(Segment(t, t + d * k, a_, b_, lift, name))
        t += d * k
    seg_by = {s.name: s for s in segs}
    timeline = Timeline(segs, t_lift=seg_by["carry"].t0, t_placed=seg_by["place"].t1)

    # ---- distractors: not where the target is or goes, not in the hand's corridor ------------
    distractors: list[SceneObject] = []
    tries = 0
    while len(distractors) < CLUTTER_OBJECTS[clutter] - 1 and tries < 500:
        tries += 1
        sh = _random_shape(rng, target=False)
        p = np.array([rng.uniform(-0.40, 0.40), rng.uniform(0.22, 0.80), 0.0])
        o = SceneObject(f"distractor{len(distractors)}", sh, rigid(rot_z(rng.uniform(0, np.pi)), p), _color(rng))
        rad = o.radius
        clear = [np.linalg.norm(p[:2] - q[:2]) - rad - target.radius for q in (tpos, place_pos)]
        corridor = min(_seg_dist(p[:2], rest[:2], tpos[:2]), _seg_dist(p[:2], rest2[:2], place_pos[:2]),
                       _seg_dist(p[:2], tpos[:2], place_pos[:2])) - rad
        others = [np.linalg.norm(p[:2] - q.pose0[:2, 3]) - rad - q.radius for q in distractors]
        if min(clear) > 0.04 and corridor > 0.09 and all(x > 0.015 for x in others):
            distractors.append(o)

    # ---- camera -------------------------------------------------------------------------------
    amp = {"none": (0.0, 0.0, 0.0, (0.1, 0.5)), "mild": (0.012, np.radians(1.5), 0.35, (0.15, 0.7)),
           "strong": (0.035, np.radians(4.5), 0.8, (0.3, 1.4))}[ego_motion]
    head0 = np.array([u(-0.05, 0.03), u(-0.12, -0.05), u(0.40, 0.50)])
    gaze0 = 0.75 * tpos + 0.25 * np.array([rest[0], rest[1], 0]) + np.array([u(-0.04, 0.04), u(-0.02, 0.06), 0])
    gaze0[2] = 0.0
    cam = CameraPath(head0=head0, gaze0=gaze0, turn=amp[2],
                     trans_amp=amp[0] * np.array([1.0, 0.8, 0.6]),
                     rot_amp=amp[1] * np.array([1.0, 1.0, 0.6]),
                     freqs=rng.uniform(*amp[3], size=(6, 3)), phases=rng.uniform(0, 2 * np.pi, size=(6, 3)),
                     t_turn=(seg_by["reach"].t0, seg_by["approach"].t1))

    # ---- light --------------------------------------------------------------------------------
    # from above and behind the person (a light beyond the back wall would leave the desk in shadow)
    el, az = u(np.radians(45), np.radians(75)), u(np.radians(200), np.radians(340))
    d = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    warm = u(-0.08, 0.08)
    sun = u(0.6, 0.9) * np.array([1 + warm, 1.0, 1 - warm])
    ambient = u(0.3, 0.45) * np.array([1 - warm / 2, 1.0, 1 + warm / 2])
    lighting = Lighting(d, sun, ambient)

    return Scene(seed=int(seed), clutter=clutter, ego_motion=ego_motion, duration=duration, room=room,
                 target=target, distractors=distractors, hand=hm, timeline=timeline,
                 grasp_from_target=grasp_from_target, camera=cam, lighting=lighting,
                 grip=grip, meta={"grasp": "side" if side else "top"})
