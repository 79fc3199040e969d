"""EgoLoc (paper Sec. III-B..F): self-adaptive sampling -> one-step VLM localizer on the
numbered grid -> closed-loop feedback, first for contact, then for separation in the segment
after the contact. EgoLoc-2D is this same strategy on the image-plane (2D) speed curve.

One event, round by round:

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
   estimate (`estimate_source` "after grid: none"; the last tile itself at the end of the
   range); a call that failed after the client's retries makes the ANCHOR the estimate
   ("anchor: error"). Either then goes through the feedback like any other estimate.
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
from .session import Session
from .types import EventResult, Round, TrialResult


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
        ss.ask_tile(event, frames, trial, f"t{trial}_{event}_r{r}", rnd)
        rounds.append(rnd)
        if rnd.answer_frame is not None:
            est = rnd.answer_frame
        elif rnd.answer_none:
            est, rnd.estimate_source = min(frames[-1] + 1, gb[1] - 1), "after grid: none"
        else:
            est, rnd.estimate_source = anchor, "anchor: error"
        rnd.estimate = est
        v = speed[est]
        rnd.speed = float(v) if np.isfinite(v) else None
        if r == max_rounds - 1:
            rnd.outcome = "final" if r > 0 else "no feedback"
            break
        # closed-loop feedback on this round's estimate
        if cfg.vlm_discriminator:
            rnd.vlm_verdict, rnd.vlm_raw = ss.ask_state(event, est, trial)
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
            kf = S.keyframes(speed, lo, hi, cfg.n_key, slower_than=float(v), exclude=(est,))
            gb = grid_bounds
            reason = f"slower than {est}"
            continue
        rnd.accepted, rnd.outcome = True, "accepted"
        break
    if not any(x.answer_ok for x in rounds):
        return EventResult(event, None, rounds, status="error",
                           note=f"{event}: every localizer call failed ({rounds[-1].error})")
    return EventResult(event, rounds[-1].estimate, rounds)


def run_trial(ss: Session, trial: int, seed: int) -> TrialResult:
    """One EgoLoc trial: contact first, then separation after it."""
    rng = np.random.default_rng(seed)
    n = ss.num_frames
    span = S.active_span(ss.speed) if ss.cfg.trim_rest else (0, n)
    contact = _localize_event(ss, "contact", S.clip_to(S.contact_segment(n), span), (0, n), trial, rng)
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
        sep = _localize_event(ss, "separation", kseg, seg, trial, rng)
    return TrialResult(trial, seed, contact, sep)
