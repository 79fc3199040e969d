"""Write synthetic scenes as clip directories (format v1, docs/formats.md) with exact ground truth."""
from __future__ import annotations

import json
import os
import re
import shutil
import tempfile
from pathlib import Path

import numpy as np

from ..cache import default_mode
from ..errors import InputError
from .contact import CONTACT_MM, TargetDistance, contact_events
from .geometry import apply, inv_rigid
from .render import LIFELIKE_LOOK, Camera, Look, Renderer
from .scene import CLUTTER_OBJECTS, EGO_LEVELS, make_scene

SYNTH_VERSION = 2   # 2: textures prefiltered (no moire) and a centimetre-scale figure on desks
MULTI_VERSION = 3   # 3: recordings with several interactions, one hand or both (egoloc.synth.multi)
# 4 (the default): hands a hand detector sees (rounded palm, knuckles, a wrist as thick as the hand,
# skin wrap lighting, lens blur); one right-hand interaction is laid out as in 2, others as in 3
LIFELIKE_VERSION = 4
DEFAULT_VERSION = LIFELIKE_VERSION
VERSIONS = (SYNTH_VERSION, MULTI_VERSION, LIFELIKE_VERSION)
MIN_FRAMES = 8  # reach, contact, hold, separation and withdrawal each need a frame or two


def _write_png(path: Path, img: np.ndarray) -> None:
    import cv2

    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
    if not cv2.imwrite(str(path), img, [cv2.IMWRITE_PNG_COMPRESSION, 1]):
        raise OSError(f"{path}: cannot write PNG")


def _json(path: Path, obj) -> None:
    path.write_text(json.dumps(obj, indent=1) + "\n")


def is_multi(interactions: int | None, hand: str | None) -> bool:
    """More than one interaction or another hand than the right: the layout of version 3."""
    return (interactions is not None and interactions != 1) or (hand is not None and hand != "right")


def synth_version(interactions: int | None, hand: str | None, version: int | None) -> int:
    """The generator a request needs: DEFAULT_VERSION unless one is asked for; version 2 has
    one right-hand interaction only."""
    multi = is_multi(interactions, hand)
    if version is None:
        return DEFAULT_VERSION
    if version not in VERSIONS:
        raise InputError(f"synth version must be one of {', '.join(map(str, VERSIONS))} (got {version})")
    if multi and version < MULTI_VERSION:
        raise InputError(f"synth version {version} has one right-hand interaction per clip; "
                         f"--interactions and --hand need version {MULTI_VERSION}")
    return version


def render_clip(out_dir: str | os.PathLike, *, seed: int = 0, fps: float | None = None, size: tuple[int, int] = (640, 480),
                clutter: str = "low", ego_motion: str = "mild", duration_s: float | None = None,
                interactions: int | None = None, hand: str | None = None, version: int | None = None,
                overwrite: bool = False, scene: str | None = None, view: str = "ego") -> Path:
    """Render one synthetic RGB-D egocentric clip into `out_dir` and return it. An existing
    `out_dir` is replaced only if it is empty or an earlier synthetic clip holding only what
    synth writes (else InputError), or with `overwrite`.

    Contact/separation ground truth follows the rule in `contact.py` (hand geometry within
    CONTACT_MM = 3 mm of an object's surface). Deterministic for a given argument set. Without
    `version` the clip is a version-4 clip; `version=2` (one right-hand interaction) and
    `version=3` write byte for byte what earlier releases wrote; see `synth_version`. `scene` (a
    name of egoloc.synth.scenes.SCENES) and `view="third"` use the layout of version 3 (the
    hand, interactions and frame rate of a named scene apply unless given)."""
    from .scenes import VIEWS, named

    if view not in VIEWS:
        raise InputError(f"view must be one of {', '.join(VIEWS)} (got {view!r})")
    try:
        ns = named(scene)
    except ValueError as e:
        raise InputError(str(e)) from None
    if ns is not None:
        if hand is not None and hand != ns.hand:
            raise InputError(f"scene {ns.name} is played by {'both hands' if ns.hand == 'both' else 'the ' + ns.hand + ' hand'} "
                             f"(got --hand {hand})")
        if ns.plan is not None and interactions is not None and interactions != ns.interactions:
            raise InputError(f"scene {ns.name} holds {ns.interactions} interactions (got --interactions {interactions})")
        hand = ns.hand
        interactions = ns.interactions if interactions is None else interactions
        fps = ns.fps if fps is None else fps
    fps = 30.0 if fps is None else float(fps)
    special = ns is not None or view != "ego"
    if special and version is not None and version < MULTI_VERSION:
        raise InputError(f"--scene and --view third need synth version {MULTI_VERSION} or {LIFELIKE_VERSION} (got {version})")
    version = synth_version(interactions, hand, version)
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
    _check_replaceable(final, overwrite)
    if version == MULTI_VERSION or (version == LIFELIKE_VERSION and (is_multi(interactions, hand) or special)):
        return _render_multi(final, seed=seed, fps=fps, size=(w, h), clutter=clutter, ego_motion=ego_motion,
                             duration_s=duration_s, interactions=1 if interactions is None else interactions,
                             hand=hand or "right", version=version, overwrite=overwrite, scene_name=scene, view=view)
    scene = make_scene(seed, fps=fps, clutter=clutter, ego_motion=ego_motion, duration_s=duration_s,
                       lifelike=version >= LIFELIKE_VERSION)
    cam = Camera.realsense_like(w, h)
    n = int(round(scene.duration * fps))
    if n < MIN_FRAMES:
        raise InputError(f"{n} frames ({scene.duration:.1f} s at {fps:g} fps) is too short for a synthetic clip: "
                         f"it needs at least {MIN_FRAMES} (raise the fps or the duration)")
    times = np.arange(n) / fps

    return _write_atomically(final, lambda out: _render_into(out, scene, cam, n, times, seed, fps, clutter, ego_motion,
                                                             version), overwrite)


def _write_atomically(final: Path, fill, overwrite: bool = False) -> Path:
    """Render into a hidden sibling and rename at the end: a killed run never leaves half a clip.
    The folder it replaces is checked again first (a file the user put there meanwhile is kept)."""
    final.parent.mkdir(parents=True, exist_ok=True)
    out = Path(tempfile.mkdtemp(prefix=f".{final.name}.", suffix=".tmp", dir=final.parent))
    try:
        fill(out)
    except BaseException:
        shutil.rmtree(out, ignore_errors=True)
        raise
    os.chmod(out, default_mode(directory=True))  # mkdtemp made it private
    try:
        _check_replaceable(final, overwrite)
    except InputError:
        shutil.rmtree(out, ignore_errors=True)
        raise
    if final.exists():
        shutil.rmtree(final)
    os.replace(out, final)
    return final


# what a synthetic clip folder holds (every version): anything else there is the user's
SYNTH_FILES = re.compile(r"(clip\.json|annotation\.json|(color|depth|masks|masks_right|masks_left)/\d+\.png"
                         r"|gt/\w+\.(npy|json))")


def _check_replaceable(p: Path, overwrite: bool = False) -> None:
    """Only an empty folder or an earlier synthetic clip holding nothing but what synth writes may
    be replaced; `overwrite` (--overwrite) replaces any folder."""
    if not p.exists():
        return
    if not p.is_dir():
        raise InputError(f"{p}: exists and is not a folder")
    if overwrite or not any(p.iterdir()):
        return
    try:
        synth = "synth" in json.loads((p / "clip.json").read_text())
    except (OSError, ValueError):
        synth = False
    if not synth:
        raise InputError(f"{p}: exists and is not a synthetic clip (refusing to overwrite it; "
                         "--overwrite replaces it)")
    foreign = _foreign_files(p)
    if foreign:
        more = f" and {len(foreign) - 1} more" if len(foreign) > 1 else ""
        raise InputError(f"{p}: holds files that synth did not write ({foreign[0]}{more}); move them out "
                         "or pass --overwrite to replace the folder")


def _foreign_files(p: Path) -> list[str]:
    """Files under `p` (relative, sorted) that no synth version writes."""
    out = []
    for root, dirs, files in os.walk(p):
        dirs.sort()
        rel = Path(root).relative_to(p)
        for f in sorted(files):
            name = (rel / f).as_posix()
            if not SYNTH_FILES.fullmatch(name):
                out.append(name)
    return out


def look_of(version: int) -> Look:
    """The image formation of a synth version (render.Look)."""
    return LIFELIKE_LOOK if version >= LIFELIKE_VERSION else Look()


def _render_into(out: Path, scene, cam: Camera, n: int, times: np.ndarray, seed: int, fps: float,
                 clutter: str, ego_motion: str, version: int = SYNTH_VERSION) -> None:
    w, h = cam.width, cam.height
    for sub in ("color", "depth", "masks", "gt"):
        (out / sub).mkdir(parents=True, exist_ok=True)

    renderer = Renderer(scene, cam, look_of(version))
    dist_fn = TargetDistance(scene.target.shape)
    salt = [] if version == SYNTH_VERSION else [version]
    noise_rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0xD3, w, h, *salt]))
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
        "synth": {"version": version, "seed": int(seed), "clutter": clutter, "ego_motion": ego_motion,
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


def make_dataset(out: str | os.PathLike, clips: int, *, seed: int = 0, fps: float | None = None, clutter: str = "low",
                 ego_motion: str = "mild", size: tuple[int, int] = (640, 480),
                 duration_s: float | None = None, interactions: int | None = None, hand: str | None = None,
                 version: int | None = None, progress=None, overwrite: bool = False, scene: str | None = None,
                 view: str = "ego") -> list[Path]:
    """`clips` clips in out/synth_0000, out/synth_0001, ...; clip k uses seed `seed * 1000 + k`.
    A clip folder that holds files synth did not write stops it before anything is rendered,
    unless `overwrite`."""
    if clips < 1:
        raise InputError(f"clips must be at least 1 (got {clips})")
    synth_version(interactions, hand, version)   # refuse a bad combination before rendering anything
    if (scene is not None or view != "ego") and version is not None and version < MULTI_VERSION:
        raise InputError(f"--scene and --view third need synth version {MULTI_VERSION} or {LIFELIKE_VERSION} (got {version})")
    root = Path(out)
    for k in range(clips):
        _check_replaceable(root / f"synth_{k:04d}", overwrite)
    root.mkdir(parents=True, exist_ok=True)
    paths = []
    for k in range(clips):
        p = render_clip(root / f"synth_{k:04d}", seed=int(seed) * 1000 + k, fps=fps, size=size, clutter=clutter,
                        ego_motion=ego_motion, duration_s=duration_s, interactions=interactions, hand=hand,
                        version=version, overwrite=overwrite, scene=scene, view=view)
        paths.append(p)
        if progress:
            progress(k + 1, clips, p)
    return paths


# ---------------------------------------------------------------------------------------------
# version 3: several interactions, one hand or both
# ---------------------------------------------------------------------------------------------

MAX_INTERACTIONS = 50


class PlanMismatch(RuntimeError):
    """The contacts the geometry shows at the clip's frame rate are not the planned ones."""


def _render_multi(final: Path, *, seed: int, fps: float, size: tuple[int, int], clutter: str, ego_motion: str,
                  duration_s: float | None, interactions: int, hand: str, version: int = MULTI_VERSION,
                  overwrite: bool = False, scene_name: str | None = None, view: str = "ego") -> Path:
    from .multi import HAND_MODES, DurationTooShort, make_multi_scene
    from .scenes import lost_frames, named, repeated_times, staging

    if not 1 <= interactions <= MAX_INTERACTIONS:
        raise InputError(f"interactions must be in 1..{MAX_INTERACTIONS} (got {interactions})")
    if hand not in HAND_MODES:
        raise InputError(f"hand must be one of {', '.join(HAND_MODES)} (got {hand!r})")
    cam = Camera.realsense_like(*size)
    attempt = 0
    for _ in range(8):   # the plan is checked at 12 Hz; a touch it missed at this frame rate: redraw
        try:
            scene = make_multi_scene(seed, interactions=interactions, hand_mode=hand, clutter=clutter,
                                     ego_motion=ego_motion, duration_s=duration_s, first_attempt=attempt,
                                     lifelike=version >= LIFELIKE_VERSION, fps=fps,
                                     staging=staging(scene_name, view))
        except DurationTooShort as e:
            raise InputError(str(e))
        n = int(round(scene.duration * fps))
        if n < MIN_FRAMES:
            raise InputError(f"{n} frames ({scene.duration:.1f} s at {fps:g} fps) is too short for a synthetic clip: "
                             f"it needs at least {MIN_FRAMES} (raise the fps or the duration)")
        ns = named(scene_name)
        times = np.arange(n) / fps if ns is None or ns.repeat == 1 else repeated_times(n, fps, ns.repeat)
        dist = multi_distances(scene, times)
        try:
            events = multi_events(scene, dist, seed)
            break
        except PlanMismatch:
            attempt = scene.meta["attempt"] + 1
    else:
        raise RuntimeError(f"synthetic clip seed={seed}: no draw whose contacts match its plan")
    lost = lost_frames(events, n, fps, seed) if ns is not None and ns.lost else None
    return _write_atomically(final, lambda out: _render_multi_into(out, scene, cam, times, seed, fps, clutter,
                                                                   ego_motion, dist, events, version, lost), overwrite)


def multi_distances(scene, times: np.ndarray) -> dict[str, np.ndarray]:
    """hand -> (N, objects) signed hand-object distance (metres): exact within 3 cm, beyond it a
    lower bound (the hand's reach around its frame origin against the object's bounding sphere)."""
    from .multi import flip_pt, reach_bound

    tds = [TargetDistance(o.shape) for o in scene.objects]
    out = {}
    for h in scene.hands:
        d = np.zeros((len(times), len(scene.objects)))
        for i, t in enumerate(times):
            tp = scene.plan_time(float(t))
            s, _ = scene.tracks[h].at(tp)
            origin = flip_pt(h, s.pos)
            bodies = None
            for j, o in enumerate(scene.objects):
                P = o.pose(tp, scene.tracks)
                bound = reach_bound(origin, o, P)
                if bound > 0.03:
                    d[i, j] = bound
                    continue
                if bodies is None:
                    bodies = scene.hand_bodies_of(h, float(t))
                d[i, j] = tds[j].between(bodies, P)
        out[h] = d
    return out


def multi_events(scene, dist: dict[str, np.ndarray], seed: int) -> list[dict]:
    """The interactions the geometry shows, one per touching stretch of a hand and an object,
    checked against the plan (one stretch per planned contact, none unplanned)."""
    from .contact import contact_intervals

    events = []
    for h in scene.hands:
        for j, o in enumerate(scene.objects):
            for c, s in contact_intervals(dist[h][:, j]):
                if s is None:
                    raise PlanMismatch(f"synthetic clip seed={seed}: the {h} hand still holds {o.name} at the end")
                events.append({"hand": h, "object": o.name, "contact_frame": c, "separation_frame": s})
    planned = sorted((p.hand, p.obj) for p in scene.planned)
    seen = sorted((e["hand"], e["object"]) for e in events)
    if planned != seen:
        raise PlanMismatch(f"synthetic clip seed={seed}: planned contacts {planned} but the geometry shows {seen}")
    events.sort(key=lambda e: (e["contact_frame"], e["hand"]))
    return events


def _render_multi_into(out: Path, scene, cam: Camera, times: np.ndarray, seed: int, fps: float, clutter: str,
                       ego_motion: str, dist: dict[str, np.ndarray], events: list[dict],
                       version: int = MULTI_VERSION, lost: np.ndarray | None = None) -> None:
    """Write a multi-interaction clip. A time equal to the frame before's shows the same picture
    (a named scene's repeated frames); `lost` frames get empty masks (the detector lost the hands
    there; gt/ keeps the truth and gt/masks_lost.npy says which)."""
    from .multi import HANDS
    from .render import OWNERS

    n = len(times)
    w, h = cam.width, cam.height
    for sub in ("color", "depth", "masks", "masks_right", "masks_left", "gt"):
        (out / sub).mkdir(parents=True, exist_ok=True)
    renderer = Renderer(scene, cam, look_of(version))
    noise_rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0xD3, w, h, version]))
    cam0_from_world = inv_rigid(scene.world_from_cam(0.0))
    hand_cam0 = np.full((n, 3), np.nan)
    per_hand = {k: np.full((n, 3), np.nan) for k in HANDS}
    poses = np.zeros((n, 4, 4))
    empty = np.zeros((h, w), np.uint8)
    fr = None
    for i, t in enumerate(times):
        if fr is None or i == 0 or times[i] != times[i - 1]:
            fr = renderer.render(float(t), noise_rng)
        dropped = lost is not None and bool(lost[i])
        name = f"{i:06d}.png"
        _write_png(out / "color" / name, fr.color)
        _write_png(out / "depth" / name, fr.depth_mm)
        _write_png(out / "masks" / name, empty if dropped else fr.mask)
        for k in HANDS:
            code = OWNERS.index(k) + 1
            m = empty if fr.owner is None or dropped else ((fr.owner == code) * 255).astype(np.uint8)
            _write_png(out / f"masks_{k}" / name, m)
            if fr.owner_world is not None and (fr.owner_world == code).any():
                per_hand[k][i] = apply(cam0_from_world, fr.hand_world[fr.owner_world == code]).mean(axis=0)
        if len(fr.hand_world):
            hand_cam0[i] = apply(cam0_from_world, fr.hand_world).mean(axis=0)
        poses[i] = cam0_from_world @ scene.world_from_cam(float(t))

    def speed(x):
        v = np.linalg.norm(np.diff(x, axis=0), axis=1) * fps
        return np.append(v, v[-1]) if len(v) else np.zeros(1)

    first = events[0] if events else None
    extra = {}
    if scene.meta.get("scene"):
        extra["scene"] = scene.meta["scene"]
    if scene.meta.get("view", "ego") != "ego":
        extra["view"] = scene.meta["view"]
    _json(out / "clip.json", {
        "fps": float(fps), "width": w, "height": h,
        "intrinsics": {"fx": cam.fx, "fy": cam.fy, "cx": cam.cx, "cy": cam.cy},
        "depth_scale": 0.001,
        "synth": {"version": version, "seed": int(seed), "clutter": clutter, "ego_motion": ego_motion,
                  "objects": len(scene.objects), "interactions": len(events), "hand": scene.hand_mode, **extra},
    })
    _json(out / "annotation.json", {
        "contact_frame": first["contact_frame"] if first else None,
        "separation_frame": first["separation_frame"] if first else None,
        "interactions": events,
        "rule": f"hand (palm+fingers, not forearm) within {CONTACT_MM:g} mm of the object surface"})
    g = out / "gt"
    np.save(g / "hand_cam0.npy", hand_cam0)
    np.save(g / "cam0_from_cam.npy", poses)
    np.save(g / "speed.npy", speed(hand_cam0))
    if lost is not None:
        np.save(g / "masks_lost.npy", np.asarray(lost, bool))
    thr = CONTACT_MM / 1000.0
    for k in HANDS:
        np.save(g / f"hand_{k}_cam0.npy", per_hand[k])
        np.save(g / f"speed_{k}.npy", speed(per_hand[k]))
        d = dist.get(k, np.full((n, len(scene.objects)), np.inf))
        np.save(g / f"hand_object_distance_{k}.npy", d)
        touching = d <= thr
        np.save(g / f"contact_{k}.npy", np.where(touching.any(axis=1), touching.argmax(axis=1), -1).astype(np.int16))
    n_desk = cam0_from_world[:3, :3] @ np.array([0.0, 0.0, 1.0])
    _json(g / "scene.json", {
        "world_from_cam0": inv_rigid(cam0_from_world).tolist(),
        "desk_plane_cam0": {"normal": n_desk.tolist(), "offset": float(-n_desk @ cam0_from_world[:3, 3])},
        "desk_extent_world": {"x": [-0.8, 0.8], "y": [-0.145, 0.905]},
        "objects": [{"name": o.name, "shape": o.shape.kind, "size": list(o.shape.size),
                     "world_from_object_at_rest": o.pose0.tolist()} for o in scene.objects],
        "hands": scene.hands,
        "episodes_s": [{"kind": k, "hands": list(who),
                        "start": float(np.interp(a, scene.warp.plan_knots, scene.warp.clip_knots)),
                        "end": float(np.interp(b, scene.warp.plan_knots, scene.warp.clip_knots))}
                       for k, a, b, who in scene.episodes],
        "contact_threshold_mm": CONTACT_MM,
    })
