"""EgoLoc's fast sampling (`--sampling fast`, not in the paper): two questions per event
(`LocateConfig.fast_calls_per_event`), a third only when those two disagree
(`fast_tiebreak`), every grid a 3x3 of distinct pictures.

Why: every question is a paid, slow high-detail VLM call. A 3x3 grid can resolve 9 candidate
frames at once, so a first grid whose tiles are at most 9 frames apart, followed by one grid of
the consecutive frames between the two tiles that bracket the answer, pins the event to the
frame in two questions -- the search T-PIVOT spreads over four halvings, done in two steps.

Per event (the same stage segments as the other samplings: contact in the first half of the
hand's active span, separation after the contact's own low-speed valley; `egoloc.run_trial`):

1. the first grid (no VLM needed to place it): 9 tiles at the centres of 9 equal cells of the
   keyframe segment when it is at most `9 * 9` frames long (every gap <= 9 frames, and a
   gap of a ninth of the segment, not an eighth: the refinement's bracket is what a noisy
   observer answers early in, see below); a longer segment
   gets 9 tiles 9 frames apart centred on the speed prior -- an anchor drawn from the segment's
   slowest frames and moved to the edge of its slow run (contact: the run's first frame, the hand
   decelerates into the touch; separation: its last);
2. the answer (the first tile showing the after-event state) brackets the event:
   - tile i > 1: the event is in (tile i-1, tile i]; the second grid shows those frames
     consecutively, padded to 9 with the frames after them and, when pictures are at least
     `fast_pad_interval_s` apart (low picture rates), with as many before them (a first answer
     one tile late is still inside it). At high rates the one frame before them is tile i-1
     itself, re-shown (see 4). Why no more before at high rates: the answer is the first
     tile that looks like the after state, so one misread frame shortly before the event makes
     it premature (a late answer needs every frame from the event on misread), and each frame
     shown within the observer's confusion (a few frames at 30 FPS, about none at 5 FPS) is
     one more chance of that;
   - tile 1: the event is at or before the first tile; the second grid ends there;
   - "-1": the event is after the last tile; the second grid starts after it;
   (for these two, spaced a third of the first grid's gap apart, at least 1);
   - tile 1 or "-1" with fewer than 9 frames left outside the grid: the second grid shows the
     consecutive frames at that edge of the search, the tile included (a confirmation: one
     answer never decides an event while the budget allows a second);
   - a first grid that was already consecutive gets a second look centred on its answer;
3. the second answer is the estimate ("-1": the frame after its last tile); a failed question
   keeps the previous estimate, a failed first question is asked once more;
4. only when the second answer contradicts the first (`_doubt`: after a consecutive first grid,
   answers more than a frame apart; after a bracket, "-1", or a tile more than
   `fast_doubt_s` seconds outside the bracket, or -- at high rates, on a bracket at least
   `fast_recheck_s` long -- the re-shown tile i-1, read as before in the first grid, now read
   as after) one more grid settles it (around the second answer; after the refinement; between
   the two answers; 9 consecutive frames from 2 before the re-shown tile) and its answer is the
   estimate. The re-shown tile read both ways is the refinement's tile-1 answer made visible as
   a contradiction: either the first grid misread it (the event is before the bracket, every
   refinement answer late) or the refinement misread it (a premature answer); a short bracket
   keeps either within a few frames of the event, so only long ones are looked at again. Why:
   one careless answer (a random tile) otherwise decides the event, and a contradiction is the
   one sign of it that costs nothing to see. The slack is a time, not a frame count: an
   observer's confusion near the event spans about the same time at any frame rate, so at
   30 FPS an answer a few frames outside the bracket is a near miss, at 5 FPS a careless one.
   A "-1" first answer followed by the frame right after the first grid's last tile (the second
   grid's tile 1) is doubt too (that tile misread, or the event exactly there): 9 consecutive
   frames centred on the last tile decide.
   A third grid that could only repeat the second's pictures (a contradiction at the clip's end:
   slid inside the clip onto the same frames, it would get the same reading) is replaced by one
   state question on the contested frame, the earlier answer's (`_state_tiebreak`).

No other state (discriminator) question is asked: a grid of consecutive frames already shows the
before and after states side by side. Tiles are sent at the smallest legible size
(grid.min_tile_width), and the tile count stays 9 (the limits a real model can read).
"""
from __future__ import annotations

import numpy as np

from .. import sampling as S
from .session import Session
from .records import EventResult, Round, final_result

GRID = 3                      # the fast sampling's grid is GRID x GRID
K = GRID * GRID
MAX_GAP = K                   # a refinement grid of K consecutive frames resolves a gap of K
RECHECK_BEFORE = 2            # frames before the re-shown tile in the re-check grid (the rest after it)


def edge_anchor(ss: Session, event: str, frame: int, bounds: tuple[int, int]) -> int:
    """Adaptive sampling: the keyframe moved to the edge of the run of slow frames that holds
    it -- the first frame of the run for contact (the hand decelerates into the touch and then
    holds still), the last frame for separation (the hand is still until it lets go)."""
    cfg, speed = ss.cfg, ss.speed
    mode = str(cfg.anchor_edge)
    if mode == "none":
        return int(frame)
    v = float(speed[frame])
    if mode == "clip":
        thr = S.slow_threshold(speed, cfg.mu_vel)
    elif mode.startswith("rel:"):
        thr = float(mode[4:]) * v
    else:
        raise ValueError(f"anchor_edge must be none, clip or rel:F (got {mode!r})")
    if np.isfinite(v):
        thr = max(thr, v) if np.isfinite(thr) else v
    gap = int(round(float(cfg.edge_gap_s) * float(ss.fps)))
    side = "start" if event == "contact" else "end"
    return S.slow_run_edge(speed, frame, thr, side, bounds[0], bounds[1], gap)


def first_grid(lo: int, hi: int, prior: int, bounds: tuple[int, int], k: int = K) -> list[int]:
    """The first grid's pictures: `k` cell centres of ``[lo, hi)`` when no two are more than
    `MAX_GAP` apart, else `k` frames `MAX_GAP` apart centred on `prior`, inside `bounds`."""
    lo, hi = int(lo), int(hi)
    if hi - lo <= k * MAX_GAP:
        return cell_centres(lo, hi, k)
    return S.strided_frames(prior, k, MAX_GAP, bounds[0], bounds[1])


def cell_centres(lo: int, hi: int, k: int = K) -> list[int]:
    """`k` frames at the centres of `k` equal cells of ``[lo, hi)`` (all of it when shorter).
    Why not both ends: a tile on the segment's edge brackets half a gap that an event is seldom
    in (the segment is cut around the event), and the gaps between tiles are what the second
    grid has to show; centres make them the segment's length over `k`, not over `k - 1`."""
    lo, hi = int(lo), int(hi)
    if hi - lo <= k:
        return list(range(lo, hi))
    step = (hi - lo) / k
    return sorted({int(lo + np.floor((i + 0.5) * step)) for i in range(k)})


def bracket_grid(prev: int, cur: int, bounds: tuple[int, int], k: int = K, pad_before: bool = True,
                 before: int | None = None) -> list[int]:
    """`k` consecutive pictures holding every frame of (prev, cur], the rest split between the
    frames before and after them (`pad_before=False`: all after; `before`: at most that many
    before, the rest after), slid inside `bounds`."""
    cand = max(1, int(cur) - int(prev))
    extra = max(0, k - cand)
    lead = min(extra, max(0, int(before))) if before is not None else (extra // 2 if pad_before else 0)
    start = int(prev) + 1 - lead
    start = max(bounds[0], min(start, bounds[1] - k))
    return list(range(max(bounds[0], start), min(bounds[1], max(bounds[0], start) + k)))


def outside_grid(edge: int, gap: int, side: str, bounds: tuple[int, int], k: int = K) -> list[int]:
    """`k` pictures ending at (`side="before"`) or starting after (`"after"`) `edge`, spaced a
    third of `gap` apart (at least 1), inside `bounds`."""
    step = max(1, int(gap) // 3)
    if side == "before":
        return S.strided_frames(edge, k, step, bounds[0], min(bounds[1], edge + 1), before=k - 1)
    return S.strided_frames(edge + 1, k, step, min(bounds[1] - 1, edge + 1), bounds[1], before=0)


def _prior(ss: Session, event: str, lo: int, hi: int, bounds: tuple[int, int],
           rng: np.random.Generator) -> tuple[S.Keyframes, int, int]:

    kf = S.keyframes(ss.speed, lo, hi, ss.cfg.n_key)
    key = S.draw_anchor(kf, rng)
    return kf, key, edge_anchor(ss, event, key, bounds)


def _doubt(rnd: Round, frames: list[int], first: dict, cf=int) -> str | None:
    """Why the second answer contradicts the first (None when it does not): after a consecutive
    first grid, the two answers more than one frame apart; after a bracket (prev, cur], "-1"
    (every frame of the refinement, the whole bracket included, is before the event) or a tile
    more than `first["slack"]` frames outside it (`fast_doubt_s` at the picture rate, at least
    one frame); after a first grid read as before throughout ("-1"), the frame right after its
    last tile (the second grid's first: the two answers agree only if the event is exactly
    there; a later tile of the second grid agrees with "-1"); `cf` names a picture by its clip
    frame in the reason. An answer just before the bracket is not taken as doubt: an observer
    unsure near the event answers early more often than late, so looking earlier still would
    mostly move a good answer away."""
    if not rnd.answer_ok:
        return None
    last = first.get("after")
    if last is not None and rnd.answer_frame == last + 1:
        return f"{cf(rnd.answer_frame)}, the frame after a grid read as before the event throughout"
    e1 = first.get("estimate")
    if e1 is None:
        return None
    if first["consecutive"]:
        if rnd.answer_frame is None:
            return "none after a tile answer"
        return f"{cf(rnd.answer_frame)} vs {cf(e1)}" if abs(rnd.answer_frame - e1) > 1 else None
    if rnd.answer_none:
        return "none: the event is after the refinement"
    prev, cur = first.get("bracket") or (None, None)
    f, slack = rnd.answer_frame, first.get("slack", 1)
    if prev is not None and f is not None and (f <= prev - slack or f > cur + slack):
        return f"{cf(f)} outside the bracket ({cf(prev)}, {cf(cur)}]"
    if prev is not None and f == prev and first.get("recheck") and cur - prev >= first["recheck"]:
        return f"{cf(f)}, read as before the event in the first grid, now as after it"
    return None


def _tiebreak_grid(rnd: Round, frames: list[int], first: dict, bounds: tuple[int, int]) -> list[int]:
    """The third grid: around the second answer (consecutive case), or after the refinement,
    spaced half the first grid's gap."""
    prev = (first.get("bracket") or (None,))[0]
    if prev is not None and rnd.answer_frame == prev and not first["consecutive"]:
        # the re-shown tile read both ways: consecutive frames from just before it, mostly after
        return S.strided_frames(prev, K, 1, bounds[0], bounds[1], before=RECHECK_BEFORE)
    after = first.get("after")
    if after is not None and rnd.answer_frame == after + 1 and not first["consecutive"]:
        # "-1", then the very next frame: the first grid's last tiles were misread (a "-1" needs
        # every tile after the event read as before, so the event is a few frames before the last
        # one), or the event is right after them: the consecutive frames centred on that tile
        return S.strided_frames(after, K, 1, bounds[0], bounds[1], before=K // 2)
    if first["consecutive"]:
        if rnd.answer_frame is not None:
            return S.strided_frames(rnd.answer_frame, K, 1, bounds[0], bounds[1], before=K // 2)
        return S.strided_frames(frames[-1] + 1, K, 1, bounds[0], bounds[1], before=0)
    if rnd.answer_frame is not None and first.get("bracket"):   # between the two answers
        prev, cur = first["bracket"]
        mid = (rnd.answer_frame + (prev + 1 + cur) / 2) / 2
        return S.strided_frames(int(round(mid)), K, 1, bounds[0], bounds[1], before=K // 2)
    step = max(2, first["gap"] // 2) * 3              # outside_grid spaces a third of this
    return outside_grid(frames[-1], step, "after", bounds)


def _state_tiebreak(ss: Session, event: str, rnd: Round, first_answer: int, trial: int, cf, doubt: str) -> int:
    """Two answers that disagree, and no grid left that shows a frame not yet read: one state
    question on the earlier answer's frame, the earliest frame one answer reads as after the
    event and the other as before it. After -> the earlier answer, before -> the later one, no
    usable answer -> the second answer, as without a tie-break."""
    a2 = int(rnd.answer_frame)
    early, late = sorted((int(first_answer), a2))
    rnd.vlm_verdict, rnd.vlm_raw = ss.ask_state(event, early, trial, rnd)
    if rnd.vlm_verdict is None:
        est, said = a2, "no usable answer: the second answer kept"
    else:
        est = early if rnd.vlm_verdict else late
        said = "after" if rnd.vlm_verdict else "before"
    rnd.accepted = True
    rnd.outcome = f"answers disagree: {doubt}; no new frame to show: the state at {cf(early)} read as {said}"
    if rnd.vlm_verdict is not None:
        rnd.outcome += f" -> {cf(est)}"
    rnd.estimate_source = "state question on the contested frame"
    return est


def _estimate(rnd: Round, frames: list[int], bounds: tuple[int, int], fallback: int) -> int:
    if rnd.answer_frame is not None:
        return rnd.answer_frame
    if rnd.answer_none:
        rnd.estimate_source = "after grid: none"
        return min(frames[-1] + 1, bounds[1] - 1)
    rnd.estimate_source = "previous estimate: error"
    return fallback


def localize_event(ss: Session, event: str, seg: tuple[int, int], bounds: tuple[int, int],
                   trial: int, rng: np.random.Generator) -> EventResult:
    """One event with at most `fast_calls_per_event` questions (module docstring)."""
    lo, hi = seg
    b0, b1 = bounds
    cf = ss.clip_frame                                   # records name clip frames, not picture indices
    pad_before = ss.fps > 0 and 1.0 / ss.fps >= float(ss.cfg.fast_pad_interval_s)
    # at high rates the refinement re-shows the first grid's tile before the bracket (and no other
    # frame before it): a tile read as before and then as after is a contradiction worth a look
    recheck_s = float(ss.cfg.fast_recheck_s)
    recheck = 0 if pad_before or recheck_s <= 0 else max(1, int(round(recheck_s * ss.fps)))
    if hi <= lo or b1 <= b0:
        return EventResult(event, None, [], status="empty", note=f"{event}: nothing to search in frames [{lo}, {hi})")
    budget = max(1, int(ss.cfg.fast_calls_per_event)) if ss.cfg.feedback else 1
    kf, key, prior = _prior(ss, event, lo, hi, bounds, rng)
    frames = first_grid(lo, hi, prior, bounds)
    strat = {"keyframes": list(kf.frames), "keyframe_segment": [kf.lo, kf.hi], "keyframe_fallback": kf.fallback,
             "anchor": key, "edge_anchor": prior, "sampling": "first grid: the segment"
             if hi - lo <= K * MAX_GAP else "first grid: around the speed prior"}
    rounds: list[Round] = []
    est: int | None = None
    tiebreak = bool(ss.cfg.fast_tiebreak) and budget >= 2
    first: dict = {}                                     # what the first answer said
    for r in range(budget + (1 if tiebreak else 0)):
        gaps = np.diff(frames)
        gap = int(gaps.max()) if gaps.size else 1        # a one-tile grid has no gap
        rnd = Round(event=event, round=r, grid_frames=list(frames),
                    strategy={**strat, "stride": gap})
        ss.ask_tile(event, frames, trial, rnd)
        rounds.append(rnd)
        fallback = est if est is not None else min(max(prior, b0), b1 - 1)
        if est is None and not rnd.answer_ok:
            rnd.estimate_source = "anchor: error"
        est = _estimate(rnd, frames, bounds, fallback)
        rnd.place(est, ss.speed)
        if r == 0:
            first = {"consecutive": gap <= 1, "estimate": rnd.answer_frame, "gap": gap, "recheck": recheck,
                     "slack": max(1, int(round(float(ss.cfg.fast_doubt_s) * ss.fps)))}
        nxt, why = None, ""
        if r >= budget - 1:
            doubt = _doubt(rnd, frames, first, cf) if tiebreak and r == budget - 1 else None
            if doubt is None:
                rnd.outcome = "final" if budget > 1 else "no feedback"
                break
            nxt, why = _tiebreak_grid(rnd, frames, first, bounds), f"answers disagree: {doubt}"
            if not set(nxt) - set(frames) and rnd.answer_frame is not None and first.get("estimate") is not None:
                # the grid could only repeat pictures already read: the frame the two answers read
                # differently is looked at on its own instead
                est = _state_tiebreak(ss, event, rnd, first["estimate"], trial, cf, doubt)
                rnd.place(est, ss.speed)
                break
        elif not rnd.answer_ok:
            if r == 0:
                nxt, why = list(frames), "the first question failed: asked once more"
        elif gap <= 1:
            if rnd.answer_frame is not None:             # consecutive already: a second look centred on it
                nxt = S.strided_frames(rnd.answer_frame, K, 1, b0, b1, before=K // 2)
                why = f"consecutive frames centred on {cf(rnd.answer_frame)}"
            elif frames[-1] + 1 < b1:
                nxt = S.strided_frames(frames[-1] + 1, K, 1, b0, b1, before=0)
                why = f"frames after {cf(frames[-1])} (none)"
        elif rnd.answer_frame is not None:
            i = frames.index(rnd.answer_frame)
            if i > 0:
                nxt = bracket_grid(frames[i - 1], frames[i], bounds, pad_before=pad_before,
                                   before=None if pad_before else int(recheck > 0))
                why = f"consecutive frames between tiles {i} and {i + 1}"
                first["bracket"] = (frames[i - 1], frames[i])
            elif frames[0] - b0 >= K:
                nxt = outside_grid(frames[0], gap, "before", bounds)
                why = f"frames ending at {cf(frames[0])} (tile 1)"
            else:                                        # fewer than K frames before tile 1
                nxt = bracket_grid(b0 - 1, frames[0], bounds, pad_before=False)
                why = f"consecutive frames from {cf(b0)} (tile 1, the search's start): confirm"
        elif b1 - 1 - frames[-1] >= K:                   # "-1": the event is after every tile
            nxt = outside_grid(frames[-1], gap, "after", bounds)
            why = f"frames after {cf(frames[-1])} (none)"
            first["after"] = frames[-1]
        elif frames[-1] + 1 < b1:                        # fewer than K frames after the last tile
            nxt = bracket_grid(frames[-1], b1 - 1, bounds, pad_before=False)
            why = f"consecutive frames up to {cf(b1 - 1)} (none, the search's end): confirm"
            first["after"] = frames[-1]
        elif len(frames) > 1:                            # "-1" with nothing after the last tile
            nxt = bracket_grid(frames[-2], frames[-1], bounds)
            why = f"consecutive frames up to {cf(frames[-1])} (none, nothing after it): confirm"
        if nxt is None or (nxt == frames and rnd.answer_ok):
            rnd.accepted, rnd.outcome = True, "accepted"
            break
        rnd.accepted, rnd.outcome = False, why
        frames = nxt
        strat = {**strat, "sampling": why, "edge_anchor": None}
    return final_result(event, rounds, b1)
