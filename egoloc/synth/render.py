"""CPU ray casting (Open3D RaycastingScene) of a synthetic scene into RGB, depth and hand mask,
with RealSense-like depth noise, plus the exact hand-target distance used for ground truth."""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from .geometry import Body, Shape, apply, inv_rigid

# Contact rule (README "Synthetic benchmark"): the hand (palm + fingers + thumb, not the forearm)
# is in contact with the target when some point of its surface is within CONTACT_MM of the target
# surface or inside it. contact = first such frame; separation = first later frame where it is not.
CONTACT_MM = 3.0
MIN_DEPTH_M, MAX_DEPTH_M = 0.2, 4.0
HAND_SAMPLE_SPACING_M = 0.0015


@dataclass(frozen=True)
class Camera:
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @staticmethod
    def realsense_like(width: int, height: int) -> "Camera":
        """69 degrees horizontal field of view (a RealSense D435 colour camera); square pixels,
        principal point at the image centre (pixel centres at integer coordinates)."""
        f = width / (2 * np.tan(np.radians(69.0) / 2))
        return Camera(width, height, float(f), float(f), (width - 1) / 2, (height - 1) / 2)

    def rays_cam(self) -> np.ndarray:
        """(H, W, 3) ray directions in the camera frame with z = 1 (so t_hit is z-depth)."""
        u, v = np.meshgrid(np.arange(self.width), np.arange(self.height))
        return np.stack([(u - self.cx) / self.fx, (v - self.cy) / self.fy, np.ones_like(u, float)], axis=-1)


@dataclass
class Frame:
    color: np.ndarray        # HxWx3 uint8 RGB
    depth_mm: np.ndarray     # HxW uint16, 0 = invalid (noisy, with holes)
    depth_true: np.ndarray   # HxW float64 metres, inf where nothing is hit
    mask: np.ndarray         # HxW uint8, 255 = hand (not forearm)
    hand_world: np.ndarray   # (M, 3) world points of the visible hand surface (noise-free)


def _o3d():
    from egoloc._o3d import open3d

    return open3d()


def _add(rs, body: Body) -> int:
    o3d = _o3d()
    v, f = body.shape.mesh()
    vw = apply(body.pose, v).astype(np.float32)
    return rs.add_triangles(o3d.core.Tensor(vw), o3d.core.Tensor(f.astype(np.uint32)))


def _hash_noise(x: np.ndarray, y: np.ndarray, cell: float) -> np.ndarray:
    ix, iy = np.floor(x / cell), np.floor(y / cell)
    h = np.sin(ix * 12.9898 + iy * 78.233) * 43758.5453
    return h - np.floor(h)


def _albedo(body: Body, p: np.ndarray) -> np.ndarray:
    base = np.asarray(body.color, dtype=np.float64)
    if body.texture == "wood":
        x, y = p[:, 0], p[:, 1]
        ring = np.sin(2 * np.pi * (y * 18 + 0.9 * np.sin(x * 6.0 + 0.5) + 0.35 * np.sin(x * 23.0 + y * 3)))
        fine = _hash_noise(x * 0.2, y, 0.0015)
        g = 0.86 + 0.09 * ring + 0.05 * fine
        return base[None] * g[:, None]
    if body.texture == "speckle":
        g = 0.9 + 0.1 * _hash_noise(p[:, 0], p[:, 1], 0.003)
        return base[None] * g[:, None]
    if body.role in ("object", "target"):  # faint printed-cardboard / plastic variation
        g = 0.95 + 0.05 * _hash_noise(p[:, 0] + p[:, 2], p[:, 1] - p[:, 2], 0.004)
        return base[None] * g[:, None]
    return np.repeat(base[None], len(p), axis=0)


class Renderer:
    """Renders frames of one scene at one camera model. Deterministic given the rng passed in."""

    def __init__(self, scene, cam: Camera):
        self.scene = scene
        self.cam = cam
        self.rays_cam = cam.rays_cam().reshape(-1, 3)

    def render(self, t: float, rng: np.random.Generator) -> Frame:
        o3d = _o3d()
        cam, sc = self.cam, self.scene
        bodies = sc.bodies(t)
        rs = o3d.t.geometry.RaycastingScene()
        ids = [_add(rs, b) for b in bodies]
        by_id = {i: b for i, b in zip(ids, bodies)}
        T = sc.world_from_cam(t)
        d = self.rays_cam @ T[:3, :3].T
        o = np.broadcast_to(T[:3, 3], d.shape)
        rays = np.concatenate([o, d], axis=1).astype(np.float32)
        hit = rs.cast_rays(o3d.core.Tensor(rays))
        t_hit = hit["t_hit"].numpy().astype(np.float64)
        gid = hit["geometry_ids"].numpy()
        fn = hit["primitive_normals"].numpy().astype(np.float64)
        ok = np.isfinite(t_hit) & (gid != rs.INVALID_ID)
        n_pix = len(t_hit)
        p = o + d * np.where(ok, t_hit, 0.0)[:, None]

        normal = np.zeros((n_pix, 3))
        albedo = np.full((n_pix, 3), 0.12)
        spec = np.zeros(n_pix)
        hand = np.zeros(n_pix, bool)
        for g in np.unique(gid[ok]):
            b = by_id[int(g)]
            idx = np.nonzero(gid == g)[0]
            R = b.pose[:3, :3]
            if b.shape.kind == "box":
                n = fn[idx]
            else:
                q = apply(inv_rigid(b.pose), p[idx])
                n = b.shape.normals(q, fn[idx] @ R) @ R.T
            normal[idx] = n
            albedo[idx] = _albedo(b, p[idx])
            spec[idx] = {"target": 0.25, "object": 0.2, "hand": 0.06, "arm": 0.03}.get(b.role, 0.02)
            hand[idx] = b.role == "hand"
        # normals face the camera
        flip = np.einsum("ij,ij->i", normal, d) > 0
        normal[flip] *= -1

        # shading: Lambert + ambient + a little Blinn-Phong, with cast shadows
        L = sc.lighting.direction
        ndl = np.clip(normal @ L, 0, None)
        lit = np.zeros(n_pix)
        cand = np.nonzero(ok & (ndl > 0))[0]
        if len(cand):
            sr = np.concatenate([p[cand] + normal[cand] * 1e-3, np.broadcast_to(L, (len(cand), 3))], axis=1)
            occ = rs.test_occlusions(o3d.core.Tensor(sr.astype(np.float32)), tnear=1e-4).numpy()
            lit[cand] = np.where(occ, 0.0, 1.0)
        view = -d / np.linalg.norm(d, axis=1, keepdims=True)
        hv = view + L
        hv /= np.linalg.norm(hv, axis=1, keepdims=True)
        sp = spec * lit * np.clip(np.einsum("ij,ij->i", normal, hv), 0, None) ** 40
        rgb = albedo * (sc.lighting.ambient[None] + sc.lighting.sun[None] * (ndl * lit)[:, None]) + sp[:, None]
        rgb[~ok] = 0.1

        h, w = cam.height, cam.width
        rgb = rgb.reshape(h, w, 3)
        yy, xx = np.mgrid[0:h, 0:w]
        vig = 1.0 - 0.25 * (((xx - cam.cx) / w) ** 2 + ((yy - cam.cy) / h) ** 2) * 2
        rgb = rgb * vig[..., None]
        rgb = rgb * 255.0 + rng.normal(0.0, 2.0, rgb.shape)
        color = np.clip(np.round(rgb), 0, 255).astype(np.uint8)

        depth_true = np.where(ok, t_hit, np.inf).reshape(h, w)
        depth_mm = realsense_noise(depth_true, rng)
        mask = (hand.reshape(h, w) * 255).astype(np.uint8)
        return Frame(color, depth_mm, depth_true, mask, p[hand])


def realsense_noise(z: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Noise-free z-depth (metres, inf = no return) -> uint16 millimetres as a RealSense D4xx
    would deliver it: axial noise growing with the square of distance (partly spatially
    correlated), holes along depth discontinuities, random small dropouts, and 0 outside
    [MIN_DEPTH_M, MAX_DEPTH_M]."""
    import cv2

    h, w = z.shape
    finite = np.isfinite(z)
    zf = np.where(finite, z, MAX_DEPTH_M * 2)
    sigma = 0.0008 + 0.0025 * zf**2
    small = rng.normal(0.0, 1.0, (max(2, h // 8), max(2, w // 8))).astype(np.float32)
    low = cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)
    zn = zf + sigma * (0.8 * rng.normal(0.0, 1.0, (h, w)) + 0.6 * low)
    # holes at depth edges (stereo matching fails there), a little wider on larger images
    k = 3 if w < 400 else 5
    zmax = cv2.dilate(zf.astype(np.float32), np.ones((k, k), np.uint8))
    zmin = cv2.erode(zf.astype(np.float32), np.ones((k, k), np.uint8))
    edge = (zmax - zmin) > (0.015 + 0.02 * zf)
    invalid = (edge & (rng.random((h, w)) < 0.75)) | (rng.random((h, w)) < 0.003)
    for _ in range(int(rng.integers(0, 4))):  # a few small blobs (specular / low texture)
        c = (int(rng.integers(0, w)), int(rng.integers(0, h)))
        ax = (int(rng.integers(1, 4) * w / 160), int(rng.integers(1, 3) * w / 160))
        blob = np.zeros((h, w), np.uint8)
        cv2.ellipse(blob, c, ax, float(rng.uniform(0, 180)), 0, 360, 1, -1)
        invalid |= blob.astype(bool)
    invalid |= ~finite | (zn < MIN_DEPTH_M) | (zn > MAX_DEPTH_M)
    mm = np.where(invalid, 0, np.round(zn * 1000.0))
    return np.clip(mm, 0, 65535).astype(np.uint16)


@lru_cache(maxsize=256)
def _surface_samples(shape: Shape) -> np.ndarray:
    rng = np.random.default_rng(12345)  # fixed: the samples (and so the ground truth) are deterministic
    return shape.sample_surface(HAND_SAMPLE_SPACING_M, rng)


def hand_points(bodies: list[Body]) -> np.ndarray:
    """Dense surface samples of the hand (palm, fingers, thumb; not the forearm), world frame."""
    return np.concatenate([apply(b.pose, _surface_samples(b.shape)) for b in bodies if b.role == "hand"])


class TargetDistance:
    """Signed distance (metres, negative inside) from the hand surface to the target, from the
    geometry alone: hand surface samples against the target mesh in the target's own frame."""

    def __init__(self, target_shape: Shape):
        o3d = _o3d()
        self.rs = o3d.t.geometry.RaycastingScene()
        v, f = target_shape.mesh()
        self.rs.add_triangles(o3d.core.Tensor(v.astype(np.float32)), o3d.core.Tensor(f.astype(np.uint32)))

    def __call__(self, scene, t: float) -> float:
        o3d = _o3d()
        pts = hand_points(scene.hand_bodies(t))
        q = apply(inv_rigid(scene.target_pose(t)), pts).astype(np.float32)
        sd = self.rs.compute_signed_distance(o3d.core.Tensor(q)).numpy()
        return float(sd.min())


def contact_events(dist_m: np.ndarray, threshold_mm: float = CONTACT_MM) -> tuple[int | None, int | None]:
    """contact = first frame with distance <= threshold; separation = first later frame above it."""
    touching = dist_m <= threshold_mm / 1000.0
    on = np.nonzero(touching)[0]
    if not len(on):
        return None, None
    c = int(on[0])
    off = np.nonzero(~touching[c:])[0]
    return c, (int(c + off[0]) if len(off) else None)
