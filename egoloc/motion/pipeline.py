"""`compute_track`: hand detection -> 3D lifting -> ego-motion -> speed, in one streaming pass.

One pass over the clip (motion/stream.py: read -> detect -> register, overlapped in threads;
frames are decoded only when the detector or the 2D mode needs them: masks + depth never touch
the colour video), then the detector's whole-clip hand choice,
then positions in frame 0's coordinates, short gaps filled, speed. The finished Track is cached
under cache_root()/track/<key>/track.json, keyed by the clip's content and every parameter
(hloc-style), so locate and evaluate reuse it.
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import Callable

import numpy as np

from .. import __version__
from ..cache import cache_root, key_hash
from ..errors import InputError
from ..hands import make_detector
from ..hands.base import HandObservation, observation_arrays
from .lift import LiftConfig, lift_hand
from .planar import PlanarConfig, PlanarMotion, apply_homography
from .register import EgoMotion, RegistrationConfig, smooth_poses
from .attached import AttachedConfig, attached_region
from .cuts import CutConfig, RestartingMotion
from .repeats import RepeatConfig
from .rgb3d import Rgb3dConfig, adapt_detector, rgb3d_params, run_rgb3d
from .speed import MAX_GAP, scene_speed
from .stream import StageTimes, one_blas_thread, run_stream, track_threads
from .track import HandTrack, Track

CACHE_VERSION = 6   # raised when the same parameters would give a different track (6: each hand's landmarks)
Progress = Callable[[str, int, int], None]
__all__ = ["StageTimes", "compute_track", "track_cache_path"]


def track_cache_path(key: str) -> Path:
    return cache_root() / "track" / key / "track.json"


def check_hand_mode(hand: str | None, mode: str) -> None:
    """Refuse a hand and speed mode that do not go together, before any work (or progress line)."""
    if hand == "both" and mode == "3d-rgb":
        raise InputError("--hand both is not available with --mode 3d-rgb (use 3d or 2d)")


def compute_track(clip, *, hands: str = "auto", mode: str = "3d", hand: str = "auto",
                  smoothing: int | None = None, use_cache: bool = True, progress: Progress | None = None,
                  compensate: bool = True, max_gap: int = MAX_GAP,
                  registration: RegistrationConfig | None = None, lift: LiftConfig | None = None,
                  planar: PlanarConfig | None = None, depth_model: str | None = None,
                  rgb3d=None, repeats: RepeatConfig | None = None, cuts: CutConfig | None = None,
                  attached: AttachedConfig | None = None, threads: int | None = None) -> Track:
    """The hand track of `clip` (see module doc).

    hands: "auto" (masks/ if present, else mediapipe) | "mediapipe" | "masks" | a registered name.
    mode: "3d" (m/s in frame-0 camera coordinates; needs depth + intrinsics) | "2d" (px/s in frame
    0's image plane). compensate=False skips ego-motion removal (for ablations only).
    smoothing: None (default, off) or a window in frames for a centred moving average of positions.
    repeats: how repeated frames (frame-rate conversion) are found (motion/repeats.py); their hand
    positions are interpolated and flagged, RepeatConfig(enabled=False) turns that off.
    hand: "auto" (the detector's whole-clip choice), "right" | "left" (that hand, from the wearer's
    view), "both" (each hand's curves in `Track.hands`; the top-level keys keep the "auto" hand).
    cuts: scene-cut detection (motion/cuts.py): the ego-motion chain restarts at a cut and no
    speed is taken across it; CutConfig(enabled=False) turns it off.
    attached: what the 3D registration leaves out besides the hand mask (motion/attached.py: the
    forearm and a held object); AttachedConfig(enabled=False) leaves out the hand mask only.
    depth_model: "hf:DIR" adds Depth Anything pseudo-depth to an RGB-only clip (motion/pseudodepth.py).
    mode "3d-rgb": weight-free metric depth from the hand's apparent size (motion/rgb3d.py).
    threads: 1 runs the per-frame pass in this thread; more: decoding, detection and registration
    overlap in their own threads (motion/stream.py). Default $EGOLOC_TRACK_THREADS, else 2 on a
    machine with two cores or more. The track is the same either way (threads is not in its key).
    """
    if depth_model:   # pseudo-depth: the clip gains cached depth PNGs + intrinsics, then tracks as RGB-D
        from .pseudodepth import with_pseudo_depth

        clip = with_pseudo_depth(clip, depth_model, progress=progress)
    if mode not in ("3d", "2d", "3d-rgb"):
        raise InputError(f"--mode must be 3d, 2d or 3d-rgb (got {mode!r})")
    if mode == "3d" and not clip.has_depth:
        raise InputError(f"{clip.path}: --mode 3d needs depth and camera intrinsics, and this clip has "
                         f"{'no depth' if not clip.depth_files else 'no intrinsics'} (use --mode 2d)")
    if smoothing is not None and (int(smoothing) != smoothing or smoothing < 0):
        raise InputError(f"smoothing must be a window in frames (got {smoothing!r})")
    registration = registration or RegistrationConfig()
    lift = lift or LiftConfig()
    planar = planar or PlanarConfig()
    repeats = repeats or RepeatConfig()
    cuts = cuts or CutConfig()
    attached = attached or AttachedConfig()
    check_hand_mode(hand, mode)
    threads = track_threads(threads)
    detector = make_detector(hands, clip, hand=hand)
    if mode == "3d-rgb":
        detector, rgb3d = adapt_detector(detector), rgb3d or Rgb3dConfig()
    params = {"hands": detector.name, "hand": hand, "mode": mode, "smoothing": smoothing,
              "compensate": compensate, "max_gap": max_gap, "detector": detector.params()}
    params["repeats"] = repeats.to_dict()
    params["cuts"] = cuts.to_dict()
    if mode == "3d":
        params["registration"] = registration.to_dict()
        params["lift"] = lift.__dict__.copy()
        params["attached"] = attached.to_dict()
    else:
        params["planar"] = planar.to_dict()
    if mode == "3d-rgb":
        params["rgb3d"] = rgb3d_params(clip, rgb3d)
    key = key_hash({"clip": clip.content_key(), "params": params, "v": CACHE_VERSION})
    path = track_cache_path(key)
    if use_cache and path.exists():
        try:
            tr = Track.load(path)
            tr.diagnostics["cache"] = "hit"
            return tr
        except Exception:   # a corrupt or outdated entry is recomputed and overwritten
            pass
    try:
        with one_blas_thread():
            if mode == "3d-rgb":
                tr = run_rgb3d(clip, detector, params, rgb3d, planar, compensate, max_gap, smoothing, progress,
                               repeats, cuts, threads=threads)
            else:
                tr = _run(clip, detector, mode, params, lift, registration, planar, compensate, max_gap, smoothing,
                          progress, repeats, cuts, both=hand == "both", attach_cfg=attached, threads=threads)
    finally:
        detector.close()
    tr.params["cache_key"] = key
    tr.params["egoloc_version"] = __version__
    if use_cache:
        tr.save(path)
    tr.diagnostics["cache"] = "miss"
    return tr


def _run(clip, detector, mode, params, lift_cfg, reg_cfg, planar_cfg, compensate, max_gap, smoothing,
         progress, repeat_cfg: RepeatConfig = RepeatConfig(), cut_cfg: CutConfig = CutConfig(),
         both: bool = False, attach_cfg: AttachedConfig = AttachedConfig(), threads: int = 1) -> Track:
    n = clip.num_frames
    times = StageTimes()
    t_all = time.perf_counter()
    shape = (clip.height, clip.width)
    ego = RestartingMotion(lambda: EgoMotion(clip.intrinsics, shape, reg_cfg)) if mode == "3d" and compensate else None
    plane = RestartingMotion(lambda: PlanarMotion(shape, planar_cfg)) if mode == "2d" and compensate else None
    plane_input = PlanarMotion(shape, planar_cfg) if plane is not None else None   # its `prepare` only
    ego_input = EgoMotion(clip.intrinsics, shape, reg_cfg) if ego is not None else None   # likewise
    lift_reasons: dict[str, int] = {}
    depth_seen: list[tuple[int, int, float]] = []   # per lifted frame: valid, in range, median (a sample)

    def lift(f, c):
        r = lift_hand(f.depth, c.mask, clip.intrinsics, lift_cfg)
        lift_reasons[r.reason] = lift_reasons.get(r.reason, 0) + 1
        depth_seen.append(depth_sample(f.depth, clip.depth_scale, lift_cfg))
        return r.point

    def prepare(f, excl):
        """The per-frame part of the registration, in the detect stage: in 3D, the forearm and a
        held object (they move with the hand, not with the camera) joined to the hands, and the
        frame's RegInput; in 2D, the frame's features."""
        if ego is not None:
            return ego_input.prepare(f.depth, attached_region(f.depth, excl, clip.intrinsics, attach_cfg), f.rgb,
                                     gain=ego.current.settled_gain())
        return plane_input.prepare(f.rgb, excl)

    def register(f, excl):
        if ego is not None:   # `prepare` made the frame's RegInput in the detect stage
            ego.add(None, None, prepared=excl)
        elif f.repeat:
            plane.repeat()
        else:   # `prepare` made the frame's PlanarInput in the detect stage
            plane.add(None, prepared=excl)

    need_rgb = (detector.needs_rgb or mode == "2d"
                or (ego is not None and reg_cfg.method in ("auto", "features")))
    s = run_stream(clip, detector, need_rgb=need_rgb, need_depth=mode == "3d", lift=lift if mode == "3d" else None,
                   motion=ego or plane, register=register, repeat_cfg=repeat_cfg, cut_cfg=cut_cfg,
                   skip_repeats=mode == "2d", threads=threads, progress=progress, times=times,
                   prepare=prepare if ego is not None or plane is not None else None)
    observations, lifted, cuts, repeated = s.observations, s.lifted, s.cuts, s.repeated

    t0 = time.perf_counter()
    if both:
        per_hand = detector.finish_hands(observations, cuts=cuts)
        chosen = per_hand[detector.chosen_hand or "right"]
    else:
        per_hand = None
        chosen = detector.finish(observations, cuts=cuts)
    times.hands += time.perf_counter() - t0

    t0 = time.perf_counter()
    diag: dict = {"hand": getattr(detector, "chosen_hand", None) or params["hand"]}
    cam0_from_cam = H = None
    if mode == "3d":
        cam0_from_cam = (smooth_poses(np.stack(ego.poses), clip.fps, cuts, reg_cfg.smooth_s, repeated) if ego is not None
                         else np.tile(np.eye(4), (n, 1, 1)))
        diag["lift"] = lift_reasons
        if ego is not None:
            diag["registration"] = ego.diagnostics()
    else:
        H = np.stack(plane.poses) if plane is not None else np.tile(np.eye(3), (n, 1, 1))
        if plane is not None:
            diag["planar"] = plane.diagnostics()
        diag["frame0_from_frame"] = H.round(6).tolist()
    units = depth_units_problem(depth_seen, clip.depth_scale, lift_cfg) if mode == "3d" else None
    if units:
        diag["error"] = units
    times_s = clip.times_s
    curve = dict(mode=mode, lifted=lifted, cam0_from_cam=cam0_from_cam, H=H, repeated=repeated, cuts=cuts,
                 max_gap=max_gap, smoothing=smoothing, fps=clip.fps,
                 times_s=times_s if clip.variable_rate else None)
    top, landmarks = _hand_curves(chosen, **curve)
    hands = ({h: _hand_curves(obs, **curve)[0] for h, obs in per_hand.items()} if per_hand is not None else None)
    diag["detection_rate"] = float(top.hand_detected.mean()) if n else 0.0
    diag["repeated_frames"] = [int(i) for i in np.flatnonzero(repeated)]
    diag["repeats"] = s.repeats.diagnostics()
    diag["cuts"] = s.cutter.diagnostics()
    times.speed += time.perf_counter() - t0
    times.total = time.perf_counter() - t_all
    diag["times_s"] = times.to_dict()
    diag["track_threads"] = threads
    diag["unknown_speed_frames"] = int((~np.isfinite(top.speed)).sum())
    return Track(fps=clip.fps, num_frames=n, mode=mode, speed_unit="m/s" if mode == "3d" else "px/s",
                 hand_detected=top.hand_detected, hand_px=top.hand_px, speed=top.speed, hand_cam=top.hand_cam,
                 hand_world=top.hand_world, cam0_from_cam=cam0_from_cam, hand_plane=top.hand_plane,
                 interpolated=top.interpolated, hand_score=top.hand_score, hand_landmarks=landmarks,
                 status="error" if units else top.status, times_s=times_s, cuts=cuts, hands=hands, params=params, diagnostics=diag)


def depth_sample(depth: np.ndarray, scale: float, cfg: LiftConfig) -> tuple[int, int, float]:
    """A frame's depth, every 8th pixel: how many are valid (measured, and not the 16-bit
    maximum, a sensor's "no data"), how many of those lie in the plausible range, their median."""
    z = depth[::8, ::8]
    z = z[np.isfinite(z) & (z > 0) & (z != np.float32(65535 * np.float32(scale)))]
    if not z.size:
        return 0, 0, float("nan")
    inside = int(((z >= cfg.min_depth_m) & (z <= cfg.max_depth_m)).sum())
    return int(z.size), inside, float(np.median(z))


def depth_units_problem(samples: list[tuple[int, int, float]], scale: float, cfg: LiftConfig,
                        share: float = 0.95) -> str | None:
    """Why the depth looks like the wrong units, or None: when nearly all (`share`) of the valid
    depth lies outside the plausible range (LiftConfig, 0.1-10 m, the registration's too), no
    hand is located and nothing found from the track could be trusted."""
    valid = sum(v for v, _, _ in samples)
    inside = sum(i for _, i, _ in samples)
    if not valid or (valid - inside) < share * valid:
        return None
    med = float(np.nanmedian([m for v, _, m in samples if v])) if valid else float("nan")
    lo, hi = cfg.min_depth_m, cfg.max_depth_m
    where = (f"depth looks like the wrong units: {1 - inside / valid:.0%} of the valid depth lies outside "
             f"{lo:g}-{hi:g} m (median {med:.3g} m with depth_scale {scale:g})")
    if med > hi:
        return f"{where}; millimetre depth needs depth_scale 0.001 in clip.json"
    return (f"{where}; metres stored as whole numbers? Depth PNGs hold millimetres (uint16) with "
            "depth_scale 0.001")


def _hand_curves(chosen: list[HandObservation], *, mode, lifted, cam0_from_cam, H, repeated, cuts, max_gap,
                 smoothing, fps, times_s) -> tuple[HandTrack, np.ndarray | None]:
    """One hand's per-frame observations -> its positions (frame 0's coordinates), gaps filled,
    speed, status; and its landmarks (mediapipe) or None."""
    n = len(chosen)
    detected, hand_px, score, landmarks = observation_arrays(chosen)
    hand_cam = None
    if mode == "3d":
        hand_cam = np.array([lifted[i].get(id(o), np.full(3, np.nan)) if o.detected else np.full(3, np.nan)
                             for i, o in enumerate(chosen)], dtype=np.float64).reshape(n, 3)
        world = np.einsum("nij,nj->ni", cam0_from_cam[:, :3, :3], hand_cam) + cam0_from_cam[:, :3, 3]
    else:
        world = np.array([apply_homography(H[i], hand_px[i]) for i in range(n)]).reshape(n, 2)
    world_s, speed, interpolated = scene_speed(world, repeated, cuts, max_gap, smoothing, fps, times_s)
    status = "ok"
    if not detected.any():
        status = "no_hand"
    elif not np.isfinite(speed).any() and n >= 2:
        status = "no_position"
    return HandTrack(hand_detected=detected, hand_px=hand_px, speed=speed, hand_cam=hand_cam,
                     hand_world=world_s if mode == "3d" else None, hand_plane=world_s if mode == "2d" else None,
                     interpolated=interpolated, hand_score=score, status=status, hand_landmarks=landmarks), landmarks
