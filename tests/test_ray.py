"""--executor ray: the clips of a batch run as Ray tasks on a local Ray instance the test starts,
and the files they write are the same as a local run's (timings aside)."""
from __future__ import annotations

import os

import pytest

from batch_helpers import tiny_dataset
from egoloc.runner import RESULT, SUMMARY, comparable, read_summary
from egoloc.cache import read_json
from egoloc.cli import main

from optional import requires

pytestmark = [pytest.mark.ray, requires("ray", hint="the ray extra")]

SIM = "sim:tau=0.1,lapse=0.05,seed=3"


def test_ray_run_equals_local_run(tmp_path, monkeypatch):
    import ray

    clips = tmp_path / "clips"
    tiny_dataset(clips, 6, seed=2)
    (clips / "broken.mp4").write_bytes(b"not a video")
    args = ["--vlm", SIM, "--quiet", "--trials", "2"]
    monkeypatch.delenv("RAY_ADDRESS", raising=False)    # a private local instance

    monkeypatch.setenv("EGOLOC_CACHE", str(tmp_path / "cache-local"))
    rc_local = main(["locate", str(clips), "--out", str(tmp_path / "local"), *args])
    monkeypatch.setenv("EGOLOC_CACHE", str(tmp_path / "cache-ray"))
    rc_ray = main(["locate", str(clips), "--out", str(tmp_path / "ray"), "--executor", "ray", "--jobs", "2", *args])
    assert not ray.is_initialized()          # the instance it started is shut down again
    assert rc_local == rc_ray == 1           # the broken file, in both

    names = sorted(p.name for p in (tmp_path / "local").iterdir() if p.is_dir())
    assert len(names) == 7 and names == sorted(p.name for p in (tmp_path / "ray").iterdir() if p.is_dir())
    for n in names:
        a = read_json(tmp_path / "local" / n / RESULT)
        b = read_json(tmp_path / "ray" / n / RESULT)
        assert comparable(a) == comparable(b), n
        # the artifacts too: same grid images, byte for byte
        for img in sorted((tmp_path / "local" / n).glob("grids/*.png")):
            assert img.read_bytes() == (tmp_path / "ray" / n / "grids" / img.name).read_bytes()
    ok = [n for n in names if n != "broken"]
    # they really ran elsewhere: in Ray worker processes, not in this one
    pids = {read_json(tmp_path / "ray" / n / "run.json")["worker"]["pid"] for n in ok}
    assert os.getpid() not in pids
    assert {read_json(tmp_path / "local" / n / "run.json")["worker"]["pid"] for n in ok} == {os.getpid()}
    assert all(read_json(tmp_path / "ray" / n / RESULT)["status"] == "ok" for n in ok)
    strip = lambda rows: [{k: v for k, v in r.items() if k != "seconds"} for r in rows]  # noqa: E731
    assert strip(read_summary(tmp_path / "local" / SUMMARY)) == strip(read_summary(tmp_path / "ray" / SUMMARY))
    assert (tmp_path / "ray" / "report.html").exists()


def test_an_evaluation_runs_on_ray_with_the_same_metrics(tmp_path, monkeypatch):
    import ray

    from egoloc.runner import ray_mapper
    from egoloc.evaluate import evaluate

    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    data = tmp_path / "data"
    tiny_dataset(data, 3, seed=4)
    kw = dict(methods=["egoloc", "tpivot"], vlm=SIM, trials=2, progress=lambda m: None)

    def timeless(o):
        if isinstance(o, dict):
            return {k: timeless(v) for k, v in o.items() if "seconds" not in k and k not in ("timings", "latency_s")}
        if isinstance(o, list):
            return [timeless(v) for v in o]
        return o

    monkeypatch.setenv("EGOLOC_CACHE", str(tmp_path / "cache-local"))
    local = evaluate(data, tmp_path / "local", **kw)
    monkeypatch.setenv("EGOLOC_CACHE", str(tmp_path / "cache-ray"))
    on_ray = evaluate(data, tmp_path / "ray", mapper=ray_mapper(jobs=2), **kw)
    assert not ray.is_initialized()
    assert timeless(local) == timeless(on_ray)
    # the same through the command line
    from egoloc.cli import main

    monkeypatch.setenv("EGOLOC_CACHE", str(tmp_path / "cache-ray-cli"))
    assert main(["evaluate", str(data), "--out", str(tmp_path / "ray-cli"), "--methods", "egoloc,tpivot",
                 "--vlm", SIM, "--trials", "2", "--executor", "ray", "--jobs", "2"]) == 0
    assert timeless(read_json(tmp_path / "ray-cli" / "metrics.json")) == timeless(local)
    assert local["methods"]["egoloc"]["SR@3"]["mean"] is not None
    assert timeless(read_json(tmp_path / "ray" / "metrics.json")) == timeless(read_json(tmp_path / "local" / "metrics.json"))
