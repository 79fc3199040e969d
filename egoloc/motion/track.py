"""The output of the motion stage: the per-frame hand track and speed (track.json, docs/formats.md).

Unknown values are NaN in memory and null in JSON, never zero: an undetected hand is not a
still hand.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..cache import atomic_write_json, read_json


def _rows(a):
    if a is None:
        return None
    return [None if not np.all(np.isfinite(r)) else [float(x) for x in r] for r in a]


def _vals(v):
    return None if v is None else [None if not np.isfinite(x) else float(x) for x in v]


def _arr(rows, n, k):
    if rows is None:
        return None
    return np.array([[np.nan] * k if r is None else r for r in rows], dtype=np.float64).reshape(n, k)


def _vec(v):
    return None if v is None else np.array([np.nan if x is None else x for x in v], dtype=np.float64)


def _landmark_rows(a: np.ndarray) -> list:
    return [None if not np.all(np.isfinite(r)) else r.round(2).tolist() for r in a]


def _landmarks(rows, n: int) -> np.ndarray | None:
    if not rows:
        return None
    return np.array([np.full((21, 2), np.nan) if r is None else r for r in rows], dtype=np.float64).reshape(n, 21, 2)


#: the step every speed is rounded to, per unit (1 um/s, 0.001 px/s): far below anything a hand
#: does, far above the last-bit differences that other CPUs' SIMD paths (Open3D, numpy) or
#: another summation order leave in a speed.
SPEED_QUANTUM = {"m/s": 1e-6, "px/s": 1e-3}


def quantize_speed(speed, unit: str) -> np.ndarray:
    """`speed` rounded to the unit's SPEED_QUANTUM (NaN stays NaN); idempotent.

    Why: the localizers decide on speeds (the slowest frames, a quantile threshold, a valley's
    edge). Two frames whose speeds differ only in the last bits would be ordered by float noise;
    rounded, they tie and the tie goes to the earlier frame, on every CPU. The rounded value is an
    integer number of quanta, so it is the same float wherever that integer is the same."""
    v = np.asarray(speed, dtype=np.float64)
    q = SPEED_QUANTUM.get(unit)
    if q is None or v.size == 0:
        return v
    return np.round(v / q) * q


@dataclass
class HandTrack:
    """One hand's curves (`--hand both`): the same per-frame meaning as Track's top-level keys."""

    hand_detected: np.ndarray               # (N,) bool
    hand_px: np.ndarray                     # (N,2) px
    speed: np.ndarray                       # (N,) m/s or px/s
    hand_cam: np.ndarray | None = None      # (N,3) metres (3d)
    hand_world: np.ndarray | None = None    # (N,3) metres, frame-0 camera coordinates (3d)
    hand_plane: np.ndarray | None = None    # (N,2) px in frame 0's image plane (2d)
    interpolated: np.ndarray | None = None
    hand_score: np.ndarray | None = None
    status: str = "ok"
    hand_landmarks: np.ndarray | None = None   # (N,21,2) px, NaN where none (mediapipe: the hand's box)

    def to_dict(self) -> dict:
        d = self._curves()
        if self.hand_landmarks is not None:
            d["hand_landmarks"] = _landmark_rows(self.hand_landmarks)
        return d

    def _curves(self) -> dict:
        return {"status": self.status, "hand_detected": [bool(b) for b in self.hand_detected],
                "hand_px": _rows(self.hand_px), "hand_cam": _rows(self.hand_cam), "hand_world": _rows(self.hand_world),
                "hand_plane": _rows(self.hand_plane), "speed": _vals(self.speed),
                "interpolated": None if self.interpolated is None else [bool(b) for b in self.interpolated],
                "hand_score": _vals(self.hand_score)}

    @staticmethod
    def from_dict(d: dict, n: int) -> "HandTrack":
        return HandTrack(hand_detected=np.array(d["hand_detected"], dtype=bool), hand_px=_arr(d["hand_px"], n, 2),
                         speed=_vec(d["speed"]), hand_cam=_arr(d.get("hand_cam"), n, 3),
                         hand_world=_arr(d.get("hand_world"), n, 3), hand_plane=_arr(d.get("hand_plane"), n, 2),
                         interpolated=(np.array(d["interpolated"], dtype=bool) if d.get("interpolated") is not None
                                       else None),
                         hand_score=_vec(d.get("hand_score")), status=d.get("status", "ok"),
                         hand_landmarks=_landmarks(d.get("hand_landmarks"), n))


@dataclass
class Track:
    fps: float
    num_frames: int
    mode: str                      # "3d" | "2d"
    speed_unit: str                # "m/s" | "px/s"
    hand_detected: np.ndarray      # (N,) bool: the detector found the hand in this frame
    hand_px: np.ndarray            # (N,2) float, NaN where unknown: mean of the hand-mask pixels
    speed: np.ndarray              # (N,) float, NaN where unknown
    hand_cam: np.ndarray | None = None     # (N,3) metres, camera coordinates (3d)
    hand_world: np.ndarray | None = None   # (N,3) metres, frame-0 camera coordinates (3d)
    cam0_from_cam: np.ndarray | None = None  # (N,4,4) estimated ego-motion (3d)
    hand_plane: np.ndarray | None = None     # (N,2) px in frame 0's image plane, compensated (2d)
    interpolated: np.ndarray | None = None   # (N,) bool: position filled across a short gap
    hand_score: np.ndarray | None = None     # (N,) detector confidence, NaN where none
    hand_landmarks: np.ndarray | None = None  # (N,21,2) px, NaN where none (mediapipe; redraws masks)
    status: str = "ok"                       # "ok" | "no_hand" | "no_position" (hand seen, but no speed:
                                             # never located in 3D, or only in isolated frames) | "error"
                                             # (the input cannot give a track: `error` says why)
    times_s: np.ndarray | None = None        # (N,) seconds: presentation timestamps, else frame / fps
    cuts: list[int] = field(default_factory=list)   # frames that start a new scene (no speed across)
    hands: dict[str, HandTrack] | None = None       # per hand ("right", "left"), with --hand both
    params: dict = field(default_factory=dict)   # detector, registration, smoothing ... (provenance)
    diagnostics: dict = field(default_factory=dict)  # registration fitness, fallbacks, timings

    def __post_init__(self) -> None:
        self.speed = quantize_speed(self.speed, self.speed_unit)
        for ht in (self.hands or {}).values():
            ht.speed = quantize_speed(ht.speed, self.speed_unit)

    @property
    def error(self) -> str | None:
        """Why the status is "error" (depth in the wrong units), else None."""
        return str(self.diagnostics.get("error") or "the track failed") if self.status == "error" else None

    @property
    def valid_speed(self) -> np.ndarray:
        return np.isfinite(self.speed)

    def to_dict(self) -> dict:
        def rows(a):
            if a is None:
                return None
            return [None if not np.all(np.isfinite(r)) else [float(x) for x in r] for r in a]

        d = {
            "fps": float(self.fps), "num_frames": int(self.num_frames), "mode": self.mode,
            "speed_unit": self.speed_unit, "status": self.status,
            "hand_detected": [bool(b) for b in self.hand_detected],
            "hand_px": rows(self.hand_px),
            "hand_cam": rows(self.hand_cam) if self.hand_cam is not None else None,
            "hand_world": rows(self.hand_world) if self.hand_world is not None else None,
            "cam0_from_cam": self.cam0_from_cam.tolist() if self.cam0_from_cam is not None else None,
            "hand_plane": rows(self.hand_plane) if self.hand_plane is not None else None,
            "speed": [None if not np.isfinite(v) else float(v) for v in self.speed],
            "interpolated": [bool(b) for b in self.interpolated] if self.interpolated is not None else None,
            "hand_score": ([None if not np.isfinite(v) else float(v) for v in self.hand_score]
                           if self.hand_score is not None else None),
            "hand_landmarks": _landmark_rows(self.hand_landmarks) if self.hand_landmarks is not None else None,
            "params": self.params, "diagnostics": self.diagnostics,
        }
        if self.times_s is not None:
            d["time_s"] = [round(float(t), 6) for t in self.times_s]
        d["cuts"] = [int(c) for c in self.cuts]
        if self.hands is not None:
            d["hands"] = {h: ht.to_dict() for h, ht in self.hands.items()}
        return d

    @staticmethod
    def from_dict(d: dict) -> "Track":
        n = int(d["num_frames"])

        def arr(rows, k):
            if rows is None:
                return None
            return np.array([[np.nan] * k if r is None else r for r in rows], dtype=np.float64).reshape(n, k)

        def vec(v, dtype=np.float64):
            if v is None:
                return None
            return np.array([np.nan if x is None else x for x in v], dtype=dtype)

        return Track(
            fps=float(d["fps"]), num_frames=n, mode=d["mode"], speed_unit=d["speed_unit"],
            hand_detected=np.array(d["hand_detected"], dtype=bool),
            hand_px=arr(d["hand_px"], 2), speed=vec(d["speed"]),
            hand_cam=arr(d.get("hand_cam"), 3), hand_world=arr(d.get("hand_world"), 3),
            hand_plane=arr(d.get("hand_plane"), 2),
            cam0_from_cam=np.array(d["cam0_from_cam"], dtype=np.float64) if d.get("cam0_from_cam") else None,
            interpolated=np.array(d["interpolated"], dtype=bool) if d.get("interpolated") is not None else None,
            hand_score=vec(d.get("hand_score")), status=d.get("status", "ok"),
            hand_landmarks=_landmarks(d.get("hand_landmarks"), n),
            times_s=vec(d.get("time_s")), cuts=[int(c) for c in d.get("cuts") or []],
            hands=({h: HandTrack.from_dict(v, n) for h, v in d["hands"].items()} if d.get("hands") else None),
            params=d.get("params") or {}, diagnostics=d.get("diagnostics") or {},
        )

    def save(self, path: str | Path) -> None:
        atomic_write_json(path, self.to_dict())

    @staticmethod
    def load(path: str | Path) -> "Track":
        return Track.from_dict(read_json(path))
