"""The camera's brightness falloff, learnt from registered pairs (egoloc/motion/vignette.py)."""
from __future__ import annotations

import numpy as np
import pytest

from egoloc.motion.vignette import FalloffEstimate, VignetteConfig, basis, falloff_gain, pair_equations

H, W, F, Z = 120, 160, 150.0, 1.0
CX, CY = (W - 1) / 2, (H - 1) / 2
# a lens darker by ~25 % in the corners, a little off-centre and wider than tall
THETA = np.array([0.02, -0.01, -0.55, -0.40, -0.10, -0.30, -0.05])


def _albedo(u, v):
    """A smooth surface pattern (exactly shiftable: analytic in the pixel coordinates)."""
    return 110 + 25 * np.sin(u / 13.0 + 0.3) * np.cos(v / 17.0) + 15 * np.sin((u + 2 * v) / 29.0)


def _view(shift_u, shift_v, theta, rng, shadow=False):
    vs, us = np.mgrid[0:H, 0:W].astype(np.float64)
    img = _albedo(us + shift_u, vs + shift_v) * np.exp(basis(us, vs, W, H) @ theta)
    if shadow:
        img[30:60, 40:90] *= 0.6                    # something moved over the desk in this view only
    img = img * 1.07 if shift_u > 0 else img        # and the exposure changed
    return (img + rng.normal(0, 0.3, img.shape)).astype(np.float32)


def _pair(du, dv, theta, rng, shadow=False):
    """(equations of) a reference view and a view after the camera moved by (du, dv) pixels over a
    fronto-parallel plane at 1 m; ref_from_cur is the matching translation."""
    ref = _view(0, 0, theta, rng)
    cur = _view(du, dv, theta, rng, shadow)
    T = np.eye(4)
    T[0, 3], T[1, 3] = du * Z / F, dv * Z / F
    z = np.full((H, W), Z, np.float32)
    ok = np.ones((H, W), bool)
    return pair_equations(ref, cur, z, ok, ok, T, F, F, CX, CY, VignetteConfig(max_grad=4.0))


def _estimate(theta, moves, shadow=False, frames=None):
    rng = np.random.default_rng(0)
    est = FalloffEstimate(VignetteConfig(frames=frames or len(moves)))
    for k, (du, dv) in enumerate(moves):
        eq = _pair(du, dv, theta, rng, shadow=shadow and k % 2 == 0)
        assert eq is not None
        est.add(*eq)
    assert est.fixed
    return est.theta


def test_the_falloff_is_recovered_from_registered_pairs_despite_exposure_and_a_moving_shadow():
    moves = [(12, 0), (-10, 5), (0, 12), (8, -9), (-14, -6), (5, 14)] * 2
    th = _estimate(THETA, moves, shadow=True)
    vs, us = np.mgrid[0:H:8, 0:W:8].astype(np.float64)
    true = np.exp(basis(us, vs, W, H) @ THETA)
    got = np.exp(basis(us, vs, W, H) @ th)
    assert np.max(np.abs(got / true - 1)) < 0.02, (th, np.max(np.abs(got / true - 1)))
    # the factor it gives flattens the falloff: a uniform surface comes out uniform
    flat = true * falloff_gain(th, W, H)[::8, ::8]
    assert flat.max() / flat.min() < 1.03


def test_no_falloff_and_no_motion_give_no_correction():
    moves = [(12, 0), (0, 12), (-9, 7), (6, -11)] * 2
    assert np.max(np.abs(_estimate(np.zeros(7), moves))) < 0.03     # none to find: none found
    still = _estimate(THETA, [(0, 0)] * 6)                             # a camera at rest shows none
    assert np.max(np.abs(still)) < 0.05


def test_an_implausible_fit_is_rejected():
    """A fit that puts the corners at 40 % of the centre is not a lens: the estimate stays off."""
    rows = np.random.default_rng(1).normal(0, 0.05, (400, 7))
    rows -= rows.mean(0)
    y = rows @ np.array([0, 0, -4.0, 0, 0, 0, 0])
    est = FalloffEstimate(VignetteConfig(frames=1, trim=10.0))
    est.add(rows, y - np.median(y))
    assert est.fixed and not np.any(est.theta)
    ok = FalloffEstimate(VignetteConfig(frames=1, trim=10.0))
    y = rows @ THETA
    ok.add(rows, y - np.median(y))
    assert np.allclose(ok.theta, THETA, atol=0.02)


@pytest.mark.parametrize("enabled", [True, False])
def test_the_registration_reports_its_falloff_only_when_learnt(enabled):
    from egoloc.clip import Intrinsics
    from egoloc.motion.register import EgoMotion, RegistrationConfig

    K = Intrinsics(fx=F, fy=F, cx=CX, cy=CY)
    cfg = RegistrationConfig(vignette=VignetteConfig(enabled=enabled, frames=3))
    ego = EgoMotion(K, (H, W), cfg)
    rng = np.random.default_rng(2)
    z = np.full((H, W), Z, np.float32)
    for k in range(6):
        g = _view(2.0 * k, 0.0, THETA, rng)
        ego.add(z, None, np.repeat(np.clip(g, 0, 255).astype(np.uint8)[..., None], 3, axis=2))
    fall = ego.diagnostics()["falloff"]
    assert (fall is not None) == enabled
