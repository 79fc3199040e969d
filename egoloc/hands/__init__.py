"""Hand detectors -> one `HandObservation` per frame (mask, 2D centroid, score).

`make_detector("auto"|"masks"|"mediapipe"|<registered>, clip, hand=...)` builds one;
`frame_mask(clip, track, i)` gives back the mask that a computed track used for frame i.
"""
from __future__ import annotations

import numpy as np

from ..errors import InputError
from .base import (DETECTORS, Detector, HandDetector, HandObservation, detector_factory, mask_centroid,
                   register_detector, registered_detectors)
from .masks import MasksDetector
from .mediapipe_hands import MediapipeDetector, landmarks_mask

AUTO = "auto"   # the spec that picks a detector per clip (Detector.auto)


def _grounded_sam(clip, **kw):
    """grounded-sam:DINO_DIR,SAM_DIR (hf extra): imported only when asked for."""
    from .grounded_sam import GroundedSamDetector

    return GroundedSamDetector(clip, **kw)


def _check_grounded_sam(arg: str) -> None:
    from ..hfmodels import model_dir
    from .grounded_sam import parse_spec

    dino, sam, _ = parse_spec(arg)
    model_dir(dino, "Grounding DINO")
    model_dir(sam, "SAM")


def _masks_mask(clip, track, i, params):
    """Per-hand folders when the track used them: the hand it keeps at the top level."""
    hand = track.diagnostics.get("hand") if params.get("sources") else None
    return clip.mask(i, hand if hand in clip.hand_mask_files else None)


def _landmarks_mask(clip, track, i, params):
    lm = track.hand_landmarks
    if lm is None or not np.all(np.isfinite(lm[i])):
        return None
    return landmarks_mask(lm[i], (clip.height, clip.width), params.get("dilate_frac", 0.25))


register_detector("masks", MasksDetector, "the clip's masks/ folder(s)",
                  auto=lambda clip: bool(clip.has_masks or clip.hand_mask_files), frame_mask=_masks_mask)
register_detector("mediapipe", MediapipeDetector, "MediaPipe Hands", auto=lambda clip: True,
                  frame_mask=_landmarks_mask)
register_detector("grounded-sam", _grounded_sam, "Grounding DINO + SAM from local weights (hf extra)",
                  arg="DINO_DIR,SAM_DIR", check=_check_grounded_sam)

HAND_CHOICES = ("auto", "right", "left", "both")


def split_spec(spec: str) -> tuple[str, str]:
    """"NAME:ARG" -> (NAME, ARG); "NAME" -> (NAME, "")."""
    name, _, arg = str(spec).partition(":")
    return name, arg


def detector_spec(s: str) -> str:
    """argparse type of --hands: "auto" or a registered detector (with its ":ARG" when it takes one)."""
    import argparse

    name, arg = split_spec(s)
    e = DETECTORS.find(name)
    if s == AUTO or (e is not None and bool(arg) == bool(e.arg)):
        return s
    raise argparse.ArgumentTypeError(f"invalid choice: {s!r} (choose {hands_choices()})")


def hands_choices() -> str:
    return ", ".join([AUTO] + [e.name + (f":{e.arg}" if e.arg else "") for e in DETECTORS])


def hands_help(short: bool = False) -> str:
    """--hands help: the specs and auto's order; `short`: without each detector's description
    (`egoloc methods` lists them)."""
    names = [e for e in DETECTORS if e.auto is not None]
    auto = ", else ".join(e.name for e in names)
    return f"hand detector: {hands_choices()} (auto: {auto})" + ("" if short else "; " + DETECTORS.help())


def check_spec(spec: str) -> None:
    """Fail fast (before any clip) on a detector spec whose argument is wrong (e.g. weights)."""
    name, arg = split_spec(spec)
    e = DETECTORS.find(name)
    if e is not None and e.check is not None:
        e.check(arg)


def resolve_spec(spec: str, clip) -> str:
    """"auto" -> the first registered detector whose `auto(clip)` says yes."""
    if spec == AUTO:
        for e in DETECTORS:
            if e.auto is not None and e.auto(clip):
                return e.name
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
        raise InputError(f"unknown hand detector {spec!r} (choose {hands_choices()})")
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
    e = DETECTORS.find(name)
    if e is not None and e.frame_mask is not None:
        return e.frame_mask(clip, track, i, p)
    factory = detector_factory(name)
    if factory is None:
        return None
    det = factory(clip, **{"hand": "auto", **p})   # the recorded detector params rebuild it
    try:
        return det.mask_for(clip, track, i, rgb)
    finally:
        det.close()


__all__ = ["DETECTORS", "Detector", "detector_spec", "check_spec", "hands_help", "HandDetector", "HandObservation", "MasksDetector", "MediapipeDetector", "make_detector",
           "frame_mask", "mask_centroid", "landmarks_mask", "register_detector", "resolve_spec", "HAND_CHOICES"]
