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


def _slow_entries() -> dict[str, float]:
    """entry -> its seconds (0 where the line gives none)."""
    out = {}
    for ln in SLOW_LIST.read_text().splitlines():
        if ln.strip() and not ln.startswith("#"):
            key, *sec = ln.split()
            out[key] = float(sec[0]) if sec else 0.0
    return out


def _group(item, default: str) -> str:
    mark = item.get_closest_marker("xdist_group")
    if mark is None:
        item.add_marker(pytest.mark.xdist_group(default))
        return default
    return str(mark.args[0] if mark.args else mark.kwargs.get("name", "default"))


def pytest_collection_modifyitems(config, items):
    """Mark the tests tests/slow.txt lists `slow` (`make test-fast` leaves them out). One list
    rather than decorators spread over 50 files: it is re-made from a `--durations=0` run. An entry
    whose file was collected but that matches no test fails the run, so a rename cannot leave a
    heavy test in the quick loop unnoticed.

    Each file is one xdist group (a test may name its own with `xdist_group`, to run beside its
    file), and the groups run heaviest first by the seconds slow.txt gives them: `make test`
    (`--dist loadgroup --no-loadscope-reorder`) hands them to the workers in that order, so the
    long ones start early and the two workers finish together."""
    entries = _slow_entries()
    used: set[str] = set()
    files = set()
    weight: dict[str, float] = {}
    first: dict[str, int] = {}
    counted: set[tuple[str, str]] = set()
    groups = []
    for i, item in enumerate(items):
        fname = Path(str(item.fspath)).name
        files.add(fname)
        group = _group(item, fname)
        groups.append(group)
        first.setdefault(group, i)
        weight.setdefault(group, 0.0)
        func = getattr(item, "originalname", None) or item.name.split("[")[0]
        keys = [k for k in (fname, f"{fname}::{func}") if k in entries]
        if keys:
            item.add_marker(pytest.mark.slow)
            used.update(keys)
            if (group, keys[-1]) not in counted:          # a test's own entry over its file's
                counted.add((group, keys[-1]))
                weight[group] += entries[keys[-1]]
    order = sorted(range(len(items)), key=lambda i: (-weight[groups[i]], first[groups[i]], i))
    items[:] = [items[i] for i in order]
    if any("::" in str(a) for a in config.args):   # single tests picked by node id: no check
        return
    stale = sorted(e for e in set(entries) - used if e.split("::")[0] in files)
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


@pytest.fixture(scope="session")
def review_batch(tmp_path_factory):
    """(data folder, locate output) of review_helpers.make_batch, made once per worker for
    test_review.py and test_review_browser.py (one xdist group); a test copies the output before
    it writes to it."""
    from review_helpers import make_batch

    return make_batch(tmp_path_factory.mktemp("review"))


@pytest.fixture
def demo_clips():
    if not DEMO_CLIPS.is_dir():
        pytest.skip("../shared/data/egoloc-demo is absent")
    return sorted(DEMO_CLIPS.glob("*.mp4"))
