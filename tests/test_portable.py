"""Decisions that another CPU cannot flip: speeds and positions perturbed by 1e-9 relative (far
more than the last-bit differences between CPUs' SIMD paths) leave every decision of the golden
runs and of the README's real clips unchanged. Detector differences (MediaPipe) are not covered:
they move a hand by pixels, not bits."""
from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pytest

import golden_one as G
from egoloc.clip import load_clip
from egoloc.localize import LocateConfig, locate_clip
from egoloc.motion.track import SPEED_QUANTUM, quantize_speed
from egoloc.stages import track_for

REL = 1e-9


def _jitter(a: np.ndarray, seed: int) -> np.ndarray:
    r = np.random.default_rng(seed).choice([-1.0, 1.0], size=np.shape(a))
    return np.asarray(a, dtype=np.float64) * (1.0 + REL * r)


def _perturbed_speeds(track, seed: int):
    """The same track with every speed (the top curve and each hand's) nudged by 1e-9 relative."""
    hands = None
    if track.hands:
        hands = {h: dataclasses.replace(ht, speed=_jitter(ht.speed, seed + i))
                 for i, (h, ht) in enumerate(sorted(track.hands.items()))}
    return dataclasses.replace(track, speed=_jitter(track.speed, seed), hands=hands)


def test_quantized_speeds_are_idempotent_and_keep_nan():
    v = np.array([np.nan, 0.0, 1.23456789e-3, 0.5, 2.0000004])
    q = quantize_speed(v, "m/s")
    assert np.isnan(q[0]) and np.array_equal(quantize_speed(q, "m/s")[1:], q[1:])
    assert np.allclose(q[1:], v[1:], atol=SPEED_QUANTUM["m/s"] / 2 + 1e-15)
    assert np.array_equal(quantize_speed(v, "unknown unit")[1:], v[1:])   # no quantum: untouched


def test_last_bit_noise_cannot_reorder_two_frames():
    """Two speeds 1 ulp apart tie once rounded, and the tie goes to the earlier frame (sampling's
    lexsort), whichever of the two the noise made smaller."""
    from egoloc import sampling as S

    a = 0.0123456
    for lo_first in (True, False):
        s = np.array([0.5, a, np.nextafter(a, 1.0), 0.5])
        if not lo_first:
            s[1], s[2] = s[2], s[1]
        kf = S.keyframes(quantize_speed(s, "m/s"), 0, 4, n_key=1)
        assert kf.frames == (1,)


@pytest.fixture(scope="module")
def golden_clip(tmp_path_factory):
    return G.render(tmp_path_factory.mktemp("golden"))


@pytest.fixture(scope="module")
def golden_tracks(golden_clip):
    """Config name -> its track of the golden clip, computed (uncached) once for the tests below:
    configs whose motion stage is the same share one. Each test takes a deep copy."""
    from egoloc.stages import config_mode

    clip = load_clip(golden_clip)
    made: dict = {}
    out = {}
    for name, cfg in G.configs().items():
        key = (cfg.hands, config_mode(clip, cfg), cfg.depth_model, cfg.track_hand)
        if key not in made:
            made[key] = track_for(clip, cfg, use_cache=False)
        out[name] = made[key]
    return out


@pytest.mark.parametrize("name", sorted(G.configs()))
def test_golden_decisions_survive_perturbed_speeds(golden_clip, golden_tracks, tmp_path, monkeypatch, name):
    cfg = G.configs()[name]
    monkeypatch.setenv("EGOLOC_CACHE", str(tmp_path / "cache"))
    track = copy.deepcopy(golden_tracks[name])
    base = locate_clip(golden_clip, tmp_path / "a", cfg, track=track)
    monkeypatch.setenv("EGOLOC_CACHE", str(tmp_path / "cache2"))
    moved = locate_clip(golden_clip, tmp_path / "b", cfg, track=_perturbed_speeds(track, 1))
    assert G.decisions(moved) == G.decisions(base)


def test_golden_decisions_survive_perturbed_poses(golden_clip, golden_tracks, tmp_path, monkeypatch):
    """Every hand position (the camera poses applied to the hand) nudged by 1e-9 relative before
    the speed is taken: the track is recomputed, the decisions are the same."""
    import egoloc.motion.pipeline as P

    cfg = G.configs()["heuristic"]
    monkeypatch.setenv("EGOLOC_CACHE", str(tmp_path / "cache"))
    clip = load_clip(golden_clip)
    base = locate_clip(golden_clip, tmp_path / "a", cfg, track=copy.deepcopy(golden_tracks["heuristic"]))
    real = P.scene_speed
    monkeypatch.setattr(P, "scene_speed", lambda world, *a, **k: real(_jitter(world, 2), *a, **k))
    moved_track = track_for(clip, cfg, use_cache=False)
    monkeypatch.setenv("EGOLOC_CACHE", str(tmp_path / "cache2"))
    moved = locate_clip(golden_clip, tmp_path / "b", cfg, track=moved_track)
    assert G.decisions(moved) == G.decisions(base)


def test_readme_clips_decisions_survive_perturbed_speeds(demo_clips, tmp_path, monkeypatch):
    """The README's real clips (RGB only: 2D, MediaPipe, the offline judge) under perturbed speeds."""
    cfg = LocateConfig(vlm="heuristic")
    for video in demo_clips:
        clip = load_clip(video)
        monkeypatch.setenv("EGOLOC_CACHE", str(tmp_path / f"cache-{video.stem}"))
        track = track_for(clip, cfg)
        base = locate_clip(clip, None, cfg, track=track)
        moved = locate_clip(clip, None, cfg, track=_perturbed_speeds(track, 3))
        assert G.decisions(moved) == G.decisions(base), video.name
