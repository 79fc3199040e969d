"""The contact ground truth: one rule, computed from the geometry alone.

The hand (palm, fingers and thumb; not the forearm) touches the target when some point of its
surface is within CONTACT_MM of the target's surface, or inside it. contact = the first frame
that holds; separation = the first later frame where it no longer holds.
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np

from .geometry import Body, Shape, apply, inv_rigid

CONTACT_MM = 3.0
HAND_SAMPLE_SPACING_M = 0.0015


def _o3d():
    from egoloc._o3d import open3d

    return open3d()


@lru_cache(maxsize=512)
def _surface_samples(shape: Shape, spacing: float = HAND_SAMPLE_SPACING_M) -> np.ndarray:
    rng = np.random.default_rng(12345)  # fixed: the samples (and so the ground truth) are deterministic
    return shape.sample_surface(spacing, rng)


def hand_points(bodies: list[Body]) -> np.ndarray:
    """Dense surface samples of the hand (palm, fingers, thumb; not the forearm), world frame."""
    return np.concatenate([apply(b.pose, _surface_samples(b.shape)) for b in bodies if b.role == "hand"])


class TargetDistance:
    """Signed distance (metres, negative inside) from the hand surface to the target, from the
    geometry alone: hand surface samples against the target mesh in the target's own frame."""

    def __init__(self, target_shape: Shape):
        o3d = _o3d()
        self.shape = target_shape
        self.rs = o3d.t.geometry.RaycastingScene()
        v, f = target_shape.mesh()
        self.lo, self.hi = v.min(axis=0), v.max(axis=0)
        self.rs.add_triangles(o3d.core.Tensor(v.astype(np.float32)), o3d.core.Tensor(f.astype(np.uint32)))

    def __call__(self, scene, t: float) -> float:
        return self.between(scene.hand_bodies(t), scene.target_pose(t))

    def between(self, hand_bodies: list[Body], world_from_target: np.ndarray,
                spacing: float = HAND_SAMPLE_SPACING_M) -> float:
        o3d = _o3d()
        q = apply(inv_rigid(world_from_target), surface_points(hand_bodies, ("hand",), spacing))
        # exact minimum, but only over the points that can attain it: the distance to the target's
        # bounding box is a lower bound of the true distance
        box = np.linalg.norm(np.maximum(np.maximum(self.lo - q, q - self.hi), 0.0), axis=1)
        i0 = int(np.argmin(box))
        ub = float(self.rs.compute_distance(o3d.core.Tensor(q[i0:i0 + 1].astype(np.float32))).numpy()[0])
        cand = q[box <= ub + 1e-6]
        d = self.rs.compute_distance(o3d.core.Tensor(cand.astype(np.float32))).numpy().astype(np.float64)
        inside = self.shape.contains(cand)
        return float(np.where(inside, -d, d).min())


def surface_points(bodies: list[Body], roles: tuple[str, ...], spacing: float = 0.004) -> np.ndarray:
    """World surface samples (about one per spacing^2) of the bodies with the given roles."""
    pts = [apply(b.pose, _surface_samples(b.shape, spacing)) for b in bodies if b.role in roles]
    return np.concatenate(pts) if pts else np.zeros((0, 3))


def contact_events(dist_m: np.ndarray, threshold_mm: float = CONTACT_MM) -> tuple[int | None, int | None]:
    """contact = first frame with distance <= threshold; separation = first later frame above it."""
    touching = dist_m <= threshold_mm / 1000.0
    on = np.nonzero(touching)[0]
    if not len(on):
        return None, None
    c = int(on[0])
    off = np.nonzero(~touching[c:])[0]
    return c, (int(c + off[0]) if len(off) else None)


def contact_intervals(dist_m: np.ndarray, threshold_mm: float = CONTACT_MM) -> list[tuple[int, int | None]]:
    """Every touching stretch as (contact, separation): contact = a frame with distance <= threshold
    after one above it (or frame 0), separation = the next frame above it (None if none)."""
    touching = np.asarray(dist_m) <= threshold_mm / 1000.0
    edges = np.diff(np.concatenate([[False], touching, [False]]).astype(np.int8))
    on, off = np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0]
    n = len(touching)
    return [(int(c), int(s) if s < n else None) for c, s in zip(on, off)]
