"""THE numbered grid visual prompt (paper Sec. III-C, after T-PIVOT): frames tiled in
chronological order, each with a large boxed number a VLM can read. Also encodes the single
frame shown to the discriminator, so every image sent to a VLM is made here.

Size bounds: OpenAI's high-detail mode first shrinks an image to fit 2048x2048 and then shrinks
it so that its short side is at most 768 px. Every image made here already satisfies both
(long side <= 2048, short side <= 768), so the model sees exactly the pixels we send and the
numbers keep the size we drew them at.

Crops (`crop_box`, `send_width`): a tile may show a crop around the tracked hand instead of the
whole frame, because a fingertip touch is a few pixels in a whole frame shrunk to a grid tile.
The crop keeps the frame's aspect ratio (a grid's tiles share one size), is at most
CROP_MAX_FRAC of the frame's width, and is sent at >= MIN_TILE_LONG_SIDE px on its long side.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

MAX_LONG_SIDE = 2048
MAX_SHORT_SIDE = 768
GAP = 4                     # px of separator between tiles
_GAP_COLOUR = (40, 40, 40)


@dataclass(frozen=True)
class GridLayout:
    cols: int
    rows: int
    tile_w: int
    tile_h: int
    n: int = 0                  # tiles (0: every cell); a last row with fewer tiles is centred

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) of the whole grid image."""
        return (self.cols * self.tile_w + (self.cols - 1) * GAP,
                self.rows * self.tile_h + (self.rows - 1) * GAP)

    def position(self, k: int) -> tuple[int, int]:
        """(x, y) of tile k (0-based, row by row, chronological)."""
        r, c = divmod(k, self.cols)
        n = self.n or self.cols * self.rows
        in_row = min(self.cols, n - r * self.cols)
        x0 = (self.cols - in_row) * (self.tile_w + GAP) // 2
        return x0 + c * (self.tile_w + GAP), r * (self.tile_h + GAP)


def _fits(w: int, h: int) -> bool:
    return max(w, h) <= MAX_LONG_SIDE and min(w, h) <= MAX_SHORT_SIDE


def _fit(cols: int, rows: int, n: int, aspect: float, tw: int) -> GridLayout:
    """Shrink the tile width from `tw` until the whole image is within bounds."""
    for _ in range(50):
        th = max(1, round(tw / aspect))
        lay = GridLayout(cols, rows, tw, th, n)
        w, h = lay.size
        if _fits(w, h) or tw <= 16:
            return lay
        f = min(MAX_LONG_SIDE / max(w, h), MAX_SHORT_SIDE / min(w, h))
        tw = max(16, min(tw - 1, int(tw * f)))
    return lay


def grid_layout(n_tiles: int, frame_w: int, frame_h: int, tile_width: int | None = None,
                min_long: int | None = None) -> GridLayout:
    """The arrangement of `n_tiles` frames whose tiles are largest within the size bounds: a
    square for N_adj^2 tiles; for other counts (a grid cut short by the clip's end) rows that the
    tiles fill exactly when that keeps the tiles at least 60 % as large as the best arrangement
    (3 tiles: one row, no empty grey cell), else the best arrangement with its shorter last row
    centred. Ties go to the squarer arrangement. Tile width = `tile_width` (default: the frame's
    own width) shrunk until the whole image is within bounds; the frame's aspect ratio is kept.
    `min_long` (crops, sent at >= 320 px): where that arrangement would shrink the tiles below
    `min_long` px on their long side, the one with the largest tiles, empty cells allowed (16
    tiles of 4:3 crops: 6x3 at 320 x 240 rather than 4x4 at 252 x 189)."""
    lay = _layout(n_tiles, frame_w, frame_h, tile_width)
    if min_long is None or max(lay.tile_w, lay.tile_h) >= min_long:
        return lay
    aspect = frame_w / max(1, frame_h)
    tw = int(tile_width or frame_w)
    def key(g: GridLayout) -> tuple:
        return g.tile_w * g.tile_h, -g.cols * g.rows, -abs(g.cols - g.rows)

    for cols in range(math.ceil(math.sqrt(n_tiles)), n_tiles + 1):      # landscape: cols >= rows
        rows = math.ceil(n_tiles / cols)
        if (rows - 1) * cols >= n_tiles:
            continue
        cand = _fit(cols, rows, n_tiles, aspect, tw)
        if key(cand) > key(lay):
            lay = cand
    return lay


def _layout(n_tiles: int, frame_w: int, frame_h: int, tile_width: int | None = None) -> GridLayout:
    """`grid_layout` without `min_long`."""
    if n_tiles < 1:
        raise ValueError("a grid needs at least one tile")
    aspect = frame_w / max(1, frame_h)
    tw = int(tile_width or frame_w)
    side = math.isqrt(n_tiles)
    if side * side == n_tiles:                 # N_adj^2: the paper's square grid
        return _fit(side, side, n_tiles, aspect, tw)
    cands = []
    for cols in range(math.ceil(math.sqrt(n_tiles)), n_tiles + 1):   # landscape: cols >= rows
        rows = math.ceil(n_tiles / cols)
        if (rows - 1) * cols >= n_tiles or cols > 5 * rows:   # an empty last row; a long strip
            continue
        lay = _fit(cols, rows, n_tiles, aspect, tw)
        cands.append((lay, lay.tile_w * lay.tile_h, (cols * rows - n_tiles, abs(cols - rows)), cols * rows == n_tiles))
    # at most one cell short: a centred last row then leaves under half a tile on either side
    cands = [c for c in cands if c[2][0] <= 1] or cands
    best_area = max(a for _, a, _, _ in cands)

    def pick(pool):
        top = max(a for _, a, _, _ in pool)
        return min((c for c in pool if c[1] >= 0.98 * top), key=lambda c: (c[2], -c[1]))[0]

    exact = [c for c in cands if c[3]]
    if exact and max(a for _, a, _, _ in exact) >= 0.6 * best_area:
        return pick(exact)
    return pick(cands)


def _draw_label(tile: np.ndarray, text: str) -> None:
    """A black number in a white box with a black outline, top-left, about a quarter of the tile
    height tall (readable after any resize the API might still do)."""
    import cv2

    h = tile.shape[0]
    font = cv2.FONT_HERSHEY_SIMPLEX
    target = max(12, int(0.22 * h))
    scale = target / 22.0
    thick = max(1, int(round(scale * 2)))
    (tw, th), base = cv2.getTextSize(text, font, scale, thick)
    pad = max(3, target // 5)
    x0, y0 = 2, 2
    x1, y1 = x0 + tw + 2 * pad, y0 + th + base + 2 * pad
    cv2.rectangle(tile, (x0, y0), (x1, y1), (255, 255, 255), thickness=-1)
    cv2.rectangle(tile, (x0, y0), (x1, y1), (0, 0, 0), thickness=max(1, thick // 2 + 1))
    cv2.putText(tile, text, (x0 + pad, y0 + pad + th), font, scale, (0, 0, 0), thick, cv2.LINE_AA)


def _resize(rgb: np.ndarray, w: int, h: int) -> np.ndarray:
    import cv2

    if rgb.shape[1] == w and rgb.shape[0] == h:
        return rgb.copy()
    interp = cv2.INTER_AREA if w < rgb.shape[1] else cv2.INTER_LINEAR
    return cv2.resize(rgb, (w, h), interpolation=interp)


def build_grid(images: Sequence[np.ndarray], labels: Sequence[str] | None = None,
               tile_width: int | None = None, min_long: int | None = None) -> np.ndarray:
    """Tile `images` (HxWx3 uint8 RGB, chronological) row by row, labelled "1".."k" unless
    `labels` are given (arranged by `grid_layout`, `min_long` passed on). Returns the RGB grid
    image (tiles on a dark background, GAP apart)."""
    if not images:
        raise ValueError("a grid needs at least one image")
    h0, w0 = images[0].shape[:2]
    lay = grid_layout(len(images), w0, h0, tile_width, min_long)
    labels = list(labels) if labels is not None else [str(i + 1) for i in range(len(images))]
    if len(labels) != len(images):
        raise ValueError("one label per image")
    W, H = lay.size
    out = np.empty((H, W, 3), np.uint8)
    out[:] = _GAP_COLOUR
    for k, (img, lab) in enumerate(zip(images, labels)):
        tile = _resize(np.ascontiguousarray(img[:, :, :3]), lay.tile_w, lay.tile_h)
        _draw_label(tile, lab)
        x, y = lay.position(k)
        out[y:y + lay.tile_h, x:x + lay.tile_w] = tile
    return out


def tile_size(images: Sequence[np.ndarray], tile_width: int | None = None,
              min_long: int | None = None) -> list[int]:
    """[w, h] of each tile of `build_grid(images, tile_width=tile_width, min_long=min_long)` as sent."""
    h0, w0 = images[0].shape[:2]
    lay = grid_layout(len(images), w0, h0, tile_width, min_long)
    return [int(lay.tile_w), int(lay.tile_h)]


def frame_image(rgb: np.ndarray, width: int | None = None) -> np.ndarray:
    """One frame for the discriminator: unlabelled, resized to `width` (default native) and
    shrunk to the same bounds as a grid."""
    h0, w0 = rgb.shape[:2]
    lay = grid_layout(1, w0, h0, width)
    return _resize(np.ascontiguousarray(rgb[:, :, :3]), lay.tile_w, lay.tile_h)


def encode_png(rgb: np.ndarray) -> bytes:
    """PNG bytes of an RGB image (deterministic for equal pixels, so the response cache hits)."""
    import cv2

    ok, buf = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 3])
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


def decode_png(data: bytes) -> np.ndarray:
    """RGB image from PNG bytes (tests, the human backend's preview)."""
    import cv2

    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


#: the smallest tile (long side, px, as the model sees it) that the fast sampling sends
MIN_TILE_LONG_SIDE = 320


def min_tile_width(frame_w: int, frame_h: int, min_long: int = MIN_TILE_LONG_SIDE) -> int:
    """The tile width whose long side is `min_long` px (the frame's own width when the frame is
    smaller): the cheapest tile that stays legible. Why: a high-detail image is billed per
    512-px square, so a 3x3 grid of 320x240 tiles (968x728) costs 4 squares where native
    960x540 tiles cost 6, and the hand and object stay recognisable at 320 px."""
    w, h = int(frame_w), int(frame_h)
    if max(w, h) <= min_long:
        return w
    if w >= h:
        return int(min_long)
    return int(math.ceil(min_long * w / h))


# ---- crops around the hand ------------------------------------------------------------------

CROP_MAX_FRAC = 1 / 3       # the widest crop, of the frame's width (wider gains little over the frame)
CROP_MIN_FRAC = 1 / 6       # the narrowest: a small hand still shows what lies around it
CROP_MARGIN = 0.5           # the hand box grows by this share of its longer side on every side:
                            # the fingertips and the object they touch sit at the box's edge
NOMINAL_HAND_FRAC = 0.12    # the hand box's side, of the frame's width, when only its centre is known

Box = tuple[int, int, int, int]     # x0, y0, x1, y1 in frame px, half-open


def box_union(a: Box | None, b: Box | None) -> Box | None:
    if a is None or b is None:
        return a if b is None else b
    return (min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3]))


def centre_box(cx: float, cy: float, frame_w: int, frac: float = NOMINAL_HAND_FRAC) -> Box:
    """The hand box assumed around a hand centre (a track that keeps no mask or landmarks)."""
    half = frac * frame_w / 2
    return (int(math.floor(cx - half)), int(math.floor(cy - half)), int(math.ceil(cx + half)), int(math.ceil(cy + half)))


def crop_box(frame_w: int, frame_h: int, hand: Box, near: Box | None = None) -> Box | None:
    """The crop a tile shows around `hand` (its box in frame px) and `near` (the region of the
    object it touches, where known): the hand box grown by CROP_MARGIN, joined with `near`, in
    the frame's aspect ratio, CROP_MIN_FRAC..CROP_MAX_FRAC of the frame's width, inside the frame.
    It always contains the hand box; as much of the rest as fits, centred on it. None (show the
    whole frame) when the hand box itself is larger than the largest crop or lies outside the frame."""
    W, H = int(frame_w), int(frame_h)
    x0, y0 = max(0, int(hand[0])), max(0, int(hand[1]))
    x1, y1 = min(W, int(hand[2])), min(H, int(hand[3]))
    if x1 <= x0 or y1 <= y0:
        return None
    cw_max = int(W * CROP_MAX_FRAC)
    ch_max = int(cw_max * H / W)
    if x1 - x0 > cw_max or y1 - y0 > ch_max:
        return None
    m = CROP_MARGIN * max(x1 - x0, y1 - y0)
    want = box_union((int(x0 - m), int(y0 - m), int(math.ceil(x1 + m)), int(math.ceil(y1 + m))), near)
    need_w = max(want[2] - want[0], (want[3] - want[1]) * W / H)
    cw = int(min(cw_max, max(math.ceil(W * CROP_MIN_FRAC), math.ceil(need_w))))
    ch = min(H, max(1, int(round(cw * H / W))))
    if ch < y1 - y0:            # rounding: the crop is never shorter than the hand
        ch = y1 - y0

    def place(lo: int, hi: int, w_lo: int, w_hi: int, size: int, limit: int) -> int:
        start = (w_lo + w_hi - size) // 2                # centred on what it should show
        start = min(max(start, hi - size), lo)           # ... but holding the whole hand
        return min(max(start, 0), limit - size)          # ... inside the frame

    cx0 = place(x0, x1, want[0], want[2], cw, W)
    cy0 = place(y0, y1, want[1], want[3], ch, H)
    return (cx0, cy0, cx0 + cw, cy0 + ch)


def send_width(img_w: int, img_h: int, width: int | None = None, min_long: int = MIN_TILE_LONG_SIDE) -> int:
    """The width a crop of `img_w` x `img_h` px is sent at: `width` (the size policy; None: its
    own), raised until its long side is at least `min_long` px. Why: a crop is small in pixels,
    and a model judges a fingertip on the pixels it gets (a 3x3 grid of 320 x 240 tiles is
    968 x 728, within the bounds)."""
    w = int(width) if width is not None else int(img_w)
    if img_w >= img_h:
        need = int(min_long)
    else:
        need = int(math.ceil(min_long * img_w / img_h))
    return max(w, need)


GRID_MOST_TILES = 18      # 6x3: the most 4:3 or 16:9 tiles of 320 px that the size bounds hold


def crop_grid_tiles(frame_w: int, frame_h: int, most: int = GRID_MOST_TILES,
                    min_long: int = MIN_TILE_LONG_SIDE) -> int:
    """How many tiles a grid of crops may hold (the every-interaction search's state questions
    and event grids): the most, up to `most`, whose grid keeps a crop of this frame's shape at
    >= `min_long` px on its long side within the size bounds (18 in 6x3 for 4:3 and 16:9 frames, 12 in 6x2 for square ones, 16 in 8x2 for 3:4).
    Why: a fingertip is judged on the pixels sent, and a question's frames are as cheap as its
    tiles allow."""
    w, h = max(1, int(frame_w)), max(1, int(frame_h))
    cw = max(1, int(w * CROP_MAX_FRAC))
    ch = max(1, round(cw * h / w))
    tw = send_width(cw, ch)
    for n in range(int(most), 1, -1):
        lay = grid_layout(n, cw, ch, tw, min_long)
        if max(lay.tile_w, lay.tile_h) >= min_long:
            return n
    return 1


@dataclass(frozen=True)
class Tile:
    """What one tile shows: the image (a crop, or the whole frame) and its crop box in frame px
    (None: the whole frame)."""

    image: np.ndarray
    crop: Box | None = None


def crop_tile(rgb: np.ndarray, box: Box | None) -> Tile:
    """The tile of frame `rgb` for crop `box` (None: the whole frame)."""
    if box is None:
        return Tile(rgb, None)
    x0, y0, x1, y1 = (int(v) for v in box)
    return Tile(rgb[y0:y1, x0:x1], (x0, y0, x1, y1))
