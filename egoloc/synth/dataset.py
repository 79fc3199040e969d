"""Write synthetic scenes as clip directories (format v1, docs/formats.md) with exact ground truth."""
from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

from ..errors import InputError
from .geometry import apply, inv_rigid
from .contact import CONTACT_MM, TargetDistance, contact_events
from .render import Camera, Renderer
from .scene import CLUTTER_OBJECTS, EGO_LEVELS, make_scene

SYNTH_VERSION = 2   # 2: textures prefiltered (no moire) and a centimetre-scale figure on desks
MIN_FRAMES = 8  # reach, contact, hold, separation and withdrawal each need a frame or two


def _write_png(path: Path, img: np.ndarray) -> None:
    import cv2

    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
    if not cv2.imwrite(str(path), img, [cv2.IMWRITE_PNG_COMPRESSION, 1]):
        raise OSError(f"{path}: cannot write PNG")


def _json(path: Path, obj) -> None:
    path.write_text(json.dumps(obj, indent=1) + "\n")


def render_clip(out_dir: str | os.PathLike, *, seed: int = 0, fps: float = 30.0, size: tuple[int, int] = (640, 480),
                clutter: str = "low", ego_motion: str = "mild", duration_s: float | None = None) -> Path:
    """Render one synthetic RGB-D egocentric clip into `out_dir` and return it. An existing
    `out_dir` is replaced only if it is empty or an earlier synthetic clip (else InputError).

    Contact/separation ground truth follows the rule in `contact.py` (hand geometry within
    CONTACT_MM = 3 mm of the target surface). Deterministic for a given argument set."""
    if clutter not in CLUTTER_OBJECTS:
        raise InputError(f"clutter must be one of {', '.join(CLUTTER_OBJECTS)} (got {clutter!r})")
    if ego_motion not in EGO_LEVELS:
        raise InputError(f"ego_motion must be one of {', '.join(EGO_LEVELS)} (got {ego_motion!r})")
    w, h = int(size[0]), int(size[1])
    if not (16 <= w <= 4096 and 16 <= h <= 4096):
        raise InputError(f"size must be between 16x16 and 4096x4096 (got {w}x{h})")
    if not (0 < fps <= 240):
        raise InputError(f"fps must be in (0, 240] (got {fps})")
    if duration_s is not None and not (1.5 <= duration_s <= 600):
        raise InputError(f"duration_s must be in [1.5, 600] seconds (got {duration_s})")

    final = Path(out_dir)
    _check_replaceable(final)
    scene = make_scene(seed, fps=fps, clutter=clutter, ego_motion=ego_motion, duration_s=duration_s)
    cam = Camera.realsense_like(w, h)
    n = int(round(scene.duration * fps))
    if n < MIN_FRAMES:
        raise InputError(f"{n} frames ({scene.duration:.1f} s at {fps:g} fps) is too short for a synthetic clip: "
                         f"it needs at least {MIN_FRAMES} (raise the fps or the duration)")
    times = np.arange(n) / fps

    final.parent.mkdir(parents=True, exist_ok=True)
    # render into a hidden sibling and rename at the end: a killed run never leaves half a clip
    out = Path(tempfile.mkdtemp(prefix=f".{final.name}.", suffix=".tmp", dir=final.parent))
    try:
        _render_into(out, scene, cam, n, times, seed, fps, clutter, ego_motion)
    except BaseException:
        shutil.rmtree(out, ignore_errors=True)
        raise
    os.chmod(out, 0o755)  # mkdtemp made it private
    if final.exists():
        shutil.rmtree(final)
    os.replace(out, final)
    return final


def _check_replaceable(p: Path) -> None:
    """Only an empty folder or an earlier synthetic clip may be overwritten."""
    if not p.exists():
        return
    if not p.is_dir():
        raise InputError(f"{p}: exists and is not a folder")
    if any(p.iterdir()):
        try:
            synth = "synth" in json.loads((p / "clip.json").read_text())
        except (OSError, ValueError):
            synth = False
        if not synth:
            raise InputError(f"{p}: exists and is not a synthetic clip (refusing to overwrite it)")


def _render_into(out: Path, scene, cam: Camera, n: int, times: np.ndarray, seed: int, fps: float,
                 clutter: str, ego_motion: str) -> None:
    w, h = cam.width, cam.height
    for sub in ("color", "depth", "masks", "gt"):
        (out / sub).mkdir(parents=True, exist_ok=True)

    renderer = Renderer(scene, cam)
    dist_fn = TargetDistance(scene.target.shape)
    noise_rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0xD3, w, h]))
    cam0_from_world = inv_rigid(scene.world_from_cam(0.0))
    hand_cam0 = np.full((n, 3), np.nan)
    poses = np.zeros((n, 4, 4))
    dist = np.zeros(n)
    for i, t in enumerate(times):
        fr = renderer.render(float(t), noise_rng)
        name = f"{i:06d}.png"
        _write_png(out / "color" / name, fr.color)
        _write_png(out / "depth" / name, fr.depth_mm)
        _write_png(out / "masks" / name, fr.mask)
        if len(fr.hand_world):
            hand_cam0[i] = apply(cam0_from_world, fr.hand_world).mean(axis=0)
        poses[i] = cam0_from_world @ scene.world_from_cam(float(t))
        dist[i] = dist_fn(scene, float(t))

    contact, separation = contact_events(dist)
    if contact is None or separation is None:
        raise RuntimeError(f"synthetic clip seed={seed}: the hand never {'touches' if contact is None else 'leaves'} "
                           f"the target within {n} frames (a bug in the scene generator)")
    speed = np.linalg.norm(np.diff(hand_cam0, axis=0), axis=1) * fps
    speed = np.append(speed, speed[-1]) if len(speed) else np.zeros(1)

    _json(out / "clip.json", {
        "fps": float(fps), "width": w, "height": h,
        "intrinsics": {"fx": cam.fx, "fy": cam.fy, "cx": cam.cx, "cy": cam.cy},
        "depth_scale": 0.001,
        "synth": {"version": SYNTH_VERSION, "seed": int(seed), "clutter": clutter, "ego_motion": ego_motion,
                  "objects": 1 + len(scene.distractors), "target_shape": scene.target.shape.kind,
                  "grasp": scene.meta["grasp"]},
    })
    _json(out / "annotation.json", {"contact_frame": contact, "separation_frame": separation,
                                    "rule": f"hand (palm+fingers, not forearm) within {CONTACT_MM:g} mm of the target surface"})
    np.save(out / "gt" / "hand_cam0.npy", hand_cam0)
    np.save(out / "gt" / "cam0_from_cam.npy", poses)
    np.save(out / "gt" / "speed.npy", speed)
    np.save(out / "gt" / "hand_target_distance.npy", dist)
    world_from_cam0 = inv_rigid(cam0_from_world)
    n_desk = cam0_from_world[:3, :3] @ np.array([0.0, 0.0, 1.0])
    tl = scene.timeline
    _json(out / "gt" / "scene.json", {
        "world_from_cam0": world_from_cam0.tolist(),
        "desk_plane_cam0": {"normal": n_desk.tolist(), "offset": float(-n_desk @ cam0_from_world[:3, 3])},
        "desk_extent_world": {"x": [-0.8, 0.8], "y": [-0.145, 0.905]},
        "target": {"shape": scene.target.shape.kind, "size": list(scene.target.shape.size),
                   "world_from_target_at_rest": scene.target.pose0.tolist()},
        "phases_s": {s.name: [s.t0, s.t1] for s in tl.segments},
        "contact_threshold_mm": CONTACT_MM,
    })


def make_dataset(out: str | os.PathLike, clips: int, *, seed: int = 0, fps: float = 30.0, clutter: str = "low",
                 ego_motion: str = "mild", size: tuple[int, int] = (640, 480),
                 duration_s: float | None = None, progress=None) -> list[Path]:
    """`clips` clips in out/synth_0000, out/synth_0001, ...; clip k uses seed `seed * 1000 + k`."""
    if clips < 1:
        raise InputError(f"clips must be at least 1 (got {clips})")
    root = Path(out)
    root.mkdir(parents=True, exist_ok=True)
    paths = []
    for k in range(clips):
        p = render_clip(root / f"synth_{k:04d}", seed=int(seed) * 1000 + k, fps=fps, size=size, clutter=clutter,
                        ego_motion=ego_motion, duration_s=duration_s)
        paths.append(p)
        if progress:
            progress(k + 1, clips, p)
    return paths
