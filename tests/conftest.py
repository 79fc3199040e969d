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
