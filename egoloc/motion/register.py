"""Ego-motion: register each RGB-D frame to the previous good one and chain the motions to frame 0.

Why it is built this way (the official code registered full clouds, hand included, to frame 0 with
point-to-point ICP):
- the hand (dilated mask) and invalid depth are removed: the hand moves on its own and would pull
  the camera estimate along with it;
- each frame is registered to the previous *good* frame and chained:
  cam0_from_cam[t] = cam0_from_cam[g] @ g_from_t;
- the estimate comes from the first of these that passes its check:
  1. RGB-D feature odometry (`odometry.py`; when colour is given: texture constrains what a
     plane-like desk leaves free), checked by inlier count, ratio and plausible step;
  2. point-cloud GICP (small_gicp; or Open3D's legacy point-to-plane ICP) of strided,
     voxel-downsampled background points, initialised from the previous relative motion and
     checked by fitness (share of source points with a target point within the correspondence
     distance), inlier RMSE and plausible step;
  3. the same against the last keyframe (an older good frame, every `keyframe_every` frames);
  and when all fail the pose is predicted from the last motion, flagged, and the frame is never
  used as a reference, so one bad frame does not corrupt the rest;
- every `keyframe_every` frames the new keyframe is registered again to the previous one, and the
  correction is spread over the frames between (`key_refine`): one link per interval instead of
  one per frame, so the per-frame errors add up far less.
"""
from __future__ import annotations

import contextlib
import time
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from ..clip import Intrinsics
from .dynamic import DynamicConfig, camera_points, gradient_floor, moving_mask
from .joint import (JointConfig, PhotoFrame, RefMaps, depth_maps, exp_se3, photo_frame, photo_gradients, refine,
                    with_exclusion)
from .odometry import FeatureOdometry, OdometryConfig, inv_rigid
from .vignette import FalloffEstimate, VignetteConfig, falloff_gain, pair_equations


@dataclass(frozen=True)
class RegistrationConfig:
    method: str = "auto"            # "auto" (features + point-to-plane jointly, GICP fallback) |
                                    # "features" | "small_gicp" | "open3d" (geometry only)
    target_points: int = 6000       # raw background points per frame before voxelisation (sets the stride)
    voxel_frac: float = 0.012       # voxel = voxel_frac * median scene depth of the first frame ...
    voxel_min_m: float = 0.005      # ... clamped to [voxel_min_m, voxel_max_m]
    voxel_max_m: float = 0.05
    corr_voxels: float = 4.0        # max correspondence distance, in voxels
    max_iterations: int = 20
    threads: int = 1                # small_gicp / Open3D threads. 1 keeps the track bit-identical
                                    # across runs: their multi-threaded voxel grids and OpenMP
                                    # reductions sum in a timing-dependent order (measured: speeds
                                    # 2e-3 m/s apart between two runs with 2 threads); on 2 busy
                                    # cores 1 thread was also 1.5-5x faster (no OpenMP spin-waits)
    hand_dilate_frac: float = 0.02  # the hand mask grows by this share of the image width
    min_depth_m: float = 0.1        # depth outside [min_depth_m, max_depth_m] is invalid everywhere
    max_depth_m: float = 10.0       # (features, joint refinement, GICP): 65535 mm is no data, not 65.5 m
    min_points: int = 150           # fewer background points: no cloud registration
    min_fitness: float = 0.6
    max_rmse_voxels: float = 1.5
    max_step_m: float = 0.15        # per frame; a head-mounted camera at 30 fps moves far less
    max_step_deg: float = 15.0
    keyframe_every: int = 10
    key_refine: bool = True         # a frame that becomes the keyframe is registered again to the last one
                                    # (hand error 0.64 -> 0.36 cm mean on 11 two-hand clips, BENCHMARKS.md)
    key_agree_m: float = 0.01       # ... and that pose is kept when it stays this close to the chained one
    key_agree_deg: float = 1.0
    smooth_s: float = 0.2           # the chained poses are smoothed over this long a window (`smooth_poses`;
                                    # off below 5 frames, i.e. under 25 FPS)
    agree_m: float = 0.006          # a weak estimate may differ this much per frame from the prediction
    agree_deg: float = 0.8
    joint_points: int = 1200        # source points of the joint refinement (2000 -> 1200 with 2 instead of 3
                                    # iterations: equal accuracy on 6 synthetic clips, -35 % track CPU)
    min_joint_fitness: float = 0.5  # share of source points associated after the joint refinement
    odometry: OdometryConfig = field(default_factory=OdometryConfig)
    joint: JointConfig = field(default_factory=JointConfig)
    dynamic: DynamicConfig = field(default_factory=DynamicConfig)
    vignette: VignetteConfig = field(default_factory=VignetteConfig)

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class FrameReg:
    status: str          # "ref" | "joint" | "features" | "recovered" | "gicp" | "keyframe" | "failed" | "no_points"
    fitness: float = float("nan")   # GICP fitness, or feature inlier ratio
    rmse: float = float("nan")
    n_points: int = 0               # background points (GICP) or tracked features
    reference: int = -1
    ms: float = 0.0


def plausible_depth(depth: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """depth with values outside [lo, hi] metres set to NaN (a copy only when something changes)."""
    with np.errstate(invalid="ignore"):
        bad = (depth < lo) | (depth > hi)
    if not bad.any():
        return depth
    out = np.array(depth, dtype=np.float32, copy=True)
    out[bad] = np.nan
    return out


@contextlib.contextmanager
def _o3d_threads(o3d, n: int):
    """Open3D's thread count is process-wide: set it for one call and put it back (the synthetic
    renderer in the same process keeps its own setting)."""
    u = o3d.utility
    if not hasattr(u, "set_max_threads"):
        yield
        return
    old = u.get_max_threads()
    u.set_max_threads(max(1, int(n)))
    try:
        yield
    finally:
        u.set_max_threads(old)


def _rigid(T: np.ndarray) -> np.ndarray:
    """T with its rotation block projected back onto a rotation (SVD): a pose that is composed
    from an earlier pose and its inverse again and again must not pick up scale."""
    U, _, Vt = np.linalg.svd(T[:3, :3])
    out = T.copy()
    out[:3, :3] = U @ Vt
    return out


def _rotvec(R: np.ndarray) -> np.ndarray:
    """Axis times angle of rotation matrix R (angles well under 180 degrees)."""
    th = np.arccos(np.clip((np.trace(R) - 1) / 2, -1.0, 1.0))
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return w * (0.5 if th < 1e-9 else th / (2 * np.sin(th)))


def savgol_weights(window: int) -> np.ndarray:
    """The centre weights of a quadratic Savitzky-Golay filter over `window` (odd) frames."""
    m = window // 2
    k = np.arange(-m, m + 1, dtype=np.float64)
    return (3 * (3 * m * m + 3 * m - 1) - 15 * k * k) / ((2 * m - 1) * (2 * m + 1) * (2 * m + 3))


def smooth_poses(poses: np.ndarray, fps: float, cuts=(), window_s: float = 0.2, repeated=None) -> np.ndarray:
    """(N,4,4) chained camera poses -> the same smoothed by a quadratic Savitzky-Golay filter
    over about `window_s` seconds (an odd number of frames, at least 5; else unchanged), within
    each run of new pictures: a cut or a repeated frame (motion/repeats.py: the same picture
    again, not a second measurement of the motion) ends a run; the first and last window // 2
    frames of a run are kept.

    Why: each frame's registration error is independent of the next one's (about 0.3 mm and a
    few hundredths of a degree a frame on the rendered clips), while a head moves smoothly over
    a fifth of a second. Each step's error goes straight into the hand's speed, which matters for
    a hand that barely moves. A quadratic fit leaves steady and accelerating motion as it is
    (it does not round off a turn of the head the way a moving average does). Rotations are
    averaged as rotation vectors relative to the centre frame's."""
    from .cuts import segments

    P = np.asarray(poses, dtype=np.float64)
    n = len(P)
    w = int(window_s * fps + 1e-9)   # 0.2 s at 25 FPS is 5 frames, not 4.999...
    w -= 1 - w % 2
    if w < 5 or n < w:
        return P.copy()
    wts, m = savgol_weights(w), w // 2
    out = P.copy()
    rep = np.flatnonzero(np.asarray(repeated, dtype=bool)) if repeated is not None else np.zeros(0, int)
    for a, b in segments(n, [*cuts, *rep, *(rep + 1)]):
        for t in range(a + m, b - m):
            R0 = P[t, :3, :3]
            rv = sum(c * _rotvec(R0.T @ P[t + k, :3, :3]) for c, k in zip(wts, range(-m, m + 1)))
            out[t, :3, :3] = R0 @ exp_se3(np.concatenate([rv, np.zeros(3)]))[:3, :3]
            out[t, :3, 3] = wts @ P[t - m:t + m + 1, :3, 3]
    return out


def _rot_deg(T: np.ndarray) -> float:
    c = (np.trace(T[:3, :3]) - 1) / 2
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


UNSETTLED = object()   # `settled_gain()` before the falloff estimate is fixed


@dataclass
class RegInput:
    """What the registration makes of one frame without any other (`EgoMotion.prepare`): made
    beside the detector, so that `add`, a sequential chain, does only what needs the frame before."""

    depth: np.ndarray              # plausible depth (metres, NaN invalid)
    excl: np.ndarray | None        # the dilated exclusion (hand and what moves with it)
    feat: dict | None              # tracking-scale features before the falloff correction
    maps: RefMaps | None           # vertex and normal maps of the depth, before the exclusion


@dataclass
class _Frame:
    """What a reference frame keeps: its depth, hand exclusion, features and (lazily) its cloud."""

    index: int
    depth: np.ndarray
    excl: np.ndarray | None
    feat: dict | None
    cloud: object = None
    maps: RefMaps | None = None
    depth_maps: RefMaps | None = None


@dataclass
class _Cloud:
    points: np.ndarray       # (M,3) downsampled, for fitness checks
    native: object           # backend's cloud
    tree: object | None


class EgoMotion:
    """Streaming registration: call `add(depth, hand_mask, rgb)` once per frame, in order."""

    def __init__(self, K: Intrinsics, shape: tuple[int, int], cfg: RegistrationConfig = RegistrationConfig()):
        if cfg.method not in ("auto", "joint", "features", "small_gicp", "open3d"):
            raise ValueError(f"unknown registration method {cfg.method!r}")
        self.K, self.cfg = K, cfg
        h, w = shape
        self.stride = max(1, int(round(np.sqrt(h * w / max(cfg.target_points, 1)))))
        vs, us = np.mgrid[0:h:self.stride, 0:w:self.stride]
        self._rx = ((us - K.cx) / K.fx).astype(np.float32)
        self._ry = ((vs - K.cy) / K.fy).astype(np.float32)
        self._dil = max(0, int(round(cfg.hand_dilate_frac * w)))
        self.odo = FeatureOdometry(K, shape, cfg.odometry) if cfg.method in ("auto", "joint", "features") else None
        self.use_joint = cfg.method in ("auto", "joint")
        self.use_gicp = cfg.method in ("auto", "small_gicp", "open3d")
        self.src_stride = max(1, int(round(np.sqrt(h * w / max(cfg.joint_points, 1)))))
        self.map_stride = cfg.joint.stride or max(1, int(round(w / 160)))
        self.voxel: float | None = None
        self.poses: list[np.ndarray] = []
        self.frames: list[FrameReg] = []
        self._good: _Frame | None = None
        self._key: _Frame | None = None
        self._prev: _Frame | None = None
        self._vel = np.eye(4)          # last per-frame relative motion (prev_from_cur)
        self._moving: np.ndarray | None = None   # last frame's moving-region mask (tracking scale)
        self.moving_share: list[float] = []
        self.key_corrections: list[tuple] = []   # (frame, mm, degrees) of each keyframe re-registration kept
        self._key_rng = np.random.default_rng(cfg.odometry.seed + 1)   # that re-registration's RANSAC draws
        self._since_key = 0
        # the camera's brightness falloff (vignette.py): learnt from the first registered pairs
        self.falloff = FalloffEstimate(cfg.vignette) if (self.odo is not None and cfg.vignette.enabled) else None
        self._gain: np.ndarray | None = None

    # ---- clouds -------------------------------------------------------------------------
    def _exclusion(self, hand_mask: np.ndarray | None) -> np.ndarray | None:
        if hand_mask is None or not hand_mask.any():
            return None
        if not self._dil:
            return hand_mask
        import cv2

        k = np.ones((2 * self._dil + 1,) * 2, np.uint8)   # a square: separable, so O(1) per pixel
        return cv2.dilate(hand_mask.view(np.uint8) if hand_mask.dtype == bool else hand_mask, k).astype(bool)

    def background_points(self, depth: np.ndarray, excl: np.ndarray | None) -> np.ndarray:
        """Strided back-projection of the valid depth outside the (dilated) hand mask."""
        s = self.stride
        z = depth[::s, ::s]
        with np.errstate(invalid="ignore"):
            ok = np.isfinite(z) & (z >= self.cfg.min_depth_m) & (z <= self.cfg.max_depth_m)
        if excl is not None:
            ok &= ~excl[::s, ::s]
        zz = z[ok]
        return np.stack([self._rx[ok] * zz, self._ry[ok] * zz, zz], axis=1).astype(np.float64)

    def _cloud(self, f: _Frame) -> _Cloud | None:
        if f.cloud is None:
            pts = self.background_points(f.depth, f.excl)
            if self.voxel is None:
                c = self.cfg
                med = float(np.median(pts[:, 2])) if len(pts) else 1.0
                self.voxel = float(np.clip(c.voxel_frac * med, c.voxel_min_m, c.voxel_max_m))
            f.cloud = self._prepare(pts) if len(pts) >= self.cfg.min_points else False
        return f.cloud or None

    def _prepare(self, pts: np.ndarray) -> _Cloud | bool:
        if self.cfg.method == "open3d":
            from .._o3d import open3d

            o3d = open3d()
            with _o3d_threads(o3d, self.cfg.threads):
                pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts)).voxel_down_sample(self.voxel)
                pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=4 * self.voxel, max_nn=20))
            cl = _Cloud(np.asarray(pc.points), pc, None)
        else:
            import small_gicp

            pc, tree = small_gicp.preprocess_points(pts, downsampling_resolution=self.voxel, num_neighbors=10,
                                                    num_threads=self.cfg.threads)
            cl = _Cloud(pc.points()[:, :3], pc, tree)
        return cl if len(cl.points) >= self.cfg.min_points // 2 else False

    def _align(self, tgt: _Cloud, src: _Cloud, init: np.ndarray) -> tuple[np.ndarray, float, float]:
        """-> (tgt_from_src, fitness, inlier RMSE in metres)."""
        corr = self.cfg.corr_voxels * self.voxel
        if self.cfg.method == "open3d":
            from .._o3d import open3d

            o3d = open3d()
            reg = o3d.pipelines.registration
            with _o3d_threads(o3d, self.cfg.threads):
                r = reg.registration_icp(src.native, tgt.native, corr, init,
                                         reg.TransformationEstimationPointToPlane(),
                                         reg.ICPConvergenceCriteria(max_iteration=self.cfg.max_iterations))
            return np.asarray(r.transformation), float(r.fitness), float(r.inlier_rmse)
        import small_gicp

        r = small_gicp.align(tgt.native, src.native, tgt.tree, init_T_target_source=init, registration_type="GICP",
                             max_correspondence_distance=corr, num_threads=self.cfg.threads,
                             max_iterations=self.cfg.max_iterations)
        T = np.asarray(r.T_target_source)
        moved = src.points @ T[:3, :3].T + T[:3, 3]
        _, d2 = tgt.tree.batch_nearest_neighbor_search(moved, num_threads=self.cfg.threads)
        d2 = np.asarray(d2, dtype=np.float64).reshape(-1)
        inl = d2 <= corr * corr
        fit = float(inl.mean()) if d2.size else 0.0
        rmse = float(np.sqrt(d2[inl].mean())) if inl.any() else float("inf")
        return T, fit, rmse

    def _plausible(self, T: np.ndarray, gap: int) -> bool:
        return (np.linalg.norm(T[:3, 3]) <= self.cfg.max_step_m * gap
                and _rot_deg(T) <= self.cfg.max_step_deg * gap)

    # ---- streaming ----------------------------------------------------------------------
    def prepare(self, depth: np.ndarray, hand_mask: np.ndarray | None, rgb: np.ndarray | None = None,
                gain=UNSETTLED) -> RegInput:
        """The per-frame part of `add` (a pure function of the frame and the configuration): any
        thread, any instance with the same configuration, in any order. gain: the chain's
        `settled_gain()`; when settled, the falloff correction and what derives from it are made
        here too (`add` makes them again if the chain's gain turns out to differ)."""
        depth = plausible_depth(depth, self.cfg.min_depth_m, self.cfg.max_depth_m)
        excl = self._exclusion(hand_mask)
        feat = self.odo.prepare_base(rgb, excl, depth) if (self.odo is not None and rgb is not None) else None
        if feat is not None and self.use_joint and self.cfg.dynamic.enabled:
            K, s = self.K, self.odo.s
            feat["points"] = camera_points(feat["z"], K.fx * s, K.fy * s, (K.cx + 0.5) * s - 0.5, (K.cy + 0.5) * s - 0.5)
        if feat is not None and gain is not UNSETTLED:
            FeatureOdometry.correct(feat, gain)
            if self.use_joint and self.cfg.joint.photo_weight > 0:
                feat["photo_grads"] = photo_gradients(feat["gs"])
            if self.use_joint and self.cfg.dynamic.enabled:
                feat["move_grad"] = gradient_floor(feat["gs"], self.cfg.dynamic)
        maps = depth_maps(depth, self.K, self.map_stride) if (self.use_joint and feat is not None) else None
        return RegInput(depth, excl, feat, maps)

    def settled_gain(self):
        """The falloff correction every later frame of this chain gets (None: none), once it no
        longer changes; else UNSETTLED. Read from the detect stage's thread: an attribute read."""
        if self.falloff is None:
            return None
        return self._gain if self.falloff.fixed else UNSETTLED

    def add(self, depth: np.ndarray | None, hand_mask: np.ndarray | None, rgb: np.ndarray | None = None,
            prepared: RegInput | None = None) -> np.ndarray:
        """Register the next frame; returns its pose cam0_from_cam (4x4). prepared: the frame's
        `prepare(depth, hand_mask, rgb)`, made beforehand (then depth, hand_mask, rgb are unused)."""
        t0 = time.perf_counter()
        t = len(self.poses)
        inp = prepared if prepared is not None else self.prepare(depth, hand_mask, rgb)
        feat = inp.feat
        if feat is not None:
            self.odo.finish(feat, self._gain, keep_raw=self.falloff is not None and not self.falloff.fixed)
        cur = _Frame(t, inp.depth, inp.excl, feat, depth_maps=inp.maps)
        rec = FrameReg(status="no_points")
        if self._good is None:                         # the first usable frame is the reference
            pose = self._predict(t)
            self.moving_share.append(0.0)
            if feat is not None or self._cloud(cur) is not None:
                self._good = self._key = cur
                rec.status, rec.reference = ("ref" if t == 0 else "features"), t
        else:
            pose, rec = self._register(cur, rec)
        if feat is not None:   # needed while this frame is the current one only: kept references stay small
            feat.pop("points", None)
            feat.pop("move_grad", None)
        rec.ms = (time.perf_counter() - t0) * 1e3
        self._prev = cur
        self.poses.append(pose)
        self.frames.append(rec)
        return pose

    def _predict(self, t: int) -> np.ndarray:
        if self._good is None:
            return np.eye(4) if not self.poses else self.poses[-1].copy()
        g = self._good.index
        return self.poses[g] @ np.linalg.matrix_power(self._vel, t - g)

    def _agrees(self, T: np.ndarray, guess: np.ndarray, gap: int) -> bool:
        """A weakly supported estimate must stay near the constant-velocity prediction (head
        motion is smooth; a wrong RANSAC consensus, e.g. on the forearm, usually is not)."""
        d = inv_rigid(guess) @ T
        step = np.linalg.norm(guess[:3, 3])
        return (np.linalg.norm(d[:3, 3]) <= self.cfg.agree_m * gap + 0.5 * step
                and _rot_deg(d) <= self.cfg.agree_deg * gap + 0.5 * _rot_deg(guess))

    def _accept(self, cur: _Frame, ref: _Frame, T: np.ndarray, rec: FrameReg, status: str,
                update_velocity: bool = True) -> np.ndarray:
        if update_velocity and cur.index - ref.index == 1:
            self._vel = T
        rec.status, rec.reference = status, ref.index
        self._good = cur
        self._since_key += 1
        if self._since_key >= self.cfg.keyframe_every:
            self._key, self._since_key = cur, 0
        return self.poses[ref.index] @ T

    def _maps(self, f: _Frame) -> RefMaps:
        if f.maps is None:
            base = f.depth_maps if f.depth_maps is not None else depth_maps(f.depth, self.K, self.map_stride)
            f.maps, f.depth_maps = with_exclusion(base, f.excl), None
        return f.maps

    def _photo(self, f: _Frame) -> PhotoFrame | None:
        """The frame's photometric data at tracking scale (lazily, once), or None without colour."""
        if f.feat is None or self.cfg.joint.photo_weight <= 0:
            return None
        if "photo" not in f.feat:
            ft = f.feat
            if "photo_grads" not in ft:   # kept while the frame's exclusions change its selection
                ft["photo_grads"] = photo_gradients(ft["gs"])
            f.feat["photo"] = photo_frame(ft["gs"], ft["z"], ft["mask"] > 0, self.K, self.odo.s,
                                          self.cfg.joint.photo_points, ft["photo_grads"])
        return f.feat["photo"]

    def _source(self, f: _Frame) -> np.ndarray:
        s = self.src_stride
        z = f.depth[::s, ::s]
        ok = np.isfinite(z)
        if f.excl is not None:
            ok &= ~f.excl[::s, ::s]
        vs, us = np.nonzero(ok)
        zz = z[ok].astype(np.float64)
        return np.stack([(us * s - self.K.cx) / self.K.fx * zz, (vs * s - self.K.cy) / self.K.fy * zz, zz], 1)

    def _moving_mask(self, cur: _Frame, ref: _Frame, ref_from_cur: np.ndarray) -> np.ndarray:
        o, K = self.odo, self.K
        s = o.s
        return moving_mask(ref.feat["gs"], cur.feat["gs"], cur.feat["z"], ref_from_cur, K.fx * s, K.fy * s,
                           (K.cx + 0.5) * s - 0.5, (K.cy + 0.5) * s - 0.5, self.cfg.dynamic, cur.feat.get("points"),
                           cur.feat.get("move_grad"))

    def _learn_falloff(self, cur: _Frame, ref: _Frame, ref_from_cur: np.ndarray) -> None:
        """One registered pair towards the falloff estimate; once it is used, the frames kept as
        references are corrected with it (again, while it changes), as every later frame is."""
        est = self.falloff
        if est is None or est.fixed or "raw" not in cur.feat or "raw" not in ref.feat:
            return
        import cv2

        K, s = self.K, self.odo.s
        sm = []
        for f in (ref, cur):   # each frame's smoothed raw grey once (a frame is current, then reference)
            if "raw_s" not in f.feat:
                f.feat["raw_s"] = cv2.GaussianBlur(f.feat["raw"].astype(np.float32), (5, 5), 1.0)
            sm.append(f.feat["raw_s"])
        eq = pair_equations(sm[0], sm[1], cur.feat["z"], cur.feat["mask"] > 0, ref.feat["mask"] > 0, ref_from_cur,
                            K.fx * s, K.fy * s, (K.cx + 0.5) * s - 0.5, (K.cy + 0.5) * s - 0.5, self.cfg.vignette)
        if eq is None:
            return
        est.add(*eq)
        if est.pairs < self.cfg.vignette.apply_after:
            return
        th = est.theta if est.fixed else est.current()
        h, w = cur.feat["grey"].shape
        self._gain = falloff_gain(th, w, h) if np.any(th) else None
        for f in {id(f): f for f in (cur, self._good, self._key, self._prev) if f is not None and f.feat}.values():
            if "raw" in f.feat:
                FeatureOdometry.correct(f.feat, self._gain)

    def _exclude(self, cur: _Frame, m: np.ndarray) -> None:
        """Take mask m (tracking scale) out of the current frame's features, direct term and geometry."""
        import cv2

        cur.feat["mask"][m] = 0
        cur.feat.pop("photo", None)
        h, w = cur.depth.shape
        full = m if m.shape == (h, w) else cv2.resize(m.view(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST) > 0
        cur.excl = full if cur.excl is None else (cur.excl | full)
        cur.cloud = None

    def _joint(self, cur: _Frame, ref: _Frame, T0: np.ndarray, feats, iterations: int | None = None):
        src = self._source(cur)
        if len(src) < self.cfg.min_points:
            return None, None
        pc, pr = self._photo(cur), self._photo(ref)
        photo = (pc, pr, ref.feat["mask"] > 0) if (pc is not None and pr is not None) else None
        cfg = self.cfg.joint if iterations is None else replace(self.cfg.joint, iterations=iterations)
        return refine(T0, src, self._maps(ref), self.K, feats, cfg, photo)

    def _feats_outside(self, feats, m: np.ndarray):
        """The 3D pairs whose current-frame point does not fall in mask m (tracking scale)."""
        if feats is None:
            return None
        A, B = feats
        K, s = self.K, self.odo.s
        u = np.rint((A[:, 0] / A[:, 2] * K.fx + K.cx) * s).astype(int).clip(0, m.shape[1] - 1)
        v = np.rint((A[:, 1] / A[:, 2] * K.fy + K.cy) * s).astype(int).clip(0, m.shape[0] - 1)
        keep = ~m[v, u]
        return (A[keep], B[keep]) if keep.sum() >= self.cfg.odometry.min_inliers else None

    def _without_moving(self, cur: _Frame, ref: _Frame, T, info, feats):
        """(T, info, mask or None): what the estimate T does not explain moved on its own
        (dynamic.py): it is taken out of the current frame and the frame solved again."""
        dyn = self.cfg.dynamic
        if T is None or not dyn.enabled or "gs" not in ref.feat:
            return T, info, None
        m = self._moving_mask(cur, ref, T)
        if not dyn.min_share <= float(m.mean()) <= dyn.max_share:
            return T, info, None
        self._exclude(cur, m)
        T2, info2 = self._joint(cur, ref, T, self._feats_outside(feats, m), dyn.resolve_iterations)
        return (T2, info2, m) if T2 is not None else (T, info, m)

    def _key_pose(self, cur: _Frame, key: _Frame, pose: np.ndarray) -> np.ndarray:
        """cur's pose registered directly to the previous keyframe, starting from the chained
        pose: the chain's per-frame errors add up as a random walk, so one link per keyframe
        interval instead of `keyframe_every` holds the drift down. Made only when features are
        tracked across the interval, and kept only when it stays near the chained pose (a wrong
        solve over the longer baseline must not replace a good one)."""
        if key.feat is None:
            return pose
        init = inv_rigid(self.poses[key.index]) @ pose
        # on copies, with its own random draws: unless the result is kept, the frame's tracks and
        # exclusions and the chain's RANSAC draws stay as they were for the frames after it
        probe = replace(cur, feat={**cur.feat, "mask": cur.feat["mask"].copy()}, cloud=None)
        rng, self.odo.rng = self.odo.rng, self._key_rng
        try:
            r = self.odo.estimate(dict(key.feat), probe.feat, key.depth, cur.depth, init=init)
        finally:
            self.odo.rng = rng
        if r.T is None or r.A is None or r.n_inliers < self.cfg.odometry.min_inliers:
            return pose   # no texture tracked across the interval: geometry alone slides on a desk plane
        feats = (r.A, r.B)
        Tk, info = self._joint(probe, key, init, feats)
        Tk, info, _ = self._without_moving(probe, key, Tk, info, feats)   # what moved since the keyframe
        if Tk is None or info["fitness"] < self.cfg.min_joint_fitness:
            return pose
        d = inv_rigid(init) @ Tk
        if np.linalg.norm(d[:3, 3]) > self.cfg.key_agree_m or _rot_deg(d) > self.cfg.key_agree_deg:
            return pose
        new = _rigid(self.poses[key.index] @ Tk)
        # kept: the frame, the next frames' reference, goes on without what moved since the
        # keyframe (a shadow creeping under the per-frame test's 1.5 px moved further over the
        # interval) and hands on the tracks that held across it
        for k in ("mask", "corners", "lifted", "corner_points"):
            if k in probe.feat:
                cur.feat[k] = probe.feat[k]
        cur.feat.pop("photo", None)
        cur.excl, cur.cloud = probe.excl, None
        self.key_corrections.append((cur.index, round(float(np.linalg.norm(d[:3, 3])) * 1e3, 2), round(_rot_deg(d), 3)))
        # the correction spread over the interval (a step in one frame would be a speed spike)
        C = new @ inv_rigid(pose)
        xi = np.concatenate([_rotvec(C[:3, :3]), C[:3, 3]])
        n = cur.index - key.index
        for i in range(key.index + 1, cur.index):
            self.poses[i] = _rigid(exp_se3(xi * ((i - key.index) / n)) @ self.poses[i])
        return new

    def _register(self, cur: _Frame, rec: FrameReg) -> tuple[np.ndarray, FrameReg]:
        g, prev = self._good, self._prev
        t = cur.index
        guess = np.linalg.matrix_power(self._vel, t - g.index)
        dyn = self.cfg.dynamic
        moving = None
        if dyn.enabled and cur.feat is not None and self._moving is not None and self._moving.shape == cur.feat["mask"].shape:
            self._exclude(cur, self._moving)     # what moved in the last frame probably still does
        if cur.feat is not None:
            # against the last good frame; after a failure also against the previous frame (pose
            # predicted), so a run of misses cannot strand the chain on an old frame
            for ref, status in ((g, "features"), (prev, "recovered")):
                if ref is None or ref.feat is None or (status == "recovered" and ref is g):
                    continue
                gap = t - ref.index
                init = inv_rigid(self.poses[ref.index]) @ self.poses[g.index] @ guess
                r = self.odo.estimate(ref.feat, cur.feat, ref.depth, cur.depth, init=init if gap > 1 else None)
                rec.n_points, rec.fitness, rec.rmse = r.n_tracked, r.n_inliers / max(r.n_tracked, 1), r.rmse
                strong = r.T is not None and r.n_inliers >= self.cfg.odometry.strong_ratio * max(r.n_tracked, 1)
                T = r.T if (r.T is not None and self._plausible(r.T, gap)) else None
                if self.use_joint:
                    feats = (r.A, r.B) if r.A is not None else None
                    Tj, info = self._joint(cur, ref, T if T is not None else init, feats)
                    Tj, info, m = self._without_moving(cur, ref, Tj, info, feats)
                    moving = m if m is not None else moving
                    if Tj is not None:
                        rec.fitness, rec.rmse = info["fitness"], info["rmse"]
                        T = Tj if (info["fitness"] >= self.cfg.min_joint_fitness and self._plausible(Tj, gap)) else None
                if T is not None and (strong or self._agrees(T, init, gap)):
                    st = status if not self.use_joint else ("joint" if status == "features" else status)
                    self._moving = moving
                    self.moving_share.append(float(moving.mean()) if moving is not None else 0.0)
                    key = self._key
                    pose = self._accept(cur, ref, T, rec, st, update_velocity=strong and gap == 1)
                    self._learn_falloff(cur, ref, T)
                    if self.use_joint and self.cfg.key_refine and self._key is cur and key is not None and key is not ref:
                        pose = self._key_pose(cur, key, pose)
                    return pose, rec
        self._moving = None
        self.moving_share.append(0.0)
        if self.use_gicp:
            src = self._cloud(cur)
            refs = [(g, guess)]
            k = self._key
            if k is not g:
                refs.append((k, inv_rigid(self.poses[k.index]) @ self.poses[g.index] @ guess))
            for (ref, init), status in zip(refs, ("gicp", "keyframe")):
                tgt = self._cloud(ref)
                if src is None or tgt is None:
                    continue
                T, fit, rmse = self._align(tgt, src, init)
                rec.fitness, rec.rmse, rec.n_points = fit, rmse, int(len(src.points))
                if (fit >= self.cfg.min_fitness and rmse <= self.cfg.max_rmse_voxels * self.voxel
                        and self._plausible(T, t - ref.index)):
                    return self._accept(cur, ref, T, rec, status), rec
        rec.status, rec.reference = ("failed" if (cur.feat is not None or self._cloud(cur) is not None)
                                     else "no_points"), g.index
        return self._predict(t), rec

    # ---- results ------------------------------------------------------------------------
    def _key_mm(self) -> list[float]:
        out = [0.0] * len(self.poses)
        for f, mm, _ in self.key_corrections:
            out[f] = mm
        return out

    def diagnostics(self) -> dict:
        st = [f.status for f in self.frames]
        counts: dict[str, int] = {}
        for s in st:
            counts[s] = counts.get(s, 0) + 1
        return {
            "method": self.cfg.method, "stride": self.stride, "voxel_m": self.voxel,
            "counts": counts, "status": st,
            "fitness": [round(f.fitness, 4) if np.isfinite(f.fitness) else None for f in self.frames],
            "rmse_m": [round(f.rmse, 5) if np.isfinite(f.rmse) else None for f in self.frames],
            "n_points": [f.n_points for f in self.frames],
            "reference": [f.reference for f in self.frames],
            "failed_frames": [i for i, s in enumerate(st) if s in ("failed", "no_points")],
            "fallback_frames": [i for i, s in enumerate(st) if s in (("recovered", "gicp", "keyframe") if self.odo
                                                                       else ("keyframe",))],
            "ms_mean": float(np.mean([f.ms for f in self.frames])) if self.frames else 0.0,
            "moving_share": [round(x, 4) for x in self.moving_share],   # picture share masked as moving (dynamic.py)
            # per frame: the keyframe re-registration's correction kept there, mm (0: none; `key_refine`)
            "key_correction_mm": self._key_mm(),
            "falloff": (None if self.falloff is None or not self.falloff.fixed   # log falloff terms (vignette.py)
                        else [round(float(x), 5) for x in self.falloff.theta]),
        }
