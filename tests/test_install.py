"""Installing and running like any Python tool: the package metadata, a one-line error naming the
install command for every missing part, --debug anywhere, and files that colleagues can read
(the umask's mode, not mkstemp's 0600)."""
from __future__ import annotations

import os
import stat
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from egoloc.cache import atomic_path, atomic_write_bytes, atomic_write_json, default_mode
from egoloc.cli import main
from egoloc.errors import INSTALL_HINTS, MissingDependency, missing_dependency
from batch_helpers import tiny_clip

ROOT = Path(__file__).resolve().parents[1]
PROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]


def test_metadata_is_what_pip_and_users_expect():
    assert PROJECT["requires-python"] == ">=3.11,<3.13"
    assert PROJECT["license"] == "MIT" and PROJECT["license-files"] == ["LICENSE"]
    assert "MIT License" in (ROOT / "LICENSE").read_text()
    assert "Programming Language :: Python :: 3.12" in PROJECT["classifiers"] and PROJECT["urls"]
    core = [d.replace(" ", "") for d in PROJECT["dependencies"]]
    assert any(d.startswith("mediapipe==0.10.21") for d in core)    # a plain `pip install .` runs on a video
    assert not any(d.startswith(("open3d", "torch", "transformers", "ray")) for d in core)
    extras = PROJECT["optional-dependencies"]
    assert any(d.startswith("open3d") for d in extras["synth"])
    # never a torch pin that would replace a user's CUDA build
    assert [d for d in extras["hf"] if d.startswith("torch")] == ["torch>=2.2"]
    assert not any("==" in d for group in extras.values() for d in group)


def test_makefile_fast_path_lists_every_requirement_but_mediapipe():
    import subprocess

    out = subprocess.run([sys.executable, "tools/requirements.py", "core", "synth"], cwd=ROOT, check=True,
                         capture_output=True, text=True).stdout.split()
    assert "mediapipe==0.10.21" not in out and "numpy>=1.24,<2" in out and "open3d-cpu>=0.19" in out
    mk = (ROOT / "Makefile").read_text()
    assert "--no-deps mediapipe==0.10.21" in mk and "torch==2.13.0" in mk


def _block(monkeypatch, module):
    """Make `import module` fail as it does where the package is not installed."""
    for name in list(sys.modules):
        if name == module or name.startswith(module + "."):
            monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, module, None)


def _video(path: Path, frames: int = 8, size=(64, 48)) -> Path:
    import cv2

    path.parent.mkdir(parents=True, exist_ok=True)
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 10.0, size)
    for i in range(frames):
        w.write(np.full((size[1], size[0], 3), 30 * i % 255, np.uint8))
    w.release()
    return path


def _one_line_error(capsys, rc, *needles):
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and err, err
    assert err[-1].startswith("egoloc: error: ") and "internal error" not in err[-1] and "Traceback" not in err[-1]
    for n in needles:
        assert n in err[-1], err[-1]


def test_missing_mediapipe_is_one_line_naming_the_install(tmp_path, monkeypatch, capsys):
    _block(monkeypatch, "mediapipe")
    video = _video(tmp_path / "v.mp4")
    rc = main(["locate", str(video), "--out", str(tmp_path / "o"), "--quiet"])
    _one_line_error(capsys, rc, "mediapipe", "pip install mediapipe==0.10.21")


def test_missing_mediapipe_stops_a_batch_with_the_same_line(tmp_path, monkeypatch, capsys):
    _block(monkeypatch, "mediapipe")
    for i in range(2):
        _video(tmp_path / "in" / f"v{i}.mp4")
    rc = main(["locate", str(tmp_path / "in"), "--out", str(tmp_path / "o"), "--quiet"])
    _one_line_error(capsys, rc, "pip install mediapipe==0.10.21")
    assert not (tmp_path / "o" / "v1" / "result.json").exists()   # stopped at once, not failed clip by clip


def test_missing_open3d_names_the_synth_extra(tmp_path, monkeypatch, capsys):
    from egoloc import _o3d

    _block(monkeypatch, "open3d")
    _o3d.open3d.cache_clear()
    try:
        rc = main(["synth", str(tmp_path / "s"), "--clips", "1"])
    finally:
        _o3d.open3d.cache_clear()
    _one_line_error(capsys, rc, "egoloc[synth]")


@pytest.mark.parametrize("module,needle", [("torch", "egoloc[hf]"), ("ray", "egoloc[ray]"),
                                           ("transformers", "egoloc[hf]"), ("some_unknown_pkg", "pip install egoloc")])
def test_every_hint_names_a_command(module, needle):
    try:
        __import__(module) if module == "some_unknown_pkg" else (_ for _ in ()).throw(ModuleNotFoundError(name=module))
    except ImportError as e:
        msg = str(missing_dependency(e))
    assert needle in msg and "\n" not in msg
    assert all(how.startswith("pip install") for _, how in INSTALL_HINTS.values())


def test_an_import_error_anywhere_is_exit_2_not_internal_error(monkeypatch, capsys, tmp_path):
    import egoloc.commands.track as track

    def boom(args):
        raise ModuleNotFoundError("No module named 'ray'", name="ray")
    monkeypatch.setattr(track, "run", boom)
    rc = main(["track", str(tmp_path), "--out", str(tmp_path / "o")])
    _one_line_error(capsys, rc, "egoloc[ray]")
    assert isinstance(missing_dependency(ModuleNotFoundError(name="ray")), MissingDependency)


def test_an_import_bug_inside_egoloc_stays_an_internal_error(monkeypatch, capsys, tmp_path):
    import egoloc.commands.track as track

    def boom(args):
        raise ImportError("cannot import name 'nope' from 'egoloc.motion'", name="egoloc.motion")
    monkeypatch.setattr(track, "run", boom)
    assert main(["track", str(tmp_path), "--out", str(tmp_path / "o")]) == 1
    assert "internal error: ImportError" in capsys.readouterr().err


@pytest.mark.parametrize("where", ["before", "after"])
def test_debug_is_accepted_before_or_after_the_subcommand(where, tmp_path, monkeypatch):
    import egoloc.commands.track as track

    def boom(args):
        raise RuntimeError("a bug")
    monkeypatch.setattr(track, "run", boom)
    args = ["track", str(tmp_path), "--out", str(tmp_path / "o")]
    argv = ["--debug", *args] if where == "before" else [*args, "--debug"]
    with pytest.raises(RuntimeError, match="a bug"):   # --debug: the traceback, not the one-line summary
        main(argv)
    assert main(args) == 1                               # without it: one line, exit 1


@pytest.fixture
def umask022():
    old = os.umask(0o022)
    yield
    os.umask(old)


def _mode(p: Path) -> int:
    return stat.S_IMODE(p.stat().st_mode)


def test_atomic_files_get_the_umask_mode(tmp_path, umask022):
    atomic_write_bytes(tmp_path / "a.bin", b"x")
    atomic_write_json(tmp_path / "d" / "b.json", {"k": 1})
    with atomic_path(tmp_path / "c.mp4", suffix=".mp4") as tmp:
        tmp.write_bytes(b"y")
    for p in ("a.bin", "d/b.json", "c.mp4"):
        assert _mode(tmp_path / p) == 0o644, p
    assert _mode(tmp_path / "d") == 0o755
    os.umask(0o077)
    assert default_mode() == 0o600 and default_mode(directory=True) == 0o700
    atomic_write_bytes(tmp_path / "private.bin", b"x")
    assert _mode(tmp_path / "private.bin") == 0o600                  # a stricter umask is respected too
    os.umask(0o002)
    atomic_write_bytes(tmp_path / "group.bin", b"x")
    assert _mode(tmp_path / "group.bin") == 0o664
    assert not list(tmp_path.rglob(".*.tmp"))                         # no temporary file left behind


def test_every_output_and_cache_file_of_a_run_is_readable_by_others(tmp_path, umask022):
    clip = tiny_clip(tmp_path / "kitchen", 3)
    out = tmp_path / "out"
    assert main(["locate", str(clip), "--out", str(out), "--vlm", "sim:tau=0,lapse=0", "--quiet",
                 "--segment-mp4"]) == 0
    files = [p for root in (out, tmp_path / "egoloc-cache") for p in root.rglob("*") if p.is_file()]
    assert any(p.suffix == ".mp4" for p in files) and any("egoloc-cache" in str(p) for p in files)
    assert any(p.name == "report.html" for p in files) and any(p.suffix == ".png" for p in files)
    bad = [(str(p), oct(_mode(p))) for p in files if _mode(p) & 0o044 != 0o044]
    assert not bad, bad
    dirs = [p for p in out.rglob("*") if p.is_dir()]
    assert all(_mode(d) & 0o055 == 0o055 for d in dirs)


def test_a_synthetic_clip_folder_gets_the_umask_mode(tmp_path, umask022):
    pytest.importorskip("open3d")
    from egoloc.synth.dataset import render_clip

    c = render_clip(tmp_path / "c", size=(48, 36), seed=1)
    assert _mode(c) == 0o755
    assert all(_mode(p) & 0o044 == 0o044 for p in c.rglob("*") if p.is_file())
