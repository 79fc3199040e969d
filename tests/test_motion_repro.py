"""The 3D track is bit-identical between processes (no timing-dependent reductions anywhere).

Two fresh interpreters track the same synthetic clip with the default registration and with the
GICP path (whose multi-threaded voxel grid and OpenMP reductions once made speeds differ by up
to 2e-3 m/s between runs); their speed and pose arrays must match bit for bit."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np

CHILD = r"""
import hashlib, json, sys
import numpy as np
from egoloc.clip import load_clip
from egoloc.motion import compute_track
from egoloc.motion.register import RegistrationConfig
clip = load_clip(sys.argv[1])
out = {}
for method in ("auto", "small_gicp"):
    tr = compute_track(clip, use_cache=False, registration=RegistrationConfig(method=method))
    out[method] = {"speed": hashlib.sha256(np.ascontiguousarray(tr.speed).tobytes()).hexdigest(),
                   "poses": hashlib.sha256(np.ascontiguousarray(tr.cam0_from_cam).tobytes()).hexdigest(),
                   "counts": tr.diagnostics["registration"]["counts"],
                   "speed_list": [None if not np.isfinite(v) else float(v) for v in tr.speed]}
print(json.dumps(out))
"""


def _start(path, tmp_path, k):
    env = dict(os.environ, EGOLOC_CACHE=str(tmp_path / f"cache{k}"))
    return subprocess.Popen([sys.executable, "-c", CHILD, str(path)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)


def _result(p):
    out, err = p.communicate(timeout=120)
    assert p.returncode == 0, err[-2000:]
    return json.loads(out.strip().splitlines()[-1])


def test_3d_track_is_bit_identical_across_processes(synth_factory, tmp_path):
    path = synth_factory(seed=1, ego_motion="strong", duration_s=2.0)
    # both at once: besides halving the wall time, two processes competing for the cores is
    # exactly when timing-dependent reductions show
    pa, pb = _start(path, tmp_path, 0), _start(path, tmp_path, 1)
    a, b = _result(pa), _result(pb)
    for method in ("auto", "small_gicp"):
        assert a[method]["counts"] == b[method]["counts"], method
        if a[method]["speed"] != b[method]["speed"]:
            d = np.nanmax(np.abs(np.array(a[method]["speed_list"], float) - np.array(b[method]["speed_list"], float)))
            raise AssertionError(f"{method}: speeds differ between processes by up to {d:.3g} m/s")
        assert a[method]["poses"] == b[method]["poses"], method
    # the check can fail: the GICP path really registered frames (it is not a no-op)
    assert a["small_gicp"]["counts"].get("gicp", 0) + a["small_gicp"]["counts"].get("keyframe", 0) > 10
    assert np.isfinite(np.array(a["auto"]["speed_list"], float)).sum() > 10
