"""CPU ray casting (Open3D RaycastingScene) of a synthetic scene into RGB, depth and hand mask,
with RealSense-like depth noise."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .geometry import Body, apply, inv_rigid

MIN_DEPTH_M, MAX_DEPTH_M = 0.2, 4.0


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
    if body.texture == "wood":  # boards along x: fine warped grain, per-board tone, dark seams
        x, y = p[:, 0], p[:, 1]
        board = np.floor(y / np.float32(0.16))
        tone = 0.92 + 0.12 * _hash_noise(board, board * 0.37, 1.0)
        warp = 0.004 * np.sin(x * 9.0 + board * 1.7) + 0.002 * np.sin(x * 31.0 + board)
        grain = np.sin(2 * np.pi * (y + warp) / 0.006 + 3 * np.sin(x * 2.3 + board))
        fine = _hash_noise(x * 0.05, y, 0.0008)
        seam = np.abs(y / 0.16 - np.round(y / 0.16)) * 0.16 < 0.0012
        g = tone * (0.93 + 0.045 * grain + 0.03 * fine) * np.where(seam, 0.55, 1.0)
        return (base[None] * g[:, None]).astype(np.float32)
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
        self.rays_cam = cam.rays_cam().reshape(-1, 3).astype(np.float32)
        self.rays_unit = self.rays_cam / np.linalg.norm(self.rays_cam, axis=1, keepdims=True)
        yy, xx = np.mgrid[0:cam.height, 0:cam.width]
        r2 = ((xx - cam.cx) / cam.width) ** 2 + ((yy - cam.cy) / cam.height) ** 2
        self.vignette = (1.0 - 0.5 * r2).astype(np.float32)[..., None]

    def render(self, t: float, rng: np.random.Generator) -> Frame:
        o3d = _o3d()
        cam, sc = self.cam, self.scene
        bodies = sc.bodies(t)
        rs = o3d.t.geometry.RaycastingScene()
        ids = [_add(rs, b) for b in bodies]
        T = sc.world_from_cam(t)
        d = self.rays_cam @ T[:3, :3].T.astype(np.float32)
        o = np.broadcast_to(T[:3, 3].astype(np.float32), d.shape)
        hit = rs.cast_rays(o3d.core.Tensor(np.concatenate([o, d], axis=1)))
        t_hit = hit["t_hit"].numpy()
        gid = hit["geometry_ids"].numpy()
        fn = hit["primitive_normals"].numpy()
        ok = np.isfinite(t_hit) & (gid != rs.INVALID_ID)
        n_pix = len(t_hit)
        p = o + d * np.where(ok, t_hit, 0.0).astype(np.float32)[:, None]

        normal = np.zeros((n_pix, 3), np.float32)
        albedo = np.full((n_pix, 3), 0.12, np.float32)
        spec = np.zeros(n_pix, np.float32)
        hand = np.zeros(n_pix, bool)
        present = np.bincount(gid[ok], minlength=len(ids)) if ok.any() else np.zeros(len(ids), int)
        for g, b in zip(ids, bodies):
            if not present[g]:
                continue
            idx = np.nonzero(gid == g)[0]
            R = b.pose[:3, :3]
            if b.shape.kind == "box":
                n = fn[idx]
            else:
                q = apply(inv_rigid(b.pose), p[idx].astype(np.float64))
                n = b.shape.normals(q, fn[idx] @ R) @ R.T
            normal[idx] = n
            albedo[idx] = _albedo(b, p[idx])
            spec[idx] = {"target": 0.25, "object": 0.2, "hand": 0.06, "arm": 0.04}.get(b.role, 0.03)
            hand[idx] = b.role == "hand"
        # normals face the camera
        flip = np.einsum("ij,ij->i", normal, d) > 0
        normal[flip] *= -1

        # shading: Lambert + ambient + a little Blinn-Phong, with cast shadows
        L = sc.lighting.direction.astype(np.float32)
        ndl = np.clip(normal @ L, 0, None)
        lit = np.zeros(n_pix, np.float32)
        cand = np.nonzero(ok & (ndl > 0))[0]
        if len(cand):
            sr = np.concatenate([p[cand] + normal[cand] * 1e-3, np.broadcast_to(L, (len(cand), 3))], axis=1)
            occ = rs.test_occlusions(o3d.core.Tensor(sr), tnear=1e-4).numpy()
            lit[cand] = ~occ
        hv = L[None] - self.rays_unit @ T[:3, :3].T.astype(np.float32)
        hv /= np.linalg.norm(hv, axis=1, keepdims=True)
        sp = spec * lit * np.clip(np.einsum("ij,ij->i", normal, hv), 0, None) ** 40
        shade = sc.lighting.ambient.astype(np.float32)[None] + sc.lighting.sun.astype(np.float32)[None] * (ndl * lit)[:, None]
        rgb = albedo * shade + sp[:, None]
        rgb[~ok] = 0.1

        h, w = cam.height, cam.width
        rgb = rgb.reshape(h, w, 3) * self.vignette * np.float32(255.0)
        rgb += rng.standard_normal(rgb.shape, dtype=np.float32) * np.float32(2.0)
        color = np.clip(np.rint(rgb), 0, 255).astype(np.uint8)

        depth_true = np.where(ok, t_hit, np.inf).reshape(h, w)
        depth_mm = realsense_noise(depth_true, rng)
        mask = (hand.reshape(h, w) * 255).astype(np.uint8)
        return Frame(color, depth_mm, depth_true, mask, p[hand].astype(np.float64))


def realsense_noise(z: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Noise-free z-depth (metres, inf = no return) -> uint16 millimetres as a RealSense D4xx
    would deliver it: axial noise growing with the square of distance (partly spatially
    correlated), holes along depth discontinuities, random small dropouts, and 0 outside
    [MIN_DEPTH_M, MAX_DEPTH_M]."""
    import cv2

    h, w = z.shape
    finite = np.isfinite(z)
    zf = np.where(finite, z, MAX_DEPTH_M * 2).astype(np.float32)
    sigma = 0.0008 + 0.0025 * zf**2
    small = rng.standard_normal((max(2, h // 8), max(2, w // 8)), dtype=np.float32)
    low = cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)
    zn = zf + sigma * (0.8 * rng.standard_normal((h, w), dtype=np.float32) + 0.6 * low)
    # holes at depth edges (stereo matching fails there), a little wider on larger images
    k = 3 if w < 400 else 5
    zmax = cv2.dilate(zf.astype(np.float32), np.ones((k, k), np.uint8))
    zmin = cv2.erode(zf.astype(np.float32), np.ones((k, k), np.uint8))
    edge = (zmax - zmin) > (0.015 + 0.02 * zf)
    u = rng.random((h, w), dtype=np.float32)
    invalid = (edge & (u < 0.75)) | (u > 0.997)
    for _ in range(int(rng.integers(0, 4))):  # a few small blobs (specular / low texture)
        c = (int(rng.integers(0, w)), int(rng.integers(0, h)))
        ax = (int(rng.integers(1, 4) * w / 160), int(rng.integers(1, 3) * w / 160))
        blob = np.zeros((h, w), np.uint8)
        cv2.ellipse(blob, c, ax, float(rng.uniform(0, 180)), 0, 360, 1, -1)
        invalid |= blob.astype(bool)
    invalid |= ~finite | (zn < MIN_DEPTH_M) | (zn > MAX_DEPTH_M)
    mm = np.where(invalid, 0, np.round(zn * 1000.0))
    return np.clip(mm, 0, 65535).astype(np.uint16)
