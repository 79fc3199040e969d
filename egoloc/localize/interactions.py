"""Every interaction in a recording, by either hand (`--interactions all`), and the published
long-video algorithm it is compared against (`--method egoloc-long-published`).

The paper's grid prompt is reused unchanged; what is new is where it looks (every hand's
per-frame state, `egoloc.localize.coverage`) and what it pairs.

For each hand the track follows (`track --hand both`; a one-hand track is one hand), seen by
the tracker or not:

1. **Coverage** (`coverage.coverage_frames`): the per-frame state question
   (`Session.ask_frame_states`, up to 18 frames each: `question_tiles`) at frames no more
   than `max_gap_s` apart (an option of the method), at both ends and around scene cuts,
   placed on the speed curve's cut points (`candidates.partition`) where the gaps allow.
   "Not visible" counts as observed.
2. **Brackets from the states** (`coverage.changes`): consecutive visible observations in
   different states bracket a contact, a separation, or (another object held) a separation
   then a contact. A bracket too wide for one grid is asked again inside (`refine_frames`),
   and a state seen at one observation only, contradicted by both neighbours, is confirmed by
   its nearest frames in the same questions (`coverage.lone`) or set aside.
   A hand holding something in its first observed frame, frame 0, has its contact there.
3. **Localization**: one grid of the paper's prompt per event and trial (`coverage.grid_window`:
   the bracket frame by frame where the tiles allow, reaching past it by max(0.2 s, one
   stride), clipped at cuts and ends); no answer: the first frame seen in the new state.
   Everything runs on distinct pictures (repeated frames collapsed, `Session.pictures`); a
   frame is reported as the first of its repeats.
4. **Pairing**, per hand, in time order: a contact followed by a separation is an interaction
   (status "ok"); a contact followed by another contact, or a separation with no contact before
   it, is reported on its own with status "unpaired" -- two interactions are never merged and
   no event is dropped.

Questions: per hand, one state question per `question_tiles` frames of coverage (a few more where
brackets are wide or a state rests on one observation) plus one grid per event and trial.

Confidence: `egoloc.localize.confidence` (one definition), per event and per interaction.

The published algorithm (`run_published`), written from its description: the right hand only;
speed minima of a heavily smoothed curve; a before/after pair at a fixed offset around each
minimum classifies it; the paper's grid localization with one feedback round; each contact is
paired with the next separation. Its known failures are kept: the smoothing finds no minimum
in most clips of 200-2000 frames, a missed separation merges two interactions, an event at
frame 0 cannot be a minimum, and it gives up on a recording after 5 failed VLM calls.
"""
from __future__ import annotations

from dataclasses import dataclass, field
import numpy as np

from ..result import BracketRecord, EventRecord, Interaction, Trial, TrialInteraction
from . import candidates as C
from .confidence import event_confidence, interaction_confidence
from .egoloc import _localize_event
from .session import bracket_slot, image_name
from .trials import lower_median, trial_seed
from .records import AllInteractions, EventResult
from ..result import Round
from . import coverage as V
from .. import grid as G

HANDS = ("right", "left")
PUBLISHED_MAX_FAILURES = 5
PUBLISHED_SMOOTH_FRAMES = 51        # a fixed Savitzky-Golay-like window, in frames (not seconds)
PUBLISHED_MIN_DISTANCE = 150        # frames between two minima
PUBLISHED_PAIR_OFFSET = 15          # frames before / after a minimum for the classification pair


@dataclass
class FoundEvent:
    """One contact or separation of one hand, with how it was found."""

    hand: str | None
    event: str                       # "contact" | "separation"
    frame: int | None
    bracket: tuple[int, int]
    source: str                      # "pair" | "start state"
    pair: dict = field(default_factory=dict)
    trials: list[EventResult] = field(default_factory=list)
    status: str = "ok"               # "ok" | "error" (every localizer call failed) | "empty"

    def record(self, clip) -> EventRecord:
        """Its result.json entry (`events`, and an interaction's `events`)."""
        return EventRecord(hand=self.hand, event=self.event, frame=self.frame, time_s=clip.time_of(self.frame),
                           bracket=list(self.bracket), source=self.source, status=self.status, pair=self.pair)

    def trial_records(self) -> list[Trial]:
        """Its per-trial estimates and rounds, as `trials` entries of this one event (confidence)."""
        e = self.event
        return [Trial(trial=t, **{f"{e}_frame": r.frame, f"{e}_status": r.status}, rounds=list(r.rounds))
                for t, r in enumerate(self.trials)]


def hand_curves(track, only: str | None = None, every: bool = False) -> list[tuple[str | None, np.ndarray, np.ndarray]]:
    """(hand, speed, detected) for every hand the track follows that is seen at least once
    (`every`: seen or not -- the every-interaction search asks its state regardless)."""
    out = []
    if getattr(track, "hands", None):
        for h in HANDS:
            ht = track.hands.get(h)
            if ht is None or (only and h != only):
                continue
            det = np.asarray(ht.hand_detected, dtype=bool)
            if det.any() or every:
                out.append((h, np.asarray(ht.speed, dtype=np.float64), det))
        return out
    hand = (getattr(track, "diagnostics", None) or {}).get("hand")
    hand = hand if hand in HANDS else None
    if only and hand not in (None, only):
        return []
    det = np.asarray(track.hand_detected, dtype=bool)
    return [(hand, np.asarray(track.speed, dtype=np.float64), det)] if det.any() or every else []


def picture_view(ss, detected: np.ndarray, cuts: tuple[int, ...]) -> tuple[np.ndarray, tuple[int, ...]]:
    """A hand's detections and the scene cuts in picture indices (repeated frames collapsed:
    every grid shows distinct pictures, motion/repeats.py)."""
    pics = np.asarray(ss.pictures, dtype=np.int64)
    det = np.asarray(detected, dtype=bool)[pics]
    pcuts = tuple(sorted({int(np.searchsorted(pics, int(c))) for c in cuts}))
    return det, tuple(c for c in pcuts if 0 < c < len(pics))


def to_clip_frames(ss, ev: FoundEvent) -> FoundEvent:
    """A found event from picture indices to clip frame numbers (in place)."""
    cf = ss.clip_frame
    ev.frame = None if ev.frame is None else cf(ev.frame)
    ev.bracket = (cf(ev.bracket[0]), cf(ev.bracket[1]))
    if ev.pair.get("frames"):
        ev.pair["frames"] = [cf(f) for f in ev.pair["frames"]]
    for r in ev.trials:
        ss.event_to_clip_frames(r)
    return ev


MARGIN_S = 0.2                      # a grid reaches this far (or one stride) past its bracket
MAX_STRIDE = 2                      # a bracket wider than one grid at this stride is asked again
MAX_REFINE = 3                      # ... at most this many times


def question_tiles(ss) -> int:
    """Frames per state question and tiles per event grid for the clip of `ss`: as many as keep
    a crop's tiles at >= 320 px (grid.crop_grid_tiles: 18, a 6x3 grid, for 4:3 and 16:9
    frames). An event grid that holds its whole bracket frame by frame cannot skip the event."""
    return G.crop_grid_tiles(int(ss.clip.width), int(ss.clip.height))


def _observe(ss, frames: list[int], obs: dict, records: list) -> None:
    """Ask the per-frame state question on `frames` (pictures), `question_tiles` at a time; record
    each answer. A failed question leaves its frames unobserved."""
    tiles = question_tiles(ss)
    for k in range(0, len(frames), tiles):
        part = frames[k:k + tiles]
        ss.slot = bracket_slot(ss.clip_frame(part[0]), ss.clip_frame(part[-1]))
        ans, rec = ss.ask_frame_states(part, 0, ss.image(kind="frames"))
        records.append(rec)
        if ans.ok:
            for p, st in zip(part, ans.states):
                obs[p] = V.Observation(p, st.state, st.object)


def _grid_event(ss, event: str, frames: list[int], trial: int, bracket: tuple[int, int]) -> EventResult:
    """One grid of the paper's prompt over `frames` (pictures) for the event the per-frame
    states bracket in [a, b]: the answer, else b (the first frame seen in the new state). The
    round records the grid's stride (confidence: resolution) and, as its verdict, whether the
    states agree with the answer (a < answer <= b: before-state at a, after-state at b)."""
    a, b = bracket
    stride = max((y - x for x, y in zip(frames, frames[1:])), default=1)
    rnd = Round(event=event, round=0, grid_frames=list(frames),
                strategy={"window": [frames[0], frames[-1] + 1], "stride": int(stride)})
    ss.ask_tile(event, list(frames), trial, rnd)
    if rnd.answer_frame is not None:
        rnd.estimate = rnd.answer_frame
        rnd.vlm_verdict = bool(a < rnd.estimate <= b)
    else:
        rnd.estimate, rnd.estimate_source = b, "state" if rnd.answer_ok else "state: error"
        rnd.outcome = "no tile chosen: the first frame seen in the new state"
    return EventResult(event, rnd.estimate, [rnd])


def _refine_and_confirm(ss, obs: dict, records: list) -> tuple[list[dict], set[int]]:
    """Step 2's second look, up to MAX_REFINE rounds, each one batch of state questions for the
    hand: frames inside brackets too wide for one grid (densely), and the nearest frames of
    every lone observation (`coverage.lone`: one misread tile would open a change and a change
    back). A lone observation that every one of its answered neighbours contradicts is set
    aside (it brackets nothing; it still counts as observed); one that a neighbour agrees with
    stands. -> (each check: frame, frames asked, kept), the set-aside frames."""
    width = max(1, (question_tiles(ss) - 4) * MAX_STRIDE - 1)   # a bracket a grid shows at stride <= 2, two margin tiles a side
    checks: list[dict] = []
    checked: set[int] = set()
    rejected: set[int] = set()
    for _ in range(MAX_REFINE):
        kept = [o for o in obs.values() if o.frame not in rejected]
        todo = {o.frame: V.confirm_frames(o.frame, kept, set(obs)) for o in V.lone(kept) if o.frame not in checked}
        checked |= set(todo)
        todo = {p: fs for p, fs in todo.items() if fs}
        ask = set(V.refine_frames(V.changes(kept), width, set(obs))) | {f for fs in todo.values() for f in fs}
        if not ask:
            break
        _observe(ss, sorted(ask), obs, records)
        for p, fs in sorted(todo.items()):
            verdict = V.confirmed(obs[p], [obs[f] for f in fs if f in obs])
            checks.append({"frame": p, "frames": fs, "kept": verdict is not False})
            if verdict is False:
                rejected.add(p)
    return checks, rejected


def find_events(ss, speed: np.ndarray, detected: np.ndarray, trials: int, seed: int,
                cand: C.CandidateConfig = C.CandidateConfig(), cuts: tuple[int, ...] = (),
                max_gap_s: float = 1.0) -> tuple[list[FoundEvent], list, dict]:
    """Steps 1-3 of the module doc for the hand of `ss` (`speed`, `detected` and `cuts` in clip
    frames) -> (events in time order, the speed's brackets, the coverage record), in clip
    frames. Everything runs on distinct pictures (`ss.pictures`)."""
    ss.speed_curve = speed
    sp = ss.speed                                       # per picture
    _, pcuts = picture_view(ss, detected, cuts)
    fps, n = float(ss.fps), int(ss.num_frames)
    brackets = C.partition(sp, fps, cand, pcuts)
    points = tuple(sorted({x for br in brackets for x in (br.a, br.b)}))
    obs: dict[int, V.Observation] = {}
    records: list = []
    _observe(ss, V.coverage_frames(n, fps, max_gap_s, question_tiles(ss), pcuts, points), obs, records)
    checks, rejected = _refine_and_confirm(ss, obs, records)
    seen = sorted((o for o in obs.values() if o.frame not in rejected), key=lambda o: o.frame)
    events: list[FoundEvent] = []
    first = next((o for o in seen if o.key is not None), None)
    if first is not None and first.state == V.HOLDING:
        if first.frame == 0:                            # in contact from the start: nothing before it to show
            events.append(FoundEvent(ss.hand, "contact", 0, (0, 0), "start state",
                                     {"frames": [0], "answer": f"holding {first.object or ''}".strip()}, [], "ok"))
        else:                                           # not seen before: the contact is in [0, first]
            seen = [V.Observation(0, V.FREE)] + seen
    for ch in V.changes(seen):
        frames, stride = V.grid_window(ch.a, ch.b, n, fps, question_tiles(ss), MARGIN_S, pcuts)
        ss.slot = bracket_slot(ss.clip_frame(ch.a), ss.clip_frame(ch.b))   # named again once paired
        pair = {"frames": [ch.a, ch.b], "answer": "+".join(ch.events),
                "states": [obs[f].state if f in obs else V.FREE for f in (ch.a, ch.b)]}
        found = []
        for event in ch.events:
            res = [_grid_event(ss, event, frames, t, (ch.a, ch.b)) for t in range(trials)]
            frame = lower_median([r.frame for r in res])
            found.append(FoundEvent(ss.hand, event, frame, (ch.a, ch.b), "state", dict(pair), res,
                                    "ok" if frame is not None else "error"))
        if len(found) == 2 and found[1].frame is not None and found[0].frame is not None \
                and found[1].frame < found[0].frame:    # a switch: the new object is taken after the old is let go
            found[1].frame = found[0].frame
        events += found
    events.sort(key=lambda e: (e.frame if e.frame is not None else e.bracket[1], e.bracket))
    ss.slot = "i0"
    observed = sorted(obs)
    cov = {"observed_frames": [ss.clip_frame(p) for p in observed],
           "longest_unobserved_s": round(_longest_s(ss, observed), 6),
           "states": [{"frame": ss.clip_frame(o.frame), "state": o.state, "object": o.object,
                       "rejected": o.frame in rejected} for o in sorted(obs.values(), key=lambda o: o.frame)],
           "confirmations": [dict(c, frame=ss.clip_frame(c["frame"]), frames=[ss.clip_frame(p) for p in c["frames"]])
                             for c in checks],
           "questions": [dict(r, frames=[ss.clip_frame(p) for p in r["frames"]]) for r in records]}
    out = [to_clip_frames(ss, e) for e in events]
    return out, [C.Bracket(ss.clip_frame(b.a), ss.clip_frame(b.b), b.kind) for b in brackets], cov


def _longest_s(ss, observed: list[int]) -> float:
    """The longest stretch of the recording with no observed frame, in seconds of the clip."""
    n = int(ss.clip.num_frames)
    fs = [ss.clip_frame(p) for p in observed]
    return V.longest_gap(fs, n) / float(ss.clip.fps)


def _trial_records(c: FoundEvent | None, s: FoundEvent | None, trials: int) -> list[Trial]:
    """Per-trial records of one interaction in result.json's `trials` form (for confidence and review)."""
    out = []
    for t in range(trials):
        rec = Trial(trial=t, layout=Trial.OF_INTERACTION)
        for ev, name in ((c, "contact"), (s, "separation")):
            if ev is None:
                frame, status = None, "empty"
            elif ev.trials:
                er = ev.trials[t]
                frame, status = er.frame, er.status
                rec.rounds += er.rounds
            else:                        # found without localizing (the state at frame 0)
                frame, status = ev.frame, ev.status
            setattr(rec, f"{name}_frame", frame)
            setattr(rec, f"{name}_status", status)
        out.append(rec)
    return out


def pair_events(events: list[FoundEvent], merge_missing: bool = False) -> list[tuple[FoundEvent | None, FoundEvent | None]]:
    """Step 4 (one hand's events in time order) -> (contact, separation) pairs; None = no partner.

    `merge_missing=True` is the published pairing (each contact with the NEXT separation, extra
    contacts before it dropped, a separation without a contact dropped): kept for the baseline only."""
    # at one frame: a published contact before its separation; else a separation first (a hand
    # lets go of one object as it takes the next)
    evs = sorted((e for e in events if e.frame is not None or e.status != "ok"),
                 key=lambda e: (e.frame if e.frame is not None else e.bracket[1],
                                (e.event != "contact") if merge_missing else (e.event == "contact")))
    out: list[tuple[FoundEvent | None, FoundEvent | None]] = []
    if merge_missing:
        open_c = None
        for e in evs:
            if e.event == "contact":
                open_c = open_c or e
            elif open_c is not None:
                out.append((open_c, e))
                open_c = None
        return out
    open_c = None
    for e in evs:
        if e.event == "contact":
            if open_c is not None:
                out.append((open_c, None))
            open_c = e
        else:
            out.append((open_c, e))
            open_c = None
    if open_c is not None:
        out.append((open_c, None))
    return out


def _order_key(pair) -> tuple:
    c, s = pair
    f = c.frame if c is not None and c.frame is not None else s.frame if s is not None and s.frame is not None else 1 << 60
    return f, (c or s).hand or ""


def order_pairs(pairs):
    """The interactions in their reported order (`interactions`): by contact frame (else the
    separation's), then hand."""
    return sorted(pairs, key=_order_key)


def rename_event_images(out_dir, pairs) -> None:
    """Give every image of each interaction's questions its final name (session.image_name):
    interaction k's grids become grids/i<k>_<hand>_<event>_t<trial>_r<round>.png, its state
    frames ..._state.png and the pair that found the event i<k>_<hand>_<event>_pair.png; the
    records are updated to match. `pairs` in reported order (order_pairs)."""
    from pathlib import Path

    def move(rel: str | None, name: str) -> str | None:
        if not rel or out_dir is None:
            return rel
        new = f"{Path(rel).parent.as_posix()}/{name}.png"
        if new != rel:
            src = Path(out_dir) / rel
            if src.exists():
                src.replace(Path(out_dir) / new)
        return new

    for k, (c, s) in enumerate(pairs):
        for ev in (c, s):
            if ev is None:
                continue
            slot = f"i{k}"
            for t, er in enumerate(ev.trials):
                for r in er.rounds:
                    r.grid_image = move(r.grid_image, image_name(slot, ev.hand, ev.event, t, r.round))
                    r.state_image = move(r.state_image, image_name(slot, ev.hand, ev.event, t, r.round, "state"))
            if ev.pair.get("image"):
                kind = "state" if ev.source == "start state" else "pair"
                ev.pair["image"] = move(ev.pair["image"], image_name(slot, ev.hand, ev.event, kind=kind))


def interaction_records(clip, pairs, trials: int) -> list[Interaction]:
    """result.json `interactions` entries (docs/formats.md), with per-event and per-interaction confidence."""
    rows = []
    for c, s in pairs:
        if c is None or s is None:
            status = "unpaired"
        elif c.frame is None or s.frame is None:
            status = "error"
        else:
            status = "ok"
        it = Interaction(hand=(c or s).hand, contact_frame=c.frame if c else None,
                         separation_frame=s.frame if s else None,
                         contact_time_s=clip.time_of(c.frame) if c else None,
                         separation_time_s=clip.time_of(s.frame) if s else None,
                         status=status, trials=_trial_records(c, s, trials))
        conf = interaction_confidence(it)
        it.confidence = conf.confidence
        it.contact_confidence = conf.events["contact"].confidence if c else None
        it.separation_confidence = conf.events["separation"].confidence if s else None
        it.events = {name: ev.record(clip) for name, ev in (("contact", c), ("separation", s)) if ev}
        rows.append(it)
    rows.sort(key=lambda r: (r.contact_frame if r.contact_frame is not None else
                             r.separation_frame if r.separation_frame is not None else 1 << 60, r.hand or ""))
    return rows


def trial_records(clip, pairs, trials: int, seed: int) -> list[Trial]:
    """result.json `trials`: per trial, the interactions with that trial's frames (the same
    classified events; the lower median over trials is the reported `interactions`)."""
    out = []
    for t in range(trials):
        inter, rounds = [], []
        for c, s in pairs:
            rec = TrialInteraction(hand=(c or s).hand)
            for ev, name in ((c, "contact"), (s, "separation")):
                if ev is None:
                    frame = None
                elif ev.trials:
                    frame = ev.trials[t].frame
                    rounds += ev.trials[t].rounds
                else:
                    frame = ev.frame
                setattr(rec, f"{name}_frame", frame)
            inter.append(rec)
        inter.sort(key=lambda r: (r.contact_frame if r.contact_frame is not None else
                                  r.separation_frame if r.separation_frame is not None else 1 << 60))
        first = inter[0] if inter else TrialInteraction()
        out.append(Trial(trial=t, seed=trial_seed(seed, t), contact_frame=first.contact_frame,
                         separation_frame=first.separation_frame, interactions=inter, rounds=rounds))
    return out


def run_all(ss, cfg, cand: C.CandidateConfig = C.CandidateConfig()) -> AllInteractions:
    """Every interaction of both hands."""
    track = ss.track
    cuts = tuple(int(c) for c in (getattr(track, "cuts", None) or ()))
    all_pairs, events, brackets, hands, cover = [], [], {}, [], {}
    max_gap_s = float(getattr(cfg.method_config, "max_gap_s", 1.0))
    for hand, speed, det in hand_curves(track, every=True):
        ss.hand = hand
        evs, brs, cov = find_events(ss, speed, det, int(cfg.trials), int(cfg.seed), cand, cuts, max_gap_s)
        hands.append(hand)
        cover[hand or "hand"] = cov
        brackets[hand or "hand"] = [BracketRecord(b.a, b.b, b.kind) for b in brs]
        events += evs
        all_pairs += pair_events(evs)
    ss.hand, ss.speed_curve = None, None
    all_pairs = order_pairs(all_pairs)
    if ss.cfg.save_artifacts:
        rename_event_images(ss.out_dir, all_pairs)
    return AllInteractions(interaction_records(ss.clip, all_pairs, int(cfg.trials)),
                           trial_records(ss.clip, all_pairs, int(cfg.trials), int(cfg.seed)),
                           [_event_entry(ss.clip, e) for e in events], brackets, hands,
                           coverage={"longest_unobserved_s": max((c["longest_unobserved_s"] for c in cover.values()),
                                                                 default=None), "hands": cover})


def _event_entry(clip, e: FoundEvent) -> EventRecord:
    rec = e.record(clip)
    if e.trials:
        one = Interaction(**{f"{e.event}_frame": e.frame}, trials=e.trial_records())
        rec.confidence = event_confidence(one, e.event).confidence
    else:
        rec.confidence = 0.5 if e.frame is not None else 0.0
    return rec


# ---- the published long-video algorithm -------------------------------------------------------

class _GaveUp(Exception):
    pass


def published_minima(speed: np.ndarray) -> list[int]:
    """Local minima of the speed after smoothing with a fixed window in frames; endpoints are
    never minima (so an event at frame 0 or the last frame is never a candidate)."""
    from scipy.signal import find_peaks

    s = np.asarray(speed, dtype=np.float64)
    ok = np.isfinite(s)
    if ok.sum() < 3:
        return []
    idx = np.arange(len(s))
    v = np.interp(idx, idx[ok], s[ok])
    w = PUBLISHED_SMOOTH_FRAMES
    if len(v) > w:
        v = np.convolve(v, np.ones(w) / w, mode="same")
    prom = float(np.std(v))
    peaks, _ = find_peaks(-v, distance=PUBLISHED_MIN_DISTANCE, prominence=prom)
    return [int(p) for p in peaks]


def run_published(ss, cfg) -> AllInteractions:
    """The published algorithm (module doc), right hand only."""
    track = ss.track
    curves = hand_curves(track, only="right")
    if not curves:
        return AllInteractions([], trial_records(ss.clip, [], int(cfg.trials), int(cfg.seed)), [], {}, [])
    hand, speed, det = curves[0]
    ss.hand, ss.speed_curve = hand, speed
    n = ss.num_frames                   # distinct pictures, like every method's grids
    failures = 0
    events: list[FoundEvent] = []
    gave_up = False

    def count(ok: bool) -> None:
        nonlocal failures
        failures += not ok
        if failures >= PUBLISHED_MAX_FAILURES:
            raise _GaveUp

    rngs = [np.random.default_rng(trial_seed(cfg.seed, t)) for t in range(int(cfg.trials))]
    try:
        for m in published_minima(ss.speed):
            a, b = max(0, m - PUBLISHED_PAIR_OFFSET), min(n - 1, m + PUBLISHED_PAIR_OFFSET)
            if not a < b:
                continue
            ss.slot = bracket_slot(ss.clip_frame(a), ss.clip_frame(b))
            value, rec = ss.ask_pair(a, b, 0, ss.image(kind="pair"))
            count(value is not None)
            if value not in ("contact", "separation"):
                continue
            res = []
            for t in range(int(cfg.trials)):
                er = _localize_event(ss, value, (a, b + 1), (a, b + 1), t, rngs[t])
                for r in er.rounds:
                    count(r.answer_ok)
                res.append(er)
            frame = lower_median([r.frame for r in res])
            events.append(FoundEvent(hand, value, frame, (a, b), "pair", rec, res, "ok" if frame is not None else "error"))
    except _GaveUp:
        gave_up = True
    ss.hand, ss.speed_curve = None, None
    events = [to_clip_frames(ss, e) for e in events]
    ss.slot = "i0"
    pairs = order_pairs(pair_events([e for e in events if e.frame is not None], merge_missing=True))
    if ss.cfg.save_artifacts:
        rename_event_images(ss.out_dir, pairs)
    return AllInteractions(interaction_records(ss.clip, pairs, int(cfg.trials)),
                           trial_records(ss.clip, pairs, int(cfg.trials), int(cfg.seed)),
                           [_event_entry(ss.clip, e) for e in events], {}, [hand], gave_up)
