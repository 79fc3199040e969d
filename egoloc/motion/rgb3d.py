"""`--mode 3d-rgb`: approximate metric 3D hand speed from RGB alone, with no depth and no weights.

The hand's distance comes from its apparent size through a pinhole model:

- **MediaPipe landmarks (PnP)**: MediaPipe Hands gives 21 image landmarks and 21 *metric*,
  hand-centred world landmarks (`multi_hand_world_landmarks`, metres, from a learned average
  hand). `cv2.solvePnP` of the world landmarks onto the image landmarks, with the camera
  intrinsics, gives the hand's pose; the hand's distance Z is the mean camera-frame depth of the
  posed landmarks. Error sources: the wearer's hand differs from MediaPipe's average hand
  (roughly +-10-15 % in size, i.e. the same relative error in Z), landmark jitter, and the
  guessed focal length (Z scales with fx).
- **Mask area (any detector: masks/, grounded-sam, ...)**: Z = fx * sqrt(hand_area_m2 / area_px),
  where `hand_area_m2` is the hand's assumed visible silhouette area (default 0.012 m^2: an adult
  hand, palm plus fingers, seen from the back; a fist or an edge-on hand shows less, so Z is then
  overestimated). This is the fallback whenever a frame has no world landmarks.

The 3D hand point is the mask centroid back-projected at Z (the same point that `--mode 3d`
lifts). Z is by far the noisiest coordinate: MediaPipe's world landmarks change their size from
frame to frame, so PnP distances jitter by ~5 % (3-4 cm at 0.7 m, i.e. ~1 m/s at 30 fps if taken
raw), and a 2 % mask-area jitter is a 1 % depth jitter. So log Z is smoothed over
`depth_window_s` (0.3 s: a running median, then a running mean of it) before back-projection;
the image-plane position, which is precise, is not smoothed.

Camera motion: the 2D compensation of `--mode 2d` (`PlanarMotion`: background features, hand
masked out, RANSAC homography frame t -> frame 0) moves the hand's pixel to frame 0's image; the
hand point is put on that frame-0 viewing ray at its measured distance (`transfer_to_frame0`).
That is exact for a rotating head and close for a head that translates while it keeps looking at
the workspace (the hand is near the background plane that the homography fits); head translation
*towards* the hand and parallax between hand and background are not recovered and leak into the
hand speed. Positions are reported in frame-0 camera coordinates like `--mode 3d`; there is no
metric camera pose (cam0_from_cam is null), the homographies are in diagnostics.

Like the other modes it shares the per-frame pass of motion/stream.py: a scene cut restarts the
homography chain (and the distance smoothing), and a repeated picture reuses the previous
frame's detection and gets an interpolated position.

Intrinsics: the clip's own (clip.json, or `--intrinsics FILE`), else guessed from a horizontal
field of view of `hfov_deg` (default 65 degrees: typical of phone main cameras and of head-worn
cameras in their linear mode; GoPro wide modes are ~120 degrees and need `--intrinsics FILE`, or
`Rgb3dConfig(hfov_deg=...)` from Python). The guess is recorded in the track's diagnostics.

What the speeds mean: metres per second in the first frame's camera orientation, with a scale
error equal to the hand-size error (PnP: the wearer vs MediaPipe's average hand; area: the true
vs assumed silhouette area) times the focal-length error. Timing (where the hand is slowest),
which is what EgoLoc's sampling uses, does not depend on that scale.
"""
from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass

import numpy as np

from ..clip import Intrinsics
from ..hands.base import HandObservation, observation_arrays
from ..hands.mediapipe_hands import MediapipeDetector
from .cuts import CutConfig, RestartingMotion, segments
from .planar import PlanarMotion
from .repeats import RepeatConfig
from .speed import scene_speed
from .stream import StageTimes, run_stream
from .track import Track

DEFAULT_HFOV_DEG = 65.0
DEFAULT_HAND_AREA_M2 = 0.012


@dataclass(frozen=True)
class Rgb3dConfig:
    hfov_deg: float = DEFAULT_HFOV_DEG        # used only when the clip has no intrinsics
    hand_area_m2: float = DEFAULT_HAND_AREA_M2  # mask-area depth: assumed visible hand area
    use_landmarks: bool = True                 # PnP on MediaPipe world landmarks when present
    depth_window_s: float = 0.3                # smoothing of log Z (median, then mean); 0 = off
    min_area_px: int = 16                      # smaller masks give no depth
    z_range_m: tuple[float, float] = (0.08, 3.0)  # an egocentric hand is within reach: others rejected

    def to_dict(self) -> dict:
        d = asdict(self)
        d["z_range_m"] = list(self.z_range_m)
        return d

    def validate(self) -> None:
        from ..errors import InputError

        if not 5.0 <= float(self.hfov_deg) <= 175.0:
            raise InputError(f"hfov must be between 5 and 175 degrees (got {self.hfov_deg})")
        if not float(self.hand_area_m2) > 0:
            raise InputError(f"hand area must be positive (got {self.hand_area_m2})")
        if not float(self.depth_window_s) >= 0:
            raise InputError(f"depth smoothing window must be >= 0 seconds (got {self.depth_window_s})")


def depth_window_frames(cfg: "Rgb3dConfig", fps: float) -> int:
    """The smoothing window in frames: depth_window_s seconds, odd, at least 1."""
    k = int(round(float(cfg.depth_window_s) * float(fps)))
    return max(1, k | 1) if k >= 2 else 1


def guess_intrinsics(width: int, height: int, hfov_deg: float = DEFAULT_HFOV_DEG) -> Intrinsics:
    """Square pixels, principal point at the image centre, fx from the horizontal field of view."""
    f = (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
    return Intrinsics(fx=f, fy=f, cx=width / 2.0, cy=height / 2.0)


def clip_intrinsics(clip, hfov_deg: float = DEFAULT_HFOV_DEG) -> tuple[Intrinsics, str]:
    if clip.intrinsics is not None:
        return clip.intrinsics, "clip"
    return guess_intrinsics(clip.width, clip.height, hfov_deg), f"guessed (hfov {hfov_deg:g} deg)"


def rgb3d_params(clip, cfg: Rgb3dConfig) -> dict:
    """Provenance and cache-key part: the config and the intrinsics actually used (an
    --intrinsics file is not part of the clip's content key)."""
    cfg.validate()
    K, src = clip_intrinsics(clip, cfg.hfov_deg)
    return {**cfg.to_dict(), "intrinsics": {**K.to_dict(), "source": src}}


# ---- distance from apparent size ---------------------------------------------------------------
def depth_from_area(area_px: float, fx: float, fy: float, hand_area_m2: float = DEFAULT_HAND_AREA_M2) -> float:
    """Pinhole: a fronto-parallel patch of area A at distance Z covers A * fx * fy / Z^2 pixels."""
    if not area_px > 0:
        return float("nan")
    return float(math.sqrt(hand_area_m2 * fx * fy / area_px))


def depth_from_landmarks(image_px: np.ndarray, world_m: np.ndarray, K: Intrinsics) -> float:
    """Mean camera-frame depth of the 21 world landmarks posed by PnP onto the image landmarks."""
    import cv2

    obj = np.ascontiguousarray(world_m, dtype=np.float64).reshape(-1, 1, 3)
    img = np.ascontiguousarray(image_px, dtype=np.float64).reshape(-1, 1, 2)
    if len(obj) < 6 or not (np.all(np.isfinite(obj)) and np.all(np.isfinite(img))):
        return float("nan")
    Km, dist = K.matrix(), np.zeros(4)
    try:
        ok, rvec, tvec = cv2.solvePnP(obj, img, Km, dist, flags=cv2.SOLVEPNP_SQPNP)
        if ok:
            rvec, tvec = cv2.solvePnPRefineLM(obj, img, Km, dist, rvec, tvec)
    except cv2.error:
        return float("nan")
    if not ok:
        return float("nan")
    R, _ = cv2.Rodrigues(rvec)
    z = (obj.reshape(-1, 3) @ R.T + tvec.reshape(1, 3))[:, 2]
    if not np.all(z > 0):
        return float("nan")
    return float(z.mean())


def transfer_to_frame0(H: np.ndarray, uv: np.ndarray, X: np.ndarray, K: Intrinsics) -> np.ndarray:
    """The hand point in frame-0 camera coordinates: its frame-t pixel mapped by the background
    homography to frame 0 gives the viewing ray there, its distance from the camera is kept.

    Exact for a purely rotating camera (H = K R K^-1 and rotation keeps distances); for a head
    that translates while it keeps looking at the workspace (the common egocentric case, and the
    synthetic benchmark's), the homography of the dominant background plane still moves the
    hand, which is near that plane, to about the right ray, where decomposing H into a rotation
    would not (the translation would be read as a rotation of the same image motion)."""
    if not (np.all(np.isfinite(uv)) and np.all(np.isfinite(X))):
        return np.full(3, np.nan)
    p = H @ np.array([uv[0], uv[1], 1.0])
    if not np.isfinite(p).all() or abs(p[2]) < 1e-12:
        return np.full(3, np.nan)
    u0, v0 = p[0] / p[2], p[1] / p[2]
    ray = np.array([(u0 - K.cx) / K.fx, (v0 - K.cy) / K.fy, 1.0])
    return ray / np.linalg.norm(ray) * float(np.linalg.norm(X))


def smooth_log_depth(z: np.ndarray, window: int) -> np.ndarray:
    """Robust smoothing of the hand distance: a centred running median of log z (rejects single
    frame outliers), then a centred running mean of that (removes the median's steps, which
    would be speed spikes), both over the known values within +-window//2. NaN stays NaN."""
    z = np.asarray(z, dtype=np.float64)
    if window <= 1:
        return z.copy()
    r = window // 2
    ok = np.isfinite(z) & (z > 0)
    lz = np.where(ok, np.log(np.where(ok, z, 1.0)), np.nan)
    med = np.full_like(z, np.nan)
    for t in np.flatnonzero(ok):
        med[t] = float(np.nanmedian(lz[max(0, t - r):t + r + 1]))
    out = np.full_like(z, np.nan)
    for t in np.flatnonzero(ok):
        out[t] = math.exp(float(np.nanmean(med[max(0, t - r):t + r + 1])))
    return out


# ---- MediaPipe with world landmarks -------------------------------------------------------------
class MediapipeWorldDetector(MediapipeDetector):
    """The MediaPipe detector, each candidate also carrying `world_landmarks` (21, 3) metres (for PnP)."""

    def _observations(self, result, shape):
        out = super()._observations(result, shape)
        h, w = shape
        worlds = []
        for lms, wl in zip(result.multi_hand_landmarks or [], getattr(result, "multi_hand_world_landmarks", None) or []):
            pts = np.array([[p.x * w, p.y * h] for p in lms.landmark], dtype=np.float64)
            worlds.append((pts, np.array([[p.x, p.y, p.z] for p in wl.landmark], dtype=np.float64)))
        for o in out:
            o.world_landmarks = next((W for P, W in worlds if o.landmarks is not None and np.allclose(P, o.landmarks)), None)
        return out


def adapt_detector(detector):
    """A MediaPipe detector becomes its world-landmark variant (same settings); others unchanged."""
    if isinstance(detector, MediapipeDetector) and not isinstance(detector, MediapipeWorldDetector):
        new = MediapipeWorldDetector.__new__(MediapipeWorldDetector)
        new.__dict__.update(detector.__dict__)
        return new
    return detector


# ---- the mode ------------------------------------------------------------------------------------
def candidate_depth(c: HandObservation, K: Intrinsics, cfg: Rgb3dConfig) -> tuple[float, str]:
    """(Z metres, source) for one detected hand: PnP on world landmarks, else the mask's area."""
    lo, hi = cfg.z_range_m
    W = getattr(c, "world_landmarks", None)
    if cfg.use_landmarks and W is not None and c.landmarks is not None:
        z = depth_from_landmarks(c.landmarks, W, K)
        if np.isfinite(z) and lo <= z <= hi:
            return z, "pnp"
    if c.mask is not None:
        area = float(np.count_nonzero(c.mask))
        if area >= cfg.min_area_px:
            z = depth_from_area(area, K.fx, K.fy, cfg.hand_area_m2)
            if np.isfinite(z) and lo <= z <= hi:
                return z, "area"
    return float("nan"), "none"


def run_rgb3d(clip, detector, params: dict, cfg: Rgb3dConfig, planar_cfg, compensate: bool, max_gap: int,
              smoothing: int | None, progress=None, repeat_cfg: RepeatConfig = RepeatConfig(),
              cut_cfg: CutConfig = CutConfig(), threads: int = 1):
    """The shared per-frame pass (motion/stream.py: cuts, repeats, detection, per-candidate
    distance, homographies), then the detector's hand choice, depth filtering per scene,
    back-projection, rotation into frame 0, repeats and gaps filled, speed."""
    cfg.validate()
    n = clip.num_frames
    times = StageTimes()
    t_all = time.perf_counter()
    K, k_source = clip_intrinsics(clip, cfg.hfov_deg)
    shape = (clip.height, clip.width)
    plane = RestartingMotion(lambda: PlanarMotion(shape, planar_cfg)) if compensate else None

    def register(f, excl):
        plane.repeat() if f.repeat else plane.add(f.rgb, excl)

    s = run_stream(clip, detector, need_rgb=True, need_depth=False, lift=lambda f, c: candidate_depth(c, K, cfg),
                   motion=plane, register=register, repeat_cfg=repeat_cfg, cut_cfg=cut_cfg, skip_repeats=True,
                   threads=threads, progress=progress, times=times)
    cuts, repeated = s.cuts, s.repeated

    t0 = time.perf_counter()
    chosen = detector.finish(s.observations, cuts=cuts)
    times.hands += time.perf_counter() - t0

    t0 = time.perf_counter()
    detected, hand_px, score, landmarks = observation_arrays(chosen)
    z_raw = np.full(n, np.nan)
    sources: dict[str, int] = {}
    for i, o in enumerate(chosen):
        if not o.detected or repeated[i]:   # a repeated picture's position is interpolated later
            continue
        z, src = s.lifted[i].get(id(o), (float("nan"), "none"))
        z_raw[i] = z
        sources[src] = sources.get(src, 0) + 1
    z = np.full(n, np.nan)
    for a, b in segments(n, cuts):      # the distance is never smoothed across a cut
        z[a:b] = smooth_log_depth(z_raw[a:b], depth_window_frames(cfg, clip.fps))
    hand_cam = np.full((n, 3), np.nan)
    for i in np.flatnonzero(np.isfinite(z) & np.all(np.isfinite(hand_px), axis=1)):
        u, v = hand_px[i]
        hand_cam[i] = [(u - K.cx) / K.fx * z[i], (v - K.cy) / K.fy * z[i], z[i]]
    H = np.stack(plane.poses) if plane is not None else np.tile(np.eye(3), (n, 1, 1))
    world = np.array([transfer_to_frame0(H[i], hand_px[i], hand_cam[i], K) for i in range(n)]).reshape(n, 3)
    world_s, speed, interpolated = scene_speed(world, repeated, cuts, max_gap, smoothing, clip.fps,
                                               clip.times_s if clip.variable_rate else None)
    times.speed += time.perf_counter() - t0
    times.total = time.perf_counter() - t_all

    status = "ok"
    if not detected.any():
        status = "no_hand"
    elif not np.isfinite(speed).any() and n >= 2:
        status = "no_position"
    diag: dict = {"detection_rate": float(detected.mean()) if n else 0.0,
                  "hand": getattr(detector, "chosen_hand", None) or params.get("hand"),
                  "intrinsics": {**K.to_dict(), "source": k_source},
                  "depth_source": sources,
                  "hand_distance_m": [None if not np.isfinite(x) else round(float(x), 4) for x in z],
                  "repeated_frames": [int(i) for i in np.flatnonzero(repeated)],
                  "repeats": s.repeats.diagnostics(), "cuts": s.cutter.diagnostics(),
                  "times_s": times.to_dict(), "track_threads": threads,
                  "unknown_speed_frames": int((~np.isfinite(speed)).sum())}
    if plane is not None:
        diag["planar"] = plane.diagnostics()
    diag["frame0_from_frame"] = H.round(6).tolist()
    return Track(fps=clip.fps, num_frames=n, mode="3d-rgb", speed_unit="m/s",
                 hand_detected=detected, hand_px=hand_px, speed=speed, hand_cam=hand_cam,
                 hand_world=world_s, cam0_from_cam=None, hand_plane=None,
                 interpolated=interpolated, hand_score=score, hand_landmarks=landmarks, status=status,
                 times_s=clip.times_s, cuts=cuts, params=params, diagnostics=diag)
