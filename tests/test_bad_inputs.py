"""The bad-input corpus: odd, broken and hostile inputs made by the tests in temporary folders
(no committed binaries), each with its exact expected behaviour -- a one-line error on stderr and
exit status 2, or a result with the documented non-ok status, or (for inputs that are odd but
valid) a normal result. Run through `egoloc track`, `egoloc locate --vlm heuristic` and
`egoloc evaluate` (in-process via egoloc.cli.main, as the console script does), plus a
10,000-frame clip whose peak memory is measured in a subprocess.
"""
from __future__ import annotations

import json
import os
import struct
import subprocess
import sys
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import pytest

from egoloc.cache import read_json
from egoloc.cli import main
from egoloc_command import EGOLOC

ROOT = Path(__file__).resolve().parents[1]
W, H = 64, 48


# ---- builders: each writes one input under `tmp` and returns the CLIP argument ---------------

def mp4(path: Path, frames: int, size=(W, H)) -> Path:
    import cv2

    path.parent.mkdir(parents=True, exist_ok=True)
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 10.0, size)
    for i in range(frames):
        img = np.full((size[1], size[0], 3), 60 + 9 * i, np.uint8)
        w.write(img)
    w.release()
    return path


def png(path: Path, img: np.ndarray) -> None:
    import cv2

    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), img), path


def clip_dir(tmp: Path, name="clip", *, frames=12, size=(W, H), meta: dict | None = None, color=None,
             masks="disc", depth=None, intrinsics=True, annotation=None) -> Path:
    """A clip format v1 directory: a disc ("hand") moving towards a box, masks/ of the disc,
    optional depth/ (uint16 mm), clip.json (`meta` overrides its fields; None values delete)."""
    d = tmp / name
    w, h = size
    r2 = max(4, w // 16) ** 2                          # the disc's squared radius
    for i in range(frames):
        x = int(4 + (w - 12) * i / max(frames - 1, 1))
        img = np.full((h, w, 3), 90, np.uint8)
        img[h // 3: 2 * h // 3, w - w // 4:] = (200, 90, 40)
        m = np.zeros((h, w), np.uint8)
        if masks == "disc":
            yy, xx = np.ogrid[:h, :w]
            m[(xx - x) ** 2 + (yy - h // 2) ** 2 <= r2] = 255
        elif masks == "two":
            yy, xx = np.ogrid[:h, :w]
            m[(xx - x) ** 2 + (yy - h // 3) ** 2 <= 12] = 255
            m[(xx - (w - 1 - x)) ** 2 + (yy - 2 * h // 3) ** 2 <= 12] = 255
        img[m > 0] = (200, 160, 130)
        png(d / "color" / f"{i:06d}.png", color(img, i) if color else img[:, :, ::-1])
        if masks is not None:
            png(d / "masks" / f"{i:06d}.png", m)
        if depth is not None:
            dep = depth(i, m)
            if dep is not None:
                png(d / "depth" / f"{i:06d}.png", dep)
    cj = {"fps": 10.0, "width": w, "height": h, "depth_scale": 0.001}
    if intrinsics is True:
        cj["intrinsics"] = {"fx": 50.0, "fy": 50.0, "cx": w / 2, "cy": h / 2}
    elif intrinsics is not None and intrinsics is not False:
        cj["intrinsics"] = intrinsics
    for k, v in (meta or {}).items():
        if v is None:
            cj.pop(k, None)
        else:
            cj[k] = v
    (d / "clip.json").write_text(json.dumps(cj))
    if annotation is not None:
        (d / "annotation.json").write_text(json.dumps(annotation))
    return d


def flat_depth(mm: int):
    def f(i, m):
        d = np.full(m.shape, mm, np.uint16)
        d[m > 0] = max(mm - 80, 0) if mm else 0
        return d
    return f


def png_header_only(path: Path, w: int, h: int) -> None:
    """A PNG whose IHDR claims w x h but whose image data is a few bytes."""
    def chunk(t, data):
        return struct.pack(">I", len(data)) + t + data + struct.pack(">I", zlib.crc32(t + data) & 0xFFFFFFFF)
    path.parent.mkdir(parents=True, exist_ok=True)
    ihdr = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\0" * 16))
                     + chunk(b"IEND", b""))


# ---- the table ---------------------------------------------------------------------------------

@dataclass
class Case:
    id: str
    build: Callable[[Path], list[str]]      # -> argv after the command name, without --out
    cmd: str = "track"                      # track | locate | evaluate
    rc: int = 2
    err: str | None = None                  # the one-line error must contain this
    status: str | None = None               # result.json / track.json status
    check: Callable[[dict], None] | None = None
    extra: list[str] = field(default_factory=list)


def _truncated_mp4(t: Path) -> list[str]:
    p = mp4(t / "full.mp4", 30)
    data = p.read_bytes()
    (t / "truncated.mp4").write_bytes(data[: len(data) // 2])
    return [str(t / "truncated.mp4")]


def _corrupt_mp4(t: Path) -> list[str]:
    p = mp4(t / "full.mp4", 30)
    data = bytearray(p.read_bytes())
    rnd = np.random.default_rng(0).integers(0, 256, len(data) - 64, dtype=np.uint8).tobytes()
    data[32:len(data) - 32] = rnd[: len(data) - 64]
    (t / "corrupt.mp4").write_bytes(bytes(data))
    return [str(t / "corrupt.mp4")]


def _text_as_mp4(t: Path) -> list[str]:
    (t / "notes.mp4").write_text("this is not a video\n" * 20)
    return [str(t / "notes.mp4")]


def _empty(t: Path) -> list[str]:
    (t / "empty.mp4").write_bytes(b"")
    return [str(t / "empty.mp4")]


def _track_ok(mode: str, detected_min: int = 1):
    def check(tr: dict) -> None:
        assert tr["mode"] == mode
        assert sum(tr["hand_detected"]) >= detected_min
        assert len(tr["speed"]) == tr["num_frames"] == len(tr["hand_detected"])
    return check


def _finite_json(tr: dict) -> None:
    """Every number in the document is finite (unknown values are null, never NaN or inf)."""
    def walk(o):
        if isinstance(o, float):
            assert np.isfinite(o), o
        elif isinstance(o, dict):
            [walk(v) for v in o.values()]
        elif isinstance(o, list):
            [walk(v) for v in o]
    walk(tr)
    assert sum(v is not None for v in tr["speed"]) >= tr["num_frames"] // 2


def _all_speed_unknown(tr: dict) -> None:
    assert all(v is None for v in tr["speed"])


def _unwritable(t: Path) -> list[str]:
    clip_dir(t)
    (t / "blocker").write_text("a file where the output folder's parent should be")
    return [str(t / "clip"), "--out", str(t / "blocker" / "out")]


def _sim_bad_annotation(t: Path) -> list[str]:
    clip_dir(t, annotation={"contact_frame": 9, "separation_frame": 3})
    return [str(t / "clip"), "--vlm", "sim"]


def _eval_data(annotation) -> Callable[[Path], list[str]]:
    def b(t: Path) -> list[str]:
        clip_dir(t / "data", "a", annotation=annotation)
        return [str(t / "data"), "--methods", "egoloc", "--trials", "1", "--vlm", "heuristic"]
    return b


def _depth_nan_like(t: Path) -> list[str]:
    clip_dir(t, depth=lambda i, m: np.full(m.shape, 65535, np.uint16))
    return [str(t / "clip"), "--mode", "3d"]


def _depth_float(t: Path) -> list[str]:
    import cv2

    clip_dir(t, depth=flat_depth(800))
    f = t / "clip" / "depth" / "000000.png"
    # a float32 depth image (NaN and inf inside) written as TIFF bytes under the .png name
    a = np.full((H, W), 0.8, np.float32)
    a[0, :5] = [np.nan, np.inf, -1.0, 1e30, 0.0]
    ok, buf = cv2.imencode(".tiff", a)
    assert ok
    f.write_bytes(buf.tobytes())
    return [str(t / "clip"), "--mode", "3d"]


def _fewer_depth(t: Path) -> list[str]:
    d = clip_dir(t, depth=flat_depth(800))
    for p in sorted((d / "depth").iterdir())[-3:]:
        p.unlink()
    return [str(d)]


def _two_hands_check(tr: dict) -> None:
    assert tr["mode"] == "2d" and all(tr["hand_detected"])
    assert sum(v is not None for v in tr["speed"]) >= tr["num_frames"] - 1


def _mixed_sizes(t: Path) -> list[str]:
    d = clip_dir(t)
    png(d / "color" / "000005.png", np.zeros((H + 2, W, 3), np.uint8))
    return [str(d)]


def _corrupt_png(t: Path) -> list[str]:
    d = clip_dir(t)
    (d / "color" / "000004.png").write_bytes(b"\x89PNG\r\n\x1a\n" + b"\x00" * 40)
    return [str(d)]


def _no_hand_video(t: Path) -> list[str]:
    mp4(t / "empty room.mp4", 8)
    return [str(t / "empty room.mp4")]


def _unicode_path(t: Path) -> list[str]:
    d = clip_dir(t / "my clips ñ ü 日本", "kitchen run 1 – café", depth=flat_depth(700))
    return [str(d)]


def _gray(t: Path) -> list[str]:
    clip_dir(t, color=lambda img, i: img.mean(axis=2).astype(np.uint8), depth=flat_depth(700))
    return [str(t / "clip")]


def _sixteen_bit(t: Path) -> list[str]:
    clip_dir(t, color=lambda img, i: (img[:, :, ::-1].astype(np.uint16) * 257), depth=flat_depth(700))
    return [str(t / "clip")]


def _big_frames(t: Path) -> list[str]:
    # big but cheap: 4000x3000 flat frames compress to a few kB each
    clip_dir(t, frames=2, size=(4000, 3000), intrinsics=False)
    return [str(t / "clip")]


def _header_only_huge(t: Path) -> list[str]:
    d = t / "clip"
    png_header_only(d / "color" / "000000.png", 60000, 60000)
    (d / "clip.json").write_text(json.dumps({"fps": 10.0}))
    return [str(d)]


# ---- frame file names (ordered and paired by the number in each name) ---------------------------

def renamed(d: Path, sub: str, name: Callable[[int], str]) -> None:
    """Rename `d/sub`'s 000000.png ... to name(i) (i = the frame's position)."""
    for p in sorted((d / sub).iterdir()):
        p.rename(p.with_name(name(int(p.stem))))


def _named_frames(color: Callable[[int], str], masks: Callable[[int], str] | None = None,
                  depth: Callable[[int], str] | None = None, frames: int = 12) -> Callable[[Path], list[str]]:
    def b(t: Path) -> list[str]:
        d = clip_dir(t, frames=frames, depth=flat_depth(700) if depth else None)
        renamed(d, "color", color)
        renamed(d, "masks", masks or color)
        if depth:
            renamed(d, "depth", depth)
        return [str(d)]
    return b


def _moves_right(names: list[str]):
    """The disc moves right in every frame: the track is in frame order; frame_files as named."""
    def check(tr: dict) -> None:
        xs = [p[0] for p in tr["hand_px"]]
        assert all(b > a for a, b in zip(xs, xs[1:])), xs
        assert tr["frame_files"] == names
    return check


def _gap_clip(t: Path, annotate: bool = False) -> list[str]:
    """Frames numbered 0-4 and 8-14 (5, 6, 7 missing), as `%d.png` (positions 3 and 9 annotated:
    files 3.png and 12.png)."""
    d = clip_dir(t, frames=12)
    if annotate:
        (d / "annotation.json").write_text(json.dumps({"contact_frame": 3, "separation_frame": 9}))
    num = lambda i: i if i < 5 else i + 3          # noqa: E731
    renamed(d, "color", lambda i: f"{num(i)}.png")
    renamed(d, "masks", lambda i: f"{num(i)}.png")
    return [str(d)]


GAP_NAMES = [f"{i if i < 5 else i + 3}.png" for i in range(12)]


def _gap_track(tr: dict) -> None:
    assert any("skip 5-7" in w for w in tr["warnings"]), tr["warnings"]
    assert tr["frame_files"] == GAP_NAMES and tr["num_frames"] == 12


def _gap_locate(r: dict) -> None:
    assert any("skip 5-7" in w for w in r["warnings"]), r["warnings"]
    for key in ("contact", "separation"):
        f = r[f"{key}_frame"]
        assert r[f"{key}_file"] == (None if f is None else GAP_NAMES[f])
    assert (r["contact_file"], r["separation_file"]) == ("3.png", "12.png"), r["status"]


def _file_as(d: Path, rel: str, data: bytes) -> Path:
    (d / rel).write_bytes(data)
    return d


def _masks_shifted(t: Path) -> list[str]:
    # as many masks as colour frames, but numbered 1..12 against colour 0..11
    d = clip_dir(t)
    for p in sorted((d / "masks").iterdir(), reverse=True):
        p.rename(p.with_name(f"{int(p.stem) + 1:06d}.png"))
    return [str(d)]


def _hand_masks_unpaired(t: Path) -> list[str]:
    d = clip_dir(t)
    (d / "masks_right").mkdir()
    for p in sorted((d / "masks").iterdir())[:-1]:
        (d / "masks_right" / p.name).write_bytes(p.read_bytes())
    return [str(d)]


def _duplicate_number(t: Path) -> list[str]:
    d = clip_dir(t)
    (d / "color" / "3.png").write_bytes((d / "color" / "000003.png").read_bytes())
    return [str(d)]


def _unnumbered(t: Path) -> list[str]:
    d = clip_dir(t)
    (d / "color" / "cover.png").write_bytes((d / "color" / "000003.png").read_bytes())
    return [str(d)]


# ---- JSON inputs: deep, huge, not UTF-8, the wrong shape ---------------------------------------

DEEP = "[" * 200_000 + "]" * 200_000


def _clip_json(text: str | bytes, **kw) -> Callable[[Path], list[str]]:
    def b(t: Path) -> list[str]:
        d = clip_dir(t, **kw)
        (d / "clip.json").write_bytes(text if isinstance(text, bytes) else text.encode())
        return [str(d)]
    return b


def _huge_file(p: Path, size: int = (64 << 20) + 10) -> None:
    with open(p, "wb") as f:       # sparse: cheap on disk, still too big to read
        f.truncate(size)


def _clip_json_huge(t: Path) -> list[str]:
    d = clip_dir(t)
    _huge_file(d / "clip.json")
    return [str(d)]


def _nested_object(depth: int) -> str:
    return '{"fps": 10.0, "extra": ' + '{"a": ' * depth + "1" + "}" * depth + "}"


def _eval_annotation_text(text: bytes) -> Callable[[Path], list[str]]:
    def b(t: Path) -> list[str]:
        clip_dir(t / "data", "a", annotation={"contact_frame": 2, "separation_frame": 8})
        (t / "data" / "a" / "annotation.json").write_bytes(text)
        return [str(t / "data"), "--methods", "egoloc", "--trials", "1", "--vlm", "heuristic"]
    return b


def _eval_list(text: bytes) -> Callable[[Path], list[str]]:
    def b(t: Path) -> list[str]:
        clip_dir(t / "data", "a", annotation={"contact_frame": 2, "separation_frame": 8})
        (t / "data" / "clips.txt").write_bytes(text)
        return [str(t / "data" / "clips.txt"), "--methods", "egoloc", "--trials", "1", "--vlm", "heuristic"]
    return b


def _intrinsics_file(text: bytes) -> Callable[[Path], list[str]]:
    def b(t: Path) -> list[str]:
        v = mp4(t / "v.mp4", 6)
        (t / "depth").mkdir()
        for i in range(6):
            png(t / "depth" / f"{i}.png", np.full((H, W), 700, np.uint16))
        (t / "K.json").write_bytes(text)
        return [str(v), "--depth", str(t / "depth"), "--intrinsics", str(t / "K.json")]
    return b


# ---- depth type, disguised files, absurd intrinsics --------------------------------------------

def _depth_frame_replaced(i: int, img: np.ndarray) -> Callable[[Path], list[str]]:
    def b(t: Path) -> list[str]:
        d = clip_dir(t, depth=flat_depth(800))
        png(d / "depth" / f"{i:06d}.png", img)
        return [str(d)]
    return b


def _image_as_video(ext: str, name: str) -> Callable[[Path], list[str]]:
    def b(t: Path) -> list[str]:
        import cv2

        ok, buf = cv2.imencode(ext, np.full((H, W, 3), 120, np.uint8))
        assert ok
        (t / name).write_bytes(buf.tobytes())
        return [str(t / name)]
    return b


def _focal(fx: float) -> Callable[[Path], list[str]]:
    return lambda t: [str(clip_dir(t, depth=flat_depth(800), intrinsics={"fx": fx, "fy": fx, "cx": 32, "cy": 24}))]


def _repeated_timestamps_mkv(t: Path) -> list[str]:
    """20 frames at 20 fps whose timestamps come in pairs (0, 0, 100, 100 ... ms), in a Matroska
    file whose stream rate is its time base (1000): the container's rate is no frame rate."""
    import av

    path = t / "pairs.mkv"
    with av.open(str(path), "w") as out:
        s = out.add_stream("mpeg4", rate=1000)
        s.width, s.height, s.pix_fmt = W, H, "yuv420p"
        s.codec_context.max_b_frames = 0
        n = 0

        def mux(packets):
            nonlocal n
            for pk in packets:
                pk.pts = pk.dts = (n // 2) * 100
                n += 1
                out.mux(pk)
        for i in range(20):
            f = av.VideoFrame.from_ndarray(np.full((H, W, 3), 10 * i, np.uint8), format="rgb24")
            f.pts = i
            mux(s.encode(f))
        mux(s.encode())
    return [str(path)]


def _repeated_timestamps_check(tr: dict) -> None:
    assert abs(tr["fps"] - 20.0) < 0.5, tr["fps"]
    assert any("timestamps repeat" in w and "average rate" in w for w in tr["warnings"]), tr["warnings"]
    times = tr.get("time_s") or [i / tr["fps"] for i in range(tr["num_frames"])]
    assert abs(times[-1] - 19 / 20.0) < 0.05, times[-1]


def _both_color(t: Path) -> list[str]:
    d = clip_dir(t)
    mp4(d / "color.mp4", 12)
    return [str(d)]


def _units_check(hint: str):
    def check(doc: dict) -> None:
        assert doc["status"] == "error"
        w = [x for x in doc["warnings"] if "wrong units" in x]
        assert len(w) == 1 and hint in w[0] and "0.1-10 m" in w[0], doc["warnings"]
        if "vlm_calls" in doc:               # locate: nothing asked, nothing reported
            assert doc["vlm_calls"] == 0 and doc["contact_frame"] is None and doc["separation_frame"] is None
            assert "wrong units" in doc["error"]
    return check


def _metres_as_uint16(t: Path) -> list[str]:   # 1 m and 2 m stored as the integers 1 and 2
    return [str(clip_dir(t, depth=lambda i, m: np.where(m > 0, 1, 2).astype(np.uint16)))]


def _mm_with_scale_1(t: Path) -> list[str]:
    return [str(clip_dir(t, depth=flat_depth(800), meta={"depth_scale": 1.0}))]


_NULL_TWICE = {"contact_frame": 3, "separation_frame": 8,
               "interactions": [{"hand": None, "contact_frame": 3, "separation_frame": 8}] * 2}
_RIGHT_TWICE = {"contact_frame": 3, "separation_frame": 8,
                "interactions": [{"hand": "right", "contact_frame": 3, "separation_frame": 8}] * 2}


def _heur(b: Callable[[Path], list[str]], *extra: str) -> Callable[[Path], list[str]]:
    return lambda t: b(t) + ["--vlm", "heuristic", *extra]


def _prompt_object(want):
    return lambda r: r["status"] != "error" and r["provenance"]["prompts"]["object"] == want


CASES: list[Case] = [
    # ---- containers and videos
    Case("empty-file", _empty, err="empty file"),
    Case("truncated-mp4", _truncated_mp4, err="not a readable video"),
    Case("corrupt-mp4", _corrupt_mp4, err="not a readable video"),
    Case("text-file-named-mp4", _text_as_mp4, err="not a readable video"),
    Case("video-0-frames", lambda t: [str(mp4(t / "v0.mp4", 0))], err="not a readable video"),
    Case("video-1-frame", lambda t: [str(mp4(t / "v1.mp4", 1))], rc=0, status="no_hand", check=_all_speed_unknown),
    Case("video-2-frames", lambda t: [str(mp4(t / "v2.mp4", 2))], rc=0, status="no_hand", check=_all_speed_unknown),
    Case("no-hand-at-all", _no_hand_video, rc=0, status="no_hand", check=_all_speed_unknown),
    Case("no-such-path", lambda t: [str(t / "nothing here")], err="no such file"),
    Case("not-a-clip", lambda t: [str((t / "x.txt").write_text("x") and t / "x.txt")], err="not a clip directory"),
    Case("dir-without-color", lambda t: [str((t / "c").mkdir() or (t / "c"))], err="no color.mp4 and no color/"),
    # ---- frames
    Case("huge-resolution-header-only", _header_only_huge, err="unreadable image file"),
    Case("huge-resolution-claimed", lambda t: [str(clip_dir(t, meta={"width": 100000, "height": 100000}))],
         err="width is 100000 but the color frames are 64x48"),
    Case("big-frames-4000x3000", _big_frames, rc=0, status="ok", check=_track_ok("2d", 2)),
    Case("odd-size-161x121", lambda t: [str(clip_dir(t, size=(161, 121), depth=flat_depth(700)))], rc=0, status="ok",
         check=_track_ok("3d", 10)),
    Case("grayscale-frames", _gray, rc=0, status="ok", check=_track_ok("3d", 10)),
    Case("16-bit-frames", _sixteen_bit, rc=0, status="ok", check=_track_ok("3d", 10)),
    Case("frames-of-two-sizes", _mixed_sizes, err="differs from the clip's 64x48"),
    Case("corrupt-png-frame", _corrupt_png, err="unreadable image"),
    # ---- depth and intrinsics
    Case("depth-all-zero", lambda t: [str(clip_dir(t, depth=flat_depth(0))), "--mode", "3d"], rc=0,
         status="no_position", check=_all_speed_unknown),
    # 65535 (65.5 m) is outside the plausible depth range (0.1-10 m by default, motion/lift.py and
    # register.py): invalid like 0, so the hand is seen but never located
    Case("depth-65535-nan-like", _depth_nan_like, rc=0, status="no_position", check=_all_speed_unknown),
    # float32 depth is accepted; its NaN / inf / negative pixels must not leak into the track
    Case("depth-float-nan-inf", _depth_float, rc=0, status="ok", check=_finite_json),
    Case("depth-fewer-frames", _fewer_depth, err="9 depth frames but 12 color frames"),
    Case("depth-other-size", lambda t: [str(clip_dir(t, depth=lambda i, m: np.full((24, 32), 800, np.uint16)))],
         err="depth size 32x24 differs from color 64x48"),
    Case("depth-rgb-png", lambda t: [str(clip_dir(t, depth=lambda i, m: np.full((H, W, 3), 80, np.uint8)))],
         err="depth"),
    Case("intrinsics-missing", lambda t: [str(clip_dir(t, depth=flat_depth(800), intrinsics=False))],
         err="clip has depth but no intrinsics"),
    Case("intrinsics-zero", lambda t: [str(clip_dir(t, depth=flat_depth(800),
                                                    intrinsics={"fx": 0, "fy": 0, "cx": 32, "cy": 24}))],
         err="fx and fy must be positive"),
    Case("intrinsics-negative", lambda t: [str(clip_dir(t, depth=flat_depth(800),
                                                        intrinsics={"fx": -50, "fy": 50, "cx": 32, "cy": 24}))],
         err="fx and fy must be positive"),
    Case("intrinsics-incomplete", lambda t: [str(clip_dir(t, depth=flat_depth(800), intrinsics={"fx": 50}))],
         err="intrinsics is missing 'fy'"),
    Case("intrinsics-nan", lambda t: [str(clip_dir(t, depth=flat_depth(800),
                                                   intrinsics={"fx": "NaN", "fy": 50, "cx": 32, "cy": 24}))],
         err="must be a number"),
    # ---- clip.json
    Case("fps-zero", lambda t: [str(clip_dir(t, meta={"fps": 0}))], err="fps must be in (0, 1000]"),
    Case("fps-negative", lambda t: [str(clip_dir(t, meta={"fps": -30}))], err="fps must be in (0, 1000]"),
    Case("fps-string", lambda t: [str(clip_dir(t, meta={"fps": "thirty"}))], err="fps must be a number"),
    Case("clip-json-missing", lambda t: [str((lambda d: (d / "clip.json").unlink() or d)(clip_dir(t)))],
         err="missing 'fps'"),
    Case("clip-json-garbage", lambda t: [str((lambda d: (d / "clip.json").write_text("{fps: 30,") and d)(clip_dir(t)))],
         err="not valid JSON"),
    Case("clip-json-a-list", lambda t: [str((lambda d: (d / "clip.json").write_text("[30]") and d)(clip_dir(t)))],
         err="must be a JSON object"),
    Case("depth-scale-zero", lambda t: [str(clip_dir(t, depth=flat_depth(800), meta={"depth_scale": 0}))],
         err="depth_scale must be positive"),
    # ---- masks and hands
    Case("masks-empty-everywhere", lambda t: [str(clip_dir(t, masks="none-drawn"))], rc=0, status="no_hand",
         check=lambda tr: (not any(tr["hand_detected"])) and _all_speed_unknown(tr)),
    Case("masks-other-size", lambda t: [str((lambda d: png(d / "masks" / "000000.png", np.zeros((10, 10), np.uint8))
                                             or d)(clip_dir(t)))], err="masks size 10x10 differs from color 64x48"),
    Case("masks-fewer", lambda t: [str((lambda d: (d / "masks" / "000011.png").unlink() or d)(clip_dir(t)))],
         err="11 masks frames but 12 color frames"),
    Case("two-hands", lambda t: [str(clip_dir(t, masks="two"))], rc=0, status="ok", check=_two_hands_check),
    # ---- paths and outputs
    Case("path-with-spaces-and-unicode", _unicode_path, rc=0, status="ok", check=_track_ok("3d", 10)),
    Case("unwritable-output", _unwritable, err="blocker/out: Not a directory"),
    # ---- locate (heuristic judge) and the simulated observer
    Case("locate-masks-empty-no-hand", lambda t: [str(clip_dir(t, masks="none-drawn")), "--vlm", "heuristic"],
         cmd="locate", rc=0, status="no_hand", check=lambda r: r["vlm_calls"] == 0),
    Case("locate-cjk-and-emoji-name", lambda t: [str(clip_dir(t, "台所 🍳 漢字")), "--vlm", "heuristic"], cmd="locate",
         rc=0, check=lambda r: r["clip"] == "台所 🍳 漢字" and r["num_frames"] == 12),
    Case("locate-unicode-path", lambda t: _unicode_path(t) + ["--vlm", "heuristic"], cmd="locate", rc=0,
         check=lambda r: r["status"] in ("ok", "no_contact", "no_separation") and r["num_frames"] == 12),
    # one clip given: its bad input is the user's error (exit 2); inside a batch it is a failed clip (exit 1)
    Case("locate-empty-file", lambda t: _empty(t) + ["--vlm", "heuristic"], cmd="locate", err="empty file"),
    Case("locate-unwritable-output", lambda t: _unwritable(t) + ["--vlm", "heuristic"], cmd="locate",
         err="blocker/out: Not a directory"),
    # found while the clip runs, not before: still the one clip's bad input, so exit 2 like `track`
    Case("sim-contact-after-separation", _sim_bad_annotation, cmd="locate",
         err="separation_frame (3) must come after contact_frame (9)"),
    Case("sim-annotation-out-of-range", lambda t: [str(clip_dir(t, annotation={"contact_frame": 2,
                                                                                "separation_frame": 12})),
                                                   "--vlm", "sim"],
         cmd="locate", err="separation_frame=12 is outside the clip's frames 0..11"),
    Case("locate-no-hand-video", lambda t: _no_hand_video(t) + ["--vlm", "heuristic"], cmd="locate", rc=0,
         status="no_hand", check=lambda r: r["vlm_calls"] == 0 and r["contact_frame"] is None),
    Case("sim-without-annotation", lambda t: [str(clip_dir(t)), "--vlm", "sim"], cmd="locate", err="annotation"),
    # ---- evaluate
    Case("evaluate-contact-after-separation", _eval_data({"contact_frame": 8, "separation_frame": 2}),
         cmd="evaluate", err="separation_frame (2) must come after contact_frame (8)"),
    Case("evaluate-annotation-out-of-range", _eval_data({"contact_frame": 3, "separation_frame": 40}),
         cmd="evaluate", err="separation_frame=40 is outside the clip's frames 0..11"),
    Case("evaluate-annotation-negative", _eval_data({"contact_frame": -1, "separation_frame": 4}),
         cmd="evaluate", err="contact_frame=-1 is outside"),
    Case("evaluate-annotation-not-int", _eval_data({"contact_frame": "3", "separation_frame": 7}),
         cmd="evaluate", err="contact_frame must be an integer"),
    Case("evaluate-no-annotation", lambda t: [str(clip_dir(t / "data", "a").parent), "--vlm", "heuristic"],
         cmd="evaluate", err="annotation"),
    # ---- frame file names: ordered and paired by the number in each name
    Case("frames-unpadded-%d", _named_frames(lambda i: f"{i}.png"), rc=0, status="ok",
         check=_moves_right([f"{i}.png" for i in range(12)])),
    Case("frames-unpadded-from-1", _named_frames(lambda i: f"{i + 1}.png"), rc=0, status="ok",
         check=_moves_right([f"{i + 1}.png" for i in range(12)])),
    Case("frames-mixed-widths", _named_frames(lambda i: f"{i:03d}.png" if i % 2 else f"{i}.png"), rc=0,
         status="ok", check=_moves_right([f"{i:03d}.png" if i % 2 else f"{i}.png" for i in range(12)])),
    Case("frames-prefixed-depth-other-names", _named_frames(lambda i: f"frame_{i}.png", lambda i: f"mask-{i:04d}.png",
                                                            lambda i: f"depth_{i:06d}.png"), rc=0, status="ok",
         check=lambda tr: tr["mode"] == "3d" and _moves_right([f"frame_{i}.png" for i in range(12)])(tr)),
    Case("frames-gap-is-a-warning", _gap_clip, rc=0, status="ok", check=_gap_track),
    Case("locate-frames-gap-reports-file-names", lambda t: _gap_clip(t, annotate=True) + ["--vlm", "sim:tau=0,lapse=0"],
         cmd="locate", rc=0, check=_gap_locate),
    Case("masks-numbered-off-by-one", _masks_shifted, err="no masks frame numbered 0"),
    Case("depth-extra-number", lambda t: [str(_file_as(clip_dir(t, depth=flat_depth(800)), "depth/000012.png",
                                                       (t / "clip" / "depth" / "000000.png").read_bytes()))],
         err="depth frame numbered 12 has no color frame"),
    Case("masks-right-unpaired", _hand_masks_unpaired, err="11 masks_right frames but 12 color frames"),
    Case("frames-duplicate-number", _duplicate_number, err="two color files are frame number 3"),
    Case("frames-name-without-number", _unnumbered, err="cover.png: color file name has no frame number"),
    # ---- one code path for a bad frame found while working: track and single-clip locate alike
    Case("depth-later-frame-other-size", _depth_frame_replaced(5, np.full((24, 32), 800, np.uint16)),
         err="000005.png: depth size 32x24 differs from color 64x48"),
    Case("locate-depth-later-frame-other-size",
         lambda t: _depth_frame_replaced(5, np.full((24, 32), 800, np.uint16))(t) + ["--vlm", "heuristic"],
         cmd="locate", err="000005.png: depth size 32x24 differs from color 64x48"),
    # ---- depth must be 16-bit
    Case("depth-8-bit-grey", lambda t: [str(clip_dir(t, depth=lambda i, m: np.full(m.shape, 80, np.uint8)))],
         err="depth must be a single-channel 16-bit PNG (got 8-bit grey)"),
    Case("depth-8-bit-rgb", lambda t: [str(clip_dir(t, depth=lambda i, m: np.full((H, W, 3), 80, np.uint8)))],
         err="depth must be a single-channel 16-bit PNG (got 3 channels, uint8)"),
    Case("depth-8-bit-later-frame", _depth_frame_replaced(7, np.full((H, W), 80, np.uint8)),
         err="000007.png: depth must be a single-channel 16-bit PNG (got 8-bit grey)"),
    Case("locate-depth-8-bit-later-frame",
         lambda t: _depth_frame_replaced(7, np.full((H, W), 80, np.uint8))(t) + ["--vlm", "heuristic"],
         cmd="locate", err="000007.png: depth must be a single-channel 16-bit PNG (got 8-bit grey)"),
    # ---- files that are not what their name says
    Case("png-renamed-mp4", _image_as_video(".png", "frame.mp4"), err="is a PNG image, not a video"),
    Case("jpeg-renamed-mov", _image_as_video(".jpg", "still.mov"), err="is a JPEG image, not a video"),
    Case("locate-png-renamed-mp4", lambda t: _image_as_video(".png", "frame.mp4")(t) + ["--vlm", "heuristic"],
         cmd="locate", err="is a PNG image, not a video"),
    # ---- absurd intrinsics (the lifting divides by them: only overflow would come out)
    Case("intrinsics-fx-1e-300", _focal(1e-300), err="fx=1e-300 is not a focal length in pixels"),
    Case("intrinsics-fx-1e300", _focal(1e300), err="fx=1e+300 is not a focal length in pixels"),
    Case("intrinsics-cx-1e200", lambda t: [str(clip_dir(t, depth=flat_depth(800),
                                                        intrinsics={"fx": 50, "fy": 50, "cx": 1e200, "cy": 24}))],
         err="cx=1e+200 is not a principal point"),
    # ---- JSON inputs: nested, huge, not UTF-8, the wrong shape
    Case("clip-json-nested-200000", _clip_json(DEEP), err="clip.json: not valid JSON (nested more than 64 levels"),
    Case("clip-json-nested-object-1000", _clip_json(_nested_object(1000)), err="nested more than 64 levels"),
    Case("clip-json-huge", _clip_json_huge, err="clip.json: larger than 64 MB"),
    Case("clip-json-not-utf8", _clip_json(b'{"fps": 10.0, "note": "caf\xe9"}'), err="clip.json: not UTF-8 text"),
    Case("clip-json-utf16", _clip_json('{"fps": 10.0}'.encode("utf-16")), err="clip.json: not UTF-8 text"),
    Case("clip-json-a-string", _clip_json('"fps=10"'), err="clip.json: must be a JSON object (got a string)"),
    Case("clip-json-null", _clip_json("null"), err="clip.json: must be a JSON object (got null)"),
    Case("clip-json-intrinsics-a-list", _clip_json('{"fps": 10, "intrinsics": [50, 50, 32, 24]}', depth=flat_depth(800)),
         err="intrinsics must be an object"),
    Case("clip-json-with-bom", _clip_json(b"\xef\xbb\xbf" + json.dumps({"fps": 10.0}).encode()), rc=0, status="ok",
         check=_track_ok("2d", 10)),
    Case("intrinsics-file-nested", _intrinsics_file(DEEP.encode()), err="K.json: not valid JSON (nested"),
    Case("intrinsics-file-not-utf8", _intrinsics_file(b'{"fx": 50, "fy": 50, "cx": 32, "cy": 24, "n": "\xff"}'),
         err="K.json: not UTF-8 text"),
    Case("intrinsics-file-a-list", _intrinsics_file(b"[50, 50, 32, 24]"), err="K.json: must be a JSON object"),
    Case("evaluate-annotation-nested", _eval_annotation_text(DEEP.encode()), cmd="evaluate",
         err="annotation.json: not valid JSON (nested"),
    Case("evaluate-annotation-a-list", _eval_annotation_text(b"[2, 8]"), cmd="evaluate",
         err="annotation.json: must be a JSON object (got an array)"),
    Case("evaluate-annotation-not-utf8", _eval_annotation_text(b'{"contact_frame": 2, "separation_frame": 8, "x": "\xff"}'),
         cmd="evaluate", err="annotation.json: not UTF-8 text"),
    Case("evaluate-annotation-missing-key", _eval_annotation_text(b'{"contact_frame": 2}'), cmd="evaluate",
         err="annotation.json: needs integer contact_frame and separation_frame"),
    Case("evaluate-list-not-utf8", _eval_list(b"a\n\xff\xfe\xfd/clip\n"), cmd="evaluate", err="clips.txt: not UTF-8 text"),
    Case("evaluate-list-huge", lambda t: (_eval_list(b"")(t), _huge_file(t / "data" / "clips.txt"))[0], cmd="evaluate",
         err="clips.txt: larger than 64 MB"),
    Case("sim-annotation-nested", lambda t: [str(_file_as(clip_dir(t), "annotation.json", DEEP.encode())), "--vlm", "sim"],
         cmd="locate", err="annotation.json: not valid JSON (nested"),
    # ---- reliability round 3: units, timestamps, ambiguous inputs, option values
    # depth in the wrong units: nearly all of it outside 0.1-10 m is named, and nothing is reported
    Case("depth-metres-as-uint16", _metres_as_uint16, rc=0, status="error", check=_units_check("metres stored")),
    Case("depth-mm-with-scale-1", _mm_with_scale_1, rc=0, status="error", check=_units_check("depth_scale 0.001")),
    Case("locate-depth-metres-as-uint16", _heur(_metres_as_uint16), cmd="locate", rc=1, status="error",
         err="wrong units", check=_units_check("metres stored")),
    Case("locate-depth-mm-with-scale-1", _heur(_mm_with_scale_1), cmd="locate", rc=1, status="error",
         err="wrong units", check=_units_check("millimetre depth needs depth_scale 0.001")),
    Case("video-repeated-timestamps", _repeated_timestamps_mkv, rc=0, check=_repeated_timestamps_check),
    Case("color-mp4-and-color-folder", _both_color, rc=0, status="ok",
         check=lambda tr: any("both color.mp4 and color/" in w and "read from color/" in w for w in tr["warnings"])),
    Case("evaluate-unnamed-hand-listed-twice", _eval_data(_NULL_TWICE), cmd="evaluate",
         err="the interaction of contact 3 and separation 8 is listed twice (no hand named)"),
    Case("evaluate-right-hand-listed-twice", _eval_data(_RIGHT_TWICE), cmd="evaluate",
         err="two interactions of the right hand overlap"),
    Case("locate-anchor-edge-rel-nan", _heur(lambda t: [str(clip_dir(t))], "--set", "anchor_edge=rel:nan"),
         cmd="locate", err="anchor_edge must be none, clip or rel:F with F a finite number"),
    Case("locate-trials-1e9", _heur(lambda t: [str(clip_dir(t))], "--trials", "1000000000"), cmd="locate",
         err="argument --trials: must be in 1..1000"),
    Case("evaluate-trials-1e9", lambda t: _eval_data({"contact_frame": 3, "separation_frame": 8})(t)[:-4] + [
        "--vlm", "heuristic", "--trials", "1000000000"], cmd="evaluate", err="argument --trials: must be in 1..1000"),
    Case("locate-seed-negative", _heur(lambda t: [str(clip_dir(t))], "--seed", "-1"), cmd="locate",
         err="argument --seed: must be in 0..4294967295 (got -1)"),
    Case("evaluate-seed-negative", lambda t: _eval_data({"contact_frame": 3, "separation_frame": 8})(t) + [
        "--seed", "-1"], cmd="evaluate", err="argument --seed: must be in 0.."),
    Case("evaluate-grid-empty-item", lambda t: _eval_data({"contact_frame": 3, "separation_frame": 8})(t) + [
        "--grid", "2,,3"], cmd="evaluate", err="--grid must be N or a comma list like 2,3,4 (got '2,,3')"),
    Case("locate-set-object", _heur(lambda t: [str(clip_dir(t))], "--set", "object=mug"), cmd="locate", rc=0,
         check=_prompt_object("mug")),
    Case("locate-set-object-empty", _heur(lambda t: [str(clip_dir(t))], "--set", "object="), cmd="locate", rc=0,
         check=_prompt_object(None)),
    Case("locate-object-empty", _heur(lambda t: [str(clip_dir(t))], "--object", ""), cmd="locate",
         err="--object must be a short one-line phrase"),
]


def run_cli(argv: list[str], capsys) -> tuple[int, str, str]:
    """main(argv) as the console script runs it; a Python warning it lets through (which the
    console script would print on stderr) is appended to the returned stderr. Garbage of earlier
    tests in this worker (an unclosed socket's ResourceWarning) is collected first: not this run's."""
    import gc
    import warnings

    gc.collect()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            rc = main(argv)
        except SystemExit as e:            # argparse usage errors
            rc = e.code
    cap = capsys.readouterr()
    shown = "".join(f"{w.category.__name__}: {w.message}\n" for w in caught)
    return rc, cap.out, shown + cap.err


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_input(case: Case, tmp_path, capsys):
    args = case.build(tmp_path)
    if "--out" in args:
        out = Path(args[args.index("--out") + 1])
    else:
        out = tmp_path / "out"
        args = args + ["--out", str(out)]
    argv = [case.cmd, *args, *case.extra]
    if case.cmd != "evaluate":
        argv.append("--quiet") if case.cmd == "locate" else None
    rc, so, se = run_cli(argv, capsys)
    assert "Traceback" not in se + so and "internal error" not in se, se
    assert "Warning" not in se, se                     # no numpy/Python warnings, with or without --quiet
    assert rc == case.rc, (rc, se[-2000:])
    if case.rc == 2:
        # one error line of its own, the last (progress lines may precede it on stderr)
        lines = se.split("\n")
        assert se.endswith("\n") and lines[-1] == "" and lines[-2].startswith("egoloc: error: "), se
        assert se.count("egoloc: error: ") == 1 and "\r" not in lines[-2], se
        line = lines[-2]
        assert case.err in line, line
        assert not list(out.rglob("*.json")) if out.is_dir() else True     # nothing half-made
        return
    name = {"track": "track.json", "locate": "result.json"}.get(case.cmd)
    if name:
        doc = read_json(out / name)
        if case.status:
            assert doc["status"] == case.status, doc.get("status")
        if case.err:
            assert case.err in doc.get("error", "") + so, (doc.get("error"), so)
        if case.check:
            case.check(doc)


def test_the_corpus_is_big_enough():
    assert len(CASES) >= 25 and len({c.id for c in CASES}) == len(CASES)


# ---- a 10,000-frame clip: memory stays bounded -------------------------------------------------

RSS_PROBE = r"""
import resource, subprocess, sys, json
p = subprocess.run(sys.argv[1:], capture_output=True, text=True)
print(json.dumps({"rc": p.returncode, "err": p.stderr[-2000:],
                  "maxrss_mb": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024}))
"""


def _long_clip(d: Path, n: int) -> Path:
    """n frames of 32x24 colour + masks (a disc that moves back and forth), as PNG folders."""
    import cv2

    (d / "color").mkdir(parents=True)
    (d / "masks").mkdir()
    bg = np.full((24, 32, 3), 90, np.uint8)
    for i in range(n):
        x = 4 + (i % 48 if (i // 48) % 2 == 0 else 47 - i % 48) // 2
        m = np.zeros((24, 32), np.uint8)
        cv2.circle(m, (x, 12), 3, 255, -1)
        img = bg.copy()
        img[m > 0] = (200, 160, 130)
        cv2.imwrite(str(d / "color" / f"{i:06d}.png"), img)
        cv2.imwrite(str(d / "masks" / f"{i:06d}.png"), m)
    (d / "clip.json").write_text(json.dumps({"fps": 30.0, "width": 32, "height": 24}))
    return d


def _peak_rss(clip: Path, out: Path, env: dict) -> dict:
    cmd = [sys.executable, "-c", RSS_PROBE, *EGOLOC, "track", str(clip),
           "--out", str(out), "--hands", "masks"]
    p = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600)
    return json.loads(p.stdout.strip().splitlines()[-1])


def test_a_10000_frame_clip_runs_in_bounded_memory(tmp_path, capsys):
    env = dict(os.environ)
    small = _peak_rss(_long_clip(tmp_path / "short", 100), tmp_path / "o-short", env)
    big = _peak_rss(_long_clip(tmp_path / "long", 10_000), tmp_path / "o-long", env)
    assert small["rc"] == 0 and big["rc"] == 0, (small["err"], big["err"])
    tr = read_json(tmp_path / "o-long" / "track.json")
    assert tr["num_frames"] == 10_000 and sum(tr["hand_detected"]) == 10_000
    assert sum(v is not None for v in tr["speed"]) >= 9_990
    growth = big["maxrss_mb"] - small["maxrss_mb"]
    with capsys.disabled():
        print(f"\n10,000-frame clip: peak RSS {big['maxrss_mb']:.0f} MB (100 frames: {small['maxrss_mb']:.0f} MB, "
              f"+{growth:.0f} MB)")
    # Measured: ~200 MB peak vs ~95 MB for 100 frames; the growth is per-frame bookkeeping (paths,
    # observations, the track, its JSON and plot: ~10 kB a frame), not frames -- 1,000 frames at
    # 32x24 and at 320x240 peak alike. Keeping decoded frames or masks would scale with their size.
    assert growth < 150, (small, big)
    assert big["maxrss_mb"] < 1024


# ---- convert: validate the sources first, write all or nothing -----------------------------------

def _recording(root: Path, n: int = 8, annotation: dict | bytes | None = None, depth_dtype=np.uint16) -> Path:
    """A RealSense-viewer-style recording: color/ and depth/ frames and intrinsics.json."""
    for i in range(n):
        png(root / "color" / f"_Color_{i}.png", np.full((H, W, 3), 20 * i % 255, np.uint8))
        png(root / "depth" / f"_Depth_{i}.png", np.full((H, W), 700, depth_dtype))
    (root / "intrinsics.json").write_text(json.dumps({"width": W, "height": H, "fx": 50.0, "fy": 50.0, "ppx": 32.0,
                                                      "ppy": 24.0, "depth_scale": 0.001, "fps": 10}))
    if annotation is not None:
        data = annotation if isinstance(annotation, bytes) else json.dumps(annotation).encode()
        (root / "annotation.json").write_bytes(data)
    return root


def _convert(argv: list[str], capsys) -> tuple[int, str]:
    rc, _, se = run_cli(["convert", *argv], capsys)
    assert "Traceback" not in se and "internal error" not in se, se
    return rc, se


def _only_error_line(se: str) -> str:
    lines = se.splitlines()
    assert len(lines) == 1 and lines[0].startswith("egoloc: error: "), se
    return lines[0]


def _nothing_written(out: Path) -> None:
    assert not out.exists(), list(out.rglob("*"))
    assert not [p for p in out.parent.iterdir() if p.name.startswith(f".{out.name}.")]   # no staging left


@pytest.mark.parametrize("bad, expect", [
    ({"contact_frame": 6, "separation_frame": 2}, "annotation.json: separation_frame (2) must come after contact_frame (6)"),
    ({"contact_frame": 2, "separation_frame": 8}, "annotation.json: separation_frame=8 is outside the clip's frames 0..7"),
    (DEEP.encode(), "annotation.json: not valid JSON (nested"),
    (b'{"contact_frame": 1, "separation_frame": 4, "by": "\xff"}', "annotation.json: not UTF-8 text"),
])
def test_convert_validates_the_annotation_first_and_writes_nothing(tmp_path, capsys, bad, expect):
    rec = _recording(tmp_path / "rec", annotation=bad)
    out = tmp_path / "clips" / "rec"
    rc, se = _convert(["--from", "realsense", str(rec), str(out)], capsys)
    line = _only_error_line(se)
    assert rc == 2 and expect in line and str(rec / "annotation.json") in line, line
    assert str(out) not in line                    # the user's file is named, not the copy
    _nothing_written(out)
    (rec / "annotation.json").write_text(json.dumps({"contact_frame": 2, "separation_frame": 6}))
    rc, se = _convert(["--from", "realsense", str(rec), str(out)], capsys)   # the rerun is not blocked
    assert rc == 0, se
    assert read_json(out / "annotation.json") == {"contact_frame": 2, "separation_frame": 6}


def test_convert_of_several_recordings_is_all_or_nothing(tmp_path, capsys):
    src = tmp_path / "recs"
    _recording(src / "a", annotation={"contact_frame": 1, "separation_frame": 5})
    _recording(src / "b", depth_dtype=np.uint8)            # found only after a/ was converted
    out = tmp_path / "clips"
    rc, se = _convert(["--from", "realsense", str(src), str(out)], capsys)
    line = _only_error_line(se)
    assert rc == 2 and "_Depth_0.png: depth must be a single-channel uint16 PNG" in line, line
    _nothing_written(out)                                  # not even a/
    _recording(src / "b")
    rc, se = _convert(["--from", "realsense", str(src), str(out)], capsys)
    assert rc == 0, se
    assert sorted(p.name for p in out.iterdir()) == ["a", "b"]


def test_convert_egopat3d_table_error_names_the_table(tmp_path, capsys):
    src = tmp_path / "src"
    for s in ("s1", "s2"):
        _recording(src / "scene" / s)
        (src / "scene" / s / "color").rename(src / "scene" / s / "rgb")
    (src / "annotations.csv").write_text("sequence,contact_frame,separation_frame\nscene/s1,1,4\nscene/s2,6,3\n")
    out = tmp_path / "out"
    rc, se = _convert(["--from", "egopat3d", str(src), str(out), "--intrinsics", str(src / "scene" / "s1" /
                                                                                       "intrinsics.json")], capsys)
    line = _only_error_line(se)
    assert rc == 2 and str(src / "annotations.csv") in line and "must come after contact_frame (6)" in line, line
    _nothing_written(out)


def test_numeric_warnings_never_reach_stderr(tmp_path, monkeypatch, capsys):
    """The pipeline turns overflow and 0/0 into NaN (unknown) itself: numpy's RuntimeWarnings are
    not shown (with or without --quiet), except under --debug."""
    import warnings

    import egoloc.motion as motion

    real = motion.compute_track

    def noisy(*a, **k):
        np.log(np.zeros(2))                              # divide by zero
        np.float64(1e308) * 10                           # overflow
        return real(*a, **k)

    monkeypatch.setattr(motion, "compute_track", noisy)
    clip = clip_dir(tmp_path)
    for extra, shown in (([], False), (["--debug"], True)):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            assert main([*extra, "track", str(clip), "--out", str(tmp_path / "o")]) == 0
        assert any(issubclass(w.category, RuntimeWarning) for w in caught) == shown
    capsys.readouterr()


@pytest.mark.parametrize("text", [DEEP, "[1, 2]", '"speed"', '{"speed": ' + "[" * 5000 + "]" * 5000 + "}"])
def test_a_track_json_read_back_of_the_wrong_shape_is_ignored(tmp_path, monkeypatch, capsys, text):
    """track.json is read back from the track cache and beside a result (the report's speed
    curve): deep, non-object or foreign content there is a miss, recomputed, never a crash."""
    from egoloc.report.plot import speed_curve
    from egoloc.result import LocateResult

    monkeypatch.setenv("EGOLOC_CACHE", str(tmp_path / "cache"))
    clip = clip_dir(tmp_path)
    assert main(["track", str(clip), "--out", str(tmp_path / "o1")]) == 0
    [cached] = (tmp_path / "cache" / "track").glob("*/track.json")
    cached.write_text(text)
    assert main(["track", str(clip), "--out", str(tmp_path / "o2")]) == 0
    assert read_json(tmp_path / "o2" / "track.json")["diagnostics"]["cache"] == "miss"
    (tmp_path / "o2" / "track.json").write_text(text)
    assert speed_curve(LocateResult(speed_unit="px/s"), tmp_path / "o2") == (None, "px/s")
    capsys.readouterr()
