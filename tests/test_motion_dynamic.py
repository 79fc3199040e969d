"""Moving-region masks, texture prefiltering in the renderer, per-cell corners: the three pieces
that keep the registration on the static scene (docs/method.md)."""
from __future__ import annotations

import numpy as np

from egoloc.clip import Intrinsics
from egoloc.motion.dynamic import DynamicConfig, moving_mask
from egoloc.motion.odometry import FeatureOdometry, OdometryConfig, detect_corners


def _texture(h, w, seed=0):
    import cv2

    rng = np.random.default_rng(seed)
    return cv2.GaussianBlur(rng.uniform(40, 210, (h, w)).astype(np.float32), (0, 0), 1.5)


def test_moving_mask_marks_what_moved_on_its_own_and_nothing_static():
    h, w = 120, 160
    ref = _texture(h, w)
    cur = ref.copy()
    cur[40:70, 60:100] = ref[40:70, 48:88]          # a patch slid 12 px (a shadow, an arm)
    z = np.full((h, w), 0.8, np.float32)
    m = moving_mask(ref, cur, z, np.eye(4), 200.0, 200.0, w / 2, h / 2)
    assert m[45:65, 65:95].mean() > 0.8             # the moved patch is marked ...
    static = np.ones((h, w), bool)
    static[30:80, 50:110] = False                   # (its dilated surroundings aside)
    assert m[static].mean() < 0.01                  # ... the static texture is not


def test_moving_mask_follows_the_camera_motion_it_is_given():
    """A picture shifted by a known camera motion is all static under that motion (and mostly
    moving under a wrong one)."""
    import cv2

    h, w, f, z0 = 120, 160, 200.0, 1.0
    ref = _texture(h, w, seed=1)
    tx = 0.02                                        # 2 cm sideways at 1 m: 4 px
    cur = cv2.warpAffine(ref, np.float32([[1, 0, -f * tx / z0], [0, 1, 0]]), (w, h), borderMode=cv2.BORDER_REFLECT)
    z = np.full((h, w), z0, np.float32)
    T = np.eye(4)
    T[0, 3] = tx                                     # ref_from_cur
    inner = (slice(10, -10), slice(10, -10))
    assert moving_mask(ref, cur, z, T, f, f, w / 2, h / 2)[inner].mean() < 0.01
    assert moving_mask(ref, cur, z, np.eye(4), f, f, w / 2, h / 2)[inner].mean() > 0.3


def test_moving_mask_ignores_invalid_depth_and_can_be_made_stricter():
    h, w = 60, 80
    ref = _texture(h, w, seed=2)
    cur = np.roll(ref, 6, axis=1)
    z = np.full((h, w), np.nan, np.float32)         # no depth: nothing can be judged
    assert not moving_mask(ref, cur, z, np.eye(4), 100.0, 100.0, w / 2, h / 2).any()
    z = np.full((h, w), 1.0, np.float32)
    loose = moving_mask(ref, cur, z, np.eye(4), 100.0, 100.0, w / 2, h / 2, DynamicConfig(max_flow_px=20.0))
    strict = moving_mask(ref, cur, z, np.eye(4), 100.0, 100.0, w / 2, h / 2)
    assert loose.mean() < strict.mean()


def test_corners_are_found_in_every_cell_even_beside_a_high_contrast_object():
    """One strong object must not set the corner threshold for the whole picture (the faint desk
    texture, which is what stays still, would get no corners at all)."""
    h, w = 240, 320
    rng = np.random.default_rng(3)
    import cv2

    grey = (120 + cv2.GaussianBlur(rng.normal(0, 6, (h, w)).astype(np.float32), (0, 0), 1.2)).clip(0, 255)
    grey[100:140, 140:180] = 255                    # a bright box with four hard corners ...
    grey[110:130, 150:170] = 0
    grey = grey.astype(np.uint8)
    mask = np.full((h, w), 255, np.uint8)

    def cells_hit(cfg):
        p = detect_corners(grey, mask, 1000, cfg.quality, 5.0, cfg.grid_x, cfg.grid_y, 0)
        cx = np.clip((p[:, 0] * 4 // w).astype(int), 0, 3)
        cy = np.clip((p[:, 1] * 3 // h).astype(int), 0, 2)
        return len({(a, b) for a, b in zip(cx, cy)})

    assert cells_hit(OdometryConfig()) == 12        # ... yet every cell of the 4x3 grid has corners
    assert cells_hit(OdometryConfig(grid_x=1, grid_y=1)) < 12


def test_corners_on_a_straight_edge_are_dropped():
    h, w = 120, 160
    rng = np.random.default_rng(4)
    grey = np.full((h, w), 60.0)
    grey[:, 80:] = 200                              # one vertical edge, and sensor noise
    grey = (grey + rng.normal(0, 1.0, (h, w))).clip(0, 255).astype(np.uint8)
    K = Intrinsics(fx=150.0, fy=150.0, cx=w / 2, cy=h / 2)

    def on_edge(cfg):
        f = {"grey": grey, "mask": np.full((h, w), 255, np.uint8), "corners": None}
        p = FeatureOdometry(K, (h, w), cfg)._corners(f)
        return 0 if p is None else int((np.abs(p[:, 0] - 79.5) < 4).sum())

    assert on_edge(OdometryConfig(min_isotropy=0)) >= 4    # Shi-Tomasi alone takes the edge ...
    assert on_edge(OdometryConfig()) == 0                  # ... where a tracker would slide along it


def test_rendered_texture_is_prefiltered_not_aliased():
    """The wood grain (6 mm) is finer than a pixel at 160x120: sampled per pixel it becomes a moire
    that slides with the camera; prefiltered it fades, while the centimetre figure stays."""
    from egoloc.synth.geometry import Body, Shape, rigid
    from egoloc.synth.render import _albedo

    body = Body("desk", Shape("box", (1.0, 1.0, 0.03)), rigid(None, (0, 0, 0)), (0.6, 0.45, 0.3), "desk", "wood")
    y = np.linspace(0.2, 0.26, 4000)
    p = np.stack([np.full_like(y, 0.1), y, np.zeros_like(y)], 1)
    point = _albedo(body, p)[:, 1]
    fine_step = np.zeros_like(p)
    fine_step[:, 1] = 0.0002                         # 0.2 mm a pixel: every detail resolved
    coarse = np.zeros_like(p)
    coarse[:, 1] = 0.006                             # 6 mm a pixel: the grain is below resolution
    near = _albedo(body, p, fine_step, fine_step[:, [1, 0, 2]])[:, 1]
    far = _albedo(body, p, coarse, coarse[:, [1, 0, 2]])[:, 1]
    hp = lambda a: a - np.convolve(a, np.ones(400) / 400, mode="same")   # detail finer than 6 cm
    inner = slice(400, -400)
    assert np.std(hp(near)[inner]) > 0.5 * np.std(hp(point)[inner])      # resolved: kept
    assert np.std(hp(far)[inner]) < 0.5 * np.std(hp(point)[inner])       # unresolved: averaged away
    assert np.std(far) > 0.005                                           # the figure is still there
