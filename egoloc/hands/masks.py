"""The `masks` detector: the clip's own masks/ folder (synthetic clips, datasets, external
segmenters). It needs no RGB, so the 3D path never decodes the colour video."""
from __future__ import annotations

import numpy as np

from ..errors import InputError
from .base import HandDetector, HandObservation, mask_centroid


class MasksDetector(HandDetector):
    name = "masks"
    needs_rgb = False

    def __init__(self, clip, hand: str = "auto", min_pixels: int | None = None):
        if not clip.has_masks:
            raise InputError(f"{clip.path}: --hands masks needs a masks/ folder, and this clip has none")
        self.clip = clip
        self.hand = hand  # masks/ holds one hand mask per frame: there is nothing to choose
        # a handful of stray pixels is noise, not a hand: 0.01 % of the image, at least 4 pixels
        self.min_pixels = min_pixels if min_pixels is not None else max(4, int(1e-4 * clip.width * clip.height))

    def read_ahead(self, index: int):
        return self.clip.mask(index)    # PNG decoding, in the read-ahead thread

    def detect(self, rgb: np.ndarray | None, index: int, pre=None) -> HandObservation:
        m = self.clip.mask(index) if pre is None else pre
        c = mask_centroid(m, self.min_pixels)
        if c is None:
            return HandObservation()
        obs = HandObservation(mask=m, centroid_px=c, score=1.0)
        obs.candidates = [obs]
        return obs

    def mask_for(self, clip, track, i, rgb=None):
        return clip.mask(i)

    def params(self) -> dict:
        return {"hands": self.name, "min_pixels": self.min_pixels}
