"""The `masks` detector: the clip's own masks/ folder (synthetic clips, datasets, external
segmenters), or its per-hand masks_right/ and masks_left/ (DESIGN.md section 8). It needs no RGB,
so the 3D path never decodes the colour video."""
from __future__ import annotations

import numpy as np

from ..errors import InputError
from .base import HandDetector, HandObservation, mask_centroid

HANDS = ("right", "left")


class MasksDetector(HandDetector):
    name = "masks"
    needs_rgb = False

    def __init__(self, clip, hand: str = "auto", min_pixels: int | None = None):
        per_hand = sorted(clip.hand_mask_files)
        if hand == "both" and set(per_hand) != set(HANDS):
            raise InputError(f"{clip.path}: --hand both with masks needs masks_right/ and masks_left/ "
                             f"(this clip has {', '.join(f'masks_{h}/' for h in per_hand) or 'neither'})")
        if not clip.has_masks and not per_hand:
            raise InputError(f"{clip.path}: --hands masks needs a masks/ folder, and this clip has none")
        if hand in HANDS and hand not in per_hand and not clip.has_masks:
            raise InputError(f"{clip.path}: --hand {hand} needs masks_{hand}/ (or masks/), and this clip has neither")
        self.clip = clip
        self.hand = hand
        # which folders are read: masks/ for auto (one hand mask per frame: nothing to choose),
        # each hand's own folder where it exists; a single-hand clip's masks/ is its one hand
        self.sources = ([h for h in HANDS if h in per_hand] if (hand == "both" or hand in per_hand) else [None])
        # a handful of stray pixels is noise, not a hand: 0.01 % of the image, at least 4 pixels
        self.min_pixels = min_pixels if min_pixels is not None else max(4, int(1e-4 * clip.width * clip.height))
        self.chosen_hand: str | None = None

    def read_ahead(self, index: int):
        return [self.clip.mask(index, h) for h in self.sources]    # PNG decoding, in the read-ahead thread

    def detect(self, rgb: np.ndarray | None, index: int, pre=None) -> HandObservation:
        masks = self.read_ahead(index) if pre is None else pre
        cands = []
        for h, m in zip(self.sources, masks):
            c = mask_centroid(m, self.min_pixels)
            if c is not None:
                cands.append(HandObservation(mask=m, centroid_px=c, score=1.0, handedness=h))
        if not cands:
            return HandObservation()
        mine = [c for c in cands if c.handedness == self.hand] or cands
        obs = mine[0]
        obs.candidates = cands
        return obs

    def finish(self, observations: list[HandObservation], cuts=()) -> list[HandObservation]:
        if self.sources == [None]:
            return observations
        if self.hand == "both":
            per = self.finish_hands(observations, cuts)
            return per[self.chosen_hand]
        self.chosen_hand = self.hand
        return [next((c for c in o.candidates if c.handedness == self.hand), None) or HandObservation()
                for o in observations]

    def finish_hands(self, observations: list[HandObservation], cuts=()) -> dict[str, list[HandObservation]]:
        if self.sources != list(HANDS):
            return super().finish_hands(observations, cuts)
        per = {h: [next((c for c in o.candidates if c.handedness == h), None) or HandObservation()
                   for o in observations] for h in HANDS}
        counts = {h: sum(o.detected for o in per[h]) for h in HANDS}
        self.chosen_hand = max(HANDS, key=lambda h: counts[h])     # ties -> right
        return per

    def mask_for(self, clip, track, i, rgb=None):
        return clip.mask(i, self.chosen_hand if self.sources != [None] else None)

    def params(self) -> dict:
        d = {"hands": self.name, "min_pixels": self.min_pixels}
        if self.sources != [None]:
            d["sources"] = [f"masks_{h}" for h in self.sources]
        return d
