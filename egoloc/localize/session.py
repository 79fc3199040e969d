"""What every strategy (EgoLoc, T-PIVOT, Greedy) shares while localizing one clip: the frames,
the speed curve, the VLM client, the grid images it saves, and the count of questions asked.

Strategies only decide WHICH frames to show; showing them (one grid builder, one PNG encoder,
one VLM client with its prompt table and cache) happens here, identically for all of them.

Distinct pictures: a video stored at a higher frame rate than it was shot (each picture
repeated, motion/repeats.py) would put copies of one picture side by side in a grid, and the
answer among them would be arbitrary. So strategies work on PICTURE indices 0..P-1, each the
first frame of its run of repeats (`pictures`); `speed`, `num_frames` and `fps` are those of
the pictures, and `to_clip_frames` turns a finished trial back into clip frame numbers. Without
repeats the two numberings are the same.

Crops (`tiles`, the one entry point for what a tile shows): in the every-interaction search a
tile is a crop around the hand asked about where it is tracked (grid.crop_box), else the whole
frame; the method option `crop` (auto: every-interaction search only; on; off) decides. The
hand box comes from the clip's hand masks, else the track's landmarks, else a box of
grid.NOMINAL_HAND_FRAC around the track's hand centre.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .. import grid as G
from ..cache import atomic_write_bytes
from .records import EventResult, Round, TrialResult

#: strategy-record keys holding one picture index / a list of them / a half-open range
_FRAME_KEYS = ("anchor", "edge_anchor")
_LIST_KEYS = ("keyframes",)
_RANGE_KEYS = ("keyframe_segment", "window", "segment")


FRAME_CACHE = 256   # decoded frames kept for re-use (a grid's neighbours are often shown again)
HANDS = ("right", "left")


def image_name(slot: str, hand: str | None, event: str | None = None, trial: int | None = None,
               round: int | None = None, kind: str = "grid") -> str:
    """The one name of every image a question shows (docs/formats.md, "Evidence images"):
    ``<slot>_<hand>[_<event>][_t<trial>][_r<round>][_<kind>]``, under grids/.

    `slot` is the interaction, ``i<k>`` (``i0`` for a one-interaction result); while the
    interactions of a recording are still being found it is the bracket the question is about,
    ``b<first>-<last>`` (clip frames), and `rename_event_images` gives the final name once the
    interaction's place is known. `hand` is "right", "left" or "hand" (a track of one hand that
    does not say which). `kind`: "grid" (a numbered grid; a one-row grid is a strip), "state"
    (the frame a state question shows) or "pair" (the two end frames of a bracket)."""
    parts = [slot, hand if hand in HANDS else "hand"]
    if event:
        parts.append(event)
    if trial is not None:
        parts.append(f"t{int(trial)}")
    if round is not None:
        parts.append(f"r{int(round)}")
    if kind != "grid":
        parts.append(kind)
    return "_".join(parts)


def bracket_slot(a: int, b: int) -> str:
    """The provisional slot of a question about the bracket of clip frames [a, b]."""
    return f"b{int(a):06d}-{int(b):06d}"


@dataclass
class Session:
    clip: Any                       # egoloc.clip.Clip
    track: Any                      # egoloc.motion.track.Track
    client: Any                     # egoloc.vlm.VLMClient (bound to this clip)
    cfg: Any                        # egoloc.localize.types.LocateConfig
    out_dir: Path | None = None
    hand: str | None = None         # ask about one of the wearer's hands (None: whichever acts)
    speed_curve: np.ndarray | None = None   # that hand's speed (None: the track's)
    tile_calls: int = 0
    state_calls: int = 0
    _frames: dict[int, np.ndarray] = field(default_factory=dict)
    pictures: list[int] = field(default_factory=list)   # clip frame of each distinct picture
    image_sizes: list[list[int]] = field(default_factory=list)   # [w, h] of every image sent (cost)
    slot: str = "i0"                # the interaction (or bracket) the images saved now belong to
    last_state_image: str | None = None     # the image of the last state question asked by name
    last_state_crop: list[int] | None = None   # its crop box in frame px (None: the whole frame)

    def __post_init__(self) -> None:
        if not self.pictures:
            from ..motion.repeats import distinct_pictures

            diag = getattr(self.track, "diagnostics", None) or {}
            self.pictures = distinct_pictures(int(self.clip.num_frames), diag.get("repeated_frames"))

    @property
    def speed(self) -> np.ndarray:
        base = self.speed_curve if self.speed_curve is not None else self.track.speed
        return np.asarray(base, dtype=np.float64)[self.pictures]

    @property
    def num_frames(self) -> int:
        return len(self.pictures)

    @property
    def fps(self) -> float:
        """Pictures per second (the clip's frame rate when no frame repeats)."""
        n = int(self.clip.num_frames)
        return float(self.clip.fps) * (len(self.pictures) / n if n else 1.0)

    def clip_frame(self, p: int) -> int:
        return int(self.pictures[int(p)])

    def clip_bound(self, p: int) -> int:
        """A half-open range end in pictures -> in clip frames."""
        p = int(p)
        return int(self.pictures[p]) if p < len(self.pictures) else int(self.clip.num_frames)

    def to_clip_frames(self, t: TrialResult) -> TrialResult:
        """Rewrite a finished trial from picture indices to clip frame numbers (in place)."""
        for ev in (t.contact, t.separation):
            self.event_to_clip_frames(ev)
        return t

    def event_to_clip_frames(self, ev: EventResult) -> EventResult:
        """Rewrite one localized event from picture indices to clip frame numbers (in place)."""
        if len(self.pictures) == int(self.clip.num_frames):
            return ev
        cf = self.clip_frame
        ev.frame = None if ev.frame is None else cf(ev.frame)
        for r in ev.rounds:
            r.grid_frames = [cf(f) for f in r.grid_frames]
            r.answer_frame = None if r.answer_frame is None else cf(r.answer_frame)
            r.estimate = None if r.estimate is None else cf(r.estimate)
            st = r.strategy
            for k in _FRAME_KEYS:
                if st.get(k) is not None:
                    st[k] = cf(st[k])
            for k in _LIST_KEYS:
                if st.get(k) is not None:
                    st[k] = [cf(f) for f in st[k]]
            for k in _RANGE_KEYS:
                if st.get(k) is not None:
                    st[k] = [self.clip_bound(st[k][0]), self.clip_bound(st[k][1])]
        return ev

    @property
    def calls(self) -> int:
        return self.tile_calls + self.state_calls

    def images(self, frames: list[int]) -> list[np.ndarray]:
        """RGB frames, decoded in one sequential pass for the ones not seen yet (kept small:
        only frames that were shown)."""
        frames = [self.clip_frame(p) for p in frames]
        missing = [f for f in frames if f not in self._frames]
        if missing:
            self._frames.update(self.clip.read_frames(missing))
        out = [self._frames[f] for f in frames]
        while len(self._frames) > FRAME_CACHE:   # bounded for long recordings: oldest first
            self._frames.pop(next(iter(self._frames)))
        return out

    @property
    def image_hand(self) -> str | None:
        """The hand named in image names: the one asked about, else the one the track follows."""
        if self.hand in HANDS:
            return self.hand
        h = (getattr(self.track, "diagnostics", None) or {}).get("hand")
        return h if h in HANDS else None

    def image(self, event: str | None = None, trial: int | None = None, round: int | None = None,
              kind: str = "grid") -> str:
        """The name (image_name) of an image shown now, in this search's slot and hand."""
        return image_name(self.slot, self.image_hand, event, trial, round, kind)

    @property
    def crops(self) -> bool:
        """Whether tiles are crops around the hand: the `crop` option (methods without it: off)."""
        mode = str(getattr(self.cfg, "crop", "off"))
        if mode == "auto":
            from .methods import METHODS

            m = METHODS.find(self.cfg.method)
            return bool(m is not None and m.finds_all(self.cfg.interactions))
        return mode == "on"

    def _hand_track(self):
        """The per-hand curves of the hand asked about, else None (the track's own curves)."""
        return (self.track.hands or {}).get(self.hand) if self.hand in HANDS else None

    def hand_box(self, p: int) -> G.Box | None:
        """The box (frame px) of the hand asked about in picture `p`, None where it is not tracked:
        the bounding box of its mask, else of its landmarks, else a nominal box around its centre."""
        f = self.clip_frame(p)
        ht = self._hand_track()
        tracked = (getattr(self.track, "diagnostics", None) or {}).get("hand")
        if ht is None and self.hand in HANDS and tracked in HANDS and tracked != self.hand:
            return None                 # the track follows the other hand: nothing known of this one
        src = ht if ht is not None else self.track
        det = getattr(src, "hand_detected", None)
        if det is None or f >= len(det) or not bool(det[f]):
            return None
        m = self._hand_mask(f)
        if m is not None:
            import cv2

            x, y, w, h = cv2.boundingRect(np.ascontiguousarray(m).astype(np.uint8))
            if w > 0 and h > 0:
                return (int(x), int(y), int(x + w), int(y + h))
        lm = getattr(src, "hand_landmarks", None)
        if lm is not None and np.isfinite(lm[f]).all():
            return (int(np.floor(lm[f][:, 0].min())), int(np.floor(lm[f][:, 1].min())),
                    int(np.ceil(lm[f][:, 0].max())) + 1, int(np.ceil(lm[f][:, 1].max())) + 1)
        px = getattr(src, "hand_px", None)
        if px is not None and np.isfinite(px[f]).all():
            return G.centre_box(float(px[f][0]), float(px[f][1]), int(self.clip.width))
        return None

    def _hand_mask(self, f: int) -> np.ndarray | None:
        """The clip's mask of the hand asked about in frame f (masks_<hand>/, else masks/ when it
        is the tracked hand's), or None."""
        clip = self.clip
        files = getattr(clip, "hand_mask_files", None) or {}
        if self.hand in files:
            return clip.mask(f, self.hand)
        tracked = (getattr(self.track, "diagnostics", None) or {}).get("hand")
        if getattr(clip, "mask_files", None) and (self.hand is None or self.hand == tracked or tracked not in HANDS):
            return clip.mask(f)
        return None

    def tiles(self, frames: list[int]) -> list[G.Tile]:
        """What each of `frames` (pictures) is shown as: a crop around the hand where `crops` is
        on and the hand is tracked there, else the whole frame. Every question's images (grids,
        state frames, pairs) are made from these."""
        imgs = self.images(frames)
        if not self.crops:
            return [G.Tile(im) for im in imgs]
        W, H = int(self.clip.width), int(self.clip.height)
        out = []
        for p, im in zip(frames, imgs):
            hb = self.hand_box(p)
            out.append(G.crop_tile(im, None if hb is None else G.crop_box(W, H, hb)))
        return out

    @staticmethod
    def _send_width(tiles: list[G.Tile], width: int | None) -> int | None:
        """The tile width for `tiles` under the size policy `width`: a crop among them is sent at
        >= grid.MIN_TILE_LONG_SIDE px on its long side (grid.send_width)."""
        crop = next((t for t in tiles if t.crop is not None), None)
        if crop is None:
            return width
        h, w = crop.image.shape[:2]
        return G.send_width(w, h, width)

    def tile_grid(self, frames: list[int]) -> tuple[np.ndarray, list[G.Tile], list[int]]:
        """The numbered grid of `frames` (pictures) that every grid-shaped question shows (grids,
        pairs, per-frame states): the image, its tiles (crops or whole frames) and the size
        [w, h] each tile is sent at. Record them with `crop_fields`."""
        tiles = self.tiles(frames)
        tw = self._send_width(tiles, self._tile_width(len(frames)))
        images = [t.image for t in tiles]
        least = G.MIN_TILE_LONG_SIDE if any(t.crop is not None for t in tiles) else None   # a crop keeps its 320 px
        img = G.build_grid(images, tile_width=tw, min_long=least)
        return img, tiles, G.tile_size(images, tw, least)

    def _crop_record(self, tiles: list[G.Tile]) -> list | None:
        """Each tile's crop box (null: the whole frame), or None where crops are off."""
        return [None if t.crop is None else list(t.crop) for t in tiles] if self.crops else None

    def _save(self, name: str, png: bytes) -> str | None:
        if self.out_dir is None or not self.cfg.save_artifacts:
            return None
        rel = f"grids/{name}.png"
        atomic_write_bytes(Path(self.out_dir) / rel, png)
        return rel

    def ask_tile(self, event: str, frames: list[int], trial: int, rnd: Round, *older: Round) -> None:
        """Show `frames` as one numbered grid and record the localizer's answer in `rnd` (the
        grid saved as grids/<image_name>.png, named by the round). The older call form
        ``ask_tile(event, frames, trial, name, rnd)`` still works; its name is not used."""
        if isinstance(rnd, str) and older:
            rnd = older[0]
        img, tiles, tile_size = self.tile_grid(frames)
        png = G.encode_png(img)
        rnd.grid_image = self._save(self.image(event, trial, rnd.round), png)
        rnd.image_size = [int(img.shape[1]), int(img.shape[0])]
        rnd.tile_crops = self._crop_record(tiles)
        rnd.tile_size = tile_size if rnd.tile_crops is not None else None
        self.image_sizes.append(rnd.image_size)
        self.tile_calls += 1
        kw = {"hand": self.hand} if self.hand is not None else {}
        ans = self.client.choose_tile(event, png, [self.clip_frame(p) for p in frames], trial,
                                      target=self.cfg.object, **kw)
        rnd.answer_ok = bool(ans.ok)
        rnd.answer_none = bool(getattr(ans, "none", False))
        rnd.raw = ans.raw
        rnd.error = ans.error
        rnd.cached = bool(getattr(ans, "cached", False))
        if ans.ok and not rnd.answer_none and ans.tile is not None:
            rnd.answer_tile = int(ans.tile)
            rnd.answer_frame = int(frames[int(ans.tile) - 1])

    def _tile_width(self, n_tiles: int) -> int | None:
        """The tile width sent: the configured one, else the sampling's size policy (the fast
        sampling: the smallest legible tile, grid.min_tile_width), else the frame's own."""
        if self.cfg.tile_width is not None:
            return int(self.cfg.tile_width)
        if self.cfg.entry.sampled:
            from .methods import SAMPLINGS

            if SAMPLINGS.get(self.cfg.sampling).own_grid:
                return G.min_tile_width(int(self.clip.width), int(self.clip.height))
        return None

    def ask_state(self, event: str, frame: int, trial: int, rnd: Round | None = None,
                  name: str | None = None) -> tuple[bool | None, str | None]:
        """The VLM discriminator on one frame: True = the state after `event` is visible, None =
        no usable answer. The frame shown is saved as the round's state image (`name` for a
        question outside any round)."""
        tile = self.tiles([frame])[0]
        img = G.frame_image(tile.image, self._send_width([tile], self.cfg.tile_width))
        png = G.encode_png(img)
        self.last_state_crop = None if tile.crop is None else list(tile.crop)
        if rnd is not None:
            rnd.state_image_size = [int(img.shape[1]), int(img.shape[0])]
            rnd.state_crop = self.last_state_crop
            rnd.state_image = self._save(self.image(event, trial, rnd.round, "state"), png)
        elif name:
            self.last_state_image = self._save(name, png)
        self.image_sizes.append([int(img.shape[1]), int(img.shape[0])])
        self.state_calls += 1
        kw = {"hand": self.hand} if self.hand is not None else {}
        ans = self.client.judge_state(event, png, self.clip_frame(frame), 0 if trial is None else trial,
                                      target=self.cfg.object, **kw)
        raw = ans.raw if ans.raw is not None else ans.error
        return (bool(ans.value) if ans.ok and ans.value is not None else None), raw

    def ask_pair(self, a: int, b: int, trial: int, name: str | None = None) -> tuple[str | None, dict]:
        """The state question on frames a < b side by side: "contact", "separation", "neither",
        or None (no usable answer); with the record of what was shown and answered."""
        img, tiles, tile_size = self.tile_grid([a, b])   # the grids' size policy
        png = G.encode_png(img)
        rel = self._save(name, png) if name else None
        self.image_sizes.append([int(img.shape[1]), int(img.shape[0])])
        self.state_calls += 1
        kw = {"hand": self.hand} if self.hand is not None else {}
        ans = self.client.judge_pair(png, self.clip_frame(a), self.clip_frame(b), trial, **kw)
        value = ans.value if ans.ok else None
        return value, {"frames": [int(a), int(b)], "image": rel, "image_size": [int(img.shape[1]), int(img.shape[0])],
                       **self.crop_fields(tiles, tile_size), "answer": value, "raw": ans.raw,
                       "error": ans.error, "cached": bool(getattr(ans, "cached", False))}

    def crop_fields(self, tiles: list[G.Tile], tile_size: list[int]) -> dict:
        """A question record's `tile_size` and `crops` (each tile's crop box, null: the whole
        frame); nothing where crops are off."""
        crops = self._crop_record(tiles)
        return {} if crops is None else {"tile_size": tile_size, "crops": crops}

    def ask_frame_states(self, frames: list[int], trial: int, name: str | None = None):
        """The per-frame state question on `frames` (picture indices, shown as one numbered
        grid): for each, is the hand asked about free, holding which object, or not visible
        (VLMClient.frame_states, docs/state-question.md). Returns the answer (its frames are
        clip frames) and the record of what was shown and answered: each tile's frame and
        answer, the image and its size."""
        img, tiles, tile_size = self.tile_grid(frames)   # crops where the hand is tracked (and crops are on)
        png = G.encode_png(img)
        rel = self._save(name, png) if name else None
        size = [int(img.shape[1]), int(img.shape[0])]
        self.image_sizes.append(size)
        self.state_calls += 1
        ans = self.client.frame_states(png, [self.clip_frame(p) for p in frames], trial, hand=self.hand)
        return ans, {"frames": [int(p) for p in frames], "image": rel, "image_size": size,
                     **self.crop_fields(tiles, tile_size),
                     "answers": [{"frame": s.frame, "state": s.state, "object": s.object} for s in ans.states],
                     "raw": ans.raw, "error": ans.error, "cached": bool(ans.cached)}
