import numpy as np
import pytest

from egoloc import grid as G


def _frames(k, w=160, h=120):
    return [np.full((h, w, 3), 20 * i % 256, np.uint8) for i in range(k)]


@pytest.mark.parametrize("k", [4, 9, 16, 36, 5])
def test_grid_shape_and_order(k):
    img = G.build_grid(_frames(k))
    lay = G.grid_layout(k, 160, 120)
    assert img.shape == (lay.size[1], lay.size[0], 3)
    assert lay.cols == int(np.ceil(np.sqrt(k))) and lay.rows == int(np.ceil(k / lay.cols))
    # chronological: the centre pixel of tile i has frame i's colour (away from the label)
    for i in range(k):
        r, c = divmod(i, lay.cols)
        y = r * (lay.tile_h + G.GAP) + lay.tile_h - 5
        x = c * (lay.tile_w + G.GAP) + lay.tile_w - 5
        assert img[y, x, 0] == 20 * i % 256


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
