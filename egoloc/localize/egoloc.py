"""EgoLoc (paper Sec. III-B..F): self-adaptive sampling -> one-step VLM localizer on the
numbered grid -> closed-loop feedback, first for contact, then for separation in the segment
after the contact. EgoLoc-2D is this same strategy on the image-plane (2D) speed curve.

Two of the samplings chosen by `LocateConfig.sampling` (CLI `--sampling`; the third and default,
"fast", is egoloc.localize.fast), both recorded in result.json (provenance params, and per
round: keyframes, anchor, grid, stride, reason):

``sampling="adaptive"`` (not in the paper). Why: at 30 FPS the hand stands still
for 5-15 frames right after the touch (grasp) and right before the release (settle) and its
speed is noisy there, so the slowest frames sit a few frames to 1 s away from the event; four
consecutive frames around one of them rarely contain it, and the paper's feedback can only move
later or to slower frames, never earlier. Per event, at most `max_calls_per_event` (4, T-PIVOT's
count per event) questions:

1. keyframes as in the paper (the N_key slowest frames of the same segments; `keyframe_gap_s`
   > 0 makes them distinct valleys, `sampling.valley_keyframes`); the anchor drawn uniformly,
   then moved to the edge of its slow run (`anchor_edge`: contact -> the run's first frame, the
   hand decelerates into the touch; separation -> its last frame; "slow" = the speed
   discriminator's slowest-mu_vel threshold, "rel:F" = F x the keyframe's speed);
2. the first grid: N_adj^2 frames spaced `sampling.grid_stride` apart, so that it spans about
   `grid_span_s` (0.4 s) at any frame rate (stride 4 at 30 FPS with 2x2, 1 at 5 FPS = the paper's
   consecutive frames), the anchor at the paper's tile position;
3. after each answer (the localizer answers the first tile showing the event's after-state):
   - a tile i > 1 of a strided grid: the event lies between tiles i-1 and i; with `refine` the
     next grid shows those frames consecutively (then the tile is exact for a perfect observer);
   - tile 1 (the state is already visible at the first frame shown) with `boundary_feedback`:
     the next grid, same stride, ends at the estimate (the event may precede the grid);
   - "-1" (no tile fits) with `boundary_feedback`: the next grid starts after the last tile; no
     discriminator question is spent, the answer already says the event is later;
   - the VLM discriminator is asked at a tile estimate while at least one more localizer call is
     left: "no" -> the next grid starts after the estimate (the paper's rule);
   - the speed discriminator only with `adaptive_speed_check` (off: on the synthetic sets the
     hand is NOT among the slowest frames at 34 of 40 true events at 30 FPS, so a speed "no"
     mostly moves a right answer away).
   A consecutive-frame tile i > 1 (or nothing new left to show) is accepted. The estimate of the
   last localization is the result; "-1" as the last answer -> the frame after the grid (no
   frame, status "none" with a warning, when the grid already ends at the clip's end); a failed
   first call -> the (edge) anchor, a failed later call -> the previous round's estimate; an
   event whose localizer calls all failed has no result (status "error"), as below.

``sampling="paper"``, the paper's method as written:

1. keyframes: the N_key slowest frames of the stage segment (contact: first half of the clip;
   separation: after the contact, starting where the hand has left the contact's own low-speed
   valley, `sampling.past_contact_valley`; `skip_contact_valley=False` uses every frame after
   the contact as the paper states it). With `trim_rest` (default) keyframes are also kept
   inside the hand's active span (`sampling.active_span`: between its first and last movement
   faster than the clip's median speed), so a hand resting before it reaches out or after it
   withdrew is not mistaken for a contact or a release; anchor drawn uniformly from them; grid = the N_adj^2 frames
   around the anchor (clamped to the clip for contact, to the segment after the contact for
   separation).
2. localizer: the VLM picks a tile -> the round's estimate. Without a tile: "-1" (no tile
   fits: every frame shown is before the event) makes the frame AFTER the last tile the
   estimate (`estimate_source` "after grid: none"; at the end of the range, where no frame
   follows, the event is not found if that is the last answer); a call that failed after the
   client's retries makes the ANCHOR the estimate ("anchor: error"). Either then goes through the feedback like any other estimate.
3. feedback (when enabled and rounds remain):
   - VLM discriminator on the frame at the estimate. "No" (the after-event state is not visible
     yet) -> re-sample keyframes from the segment after the estimate (`sampling.after_segment`).
     A failed discriminator answer is no evidence against the estimate: it goes on to the
     speed check (recorded as vlm_verdict None).
   - speed discriminator: is the speed at the estimate within the slowest mu_vel of the whole
     clip's known speeds? "No" -> re-sample keyframes of the stage segment strictly slower than
     the estimate's speed (excluding the estimate). An unknown speed is "no".
   - both pass (or are switched off) -> accepted, the event is done.
   The estimate of the last localization is the event's result; it is not checked again (the
   paper's single round: check the first estimate, re-localize once, output the second).
   - opt-in `edge_shift` (not in the paper): a visual "yes" at an estimate that is the grid's
     FIRST tile means the event may lie before the grid; the next grid then ends at the
     estimate (anchor = estimate, placed last) instead of passing on to the speed check.
4. If every localizer call of the event failed (errors, not "-1"), the event has no result and
   status "error": an anchor alone is not an answer of the method.
"""
from __future__ import annotations

import numpy as np

from .. import sampling as S
from .fast import edge_anchor
from .session import Session
from .records import EventResult, Round, TrialResult, final_result


def _localize_event(ss: Session, event: str, seg: tuple[int, int], grid_bounds: tuple[int, int],
                    trial: int, rng: np.random.Generator) -> EventResult:
    cfg, speed, n = ss.cfg, ss.speed, ss.num_frames
    lo, hi = seg
    if hi <= lo or grid_bounds[1] <= grid_bounds[0]:
        return EventResult(event, None, [], status="empty", note=f"{event}: nothing to search in frames [{lo}, {hi})")
    max_rounds = 1 + (max(0, int(cfg.feedback_rounds)) if cfg.feedback else 0)
    kf = S.keyframes(speed, lo, hi, cfg.n_key)
    reason = "first round"
    rounds: list[Round] = []
    gb = grid_bounds
    for r in range(max_rounds):
        if not kf.frames:  # re-sampling found no frame to try (e.g. a "no" at the clip's last frame)
            if rounds:
                rounds[-1].outcome += "; nothing left to re-sample: estimate kept"
                break
            return EventResult(event, None, [], status="empty", note=f"{event}: no keyframes in [{lo}, {hi})")
        anchor = S.draw_anchor(kf, rng)
        frames = S.adjacent_frames(anchor, cfg.n_adj, *gb)
        rnd = Round(event=event, round=r, grid_frames=frames,
                    strategy={"keyframes": list(kf.frames), "keyframe_segment": [kf.lo, kf.hi],
                              "keyframe_fallback": kf.fallback, "sampling": reason, "anchor": anchor})
        ss.ask_tile(event, frames, trial, rnd)
        rounds.append(rnd)
        if rnd.answer_frame is not None:
            est = rnd.answer_frame
        elif rnd.answer_none:
            est, rnd.estimate_source = min(frames[-1] + 1, gb[1] - 1), "after grid: none"
        else:
            est, rnd.estimate_source = anchor, "anchor: error"
        rnd.place(est, speed)
        if r == max_rounds - 1:
            rnd.outcome = "final" if r > 0 else "no feedback"
            break
        # closed-loop feedback on this round's estimate
        if cfg.vlm_discriminator:
            rnd.vlm_verdict, rnd.vlm_raw = ss.ask_state(event, est, trial, rnd)
        if rnd.vlm_verdict is False:
            rnd.accepted, rnd.outcome = False, "visual no: re-sample after the estimate"
            kf = S.keyframes(speed, *S.after_segment(est, lo, hi, n), cfg.n_key)
            if est + 1 < grid_bounds[1]:
                gb = (max(grid_bounds[0], est + 1), grid_bounds[1])
            reason = f"after visual no at {est}"
            continue
        if (cfg.edge_shift and rnd.vlm_verdict is True and rnd.answer_tile == 1
                and frames[0] > grid_bounds[0]):
            # not in the paper (opt-in): the state is already visible at the first frame shown,
            # so the event may precede the grid; show the frames that end at the estimate
            rnd.accepted, rnd.outcome = False, "visual yes at tile 1: shift the grid earlier"
            k = cfg.n_adj * cfg.n_adj
            kf = S.Keyframes((est,), max(grid_bounds[0], est - k + 1), est + 1, "edge shift")
            gb = (grid_bounds[0], est + 1)
            reason = f"frames ending at {est}"
            continue
        if cfg.speed_discriminator:
            rnd.speed_verdict = S.is_slow(speed, est, cfg.mu_vel)
        if rnd.speed_verdict is False:
            rnd.accepted, rnd.outcome = False, "speed no: re-sample slower frames"
            kf = S.keyframes(speed, lo, hi, cfg.n_key, slower_than=float(speed[est]), exclude=(est,))
            gb = grid_bounds
            reason = f"slower than {est}"
            continue
        rnd.accepted, rnd.outcome = True, "accepted"
        break
    return final_result(event, rounds, grid_bounds[1])


def _localize_event_adaptive(ss: Session, event: str, seg: tuple[int, int], grid_bounds: tuple[int, int],
                             trial: int, rng: np.random.Generator) -> EventResult:
    cfg, speed = ss.cfg, ss.speed
    lo, hi = seg
    if hi <= lo or grid_bounds[1] <= grid_bounds[0]:
        return EventResult(event, None, [], status="empty", note=f"{event}: nothing to search in frames [{lo}, {hi})")
    fps = float(ss.fps)
    k = cfg.n_adj * cfg.n_adj
    stride = S.grid_stride(fps, k, cfg.grid_span_s)
    gap = max(1, int(round(float(cfg.keyframe_gap_s) * fps)))
    budget = max(1, int(cfg.max_calls_per_event)) if cfg.feedback else 1
    gb0, gb1 = grid_bounds
    L, R = gb0, gb1 - 1                  # the frames the event can still be at (first frame after it)
    kf = S.valley_keyframes(speed, lo, hi, cfg.n_key, min_gap=gap)
    if not kf.frames:
        return EventResult(event, None, [], status="empty", note=f"{event}: no keyframes in [{lo}, {hi})")
    key = S.draw_anchor(kf, rng)
    anchor = edge_anchor(ss, event, key, grid_bounds)
    frames = S.strided_frames(anchor, k, stride, gb0, gb1)
    strat = {"keyframes": list(kf.frames), "keyframe_segment": [kf.lo, kf.hi], "keyframe_fallback": kf.fallback,
             "sampling": "first round", "anchor": key, "edge_anchor": anchor}
    rounds: list[Round] = []
    calls, speed_checked = 0, False
    for r in range(4 * budget):          # bounded: every round costs at least one call
        rnd = Round(event=event, round=r, grid_frames=frames,
                    strategy={**strat, "stride": _stride_of(frames)})
        ss.ask_tile(event, frames, trial, rnd)
        calls += 1
        rounds.append(rnd)
        if rnd.answer_frame is not None:
            est = rnd.answer_frame
        elif rnd.answer_none:
            est, rnd.estimate_source = min(frames[-1] + 1, gb1 - 1), "after grid: none"
        elif rounds[:-1]:               # a later call failed: the previous round's estimate stands
            est, rnd.estimate_source = rounds[-2].estimate, "previous estimate: error"
        else:
            est, rnd.estimate_source = min(max(anchor, gb0), gb1 - 1), "anchor: error"
        rnd.place(est, speed)
        left = budget - calls
        if left <= 0 or not rnd.answer_ok:
            rnd.outcome = "final" if r > 0 else ("no feedback" if budget == 1 else "final")
            break
        nxt, why = None, ""
        if rnd.answer_frame is not None:
            i = frames.index(est)
            verdict = None
            if cfg.vlm_discriminator and left >= 2:
                rnd.vlm_verdict, rnd.vlm_raw = ss.ask_state(event, est, trial, rnd)
                verdict = rnd.vlm_verdict
                calls += 1
            s_cur = _stride_of(frames)
            if verdict is False:
                # the after-event state is not visible at the estimate: the event is later
                L = max(L, est + 1)
                if L > R:                # contradicts an earlier answer: the later side is open again
                    R = gb1 - 1
                if L <= R:
                    nxt = S.strided_frames(L, k, s_cur, L, gb1, before=0)
                    why = f"after visual no at {est}"
                rnd.accepted, rnd.outcome = False, "visual no: look after the estimate"
            else:
                R = min(R, est)
                if i == 0:
                    if cfg.boundary_feedback and est > L:
                        nxt = S.strided_frames(est, k, max(s_cur, stride), L, est + 1, before=k - 1)
                        why = f"frames ending at {est} (tile 1)"
                        rnd.accepted, rnd.outcome = False, "tile 1: look before the grid"
                else:
                    L = max(L, frames[i - 1] + 1)
                    if cfg.refine and est - frames[i - 1] > 1:
                        nb = min(k - 1, est - frames[i - 1] - 1)
                        nxt = S.strided_frames(est, k, 1, L, gb1, before=nb)
                        why = f"consecutive frames between tiles {i} and {i + 1}"
                        rnd.accepted, rnd.outcome = False, "refine between tiles"
                if nxt is None and cfg.adaptive_speed_check and cfg.speed_discriminator and not speed_checked:
                    speed_checked = True
                    rnd.speed_verdict = S.is_slow(speed, est, cfg.mu_vel)
                    if rnd.speed_verdict is False:
                        kf = S.valley_keyframes(speed, lo, hi, cfg.n_key, min_gap=gap, slower_than=float(speed[est]),
                                                exclude=(est,))
                        if kf.frames:
                            key = S.draw_anchor(kf, rng)
                            anchor = edge_anchor(ss, event, key, grid_bounds)
                            nxt = S.strided_frames(anchor, k, stride, gb0, gb1)
                            strat = {**strat, "keyframes": list(kf.frames), "keyframe_segment": [kf.lo, kf.hi],
                                     "keyframe_fallback": kf.fallback, "anchor": key, "edge_anchor": anchor}
                            L, R = gb0, gb1 - 1
                            why = f"slower than {est}"
                            rnd.accepted, rnd.outcome = False, "speed no: re-sample slower frames"
        else:   # "-1": every frame shown is before the event
            L = max(L, frames[-1] + 1)
            if cfg.boundary_feedback and L <= R:
                nxt = S.strided_frames(L, k, max(_stride_of(frames), stride), L, gb1, before=0)
                why = f"frames after {frames[-1]} (none)"
                rnd.accepted, rnd.outcome = False, "none: look after the grid"
        if nxt is None or nxt == frames:
            rnd.accepted, rnd.outcome = True, "accepted" if nxt is None else "accepted (nothing new to show)"
            break
        frames = nxt
        strat = {**strat, "sampling": why, "edge_anchor": None}
    return final_result(event, rounds, gb1)


def _stride_of(frames: list[int]) -> int:
    return int(frames[1] - frames[0]) if len(frames) > 1 else 1


def run_trial(ss: Session, trial: int, seed: int) -> TrialResult:
    """One EgoLoc trial: contact first, then separation after it."""
    rng = np.random.default_rng(seed)
    n = ss.num_frames
    span = S.active_span(ss.speed) if ss.cfg.trim_rest else (0, n)
    from .methods import SAMPLINGS

    loc = SAMPLINGS.get(ss.cfg.sampling).run
    contact = loc(ss, "contact", S.clip_to(S.contact_segment(n), span), (0, n), trial, rng)
    if contact.frame is None:
        sep = EventResult("separation", None, [], status="empty", note="separation: no contact to search after")
    else:
        seg = S.separation_segment(n, contact.frame)
        kseg = seg
        if ss.cfg.skip_contact_valley:
            start = S.past_contact_valley(ss.speed, contact.frame, ss.cfg.mu_vel)
            if start < seg[1]:
                kseg = (start, seg[1])
        kseg = S.clip_to(kseg, span)
        sep = loc(ss, "separation", kseg, seg, trial, rng)
    return TrialResult(trial, seed, contact, sep)

