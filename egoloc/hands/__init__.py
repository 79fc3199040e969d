"""Hand detectors -> one `HandObservation` per frame (mask, 2D centroid, score).

`make_detector("auto"|"masks"|"mediapipe"|<registered>, clip, hand=...)` builds one;
`frame_mask(clip, track, i)` gives back the mask that a computed track used for frame i.
"""
from __future__ import annotations

import numpy as np

from ..errors import InputError
from .base import (HandDetector, HandObservation, detector_factory, mask_centroid, register_detector,
                   registered_detectors)
from .masks import MasksDetector
from .mediapipe_hands import MediapipeDetector, landmarks_mask


def _grounded_sam(clip, **kw):
    """grounded-sam:DINO_DIR,SAM_DIR (hf extra): imported only when asked for."""
    from .grounded_sam import GroundedSamDetector

    return GroundedSamDetector(clip, **kw)


register_detector("masks", MasksDetector)
register_detector("mediapipe", MediapipeDetector)
register_detector("grounded-sam", _grounded_sam)

HAND_CHOICES = ("auto", "right", "left", "both")


def resolve_spec(spec: str, clip) -> str:
    """"auto" -> masks when the clip has a masks/ folder, else mediapipe."""
    if spec == "auto":
        return "masks" if (clip.has_masks or clip.hand_mask_files) else "mediapipe"
    return spec


def make_detector(spec: str, clip, hand: str = "auto", **kw) -> HandDetector:
    if hand not in HAND_CHOICES:
        raise InputError(f"--hand must be one of {', '.join(HAND_CHOICES)} (got {hand!r})")
    name = resolve_spec(spec, clip)
    name, sep, arg = name.partition(":")   # "NAME:ARG", e.g. grounded-sam:DINO_DIR,SAM_DIR
    if sep:
        kw.setdefault("spec", arg)
    factory = detector_factory(name)
    if factory is None:
        raise InputError(f"unknown hand detector {spec!r} (choose auto, {', '.join(registered_detectors())})")
    return factory(clip, hand=hand, **kw)


def frame_mask(clip, track, i: int, rgb: np.ndarray | None = None) -> np.ndarray | None:
    """The hand mask (bool HxW) that `track` used for frame i, or None where no hand was seen.

    Masks come from masks/ or are redrawn from the landmarks stored in the track, so nothing is
    re-detected; other backends may re-run their detector on `rgb`."""
    if not 0 <= i < track.num_frames:
        raise IndexError(f"frame {i} out of range 0..{track.num_frames - 1}")
    if not bool(track.hand_detected[i]):
        return None
    p = dict(track.params.get("detector") or {})
    name = p.pop("hands", track.params.get("hands"))
    if name == "masks":   # per-hand folders when the track used them: the hand it keeps at the top level
        hand = track.diagnostics.get("hand") if p.get("sources") else None
        return clip.mask(i, hand if hand in clip.hand_mask_files else None)
    if name == "mediapipe":
        lm = track.hand_landmarks
        if lm is None or not np.all(np.isfinite(lm[i])):
            return None
        return landmarks_mask(lm[i], (clip.height, clip.width), p.get("dilate_frac", 0.25))
    factory = detector_factory(name)
    if factory is None:
        return None
    det = factory(clip, **{"hand": "auto", **p})   # the recorded detector params rebuild it
    try:
        return det.mask_for(clip, track, i, rgb)
    finally:
        det.close()


__all__ = ["HandDetector", "HandObservation", "MasksDetector", "MediapipeDetector", "make_detector",
           "frame_mask", "mask_centroid", "landmarks_mask", "register_detector", "resolve_spec", "HAND_CHOICES"]
