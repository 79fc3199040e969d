"""Joint RGB-D refinement: point-to-plane ICP with projective association plus tracked features,
in one robust Gauss-Newton problem.

Why: a desk scene is a plane plus a few objects. Its geometry pins down three degrees of freedom
(distance to the plane, two tilts) very precisely and leaves the in-plane motion almost free;
wood grain and plank seams do the opposite (tracks slide along them, but they fix the in-plane
motion). Neither alone is enough (BENCHMARKS.md); together they are. Correspondences are found
by projecting the current frame's background points into the reference frame's depth image
(KinectFusion-style, no k-d tree), residuals are weighted by the depth noise (which grows with
the square of the depth) and by a Huber kernel, so the moving forearm and the carried object,
which the hand mask does not cover, are down-weighted rather than obeyed.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from ..clip import Intrinsics


@dataclass(frozen=True)
class JointConfig:
    stride: int = 0              # reference vertex-map stride (0: about 160 px wide)
    iterations: int = 2          # measured: 2 (with 1200 points) is as accurate as 3-10 on 6 synthetic clips (BENCHMARKS.md)
    max_dist_m: float = 0.03     # an association farther than this (at 1 m, scales with depth) is none
    huber: float = 2.0           # in units of the expected noise
    sigma_plane_m: float = 0.0015  # point-to-plane noise at 1 m (scales with depth^2), floor 0.5 mm
    sigma_feat_m: float = 0.004    # feature 3D noise at 1 m (scales with depth^2), floor 1.5 mm
    feature_weight: float = 1.0
    photo_weight: float = 0.15     # direct photometric term (0 turns it off). Its 1500 pixels are neighbours on a
                                   # smoothed picture, not independent: at 1.0 it outweighed the geometry and the
                                   # features (4 rendered two-hand clips, falloff corrected: worst hand 1.66 cm at
                                   # 1.0, 0.92 at 0.15; mean 0.85 / 0.57 cm; BENCHMARKS.md)
    sigma_photo: float = 4.0       # grey levels (sensor noise, interpolation, shading changes)
    photo_points: int = 1500       # high-gradient source pixels per frame

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class PhotoFrame:
    """What the photometric term needs of a frame, at tracking scale: the smoothed grey image,
    its gradients, and (as a source) its high-gradient background pixels lifted to 3D."""
    grey: np.ndarray          # (h,w) float32, Gaussian-smoothed (a wider basin of convergence)
    gx: np.ndarray
    gy: np.ndarray
    fx: float                 # intrinsics at tracking scale
    fy: float
    cx: float
    cy: float
    P: np.ndarray             # (M,3) camera points of the selected pixels
    I: np.ndarray             # (M,) their grey values


def photo_gradients(g: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(gx, gy, squared magnitude) of a smoothed grey picture: what `photo_frame` needs of the
    picture alone (a frame's pixel selection changes with its exclusions, these do not)."""
    import cv2

    gx = cv2.Scharr(g, cv2.CV_32F, 1, 0, scale=1 / 32)
    gy = cv2.Scharr(g, cv2.CV_32F, 0, 1, scale=1 / 32)
    return gx, gy, gx * gx + gy * gy


def photo_frame(g: np.ndarray, depth: np.ndarray, ok: np.ndarray, K: Intrinsics, scale: float,
                n_points: int, grads: tuple | None = None) -> PhotoFrame:
    """g (h,w) float32 smoothed grey and depth (h,w) metres at tracking scale `scale`; ok: usable pixels (valid
    depth, not the hand, not on a depth edge). Selects the strongest gradient pixel in each cell
    of a grid sized for about n_points pixels (spread over the image, not all on one edge).
    grads: `photo_gradients(g)`, when already made."""
    gx, gy, mag2 = grads if grads is not None else photo_gradients(g)
    fx, fy = K.fx * scale, K.fy * scale
    cx, cy = (K.cx + 0.5) * scale - 0.5, (K.cy + 0.5) * scale - 0.5
    h, w = g.shape
    mag = np.where(ok, mag2, 0.0)
    c = max(2, int(np.sqrt(h * w / max(n_points, 1))))
    hh, ww = h // c, w // c
    blocks = mag[:hh * c, :ww * c].reshape(hh, c, ww, c).transpose(0, 2, 1, 3).reshape(hh, ww, c * c)
    arg = blocks.argmax(axis=2)
    best = np.take_along_axis(blocks, arg[..., None], 2)[..., 0]
    sel = best > 4.0      # |gradient| > 2 grey levels per pixel: flat cells say nothing
    bi, bj = np.nonzero(sel)
    a = arg[sel]
    v, u = bi * c + a // c, bj * c + a % c
    z = depth[v, u].astype(np.float64)
    P = np.stack([(u - cx) / fx * z, (v - cy) / fy * z, z], 1)
    return PhotoFrame(g, gx, gy, fx, fy, cx, cy, P, g[v, u].astype(np.float64))


def _bilinear_all(imgs, u: np.ndarray, v: np.ndarray) -> list[np.ndarray]:
    """Bilinear samples of several same-sized pictures at the same points (u, v inside the
    picture's interior), the weights and indices computed once."""
    u0, v0 = np.floor(u).astype(int), np.floor(v).astype(int)
    a, b = u - u0, v - v0
    w00, w01, w10, w11 = (1 - a) * (1 - b), a * (1 - b), (1 - a) * b, a * b
    w = imgs[0].shape[1]
    i00 = v0 * w + u0
    i10 = i00 + w
    out = []
    for img in imgs:
        f = img.reshape(-1)
        out.append(w00 * f[i00] + w01 * f[i00 + 1] + w10 * f[i10] + w11 * f[i10 + 1])
    return out


def _cross_into(out: np.ndarray, a: np.ndarray, b: np.ndarray) -> None:
    """out[:] = np.cross(a, b) for (n,3) rows, computed as numpy does (the same values) without
    its per-call overhead."""
    a0, a1, a2 = a[:, 0], a[:, 1], a[:, 2]
    b0, b1, b2 = b[:, 0], b[:, 1], b[:, 2]
    out[:, 0] = a1 * b2 - a2 * b1
    out[:, 1] = a2 * b0 - a0 * b2
    out[:, 2] = a0 * b1 - a1 * b0


def photometric_terms(T: np.ndarray, cur: PhotoFrame, ref: PhotoFrame, ref_ok: np.ndarray,
                      cfg: "JointConfig") -> tuple[np.ndarray, np.ndarray, int] | None:
    """(H, g, n) of the direct term: residual I_ref(pi(T P)) - I_cur for the current frame's
    high-gradient pixels, Jacobian grad I_ref * d pi / dX * [-[X]x, I] (left perturbation, as the
    other terms). Pixels that land outside the image or on an unusable reference pixel (hand,
    invalid depth, depth edge: possibly occluded) are left out."""
    if cfg.photo_weight <= 0 or len(cur.P) < 30:
        return None
    X = cur.P @ T[:3, :3].T + T[:3, 3]
    z = X[:, 2]
    h, w = ref.grey.shape
    good = z > 0.05
    zs = np.where(good, z, 1.0)
    u = ref.fx * X[:, 0] / zs + ref.cx
    v = ref.fy * X[:, 1] / zs + ref.cy
    good &= (u >= 0) & (v >= 0) & (u < w - 1) & (v < h - 1)
    u, v, z, Xg = u[good], v[good], zs[good], X[good]
    ui, vi = np.rint(u).astype(int), np.rint(v).astype(int)
    keep = ref_ok[vi, ui]
    u, v, z, Xg = u[keep], v[keep], z[keep], Xg[keep]
    if len(u) < 30:
        return None
    I0 = cur.I[good][keep]
    grey, gu, gv = _bilinear_all((ref.grey, ref.gx, ref.gy), u, v)
    r = grey - I0
    # d r / d X = [gu fx / z, gv fy / z, -(gu fx x + gv fy y) / z^2]
    J = np.empty((len(r), 6))                               # d r / d (omega, tau): omega . (X x dX)
    dX = J[:, 3:]
    dX[:, 0] = gu * ref.fx / z
    dX[:, 1] = gv * ref.fy / z
    dX[:, 2] = -(gu * ref.fx * Xg[:, 0] + gv * ref.fy * Xg[:, 1]) / z ** 2
    _cross_into(J[:, :3], Xg, dX)
    rn = np.abs(r) / cfg.sigma_photo
    wgt = cfg.photo_weight * np.where(rn <= cfg.huber, 1.0, cfg.huber / np.maximum(rn, 1e-12)) / cfg.sigma_photo ** 2
    Jw = J * wgt[:, None]
    return Jw.T @ J, Jw.T @ r, int(len(r))


@dataclass
class RefMaps:
    V: np.ndarray       # (h,w,3) vertex map (strided)
    N: np.ndarray       # (h,w,3) unit normals (only where ok)
    ok: np.ndarray      # (h,w) bool
    stride: int


def exp_se3(xi: np.ndarray) -> np.ndarray:
    w, v = xi[:3], xi[3:]
    th = np.linalg.norm(w)
    K = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    if th < 1e-12:
        R = np.eye(3) + K
    else:
        R = np.eye(3) + np.sin(th) / th * K + (1 - np.cos(th)) / th ** 2 * K @ K
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, v
    return T


def depth_maps(depth: np.ndarray, K: Intrinsics, stride: int) -> RefMaps:
    """Strided vertex and normal maps of a frame's depth alone (invalid depth removed, no hand
    exclusion yet: `with_exclusion` adds it). Needs no other frame, so it is made beside the
    detector. Normals: cross product of the central differences along rows and columns (interior
    pixels whose four neighbours are valid), computed per component (no (h,w,3) temporaries)."""
    h, w = depth.shape
    z = depth[::stride, ::stride].astype(np.float64)
    ok = np.isfinite(z)
    X = ((np.arange(0, w, stride) - K.cx) / K.fx)[None, :] * z
    Y = ((np.arange(0, h, stride) - K.cy) / K.fy)[:, None] * z
    V = np.stack([X, Y, z], -1)
    hh, ww = z.shape
    N = np.zeros((hh, ww, 3))
    okn = np.zeros((hh, ww), bool)
    if hh >= 3 and ww >= 3:
        c = (slice(1, -1), slice(1, -1))
        ax, ay, az = (A[1:-1, 2:] - A[1:-1, :-2] for A in (X, Y, z))     # along the row
        bx, by, bz = (A[2:, 1:-1] - A[:-2, 1:-1] for A in (X, Y, z))     # down the column
        nx, ny, nz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
        nn = np.sqrt(nx * nx + ny * ny + nz * nz)
        zc = z[c]
        with np.errstate(invalid="ignore"):
            # four valid neighbours, a finite normal, and no depth jump (a normal across one is meaningless)
            o = (ok[c] & ok[1:-1, 2:] & ok[1:-1, :-2] & ok[2:, 1:-1] & ok[:-2, 1:-1] & np.isfinite(nn) & (nn > 0)
                 & (np.maximum(np.abs(az), np.abs(bz)) < 0.08 * np.maximum(zc, 0.2) * stride))
            inv = np.where(o, 1.0 / np.where(o, nn, 1.0), 0.0)
            inv = np.where(nx * X[c] + ny * Y[c] + nz * zc > 0, -inv, inv)   # face the camera
        N[c] = np.stack([np.where(o, nx, 0.0) * inv, np.where(o, ny, 0.0) * inv, np.where(o, nz, 0.0) * inv], -1)
        okn[c] = o
    return RefMaps(V=V, N=N, ok=okn, stride=stride)


def with_exclusion(maps: RefMaps, excl: np.ndarray | None) -> RefMaps:
    """`maps` (of `depth_maps`) without the excluded pixels (full resolution), exactly as if they
    had been invalid depth: a normal needs its four neighbours, so they are left out too."""
    if excl is None:
        return maps
    s = maps.stride
    e = ~excl[::s, ::s]
    ok = np.zeros_like(maps.ok)
    if ok.shape[0] >= 3 and ok.shape[1] >= 3:
        ok[1:-1, 1:-1] = (maps.ok[1:-1, 1:-1] & e[1:-1, 1:-1] & e[1:-1, 2:] & e[1:-1, :-2]
                          & e[2:, 1:-1] & e[:-2, 1:-1])
    return RefMaps(V=maps.V, N=maps.N, ok=ok, stride=s)


def reference_maps(depth: np.ndarray, excl: np.ndarray | None, K: Intrinsics, stride: int) -> RefMaps:
    """Strided vertex and normal maps of a reference frame (hand and invalid depth removed)."""
    return with_exclusion(depth_maps(depth, K, stride), excl)


def refine(T0: np.ndarray, src: np.ndarray, ref: RefMaps, K: Intrinsics, feats: tuple | None,
           cfg: JointConfig = JointConfig(), photo: tuple | None = None) -> tuple[np.ndarray, dict]:
    """ref_from_cur starting at T0. src: (M,3) current background points; feats: (A (cur), B (ref))
    3D feature pairs or None; photo: (cur PhotoFrame, ref PhotoFrame, ref usable-pixel mask) or None.
    Returns (T, info with geometric fitness and RMSE)."""
    T = T0.copy()
    hh, ww = ref.ok.shape
    s = ref.stride
    info = {"fitness": 0.0, "rmse": np.inf, "n_assoc": 0}
    if feats is not None and len(feats[0]):
        A, B = feats
        zf = np.maximum(0.5 * (A[:, 2] + B[:, 2]), 0.2)
        sf = np.maximum(cfg.sigma_feat_m * zf ** 2, 0.0015)
    else:
        A = None
    Vf, Nf, okf = ref.V.reshape(-1, 3), ref.N.reshape(-1, 3), ref.ok.reshape(-1)
    for it in range(cfg.iterations):
        R, t = T[:3, :3], T[:3, 3]
        P = src @ R.T + t
        z = P[:, 2]
        good = z > 0.05
        zs = np.where(good, z, 1)
        u = np.where(good, K.fx * P[:, 0] / zs + K.cx, -1)
        v = np.where(good, K.fy * P[:, 1] / zs + K.cy, -1)
        iu = np.round(u / s).astype(int)
        iv = np.round(v / s).astype(int)
        good &= (iu >= 0) & (iv >= 0) & (iu < ww) & (iv < hh)
        idx = np.where(good, iv * ww + iu, 0)
        good &= okf[idx]
        gi = np.flatnonzero(good)          # the associated points only from here on
        j = idx[gi]
        d = P[gi] - Vf[j]
        dist = np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] + d[:, 2] * d[:, 2])
        close = dist < cfg.max_dist_m * np.maximum(z[gi], 0.3)
        sel = gi[close]
        Pg, Ng, dg, zg = P[sel], Nf[j[close]], d[close], z[sel]
        r = np.einsum("nk,nk->n", Ng, dg)
        sig = np.maximum(cfg.sigma_plane_m * zg ** 2, 0.0005)
        info = {"fitness": float(len(sel) / len(good)) if len(good) else 0.0,
                "rmse": float(np.sqrt(np.mean(r ** 2))) if len(r) else np.inf, "n_assoc": int(len(sel))}
        if len(r) < 30:
            break
        rn = np.abs(r) / sig
        w = np.where(rn <= cfg.huber, 1.0, cfg.huber / np.maximum(rn, 1e-12)) / sig ** 2
        Jp = np.empty((len(r), 6))                                   # (n,6): d r / d (omega, tau)
        _cross_into(Jp[:, :3], Pg, Ng)
        Jp[:, 3:] = Ng
        Jw = Jp * w[:, None]
        H = Jw.T @ Jp
        g = Jw.T @ r
        if A is not None:
            Q = A @ R.T + t
            e = Q - B                                                # (m,3)
            en = np.sqrt(e[:, 0] * e[:, 0] + e[:, 1] * e[:, 1] + e[:, 2] * e[:, 2]) / sf
            wf = cfg.feature_weight * np.where(en <= cfg.huber, 1.0, cfg.huber / np.maximum(en, 1e-12)) / sf ** 2
            Jf = np.zeros((len(Q), 3, 6))                            # [-[Q]x, I] per point
            Jf[:, 0, 1], Jf[:, 0, 2] = Q[:, 2], -Q[:, 1]
            Jf[:, 1, 0], Jf[:, 1, 2] = -Q[:, 2], Q[:, 0]
            Jf[:, 2, 0], Jf[:, 2, 1] = Q[:, 1], -Q[:, 0]
            Jf[:, 0, 3] = Jf[:, 1, 4] = Jf[:, 2, 5] = 1.0
            Jf = Jf.reshape(-1, 6)
            Jw = Jf * np.repeat(wf, 3)[:, None]                      # (3m,6): BLAS, not einsum
            H = H + Jw.T @ Jf
            g = g + Jw.T @ e.reshape(-1)
        if photo is not None:
            pt = photometric_terms(T, photo[0], photo[1], photo[2], cfg)
            if pt is not None:
                H, g = H + pt[0], g + pt[1]
                info["n_photo"] = pt[2]
        import cv2   # cv2.solve: a 6x6 solve without LAPACK's per-call threading overhead

        ok_solve, xi = cv2.solve(H + 1e-9 * np.eye(6), -g.reshape(6, 1), flags=cv2.DECOMP_CHOLESKY)
        if not ok_solve:
            break
        xi = xi.ravel()
        T = exp_se3(xi) @ T
        if np.linalg.norm(xi[:3]) < 2e-4 and np.linalg.norm(xi[3:]) < 1e-4:   # 0.01 deg, 0.1 mm
            break
    return T, info
