"""Two-hand clips composed from a one-hand synthetic clip, for testing per-hand tracks.

The wearer's left hand is the right hand mirrored about the image's vertical centre line (the
rendering camera has cx = (W-1)/2, so a mirrored pixel at the same depth is the point (-x, y, z)):
colour, depth and mask of the hand are pasted over the scene (a hand held in front of it) with a
depth test against the other hand, so the two hands approach each other, cross and occlude. Ground truth per hand comes from the renderer's: the right hand's is the source's
gt/hand_cam0.npy, the left hand's the same point mirrored in each frame's camera coordinates
(x -> -x), both in frame-0 camera coordinates: gt/hand_right_cam0.npy, gt/hand_left_cam0.npy,
gt/speed_right.npy, gt/speed_left.npy (only where one hand hides part of the other does the
visible surface differ from the renderer's).
"""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np


def compose_two_hands(src: Path, out: Path) -> Path:
    """src: a synthetic clip (clip.json with intrinsics, color/, depth/, masks/, gt/)."""
    import cv2

    src, out = Path(src), Path(out)
    meta = json.loads((src / "clip.json").read_text())
    K, fps = meta["intrinsics"], float(meta["fps"])
    if abs(K["cx"] - (meta["width"] - 1) / 2) > 1e-6:
        raise ValueError("mirroring needs cx = (W-1)/2")
    if out.exists():
        shutil.rmtree(out)
    for d in ("color", "depth", "masks", "masks_right", "masks_left", "gt"):
        (out / d).mkdir(parents=True)
    (out / "clip.json").write_text(json.dumps(meta))
    poses = np.load(src / "gt" / "cam0_from_cam.npy")
    np.save(out / "gt" / "cam0_from_cam.npy", poses)
    names = sorted(p.name for p in (src / "color").iterdir())
    right_gt = np.load(src / "gt" / "hand_cam0.npy")
    flip = np.diag([-1.0, 1.0, 1.0])
    left_gt = []
    for t, name in enumerate(names):
        rgb = cv2.imread(str(src / "color" / name), cv2.IMREAD_UNCHANGED)
        dep = cv2.imread(str(src / "depth" / name), cv2.IMREAD_UNCHANGED)
        m = cv2.imread(str(src / "masks" / name), cv2.IMREAD_UNCHANGED) > 127
        rgb_m, dep_m, m_m = rgb[:, ::-1], dep[:, ::-1], m[:, ::-1]
        nearer = ~m | (dep == 0) | ((dep_m > 0) & (dep_m < dep))   # in front of the scene; depth test with the right hand
        left = m_m & nearer
        right = m & ~left
        rgb_o, dep_o = rgb.copy(), dep.copy()
        rgb_o[left], dep_o[left] = rgb_m[left], dep_m[left]
        cv2.imwrite(str(out / "color" / name), rgb_o)
        cv2.imwrite(str(out / "depth" / name), dep_o)
        for d, mk in (("masks", left | right), ("masks_right", right), ("masks_left", left)):
            cv2.imwrite(str(out / d / name), mk.astype(np.uint8) * 255)
        R, c = poses[t, :3, :3], poses[t, :3, 3]
        left_gt.append(R @ (flip @ (R.T @ (right_gt[t] - c))) + c)
    for h, pos in (("right", right_gt), ("left", np.array(left_gt))):
        v = np.linalg.norm(np.diff(pos, axis=0), axis=1) * fps
        np.save(out / "gt" / f"hand_{h}_cam0.npy", pos)
        np.save(out / "gt" / f"speed_{h}.npy", np.append(v, v[-1]))
    return out


def main(argv=None) -> int:
    """python benchmarks/two_hands.py OUT --clips N [--size 320x240]: render N strong-ego-motion
    synthetic clips and compose a two-hand clip from each."""
    import argparse

    from egoloc.synth import render_clip

    p = argparse.ArgumentParser()
    p.add_argument("out")
    p.add_argument("--clips", type=int, default=3)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--size", default="320x240")
    a = p.parse_args(argv)
    w, h = (int(x) for x in a.size.split("x"))
    root = Path(a.out)
    for k in range(a.clips):
        one = root / f"one_{w}x{h}_seed{a.seed + k}"
        if not (one / "gt" / "speed.npy").exists():
            render_clip(one, size=(w, h), seed=a.seed + k, ego_motion="strong")
        print(compose_two_hands(one, root / f"two_{w}x{h}_seed{a.seed + k}"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
