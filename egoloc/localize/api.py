"""`locate_clip`: one clip in, result.json (docs/formats.md) out, plus the images beside it.

Trials and consensus: trial t draws its anchors from a Generator seeded with
SeedSequence([seed, t]) and asks the VLM with trial index t (the response cache keeps trials
apart). The reported frame of each event is the LOWER MEDIAN of the trials' estimates that
exist (with an even count the smaller of the two middle values), so it is always a frame some
trial actually found; with one trial it is that trial's frame. Because every EgoLoc trial's
separation is after its own contact, the lower median of the separations is after the lower
median of the contacts.

Status: "no_hand" when the track has no hand in any frame (nothing is asked), "error" when the
VLM calls of the contact stage all failed (or separation ones, with no separation), "no_contact"
/ "no_separation" when a stage has nothing to report, else "ok".
"""
from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from .. import __version__
from ..cache import atomic_write_bytes, atomic_write_json
from ..clip import Clip, load_annotation, load_clip
from .session import Session
from .types import EVENTS, LocateConfig, TrialResult

GAMMAS = (0, 1, 2, 3)
_STATS_KEYS = ("questions", "calls", "cache_hits", "failures", "retries", "reasks", "prompt_tokens",
               "completion_tokens", "latency_s", "cost_usd", "connection_failures")


def _strategy(method: str):
    from . import egoloc, greedy, tpivot

    return {"egoloc": egoloc, "egoloc-2d": egoloc, "tpivot": tpivot, "greedy": greedy}[method].run_trial


def resolve_mode(clip: Clip, cfg: LocateConfig) -> str:
    """egoloc-2d always 2d; otherwise cfg.mode, else 3d when the clip has depth + intrinsics."""
    if cfg.method == "egoloc-2d":
        return "2d"
    if cfg.mode:
        return cfg.mode
    if getattr(cfg, "depth_model", None):   # pseudo-depth makes an RGB-only clip a 3d one
        return "3d"
    return "3d" if clip.has_depth else "2d"


def trial_seed(seed: int, trial: int) -> int:
    return int(np.random.SeedSequence([int(seed), int(trial)]).generate_state(1)[0])


def lower_median(values: list[int]) -> int | None:
    v = sorted(int(x) for x in values if x is not None)
    return v[(len(v) - 1) // 2] if v else None


def make_client(cfg: LocateConfig):
    from ..vlm import VLMClient, default_vlm_spec, make_backend

    return VLMClient(make_backend(cfg.vlm or default_vlm_spec()))


def _stats(client) -> dict:
    try:
        d = client.stats.to_dict()
    except AttributeError:
        return {}
    return {k: d.get(k) for k in _STATS_KEYS if k in d}


def _diff(after: dict, before: dict) -> dict:
    out = {}
    for k, v in after.items():
        b = before.get(k)
        if isinstance(v, (int, float)) and isinstance(b, (int, float)):
            out[k] = round(v - b, 6) if isinstance(v, float) else v - b
        else:
            out[k] = v
    return out


def _grid_truth(trials: list[TrialResult], truth: dict[str, int]) -> dict:
    """Mark every grid with whether it showed the true frame (reporting only: runs after
    localization) and summarise the grid recall."""
    dists: dict[str, list[int]] = {e: [] for e in EVENTS}
    for t in trials:
        for r in t.rounds:
            tf = truth.get(r.event)
            if tf is None or not r.grid_frames:
                continue
            d = int(min(abs(f - tf) for f in r.grid_frames))
            r.grid_distance_to_truth, r.grid_contains_truth = d, d == 0
            dists[r.event].append(d)
    alld = dists["contact"] + dists["separation"]
    out: dict[str, Any] = {"grids": len(alld)}
    for g in GAMMAS:
        key = "exact" if g == 0 else f"within_{g}"
        out[key] = float(np.mean([d <= g for d in alld])) if alld else None
    for e in EVENTS:
        out[e] = float(np.mean([d == 0 for d in dists[e]])) if dists[e] else None
    # first-round grids: the sampling's own ceiling before any feedback
    first = [r.grid_contains_truth for t in trials for r in t.rounds if r.round == 0 and r.grid_contains_truth is not None]
    out["first_round"] = float(np.mean(first)) if first else None
    return out


def _speed_plot(path: Path, speed: np.ndarray, unit: str, trials: list[TrialResult], mu_vel: float,
                found: dict, truth: dict, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..sampling import slow_threshold

    fig, ax = plt.subplots(figsize=(9, 3.2), dpi=100)
    x = np.arange(len(speed))
    ax.plot(x, speed, color="#345", lw=1.2, label=f"hand speed ({unit})")
    thr = slow_threshold(speed, mu_vel)
    if np.isfinite(thr):
        ax.axhline(thr, color="#999", ls=":", lw=1, label=f"slowest {int(mu_vel * 100)} %")
    kf, an, ans = set(), set(), set()
    for t in trials:
        for r in t.rounds:
            kf.update(r.strategy.get("keyframes", []))
            if r.strategy.get("anchor") is not None:
                an.add(r.strategy["anchor"])
            if r.answer_frame is not None:
                ans.add(r.answer_frame)

    def pts(fs):
        fs = sorted(f for f in fs if 0 <= f < len(speed))
        return fs, [speed[f] if np.isfinite(speed[f]) else np.nan for f in fs]

    for fs, style in ((kf, dict(marker="o", color="#1b57b5", label="keyframes", s=22)),
                      (an, dict(marker="^", color="#b26a00", label="anchors", s=40)),
                      (ans, dict(marker="x", color="#b3261e", label="answers", s=40))):
        if fs:
            ax.scatter(*pts(fs), zorder=3, **style)
    for ev, col in (("contact", "#1f7a3a"), ("separation", "#7a1f6e")):
        if found.get(ev) is not None:
            ax.axvline(found[ev], color=col, lw=1.6, label=f"found {ev}")
        if truth.get(ev) is not None:
            ax.axvline(truth[ev], color=col, lw=1, ls="--", label=f"true {ev}")
    ax.set_xlabel("frame")
    ax.set_ylabel(unit)
    from ..motion.plot import printable

    ax.set_title(printable(title), fontsize=10)
    ax.legend(fontsize=7, ncol=3, loc="upper right")
    fig.tight_layout()
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())


def locate_clip(clip_or_path: Clip | str | os.PathLike, out_dir: Path | str | None, cfg: LocateConfig | None = None,
                client=None, *, track=None, track_s: float | None = None) -> dict:
    """Localize contact and separation in one clip; returns the result.json dict and, when
    `out_dir` is given, writes it there atomically with grids/, frames/ and speed.png beside it.

    `client` (an egoloc.vlm.VLMClient) may be shared across clips (batches): the calls, tokens
    and cost reported here are this clip's share. `track` skips the (cached) motion stage;
    `track_s` is then the seconds the caller spent making it (timings, the report)."""
    cfg = cfg or LocateConfig()
    cfg.validate()
    t0 = time.perf_counter()
    clip = clip_or_path if isinstance(clip_or_path, Clip) else load_clip(clip_or_path)
    out = Path(out_dir) if out_dir is not None else None
    mode = resolve_mode(clip, cfg)
    if getattr(cfg, "depth_model", None):   # the judge sees the pseudo-depth the track used (cached PNGs)
        from ..motion.pseudodepth import with_pseudo_depth

        clip = with_pseudo_depth(clip, cfg.depth_model)
    if track is None:
        from ..motion import compute_track

        track = compute_track(clip, hands=cfg.hands, mode=mode,
                              **({"hand": cfg.track_hand} if cfg.track_hand != "auto" else {}))
    t0 -= float(track_s or 0.0)   # the caller's tracking time counts in track_s and total_s
    t_track = time.perf_counter() - t0
    if client is None:
        client = make_client(cfg)
    from ..vlm.base import ClipContext

    client.bind(ClipContext(clip, track, out_dir=out, questions=cfg.question_budget()))
    before = _stats(client)
    describe = client.describe() if hasattr(client, "describe") else {}
    spec = cfg.vlm or describe.get("spec") or describe.get("backend") or "?"
    warnings: list[str] = list(getattr(clip, "warnings", []))

    ss = Session(clip, track, client, cfg, out)
    trials: list[TrialResult] = []
    found_all: dict | None = None
    hand = bool(np.asarray(track.hand_detected).any()) and getattr(track, "status", "ok") != "no_hand"
    if not hand:
        status = "no_hand"
        warnings.append("no hand was detected in any frame: nothing was asked")
    elif cfg.finds_all:
        from . import interactions as I

        found_all = I.run_published(ss, cfg) if cfg.method == I.PUBLISHED else I.run_all(ss, cfg)
        status = "ok"
    else:
        hint = long_clip_hint(clip, track)
        if hint:
            warnings.append(hint)
        if not np.isfinite(np.asarray(track.speed, dtype=np.float64)).any():
            warnings.append(f"no hand speed is known (track status {getattr(track, 'status', '?')}): "
                            "keyframes are drawn uniformly and the speed discriminator says no")
        run = _strategy(cfg.method)
        for t in range(int(cfg.trials)):
            trials.append(ss.to_clip_frames(run(ss, t, trial_seed(cfg.seed, t))))
        status = "ok"
    t_loc = time.perf_counter() - t0 - t_track

    contact = lower_median([t.contact.frame for t in trials])
    separation = lower_median([t.separation.frame for t in trials])
    if found_all is not None:
        inter = found_all["interactions"]
        contact = inter[0]["contact_frame"] if inter else None
        separation = inter[0]["separation_frame"] if inter else None
        if not inter:
            failed = [e for e in found_all["events"] if e["status"] == "error"]
            status = "error" if failed or found_all.get("gave_up") else "no_contact"
        if found_all.get("gave_up"):
            warnings.append(f"gave up after {ss.calls} questions: too many failed VLM calls")
    elif status == "ok":
        if contact is None:
            status = "error" if any(t.contact.status == "error" for t in trials) else "no_contact"
        elif separation is None:
            status = "error" if any(t.separation.status == "error" for t in trials) else "no_separation"
    for t in trials:
        for ev in (t.contact, t.separation):
            if ev.note and ev.status != "ok":
                warnings.append(f"trial {t.trial}: {ev.note}")

    ann = load_annotation(clip)   # reporting only: everything above is already decided
    truth = {k: v for k, v in (("contact", ann.contact_frame), ("separation", ann.separation_frame))
             if v is not None} if ann else {}
    grid_recall = _grid_truth(trials, truth) if truth else None

    found = {"contact": contact, "separation": separation}
    frame_images: dict[str, str] = {}
    speed = np.asarray(track.speed, dtype=np.float64)
    if out is not None and cfg.save_artifacts:
        from .. import grid as G

        # each found frame and the frame before it: the pair a reader checks the event against
        shown: dict[str, int] = {}
        for ev, f in found.items():
            if f is not None:
                shown[ev] = f
                if f > 0:
                    shown[f"{ev}_before"] = f - 1
        if found_all is not None:
            _event_images(clip, out, found_all)
        if shown:
            imgs = clip.read_frames(sorted(set(shown.values())))
            for key, f in shown.items():
                rel = f"frames/{key}_{f:06d}.png"
                atomic_write_bytes(out / rel, G.encode_png(imgs[f]))
                frame_images[key] = rel
        _speed_plot(out / "speed.png", speed, track.speed_unit, trials, cfg.mu_vel, found, truth,
                    f"{clip.name}: {cfg.method}, {spec}")

    stats = _diff(_stats(client), before)
    from ..vlm.accounting import images_cost
    from ..vlm.prompts import prompt_hash

    cost = images_cost(ss.image_sizes)        # every question's image, whichever method asked it
    fps = float(clip.fps)
    res: dict[str, Any] = {
        "clip": clip.name, "clip_path": str(clip.path) if getattr(clip, "path", None) else None,
        "method": cfg.method, "vlm": spec,
        "simulated": bool(getattr(client, "simulated", False)),
        "status": status,
        "contact_frame": contact, "separation_frame": separation,
        # the colour file of each reported frame (image folders; null for a video)
        "contact_file": clip.frame_name(contact), "separation_file": clip.frame_name(separation),
        "contact_time_s": clip.time_of(contact),        # presentation timestamps (docs/formats.md §3)
        "separation_time_s": clip.time_of(separation),
        "fps": fps, "num_frames": int(clip.num_frames),
        "vlm_calls": ss.calls,
        "prompt_tokens": stats.get("prompt_tokens"), "completion_tokens": stats.get("completion_tokens"),
        "trials": found_all["trials"] if found_all is not None else
                  [{**t.to_dict(), "contact_file": clip.frame_name(t.contact.frame),
                    "separation_file": clip.frame_name(t.separation.frame)} for t in trials],
        "provenance": {
            "egoloc_version": __version__, "method": cfg.method, "vlm": describe, "mode": mode,
            "params": {**cfg.to_dict(), "vlm": spec, "mode": mode},
            "seed": cfg.seed, "trial_seeds": [t.seed for t in trials],
            "consensus": "lower median of the trials' estimates",
            "prompts": {"object": cfg.object, "hash": prompt_hash(cfg.object)},
            "distinct_pictures": ss.num_frames,
                        "track": {"mode": track.mode, "speed_unit": track.speed_unit, "params": getattr(track, "params", {}),
                      "hand": (getattr(track, "diagnostics", None) or {}).get("hand")},
        },
        "mode": mode,
        "calls": {"localizer": ss.tile_calls, "discriminator": ss.state_calls, "total": ss.calls},
        "vlm_stats": stats, "cost_usd": stats.get("cost_usd"),
        "cost": cost,
        "latency_s": stats.get("latency_s"),
        "grid_recall": grid_recall,
        "timings": {"track_s": round(t_track, 4), "localize_s": round(t_loc, 4),
                    "total_s": round(time.perf_counter() - t0, 4)},
        "speed": [None if not np.isfinite(v) else float(v) for v in speed],
        "speed_unit": track.speed_unit,
        "frame_images": frame_images,
        "speed_plot": "speed.png" if frame_images or (out is not None and cfg.save_artifacts) else None,
        "warnings": warnings,
    }
    if truth:
        res["ground_truth"] = {"contact_frame": truth["contact"], "separation_frame": truth["separation"],
                               "note": "read after localization, for reporting only"}
    if found_all is not None:
        res["interactions"] = found_all["interactions"]
        res["events"] = found_all["events"]
        res["brackets"] = found_all["brackets"]
        res["hands"] = found_all["hands"]
        res["hand_speed"] = {h: [None if not np.isfinite(v) else float(v) for v in sp]
                             for h, sp, _ in _hand_speeds(track)}
        if ann is not None and ann.all_interactions():
            res["ground_truth"] = {**res.get("ground_truth", {}), "interactions": [
                {"hand": i.hand, "contact_frame": i.contact_frame, "separation_frame": i.separation_frame}
                for i in ann.all_interactions()], "note": "read after localization, for reporting only"}
        if out is not None:
            from .outputs import write_interactions_csv

            write_interactions_csv(out / "interactions.csv", [res])
    if out is not None:
        atomic_write_json(out / "result.json", res)
    return res


def _hand_speeds(track):
    from .interactions import hand_curves

    return hand_curves(track)


def _event_images(clip: Clip, out: Path, found: dict) -> None:
    """frames/<hand>_<event>_<frame>.png for every event found (the report shows them)."""
    from .. import grid as G

    frames = sorted({e["frame"] for e in found["events"] if e.get("frame") is not None})
    for chunk in range(0, len(frames), 64):       # bounded memory on long recordings
        imgs = clip.read_frames(frames[chunk:chunk + 64])
        for e in found["events"]:
            f = e.get("frame")
            if f in imgs:
                rel = f"frames/{e['hand'] or 'hand'}_{e['event']}_{f:06d}.png"
                atomic_write_bytes(out / rel, G.encode_png(imgs[f]))
                e["image"] = rel
    for it in found["interactions"]:
        for name, ev in (it.get("events") or {}).items():
            match = next((e for e in found["events"] if e["hand"] == ev["hand"] and e["event"] == ev["event"]
                          and e["frame"] == ev["frame"]), None)
            if match and match.get("image"):
                ev["image"] = match["image"]


#: `--interactions one` on a recording longer than this suggests `--interactions all`
LONG_CLIP_S = 20.0


def long_clip_hint(clip: Clip, track) -> str | None:
    """A warning when a one-interaction run is given a recording that looks like it holds several:
    longer than LONG_CLIP_S, or with more slow valleys between movements than one reach, carry and
    withdrawal make (four or more, spread over more than 6 s)."""
    from .candidates import valleys

    fps = float(clip.fps) or 1.0
    dur = float(clip.num_frames) / fps
    v = [(a + b) / 2 / fps for a, b in valleys(np.asarray(track.speed, dtype=np.float64), fps) if b - a >= 0.3 * fps]
    if dur > LONG_CLIP_S or (len(v) >= 4 and v[-1] - v[0] > 6.0):
        why = f"{dur:.0f} s long" if dur > LONG_CLIP_S else f"{len(v)} slow valleys far apart"
        return (f"this recording is {why}: --interactions one finds a single contact and separation; "
                "use --interactions all to find every interaction")
    return None
