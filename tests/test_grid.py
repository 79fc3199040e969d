import numpy as np
import pytest

from egoloc import grid as G


def _frames(k, w=160, h=120):
    return [np.full((h, w, 3), 20 * i % 256, np.uint8) for i in range(k)]


@pytest.mark.parametrize("k", [4, 9, 16, 36, 5, 3, 7])
def test_grid_shape_and_order(k):
    img = G.build_grid(_frames(k))
    lay = G.grid_layout(k, 160, 120)
    assert img.shape == (lay.size[1], lay.size[0], 3)
    if int(np.sqrt(k)) ** 2 == k:            # N_adj^2 tiles: the paper's square grid
        assert lay.cols == lay.rows == int(np.sqrt(k))
    assert lay.cols * lay.rows >= k > lay.cols * (lay.rows - 1)
    # chronological, row by row: the corner pixel of tile i has frame i's colour (away from the label)
    for i in range(k):
        x, y = lay.position(i)
        assert y == (i // lay.cols) * (lay.tile_h + G.GAP)
        assert img[y + lay.tile_h - 5, x + lay.tile_w - 5, 0] == 20 * i % 256


@pytest.mark.parametrize("k", range(1, 17))
@pytest.mark.parametrize("w,h", [(160, 120), (640, 480), (1440, 1080), (1920, 1080)])
def test_no_empty_cell_in_a_short_grid(k, w, h):
    """A grid cut short by the clip's end (any tile count) shows no tile-sized empty cell: the
    tiles fill their rows, or the shorter last row is centred."""
    frames = [np.full((h, w, 3), 200, np.uint8) for _ in range(k)]
    img = G.build_grid(frames)
    lay = G.grid_layout(k, w, h)
    assert lay.cols >= lay.rows or lay.cols * lay.rows == k   # landscape (or a single column of 1)
    bg = (img == G._GAP_COLOUR).all(axis=2)
    for r in range(lay.rows):
        band = bg[r * (lay.tile_h + G.GAP) + lay.tile_h // 2]   # a pixel row through this row of tiles
        run = longest = 0
        for v in band:
            run = run + 1 if v else 0
            longest = max(longest, run)
        assert longest < lay.tile_w, (k, w, h, r, longest, lay)
    if k in (2, 3, 6, 8, 12):                # counts with an exact, not too elongated arrangement
        assert lay.cols * lay.rows == k


def test_three_tiles_make_one_row():
    lay = G.grid_layout(3, 640, 480)
    assert (lay.cols, lay.rows) == (3, 1)


@pytest.mark.parametrize("w,h,k,tw", [(1920, 1080, 4, None), (640, 480, 36, 640), (4000, 300, 16, None),
                                      (320, 240, 4, 384), (160, 120, 1, None)])
def test_grid_within_openai_high_detail_bounds(w, h, k, tw):
    lay = G.grid_layout(k, w, h, tw)
    W, H = lay.size
    assert max(W, H) <= G.MAX_LONG_SIDE and min(W, H) <= G.MAX_SHORT_SIDE
    assert abs(lay.tile_w / lay.tile_h - w / h) < 0.05 * (w / h) + 0.1


def test_tile_width_configurable():
    assert G.grid_layout(4, 320, 240, 200).tile_w == 200
    assert G.grid_layout(4, 320, 240, 200).tile_h == 150


def test_label_is_drawn_boxed():
    img = G.build_grid(_frames(4, 320, 240))
    tile = img[:240, :320]
    corner = tile[:60, :60]
    # a white box and black strokes appear where the tile was uniform grey
    assert (corner == 255).all(axis=2).sum() > 100 and (corner == 0).all(axis=2).sum() > 30
    assert (tile[200:, 200:] == 0).all()      # the rest of tile 1 untouched (frame 0 colour 0)


def test_png_roundtrip_and_determinism():
    img = G.build_grid(_frames(4))
    a, b = G.encode_png(img), G.encode_png(img.copy())
    assert a == b and a[:8] == b"\x89PNG\r\n\x1a\n"
    assert (G.decode_png(a) == img).all()


def test_frame_image_bounds():
    f = G.frame_image(np.zeros((1080, 1920, 3), np.uint8))
    assert min(f.shape[:2]) <= 768 and max(f.shape[:2]) <= 2048
    assert G.frame_image(np.zeros((120, 160, 3), np.uint8)).shape == (120, 160, 3)
