"""Metrics for recordings with several interactions by either hand (docs/formats.md §8; docs/metrics.md).

Pure functions on small dataclasses; `evaluate --interactions all` calls them once per (clip,
method, trial) and pools the counts.

- **Events.** Each interaction gives a contact event and a separation event. Per event type,
  predicted events are matched one-to-one to true events by optimal assignment
  (`scipy.optimize.linear_sum_assignment`) on |frame difference|. At tolerance gamma only pairs
  with a difference of at most gamma frames may match: the assignment first maximises the number
  of such pairs, then minimises their summed difference. Matched = true positive; an unmatched
  prediction is a false positive, an unmatched truth a false negative. Contacts and separations
  are pooled into one precision, recall and F1 (as SR@gamma pools both in the one-interaction task).
- **MAE** of matched events: the mean |difference| over the pairs of the assignment with no
  tolerance (every true event paired with a prediction of its type while any is left), so with one
  interaction and both frames found it equals the one-interaction MAE.
- **Interactions.** A predicted segment [contact, separation) matches a true one when their
  temporal IoU is at least the threshold, one-to-one (the assignment maximises the number of
  such pairs, then their summed IoU). A missing predicted separation extends the segment to the
  clip's end; a missing predicted contact makes it empty (it can only be a false positive).
- **Hands.** Only pairs of compatible hands may match: the same hand, or either side has no hand
  (a one-hand method's prediction, a one-interaction annotation). In per-hand figures a true
  event counts (matched or missed) for its own hand ("unknown" when the annotation names none);
  an unmatched prediction for its own hand, a hand-less one for the hand of the nearest true
  event of its type (ties: the earlier) -- the simulated observer's rule -- and for "unknown" when
  there is none (an unmatched hand-less interaction: the hand of the nearest true contact). So the
  hands' counts always add up to the overall counts.
- **Empty cases.** P = TP/(TP+FP), R = TP/(TP+FN), F1 = 2TP/(2TP+FP+FN). With no true and no
  predicted events all three are 1 (nothing to find, nothing claimed); otherwise a zero
  denominator gives 0 (predictions on a clip with no interaction: R = 0; no predictions on a clip
  with interactions: P = 0).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Iterable, Mapping, Sequence

import numpy as np

GAMMAS: tuple[int, ...] = (1, 2, 3)
TIOUS: tuple[float, ...] = (0.3, 0.5, 0.7)
EVENT_TYPES: tuple[str, ...] = ("contact", "separation")
HAND_BUCKETS: tuple[str, ...] = ("right", "left", "unknown")
UNKNOWN = "unknown"


@dataclass(frozen=True)
class Segment:
    """One interaction, true or predicted: a hand and its contact and separation frames. True
    interactions always have both frames; a prediction may lack either."""

    hand: str | None
    contact_frame: int | None
    separation_frame: int | None

    @classmethod
    def of(cls, d: Mapping) -> "Segment":
        """A predicted interaction from its record (a hand other than right/left: hand-less)."""
        h = d.get("hand")
        return cls(h if h in ("right", "left") else None, int_or_none(d.get("contact_frame")),
                   int_or_none(d.get("separation_frame")))


@dataclass
class Tally:
    tp: int = 0
    fp: int = 0
    fn: int = 0

    def add(self, other: "Tally") -> None:
        self.tp += other.tp
        self.fp += other.fp
        self.fn += other.fn

    def prf(self) -> tuple[float, float, float]:
        return prf(self.tp, self.fp, self.fn)


def prf(tp: int, fp: int, fn: int) -> tuple[float, float, float]:
    """Precision, recall, F1 with the module's conventions for empty cases."""
    if tp + fp + fn == 0:
        return 1.0, 1.0, 1.0
    p = tp / (tp + fp) if tp + fp else 0.0
    r = tp / (tp + fn) if tp + fn else 0.0
    return p, r, 2 * tp / (2 * tp + fp + fn)


def compatible(a: str | None, b: str | None) -> bool:
    return a is None or b is None or a == b


def _assign(score: np.ndarray, allowed: np.ndarray, maximize: bool) -> list[tuple[int, int]]:
    """One-to-one pairs (row, col) among `allowed` cells: as many as possible, then the best total
    score. A forbidden cell costs more than any set of allowed cells can save."""
    if score.size == 0 or not allowed.any():
        return []
    from scipy.optimize import linear_sum_assignment

    cost = -score if maximize else score.astype(float)
    span = float(np.abs(cost[allowed]).max()) + 1.0
    big = span * (min(cost.shape) + 1) * 2
    c = np.where(allowed, cost, big)
    rows, cols = linear_sum_assignment(c)
    return [(int(r), int(k)) for r, k in zip(rows, cols) if allowed[r, k]]


def match_events(pred: Sequence[tuple[str | None, int]], true: Sequence[tuple[str | None, int]],
                 gamma: int | None) -> list[tuple[int, int]]:
    """Optimal one-to-one matching of predicted to true events (hand, frame) of one type:
    (pred index, true index) pairs with compatible hands and |difference| <= gamma (None: any)."""
    if not pred or not true:
        return []
    d = np.abs(np.array([p[1] for p in pred], dtype=float)[:, None] - np.array([t[1] for t in true], dtype=float)[None])
    ok = np.array([[compatible(p[0], t[0]) for t in true] for p in pred], dtype=bool)
    if gamma is not None:
        ok &= d <= gamma
    return _assign(d, ok, maximize=False)


def segment_iou(a: tuple[int, int], b: tuple[int, int]) -> float:
    """Temporal IoU of two half-open frame intervals [start, end) (empty ones: 0)."""
    la, lb = max(0, a[1] - a[0]), max(0, b[1] - b[0])
    if la == 0 or lb == 0:
        return 0.0
    inter = max(0, min(a[1], b[1]) - max(a[0], b[0]))
    return inter / (la + lb - inter)


def predicted_span(s: Segment, num_frames: int) -> tuple[int, int]:
    """[contact, separation) of a prediction; missing separation = to the clip's end, missing contact = empty."""
    if s.contact_frame is None:
        return (0, 0)
    end = num_frames if s.separation_frame is None else int(s.separation_frame)
    return (int(s.contact_frame), max(int(s.contact_frame), end))


def match_segments(pred: Sequence[Segment], true: Sequence[Segment], num_frames: int,
                   threshold: float | None) -> list[tuple[int, int, float]]:
    """One-to-one matching of predicted to true interactions of compatible hands with IoU >=
    threshold (None: any IoU > 0), maximising the number of pairs, then their summed IoU."""
    if not pred or not true:
        return []
    iou = np.array([[segment_iou(predicted_span(p, num_frames), (t.contact_frame, t.separation_frame))
                     for t in true] for p in pred])
    ok = np.array([[compatible(p.hand, t.hand) for t in true] for p in pred], dtype=bool)
    ok &= (iou > 0) if threshold is None else (iou >= threshold - 1e-12)
    return [(i, j, float(iou[i, j])) for i, j in _assign(iou, ok, maximize=True)]


def _events(segs: Sequence[Segment], kind: str) -> list[tuple[str | None, int]]:
    key = f"{kind}_frame"
    return [(s.hand, int(getattr(s, key))) for s in segs if getattr(s, key) is not None]


def _nearest_hand(frame: int, true: Sequence[tuple[str | None, int]]) -> str:
    """The hand of the true event nearest to `frame` (ties: the earlier event)."""
    if not true:
        return UNKNOWN
    h = min(true, key=lambda t: (abs(t[1] - frame), t[1]))[0]
    return h or UNKNOWN


@dataclass
class ClipInteractionScore:
    """The counts of one prediction on one clip; pooled over clips by `summarize`."""

    events: dict[tuple[str, int], Tally]             # (hand bucket, gamma) -> both event types pooled
    errors: dict[str, list[int]]                     # hand bucket -> |difference| of matched events
    segments: dict[tuple[str, float], Tally]         # (hand bucket, tIoU threshold)
    n_true: int
    n_pred: int
    rows: list[dict] = field(default_factory=list)   # one per true interaction, then unmatched predictions

    def buckets(self) -> set[str]:
        return ({h for (h, _), t in self.events.items() if t.tp + t.fp + t.fn} |
                {h for (h, _), t in self.segments.items() if t.tp + t.fp + t.fn})


def held_to_end(pred: Sequence[Segment], num_frames: int) -> list[Segment]:
    """A hand's last predicted interaction that is still open (a contact, no separation after
    it) is held at the clip's last frame: scored as separating there, the way an annotation
    writes an interaction still in contact at the last frame -- as a contact at frame 0 stands
    for one already in contact at the first."""
    out = list(pred)
    last: dict[str | None, int] = {}
    for i, p in enumerate(out):
        if p.hand not in last or _latest(p) >= _latest(out[last[p.hand]]):
            last[p.hand] = i
    for i in last.values():
        p = out[i]
        if p.contact_frame is not None and p.separation_frame is None and p.contact_frame < num_frames - 1:
            out[i] = replace(p, separation_frame=int(num_frames) - 1)
    return out


def _latest(p: Segment) -> int:
    return max(f for f in (p.contact_frame, p.separation_frame, -1) if f is not None)


def score_clip(pred: Sequence[Segment], true: Sequence[Segment], num_frames: int,
               gammas: Sequence[int] = GAMMAS, thresholds: Sequence[float] = TIOUS) -> ClipInteractionScore:
    """All counts of one clip's predicted interactions against its true ones (a hand's
    interaction open at the clip's end: `held_to_end`)."""
    pred = held_to_end(pred, num_frames)
    ev: dict[tuple[str, int], Tally] = {(h, g): Tally() for h in HAND_BUCKETS for g in gammas}
    errors: dict[str, list[int]] = {h: [] for h in HAND_BUCKETS}
    pairs_uncapped: dict[str, dict[int, int]] = {}
    for kind in EVENT_TYPES:
        p_ev, t_ev = _events(pred, kind), _events(true, kind)
        for g in gammas:
            m = match_events(p_ev, t_ev, g)
            mp, mt = {i for i, _ in m}, {j for _, j in m}
            for i, j in m:
                ev[(t_ev[j][0] or UNKNOWN, g)].tp += 1
            for j, t in enumerate(t_ev):
                if j not in mt:
                    ev[(t[0] or UNKNOWN, g)].fn += 1
            for i, p in enumerate(p_ev):
                if i not in mp:
                    ev[(p[0] or _nearest_hand(p[1], t_ev), g)].fp += 1
        m = match_events(p_ev, t_ev, None)
        for i, j in m:
            errors[t_ev[j][0] or UNKNOWN].append(abs(p_ev[i][1] - t_ev[j][1]))
        # row bookkeeping: true event index -> predicted frame (event lists skip missing frames)
        t_idx = [k for k, s in enumerate(true) if getattr(s, f"{kind}_frame") is not None]
        pairs_uncapped[kind] = {t_idx[j]: p_ev[i][1] for i, j in m}
    seg: dict[tuple[str, float], Tally] = {(h, th): Tally() for h in HAND_BUCKETS for th in thresholds}
    for th in thresholds:
        m = match_segments(pred, true, num_frames, th)
        mp, mt = {i for i, _, _ in m}, {j for _, j, _ in m}
        for i, j, _ in m:
            seg[(true[j].hand or UNKNOWN, th)].tp += 1
        for j, t in enumerate(true):
            if j not in mt:
                seg[(t.hand or UNKNOWN, th)].fn += 1
        for i, p in enumerate(pred):
            if i not in mp:
                anchor = p.contact_frame if p.contact_frame is not None else p.separation_frame
                seg[(p.hand or (_nearest_hand(anchor, _events(true, "contact")) if anchor is not None else UNKNOWN),
                     th)].fp += 1
    best = {j: (i, v) for i, j, v in match_segments(pred, true, num_frames, None)}
    rows: list[dict] = []
    for j, t in enumerate(true):
        c_est, s_est = pairs_uncapped["contact"].get(j), pairs_uncapped["separation"].get(j)
        i, v = best.get(j, (None, 0.0))
        rows.append({"kind": "truth", "hand": t.hand or "", "contact_gt": t.contact_frame,
                     "separation_gt": t.separation_frame, "contact_est": c_est, "separation_est": s_est,
                     "contact_err": None if c_est is None else c_est - t.contact_frame,
                     "separation_err": None if s_est is None else s_est - t.separation_frame,
                     "pred_hand": (pred[i].hand or "") if i is not None else "", "tIoU": v})
    used = {i for i, _ in best.values()}
    for i, p in enumerate(pred):
        if i not in used:
            rows.append({"kind": "prediction", "hand": "", "contact_gt": None, "separation_gt": None,
                         "contact_est": p.contact_frame, "separation_est": p.separation_frame,
                         "contact_err": None, "separation_err": None, "pred_hand": p.hand or "", "tIoU": 0.0})
    return ClipInteractionScore(ev, errors, seg, len(true), len(pred), rows)


def summarize(scores: Iterable[ClipInteractionScore], *, calls: float, minutes: float,
              buckets: Iterable[str] | None = None, gammas: Sequence[int] = GAMMAS,
              thresholds: Sequence[float] = TIOUS) -> dict[str, float]:
    """Pool the counts of a set of clips (one trial) into metrics: overall keys (`event_F1@1`,
    `MAE`, `F1@tIoU0.5`, ...) and per-hand keys prefixed `<hand>/` for each bucket asked."""
    scores = list(scores)
    buckets = sorted(set(buckets) if buckets is not None else set().union(*(s.buckets() for s in scores)),
                     key=HAND_BUCKETS.index)
    out: dict[str, float] = {}

    def block(prefix: str, hands: Sequence[str]) -> None:
        for g in gammas:
            t = Tally()
            for s in scores:
                for h in hands:
                    t.add(s.events[(h, g)])
            p, r, f = t.prf()
            out.update({f"{prefix}event_P@{g}": p, f"{prefix}event_R@{g}": r, f"{prefix}event_F1@{g}": f})
        errs = [e for s in scores for h in hands for e in s.errors[h]]
        out[f"{prefix}MAE"] = float(np.mean(errs)) if errs else math.nan
        out[f"{prefix}matched"] = float(len(errs))
        for th in thresholds:
            t = Tally()
            for s in scores:
                for h in hands:
                    t.add(s.segments[(h, th)])
            out[f"{prefix}F1@tIoU{th:g}"] = t.prf()[2]

    block("", HAND_BUCKETS)
    for h in buckets:
        block(f"{h}/", [h])
    n_true = sum(s.n_true for s in scores)
    out["interactions"] = float(n_true)
    out["predicted_interactions"] = float(sum(s.n_pred for s in scores))
    out["vlm_calls_per_interaction"] = calls / n_true if n_true else math.nan
    out["vlm_calls_per_minute"] = calls / minutes if minutes > 0 else math.nan
    return out


def int_or_none(v) -> int | None:
    return None if v is None else int(v)
