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
    owner: np.ndarray | None = None       # HxW uint8 hand label (OWNERS index + 1, 0 = none); two-hand scenes only
    owner_world: np.ndarray | None = None  # (M,) the label of each hand_world point


OWNERS = ("right", "left")   # label k + 1 in Frame.owner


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


def _value_noise(x: np.ndarray, y: np.ndarray, cell: float, salt: float) -> np.ndarray:
    """Smooth value noise in [0, 1): hashed lattice values, smoothstep-interpolated (band-limited
    around a wavelength of two cells, unlike the per-cell hash)."""
    gx, gy = x / cell, y / cell
    ix, iy = np.floor(gx), np.floor(gy)
    fx, fy = gx - ix, gy - iy
    sx, sy = fx * fx * (3 - 2 * fx), fy * fy * (3 - 2 * fy)

    def h(i, j):
        return _hash_noise(i + salt, j - 0.5 * salt, 1.0)

    top = h(ix, iy) * (1 - sx) + h(ix + 1, iy) * sx
    bot = h(ix, iy + 1) * (1 - sx) + h(ix + 1, iy + 1) * sx
    return top * (1 - sy) + bot * sy


def _figure(x: np.ndarray, y: np.ndarray, foot: np.ndarray, octaves: tuple, stretch_x: float = 1.0) -> np.ndarray:
    """A multi-scale surface pattern (wood figure, laminate mottling) as a factor around 1: the
    centimetre-scale detail a real desk shows a camera at arm's length. Each octave (cell size,
    amplitude) fades as the pixel footprint `foot` (m) approaches its cell size (prefiltering)."""
    g = np.ones_like(x, dtype=np.float64)
    for k, (cell, amp) in enumerate(octaves):
        fade = np.exp(-1.4 * (foot / cell) ** 2)
        g += amp * fade * (2 * _value_noise(x / stretch_x, y, cell, 17.0 * (k + 1)) - 1)
    return g


PSF_PX = 0.8   # the camera's blur (lens and pixel area together), Gaussian sigma in pixels
WOOD_FIGURE = ((0.05, 0.06), (0.02, 0.05), (0.008, 0.04))      # (cell m along y, amplitude)
SPECKLE_FIGURE = ((0.03, 0.05), (0.01, 0.05))


def _box_cover(d: np.ndarray, half: float, width: np.ndarray) -> np.ndarray:
    """Share of a pixel's box footprint (`width` wide, centred at signed distance `d` from a band's
    centre line) that falls on the band of half-width `half`: a line drawn as the camera sees it."""
    wd = np.maximum(width, 1e-6)
    lo, hi = np.maximum(d - wd / 2, -half), np.minimum(d + wd / 2, half)
    return np.clip((hi - lo) / wd, 0.0, 1.0)


def _noise_gain(cell: float, area: np.ndarray) -> np.ndarray:
    """Standard deviation left of a per-cell random texture after averaging over a pixel's
    footprint `area` (m^2): 1 / sqrt(cells covered), at most 1."""
    return 1.0 / np.sqrt(np.maximum(1.0, area / (cell * cell)))


def _albedo(body: Body, p: np.ndarray, dpx: np.ndarray | None = None, dpy: np.ndarray | None = None) -> np.ndarray:
    """Surface colour at world points p, prefiltered over each pixel's footprint.

    dpx, dpy: world-space change of the hit point per pixel step along the image's x and y (what a
    shader's ddx/ddy give). A camera integrates light over the pixel (and its optics blur a little
    more); a ray tracer that samples one point per pixel instead turns detail finer than a pixel
    into moire, a pattern that slides across the surface as the camera moves and drags tracked
    corners with it. So each texture term is averaged over the footprint analytically: sinusoids
    are attenuated by a Gaussian camera blur (PSF_PX), random cells by the number
    of cells covered, seams drawn by their coverage of the pixel. Without dpx/dpy: point samples."""
    base = np.asarray(body.color, dtype=np.float64)
    if dpx is None or dpy is None:
        dpx = dpy = np.zeros_like(p)
    area = np.linalg.norm(np.cross(dpx, dpy), axis=1)
    foot = np.maximum(np.linalg.norm(dpx, axis=1), np.linalg.norm(dpy, axis=1))
    if body.texture == "wood":  # boards along x: fine warped grain, per-board tone, dark seams
        x, y = p[:, 0], p[:, 1]
        board = np.floor(y / np.float32(0.16))
        tone = 0.92 + 0.12 * _hash_noise(board, board * 0.37, 1.0)
        warp = 0.004 * np.sin(x * 9.0 + board * 1.7) + 0.002 * np.sin(x * 31.0 + board)
        # phase of the grain per pixel step: d/dpixel of 2*pi*(y + warp)/6mm (+ the slow x term)
        k = 2 * np.pi / 0.006
        dwarp = 0.004 * 9.0 * np.cos(x * 9.0 + board * 1.7) + 0.002 * 31.0 * np.cos(x * 31.0 + board)
        dph = [k * (d[:, 1] + dwarp * d[:, 0]) + 3 * 2.3 * np.cos(x * 2.3 + board) * d[:, 0] for d in (dpx, dpy)]
        grain = np.sin(2 * np.pi * (y + warp) / 0.006 + 3 * np.sin(x * 2.3 + board))
        grain *= np.exp(-0.5 * PSF_PX ** 2 * (dph[0] ** 2 + dph[1] ** 2))   # Gaussian camera blur
        fine = 0.5 + (_hash_noise(x * 0.05, y, 0.0008) - 0.5) * _noise_gain(0.0008, area)
        dseam = (y / 0.16 - np.round(y / 0.16)) * 0.16           # signed distance to the nearest seam
        wy = np.abs(dpx[:, 1]) + np.abs(dpy[:, 1])               # footprint across the seam (box)
        seam = np.where(wy > 1e-6, _box_cover(dseam, 0.0012, wy), (np.abs(dseam) < 0.0012).astype(float))
        fig = _figure(x, y, foot, WOOD_FIGURE, stretch_x=3.0)   # figure elongated along the boards
        g = tone * fig * (0.93 + 0.045 * grain + 0.03 * fine) * (1.0 - 0.45 * seam)
        return (base[None] * g[:, None]).astype(np.float32)
    if body.texture == "speckle":
        g = (0.9 + 0.1 * (0.5 + (_hash_noise(p[:, 0], p[:, 1], 0.003) - 0.5) * _noise_gain(0.003, area))) \
            * _figure(p[:, 0], p[:, 1], foot, SPECKLE_FIGURE)
        return base[None] * g[:, None]
    if body.role in ("object", "target"):  # faint printed-cardboard / plastic variation
        h = _hash_noise(p[:, 0] + p[:, 2], p[:, 1] - p[:, 2], 0.004)
        g = 0.95 + 0.05 * (0.5 + (h - 0.5) * _noise_gain(0.004, area))
        return base[None] * g[:, None]
    return np.repeat(base[None], len(p), axis=0)


def pixel_footprints(p: np.ndarray, gid: np.ndarray, ok: np.ndarray, h: int, w: int,
                     dist_per_px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(dpx, dpy), each (h*w, 3): the hit point's change per pixel step along x and y, by central
    differences between neighbours on the same body (one-sided at a body's edge). Where neither
    neighbour is on the same body: an isotropic guess, distance / focal length along every axis."""
    P = p.reshape(h, w, 3).astype(np.float64)
    G = np.where(ok, gid, -1).reshape(h, w)
    fallback = np.repeat(dist_per_px.reshape(h, w, 1), 3, axis=2)
    out = []
    for axis in (1, 0):
        fwd = np.zeros_like(P)
        bwd = np.zeros_like(P)
        has_f = np.zeros((h, w), bool)
        has_b = np.zeros((h, w), bool)
        sl_a = [slice(None)] * 2
        sl_b = [slice(None)] * 2
        sl_a[axis], sl_b[axis] = slice(0, -1), slice(1, None)
        a, b = tuple(sl_a), tuple(sl_b)
        same = (G[a] == G[b]) & (G[a] >= 0)
        fwd[a] = np.where(same[..., None], P[b] - P[a], 0.0)
        has_f[a] = same
        bwd[b] = np.where(same[..., None], P[b] - P[a], 0.0)
        has_b[b] = same
        n = has_f.astype(float) + has_b.astype(float)
        d = (fwd + bwd) / np.maximum(n, 1.0)[..., None]
        out.append(np.where((n > 0)[..., None], d, fallback).reshape(-1, 3))
    return out[0], out[1]


@dataclass(frozen=True)
class Look:
    """How the image is formed beyond the geometry (one per synth version).

    blur_per_width: Gaussian sigma of a blur of the whole colour image (before sensor noise), as
    a fraction of the image width: a lens and the pixel area spread every edge, and one ray per
    pixel would leave the hand's outline and joints as crisp as a diagram. The spot is a fixed
    angle, so a smaller image (a downscaled one) is sharper per pixel. skin_wrap: wrap lighting on
    hand and arm (light scattered under the skin reaches past the shading terminator, softening
    the shading across fingers and forearm). The defaults are the look of versions 2 and 3."""

    blur_per_width: float = 0.0
    skin_wrap: float = 0.0


LIFELIKE_LOOK = Look(blur_per_width=1 / 640, skin_wrap=0.4)   # version 4: one pixel of blur at 640x480


class Renderer:
    """Renders frames of one scene at one camera model. Deterministic given the rng passed in."""

    def __init__(self, scene, cam: Camera, look: Look = Look()):
        self.scene = scene
        self.cam = cam
        self.look = look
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
        owner = np.zeros(n_pix, np.uint8) if any(b.owner for b in bodies) else None
        present = np.bincount(gid[ok], minlength=len(ids)) if ok.any() else np.zeros(len(ids), int)
        dist_px = np.where(ok, t_hit, 0.0) * np.linalg.norm(d, axis=1) / np.float32(cam.fx)
        dpx, dpy = pixel_footprints(p, gid, ok, cam.height, cam.width, dist_px)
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
            albedo[idx] = _albedo(b, p[idx], dpx[idx], dpy[idx])
            spec[idx] = {"target": 0.25, "object": 0.2, "hand": 0.06, "arm": 0.04}.get(b.role, 0.03)
            hand[idx] = b.role == "hand"
            if owner is not None and b.role == "hand" and b.owner:
                owner[idx] = OWNERS.index(b.owner) + 1
        # normals face the camera
        flip = np.einsum("ij,ij->i", normal, d) > 0
        normal[flip] *= -1

        # shading: Lambert + ambient + a little Blinn-Phong, with cast shadows
        L = sc.lighting.direction.astype(np.float32)
        ndl = np.clip(normal @ L, 0, None)
        lit = np.zeros(n_pix, np.float32)
        if self.look.skin_wrap > 0:
            wrap = np.float32(self.look.skin_wrap)
            skin = np.zeros(n_pix, bool)
            for g, b in zip(ids, bodies):
                if present[g] and b.role in ("hand", "arm"):
                    skin |= ok & (gid == g)
            raw = normal @ L
            # the turned-away side gets the scattered light (its shadow ray would only hit the
            # limb itself); the lit side keeps its cast shadows
            lit[skin & (raw <= 0)] = 1.0
            ndl = np.where(skin, np.clip((raw + wrap) / (1 + wrap), 0, None), ndl)
        cand = np.nonzero(ok & (ndl > 0) & (lit == 0))[0]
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
        if self.look.blur_per_width > 0:
            import cv2

            rgb = cv2.GaussianBlur(rgb, (0, 0), self.look.blur_per_width * w)
        rgb += rng.standard_normal(rgb.shape, dtype=np.float32) * np.float32(2.0)
        color = np.clip(np.rint(rgb), 0, 255).astype(np.uint8)

        depth_true = np.where(ok, t_hit, np.inf).reshape(h, w)
        depth_mm = realsense_noise(depth_true, rng)
        mask = (hand.reshape(h, w) * 255).astype(np.uint8)
        if owner is None:
            return Frame(color, depth_mm, depth_true, mask, p[hand].astype(np.float64))
        return Frame(color, depth_mm, depth_true, mask, p[hand].astype(np.float64), owner.reshape(h, w), owner[hand])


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
