"""The hand-detector interface (PySceneDetect-style: small detectors behind one interface).

A detector turns one frame into a `HandObservation`: a hand mask (or none), the 2D hand position
(the mean of the mask pixels, as the paper does) and a score. Detectors that can see several
hands report them all in `candidates`; `finish()` then picks one hand per frame with the whole
clip in view (a choice that one frame alone cannot make, e.g. "the hand that moves most
consistently"). New backends (e.g. Grounded-SAM with local weights) register with
`register_detector` and need nothing else from the motion stage.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from ..registry import Entry, Registry


@dataclass
class HandObservation:
    """What a detector saw of the hand in one frame. `mask` may be dropped (set to None) once
    consumed: the motion stage streams and never keeps all masks of a clip in memory."""

    mask: np.ndarray | None = None          # bool HxW
    centroid_px: np.ndarray | None = None   # (2,) u, v: mean of the mask pixels
    score: float = float("nan")
    landmarks: np.ndarray | None = None     # (21, 2) px (mediapipe)
    handedness: str | None = None           # "right" | "left": the true (egocentric) hand
    candidates: list["HandObservation"] = field(default_factory=list)  # every hand seen (incl. this)

    @property
    def detected(self) -> bool:
        return self.centroid_px is not None


NO_HAND = HandObservation


def observation_arrays(chosen: list[HandObservation]):
    """Per-frame arrays of the chosen hand: detected (N,) bool, centroid (N,2) px, score (N,) and
    the 21 landmarks (N,21,2) or None when the detector gives none; NaN where not detected."""
    n = len(chosen)
    detected = np.array([o.detected for o in chosen], dtype=bool)
    hand_px = np.array([o.centroid_px if o.detected else [np.nan, np.nan] for o in chosen],
                       dtype=np.float64).reshape(n, 2)
    score = np.array([o.score if o.detected else np.nan for o in chosen], dtype=np.float64)
    landmarks = None
    if any(o.landmarks is not None for o in chosen):
        landmarks = np.array([o.landmarks if o.landmarks is not None else np.full((21, 2), np.nan) for o in chosen])
    return detected, hand_px, score, landmarks


def mask_centroid(mask: np.ndarray | None, min_pixels: int = 1) -> np.ndarray | None:
    """Mean (u, v) of the mask pixels, or None for an empty (or too small) mask.
    (Image moments: ~10x faster than np.nonzero on a full-HD mask.)"""
    import cv2

    if mask is None:
        return None
    m = cv2.moments(np.ascontiguousarray(mask).view(np.uint8) if mask.dtype == bool else (mask > 0).astype(np.uint8),
                    binaryImage=True)
    if m["m00"] < max(1, min_pixels):
        return None
    return np.array([m["m10"] / m["m00"], m["m01"] / m["m00"]], dtype=np.float64)


class HandDetector:
    """Base class. Subclasses set `name`, `needs_rgb` and implement `detect`."""

    name = "base"
    needs_rgb = True

    def detect(self, rgb: np.ndarray | None, index: int) -> HandObservation:  # pragma: no cover
        raise NotImplementedError

    def read_ahead(self, index: int):
        """Input for frame `index` that can be read off the main thread (the motion stage's
        read-ahead thread calls it and hands the result to `detect(..., pre=...)`); None: nothing."""
        return None

    def new_scene(self) -> None:
        """The next frame starts a new scene (a cut): forget any frame-to-frame tracking state."""

    def finish(self, observations: list[HandObservation], cuts=()) -> list[HandObservation]:
        """Whole-clip post-processing (hand choice); the default keeps every frame's best hand.
        `cuts`: frames that start a new scene (nothing is linked across them)."""
        return observations

    def finish_hands(self, observations: list[HandObservation], cuts=()) -> dict[str, list[HandObservation]]:
        """Per hand ("right", "left"), its observation in every frame (`--hand both`); sets
        `chosen_hand` to the hand that `--hand auto` would keep. Detectors that cannot tell the
        hands apart raise InputError."""
        from ..errors import InputError

        raise InputError(f"--hand both needs a detector that tells the hands apart (mediapipe, or masks with "
                         f"masks_right/ and masks_left/), not {self.name}")

    def params(self) -> dict:
        """Everything that changes the detector's output (provenance and cache keys)."""
        return {"hands": self.name}

    def mask_for(self, clip, track, i: int, rgb: np.ndarray | None = None) -> np.ndarray | None:
        """The mask used for frame i of `track`, regenerated without rerunning the whole clip."""
        if rgb is None and self.needs_rgb:
            rgb = clip.frame(i)
        return self.detect(rgb, i).mask

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


DetectorFactory = Callable[..., HandDetector]   # factory(clip, hand=..., **kw) -> HandDetector


@dataclass(frozen=True)
class Detector(Entry):
    """A hand detector: `run(clip, hand=..., **kw) -> HandDetector`. `arg` names the argument a
    spec "NAME:ARG" carries (empty: none, e.g. grounded-sam's "DINO_DIR,SAM_DIR"); `check(arg)`
    fails fast on a bad one (before any clip); `auto(clip)` says whether "auto" picks it for a
    clip (the first registered detector that says yes); `frame_mask(clip, track, i, params)`
    gives back the mask a computed track used without re-running the detector (None: rebuild
    the detector from the recorded params and ask it)."""

    arg: str = ""
    check: Callable[[str], None] | None = None
    auto: Callable[[object], bool] | None = None
    frame_mask: Callable[..., object] | None = None


DETECTORS: Registry[Detector] = Registry("hand detector", "--hands", package=__package__)


def register_detector(name: str, factory: DetectorFactory, label: str = "", **kw) -> Detector:
    """Register a hand detector under `name` (see Detector for the optional hooks)."""
    return DETECTORS.register(Detector(name=name, label=label or name, run=factory, **kw), replace=True)


def registered_detectors() -> list[str]:
    return DETECTORS.names()


def detector_factory(name: str) -> DetectorFactory | None:
    e = DETECTORS.find(name)
    return None if e is None else e.run
