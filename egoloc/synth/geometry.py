"""Rigid transforms and the primitive shapes the synthetic scene is built from.

Every shape lives in a canonical frame (base at z=0, z up) so that its exact surface normal can be
computed analytically at a ray hit: ray-cast face normals of a tessellated sphere look faceted.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np


def rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]], dtype=np.float64)


def rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]], dtype=np.float64)


def rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]], dtype=np.float64)


def rigid(R: np.ndarray | None = None, t=(0.0, 0.0, 0.0)) -> np.ndarray:
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    T[:3, 3] = t
    return T


def inv_rigid(T: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    R = T[:3, :3]
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ T[:3, 3]
    return out


def apply(T: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Transform (..., 3) points by a 4x4 rigid transform."""
    return p @ T[:3, :3].T + T[:3, 3]


@dataclass(frozen=True)
class Shape:
    """A primitive in its canonical frame: 'box' (x,y centred, z in [0,h]), 'cylinder' (axis z,
    base at 0; an elliptic cross-section when rx != ry) or 'ellipsoid' (centred at (0,0,c) with semi-axes a,b,c: a sphere when equal)."""

    kind: str
    size: tuple[float, float, float]  # box: (w, d, h); cylinder: (rx, ry, h); ellipsoid: (a, b, c)

    @property
    def height(self) -> float:
        return self.size[2] * (2.0 if self.kind == "ellipsoid" else 1.0)

    def mesh(self) -> tuple[np.ndarray, np.ndarray]:
        """(vertices float64 Vx3, triangles int32 Fx3), cached per shape."""
        return _mesh(self.kind, self.size)

    def normals(self, q: np.ndarray, face_n: np.ndarray) -> np.ndarray:
        """Exact outward normals at canonical-frame surface points q (Nx3); face_n (Nx3, canonical
        frame) decides between a cylinder's caps and its side."""
        if self.kind == "box":
            return face_n
        if self.kind == "ellipsoid":
            a, b, c = self.size
            n = np.stack([q[:, 0] / a**2, q[:, 1] / b**2, (q[:, 2] - c) / c**2], axis=1)
        else:
            rx, ry = self.size[0], self.size[1]
            if rx == ry:
                n = np.stack([q[:, 0], q[:, 1], np.zeros(len(q))], axis=1)
            else:
                n = np.stack([q[:, 0] / rx**2, q[:, 1] / ry**2, np.zeros(len(q))], axis=1)
            cap = np.abs(face_n[:, 2]) > 0.9
            n[cap] = face_n[cap]
        return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)

    def contains(self, q: np.ndarray) -> np.ndarray:
        """Exact inside test for canonical-frame points (Nx3) of the convex primitive (the mesh's
        ray-parity occupancy can be fooled by rays grazing an edge)."""
        w, d, h = self.size
        if self.kind == "box":
            return (np.abs(q[:, 0]) < w / 2) & (np.abs(q[:, 1]) < d / 2) & (q[:, 2] > 0) & (q[:, 2] < h)
        if self.kind == "cylinder":
            if w != d:
                return ((q[:, 0] / w) ** 2 + (q[:, 1] / d) ** 2 < 1.0) & (q[:, 2] > 0) & (q[:, 2] < h)
            return (q[:, 0] ** 2 + q[:, 1] ** 2 < w**2) & (q[:, 2] > 0) & (q[:, 2] < h)
        return (q[:, 0] / w) ** 2 + (q[:, 1] / d) ** 2 + ((q[:, 2] - h) / h) ** 2 < 1.0

    def sample_surface(self, spacing: float, rng: np.random.Generator) -> np.ndarray:
        """Points on the surface, about one per spacing^2 of area (area-weighted, deterministic)."""
        v, f = self.mesh()
        tri = v[f]
        area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
        n = max(16, int(area.sum() / spacing**2))
        idx = rng.choice(len(f), size=n, p=area / area.sum())
        r1, r2 = rng.random(n), rng.random(n)
        s = np.sqrt(r1)
        w = np.stack([1 - s, s * (1 - r2), s * r2], axis=1)
        return np.einsum("nk,nkj->nj", w, tri[idx])


@lru_cache(maxsize=256)
def _mesh(kind: str, size: tuple[float, float, float]) -> tuple[np.ndarray, np.ndarray]:
    from egoloc._o3d import open3d

    o3d = open3d()
    if kind == "box":
        w, d, h = size
        m = o3d.geometry.TriangleMesh.create_box(w, d, h)
        off = np.array([-w / 2, -d / 2, 0.0])
    elif kind == "cylinder":
        r, ry, h = size
        m = o3d.geometry.TriangleMesh.create_cylinder(radius=r, height=h, resolution=40 if r > 0.02 else 16, split=1)
        off = np.array([0.0, 0.0, h / 2])
        if ry != r:   # elliptic: squash the circular one along y
            v = (np.asarray(m.vertices, dtype=np.float64) + off) * np.array([1.0, ry / r, 1.0])
            return v, np.asarray(m.triangles, dtype=np.int32)
    elif kind == "ellipsoid":
        a, b, c = size
        res = 24 if max(size) > 0.02 else 10  # finger joints are tiny: fewer triangles, faster BVH builds
        m = o3d.geometry.TriangleMesh.create_sphere(radius=1.0, resolution=res)
        v = np.asarray(m.vertices) * np.array([a, b, c]) + np.array([0.0, 0.0, c])
        return v.astype(np.float64), np.asarray(m.triangles, dtype=np.int32)
    else:
        raise ValueError(f"unknown shape kind {kind!r}")
    v = np.asarray(m.vertices, dtype=np.float64) + off
    return v, np.asarray(m.triangles, dtype=np.int32)


@dataclass
class Body:
    """One rigid piece of the scene at one frame: a shape, where it is, how it looks."""

    name: str            # 'desk', 'wall', 'target', 'distractor3', 'palm', 'finger1b', 'forearm', ...
    shape: Shape
    pose: np.ndarray     # world_from_shape (4x4)
    color: tuple[float, float, float]
    role: str            # 'desk' | 'room' | 'target' | 'object' | 'hand' | 'arm'
    texture: str = ""    # '' | 'wood'
    owner: str = ""      # hand bodies of a two-hand scene: 'right' | 'left' (per-hand masks)
