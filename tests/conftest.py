"""Shared test fixtures. Every test gets its own EGOLOC_CACHE so caches never leak between tests."""
from __future__ import annotations

import os
from pathlib import Path

import pytest


def pytest_configure(config):
    """OMP_NUM_THREADS=N also limits OpenCV's pool, so the suite can be checked at 1 and 2 threads
    (decisions must not depend on the thread count)."""
    n = os.environ.get("OMP_NUM_THREADS", "")
    if n.isdigit() and int(n) > 0:
        import cv2
        cv2.setNumThreads(int(n))


SLOW_LIST = Path(__file__).with_name("slow.txt")


def _slow_entries() -> set[str]:
    return {ln.strip() for ln in SLOW_LIST.read_text().splitlines() if ln.strip() and not ln.startswith("#")}


def pytest_collection_modifyitems(config, items):
    """Mark the tests tests/slow.txt lists `slow` (`make test-fast` leaves them out). One list
    rather than decorators spread over 50 files: it is re-made from a `--durations=0` run. An entry
    whose file was collected but that matches no test fails the run, so a rename cannot leave a
    heavy test in the quick loop unnoticed."""
    entries = _slow_entries()
    used: set[str] = set()
    files = set()
    for item in items:
        fname = Path(str(item.fspath)).name
        files.add(fname)
        func = getattr(item, "originalname", None) or item.name.split("[")[0]
        for key in (fname, f"{fname}::{func}"):
            if key in entries:
                item.add_marker(pytest.mark.slow)
                used.add(key)
    if any("::" in str(a) for a in config.args):   # single tests picked by node id: no check
        return
    stale = sorted(e for e in entries - used if e.split("::")[0] in files)
    if stale:
        raise pytest.UsageError(f"tests/slow.txt names tests that do not exist: {', '.join(stale)}")


SHARED = Path(__file__).resolve().parents[2] / "shared"
DEMO_CLIPS = SHARED / "data" / "egoloc-demo"


@pytest.fixture(autouse=True)
def _isolated_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("EGOLOC_CACHE", str(tmp_path / "egoloc-cache"))
    monkeypatch.delenv("OPENAI_API_KEY", raising=False)
    monkeypatch.delenv("AZURE_OPENAI_API_KEY", raising=False)


@pytest.fixture(scope="session")
def synth_factory(tmp_path_factory):
    """make(**kw) -> Path of a rendered synthetic clip, rendered once per distinct kw per session.
    Defaults are small (160x120) to keep tests fast."""
    from egoloc.synth import render_clip

    made: dict = {}
    root = tmp_path_factory.mktemp("synth")

    def make(**kw):
        kw.setdefault("size", (160, 120))
        key = tuple(sorted((k, str(v)) for k, v in kw.items()))
        if key not in made:
            out = root / f"clip{len(made):03d}"
            made[key] = render_clip(out, **kw)
        return made[key]

    return make


@pytest.fixture
def demo_clips():
    if not DEMO_CLIPS.is_dir():
        pytest.skip("../shared/data/egoloc-demo is absent")
    return sorted(DEMO_CLIPS.glob("*.mp4"))
