"""The simulated observer exactly as docs/formats.md defines it."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from egoloc.clip import Clip
from egoloc.errors import InputError
from egoloc.vlm import ClipContext, VLMClient, make_backend
from egoloc.vlm.base import VLMRequest

T_C, T_S, FPS, N = 100, 180, 30.0, 300


def make_clip(root, contact=T_C, separation=T_S, fps=FPS, annotate=True, name="clip"):
    path = root / name
    path.mkdir(parents=True, exist_ok=True)
    if annotate:
        (path / "annotation.json").write_text(json.dumps({"contact_frame": contact, "separation_frame": separation}))
    return Clip(path=path, name=name, fps=fps, width=8, height=8, num_frames=N, is_dir=True)


def sim_client(tmp_path, spec, clip=None):
    c = VLMClient(make_backend(spec), cache_dir=tmp_path / "vlm-cache")
    c.bind(ClipContext(clip or make_clip(tmp_path)))
    return c


@settings(max_examples=60, deadline=None)
@given(st.lists(st.integers(min_value=0, max_value=N - 1), min_size=1, max_size=16, unique=True),
       st.sampled_from(["contact", "separation"]), st.integers(min_value=0, max_value=5))
def test_perfect_observer_answers_the_first_frame_at_or_after_the_event(tmp_path_factory, frames, event, trial):
    tmp = tmp_path_factory.mktemp("sim")
    c = sim_client(tmp, "sim:tau=0,lapse=0")
    frames = sorted(frames)
    t_e = T_C if event == "contact" else T_S
    a = c.choose_tile(event, b"grid", frames, trial=trial)
    after = [i for i, f in enumerate(frames) if f >= t_e]
    assert a.ok
    if after:
        assert a.tile == after[0] + 1 and a.frame == frames[after[0]] and not a.none
    else:
        assert a.none and a.frame is None
    for f in frames[:3]:
        s = c.judge_state(event, b"frame", f, trial=trial)
        assert s.ok and s.value is (f >= t_e)


def test_a_grid_holding_the_true_frame_is_answered_exactly(tmp_path):
    c = sim_client(tmp_path, "sim:tau=0,lapse=0")
    for lo in range(T_C - 8, T_C + 1):
        frames = list(range(lo, lo + 9))
        assert c.choose_tile("contact", b"g", frames).frame == T_C
    assert c.choose_tile("separation", b"g", [170, 175, 180, 185]).frame == T_S


@pytest.mark.parametrize("offset", [0, 3, -6, 12])
def test_error_rate_follows_the_formula(tmp_path, offset):
    b = make_backend("sim:tau=0.1,lapse=0.05,seed=3")
    b.bind(ClipContext(make_clip(tmp_path)))
    f = T_C + offset
    n = 3000
    wrong = 0
    for trial in range(n):
        text = b.complete(VLMRequest("state", "contact", "q", b"x", (f,), trial)).text
        wrong += (text == "yes") != (f >= T_C)
    p = 0.5 * math.exp(-abs(offset) / (0.1 * FPS))
    assert b.error_prob(f, T_C) == pytest.approx(p)
    sigma = math.sqrt(p * (1 - p) / n) + 1e-9
    assert abs(wrong / n - p) <= 4 * sigma + 0.002


def test_lapse_answers_a_random_tile(tmp_path):
    b = make_backend("sim:tau=0,lapse=0.3,seed=1")
    b.bind(ClipContext(make_clip(tmp_path)))
    frames = (90, 95, 100, 105)                       # correct tile: 3
    answers = [int(b.complete(VLMRequest("tile", "contact", "q", b"g", frames, t)).text) for t in range(4000)]
    counts = np.bincount(answers, minlength=5)[1:]
    off = sum(a != 3 for a in answers) / len(answers)
    assert off == pytest.approx(0.3 * 3 / 4, abs=0.03)            # a random tile is right 1 time in 4
    assert all(c > 0.3 / 4 * 4000 * 0.7 for c in counts)           # each tile drawn uniformly by lapses


def test_deterministic_per_seed_query_and_trial(tmp_path):
    clip = make_clip(tmp_path)

    def run(spec, trial):
        b = make_backend(spec)
        b.bind(ClipContext(clip))
        return [b.complete(VLMRequest("tile", "contact", "q", b"g", tuple(range(s, s + 9)), trial)).text
                for s in range(85, 105)]

    assert run("sim:tau=0.2,lapse=0.2,seed=0", 0) == run("sim:tau=0.2,lapse=0.2,seed=0", 0)
    assert run("sim:tau=0.2,lapse=0.2,seed=0", 0) != run("sim:tau=0.2,lapse=0.2,seed=1", 0)
    assert run("sim:tau=0.2,lapse=0.2,seed=0", 0) != run("sim:tau=0.2,lapse=0.2,seed=0", 1)


def test_refused_without_annotation_and_marked_simulated(tmp_path):
    b = make_backend("sim")
    assert b.simulated and b.params() == {"tau": 0.1, "lapse": 0.05, "seed": 0}
    with pytest.raises(InputError, match="annotation.json"):
        b.bind(ClipContext(make_clip(tmp_path, annotate=False, name="bare")))
    with pytest.raises(InputError, match="bind"):
        make_backend("sim").complete(VLMRequest("tile", "contact", "q", b"g", (1, 2)))
    c = sim_client(tmp_path, "sim:tau=0,lapse=0")
    assert c.simulated and c.describe()["simulated"] is True


@pytest.mark.parametrize("spec,msg", [("sim:tau=-1", "tau"), ("sim:lapse=2", "lapse"), ("sim:seed=x", "seed"),
                                      ("sim:speed=1", "unknown option"), ("sim:tau", "key=value")])
def test_bad_sim_options(spec, msg):
    with pytest.raises(InputError, match=msg):
        make_backend(spec)


def test_cache_is_scoped_to_the_clip(tmp_path):
    """Same image bytes on two clips with different annotations must not share cached answers."""
    cache = tmp_path / "vlm-cache"
    b = make_backend("sim:tau=0,lapse=0")
    c = VLMClient(b, cache_dir=cache)
    c.bind(ClipContext(make_clip(tmp_path, contact=100, name="a")))
    assert c.choose_tile("contact", b"g", [99, 100, 101, 102]).tile == 2
    c.bind(ClipContext(make_clip(tmp_path, contact=101, name="b")))
    a = c.choose_tile("contact", b"g", [99, 100, 101, 102])
    assert a.tile == 3 and not a.cached


def masked_clip(root, n=40, contact=12, separation=28):
    """A tiny annotated clip (64x48, hand given as masks): a disc moves to an object and back."""
    import cv2

    (root / "color").mkdir(parents=True)
    (root / "masks").mkdir()
    for i in range(n):
        x = int(8 + 40 * (0.5 - 0.5 * np.cos(2 * np.pi * i / (n - 1))))
        img = np.full((48, 64, 3), 90, np.uint8)
        m = np.zeros((48, 64), np.uint8)
        cv2.circle(m, (x, 24), 6, 255, -1)
        img[m > 0] = (180, 140, 120)
        cv2.imwrite(str(root / "color" / f"{i:06d}.png"), img)
        cv2.imwrite(str(root / "masks" / f"{i:06d}.png"), m)
    (root / "clip.json").write_text(json.dumps({"fps": 30.0, "width": 64, "height": 48}))
    (root / "annotation.json").write_text(json.dumps({"contact_frame": contact, "separation_frame": separation}))
    return root


def test_a_locate_rerun_is_replayed_from_the_cache(tmp_path, capsys):
    from egoloc.cli import main

    clip = masked_clip(tmp_path / "clip")
    results = []
    for run in ("first", "second"):
        rc = main(["locate", str(clip), "--out", str(tmp_path / run), "--vlm", "sim:tau=0.05,lapse=0",
                   "--hands", "masks", "--mode", "2d", "--trials", "2", "--no-report", "--no-artifacts", "--quiet"])
        assert rc in (0, 1), capsys.readouterr().err
        results.append(json.loads((tmp_path / run / "result.json").read_text()))
    first, second = results
    assert first["simulated"] is True and first["vlm_stats"]["calls"] > 0
    assert second["vlm_stats"]["calls"] == 0
    assert second["vlm_stats"]["cache_hits"] == first["vlm_stats"]["questions"] == second["vlm_stats"]["questions"]
    assert (second["contact_frame"], second["separation_frame"]) == (first["contact_frame"], first["separation_frame"])
