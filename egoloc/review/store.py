"""The review state of a localization output: what the localizer found, what a person decided.

An output folder is a batch (`OUT/<clip>/result.json`, `OUT/summary.csv`) or one result
(`OUT/result.json`). Each clip's decisions live in `<clip folder>/review.json`, beside the result,
which is never modified. review.json holds, per interaction of the result (one for a
single-interaction result), the frames as the reviewer left them and two flags (`accepted`,
`rejected` = "no interaction here"), a note, and a history of every change (who, when, what).

The decision of an interaction follows from those: "rejected", else "corrected" (a frame differs
from the result), else "accepted", else none (not reviewed yet: the result stands).
"""
from __future__ import annotations

import datetime as _dt
import getpass
import hashlib
import math
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..cache import atomic_write_json, read_json
from ..clip import VIDEO_EXTS
from ..errors import InputError
from ..localize.confidence import ClipConfidence, clip_confidence
from ..result import LocateResult, as_int

REVIEW = "review.json"
RESULT = "result.json"
FORMAT = "egoloc-review/1"
EVENTS = ("contact", "separation")
MAX_NOTE = 4000


def reviewer_name(given: str | None = None) -> str:
    if given:
        return str(given).strip()[:200] or "unknown"
    try:
        return getpass.getuser()
    except Exception:  # no login name (a container without a passwd entry)
        return "unknown"


def now_iso() -> str:
    return _dt.datetime.now(_dt.timezone.utc).astimezone().isoformat(timespec="seconds")


def inside(root: Path, p: Path) -> bool:
    """True when `p`, with every symlink resolved, lies within `root` (resolved)."""
    try:
        return Path(p).resolve().is_relative_to(Path(root).resolve())
    except (OSError, RuntimeError):
        return False


#: a review row's keys, in review.json's order; the result's rows show the first five (and its confidence)
ROW_KEYS = ("hand", "object", "contact_frame", "separation_frame", "rejected", "accepted", "decision")


@dataclass
class Row:
    """One interaction of a clip under review: its frames, the two flags (`rejected` = "no
    interaction here") and the decision they make against the result's row (`decision`). The
    result's own rows (`ReviewItem.original`) carry its confidence; review.json holds `to_dict()`."""

    hand: str | None = None
    object: str | None = None
    contact_frame: int | None = None
    separation_frame: int | None = None
    rejected: bool = False
    accepted: bool = False
    decision: str | None = None
    confidence: float | None = None     # the result's rows of an `interactions` list only

    @classmethod
    def of(cls, d: dict) -> "Row":
        """A row of review.json as saved (a hand-edited one: a missing key is its default, a
        flag is its truth value; `check_review` has checked the frames)."""
        v = {k: d.get(k) for k in ROW_KEYS}
        return cls(v["hand"], v["object"], v["contact_frame"], v["separation_frame"], bool(v["rejected"]),
                   bool(v["accepted"]), v["decision"])

    def frame(self, event: str) -> int | None:
        return self.contact_frame if event == "contact" else self.separation_frame

    def to_dict(self, keys: tuple[str, ...] = ROW_KEYS) -> dict:
        return {k: getattr(self, k) for k in keys}


def original_interactions(result: LocateResult) -> list[Row]:
    """The result's interactions as review rows: its `interactions` list, else the one
    interaction of the top-level frames. A result that found none gives one row marked
    `rejected` (the reviewer may confirm that, or type the frames). `hand` and `object` are the
    record's own keys where it has them (an interaction names no object; a one-interaction result
    names neither)."""
    if result.interactions is not None:
        rows = [Row(r.hand, r.extra.get("object"), r.contact_frame, r.separation_frame, confidence=r.confidence)
                for r in result.interactions]
        return rows or [Row(rejected=True)]
    return [Row(result.extra.get("hand"), result.extra.get("object"), result.contact_frame, result.separation_frame)]


def decision(orig: Row, cur: Row) -> str | None:
    if cur.rejected and not orig.rejected:
        return "rejected"
    if any(cur.frame(e) != orig.frame(e) for e in EVENTS) or cur.rejected != orig.rejected:
        return "corrected"
    if cur.accepted:
        return "rejected" if cur.rejected else "accepted"
    return None


@dataclass
class ReviewItem:
    """One clip of the output: its result, where its frames are, and its review state."""

    name: str
    out_dir: Path                       # resolved, inside OUT
    result: LocateResult
    source: Path | None                 # the clip the result was computed from (directory or video)
    confidence: ClipConfidence
    original: list[Row]
    review: dict | None = None          # review.json as read or saved
    lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    @property
    def num_frames(self) -> int | None:
        return self.result.num_frames

    @property
    def fps(self) -> float | None:
        v = self.result.fps
        return float(v) if v is not None and v > 0 else None

    def current(self) -> list[Row]:
        """The interactions as they stand now (review where there is one, else the result)."""
        if self.review and len(self.review.get("interactions") or []) == len(self.original):
            return [Row.of(r) for r in self.review["interactions"]]
        return [Row(o.hand, o.object, o.contact_frame, o.separation_frame, o.rejected) for o in self.original]

    def reviewed(self) -> bool:
        return all(r.decision for r in self.current())

    def original_rows(self) -> list[dict]:
        """The result's rows as the page shows them (with the confidence of each interaction found)."""
        keys = ROW_KEYS[:5] + (("confidence",) if self.result.interactions else ())
        return [o.to_dict(keys) for o in self.original]

    @property
    def note(self) -> str:
        return (self.review or {}).get("note", "")

    @property
    def history(self) -> list:
        return list((self.review or {}).get("history") or [])


def _result_digest(p: Path) -> str:
    try:
        return hashlib.sha256(p.read_bytes()).hexdigest()[:16]
    except OSError:
        return ""


def _source_of(clip_dir: Path, result: LocateResult, data: Path | None) -> Path | None:
    """The clip a result was computed from: under --data by its name, else where the batch's
    run.json or the result itself recorded it."""
    recorded = []
    try:
        run = read_json(clip_dir / "run.json") if (clip_dir / "run.json").exists() else {}
    except (OSError, ValueError):
        run = {}
    for v in (run.get("clip_path") if isinstance(run, dict) else None, result.clip_path):
        if isinstance(v, str):
            recorded.append(Path(v))
    if data is not None:
        name = str(result.clip or clip_dir.name)
        recorded.insert(0, data / name)
        recorded[1:1] = [data / f"{name}{ext}" for ext in VIDEO_EXTS]
    for p in recorded:
        if p.exists():
            return p
    return None


def load_output(out: str | Path, data: str | Path | None = None) -> list[ReviewItem]:
    """Every clip of OUT, least certain first (ties by name). Clip folders that resolve outside
    OUT (a symlink elsewhere) are refused: a review never writes outside the folder it was given."""
    root = Path(out)
    if not root.is_dir():
        raise InputError(f"{root}: no such output folder")
    data_dir = Path(data) if data is not None else None
    if data_dir is not None and not data_dir.is_dir():
        raise InputError(f"--data {data_dir}: no such folder")
    if (root / RESULT).is_file():
        dirs = [root]
    else:
        try:
            dirs = sorted(p for p in root.iterdir() if not p.name.startswith(".") and (p / RESULT).is_file())
        except OSError as e:
            raise InputError(f"{root}: cannot list folder ({e.strerror or e})")
    if not dirs:
        raise InputError(f"{root}: no result.json here or in its subfolders (not a locate output)")
    items: list[ReviewItem] = []
    for d in dirs:
        if not inside(root, d):
            continue
        try:
            raw = read_json(d / RESULT)
        except (OSError, ValueError) as e:
            raise InputError(f"{d / RESULT}: unreadable ({e})")
        if not isinstance(raw, dict):
            raise InputError(f"{d / RESULT}: must be a JSON object")
        result = LocateResult.from_dict(raw, str(d / RESULT))   # malformed, or a newer schema: one line, exit 2
        item = ReviewItem(name=str(result.clip or d.name), out_dir=d.resolve(), result=result,
                          source=_source_of(d, result, data_dir), confidence=clip_confidence(result),
                          original=original_interactions(result))
        rp = d / REVIEW
        if rp.exists() and inside(root, rp):
            try:
                rv = read_json(rp)
            except (OSError, ValueError) as e:
                raise InputError(f"{rp}: unreadable ({e}); move it away to start this clip's review afresh")
            item.review = rv if isinstance(rv, dict) else None
            try:
                check_review(item)
            except ReviewError as e:
                raise InputError(f"{rp}: {e}; correct it or move it away to start this clip's review afresh")
        items.append(item)
    items.sort(key=lambda it: (it.confidence.confidence, it.name))
    return items


class ReviewError(ValueError):
    """A correction that cannot be saved (a frame outside the clip, separation before contact)."""


def _frame(v: Any, n: int | None, what: str) -> int | None:
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, int):
        raise ReviewError(f"{what} must be a whole frame number (got {v!r})")
    if v < 0 or (n is not None and v >= n):
        raise ReviewError(f"{what} {v} is outside the clip's frames 0..{(n or 1) - 1}")
    return v


def check_review(item: ReviewItem) -> None:
    """A review.json read back (it may have been edited by hand) holds what `apply_update` would
    have saved: each interaction's frames inside the clip, separation after contact. ReviewError
    naming the first entry that does not."""
    rows = (item.review or {}).get("interactions")
    if item.review is None or rows is None:
        return
    if not isinstance(rows, list):
        raise ReviewError("interactions must be a list")
    n = item.num_frames
    for i, row in enumerate(rows):
        if not isinstance(row, dict):
            raise ReviewError(f"interaction {i} must be an object")
        c = _frame(row.get("contact_frame"), n, f"interaction {i}: contact frame")
        s = _frame(row.get("separation_frame"), n, f"interaction {i}: separation frame")
        if c is not None and s is not None and s <= c:
            raise ReviewError(f"interaction {i}: separation ({s}) must come after contact ({c})")


def apply_update(item: ReviewItem, body: Any, reviewer: str) -> dict:
    """Validate a page's new state of one clip, record what changed and save review.json
    atomically. Returns the saved review (unchanged state: nothing written)."""
    if not isinstance(body, dict) or not isinstance(body.get("interactions"), list):
        raise ReviewError("expected {\"interactions\": [...], \"note\": str}")
    rows = body["interactions"]
    if len(rows) != len(item.original):
        raise ReviewError(f"this clip has {len(item.original)} interaction(s), got {len(rows)}")
    note = body.get("note", "")
    if not isinstance(note, str):
        raise ReviewError("note must be text")
    note = note[:MAX_NOTE]
    n = item.num_frames
    with item.lock:
        before = item.current()
        prev_note = item.note
        new = []
        for i, (row, orig) in enumerate(zip(rows, item.original)):
            if not isinstance(row, dict):
                raise ReviewError(f"interaction {i} must be an object")
            given = Row.of(row)
            cur = Row(orig.hand, orig.object, _frame(given.contact_frame, n, "contact frame"),
                      _frame(given.separation_frame, n, "separation frame"), given.rejected, given.accepted)
            c, s = cur.contact_frame, cur.separation_frame
            if c is not None and s is not None and s <= c:
                raise ReviewError(f"separation ({s}) must come after contact ({c})")
            cur.decision = decision(orig, cur)
            if cur.decision in ("accepted", "corrected") and not cur.rejected and (c is None or s is None):
                raise ReviewError("set both frames, or mark the interaction as no interaction")
            new.append(cur)
        changes = []
        for i, (a, b) in enumerate(zip(before, new)):
            for k in ("contact_frame", "separation_frame", "rejected", "accepted"):
                av, bv = getattr(a, k), getattr(b, k)
                if av != bv:
                    changes.append({"interaction": i, "field": k, "from": av, "to": bv})
        if note != prev_note:
            changes.append({"field": "note", "from": prev_note, "to": note})
        if not changes and item.review is not None:
            return item.review
        stamp = now_iso()
        history = item.history
        if changes:
            history.append({"time": stamp, "reviewer": reviewer, "changes": changes})
        review = {"format": FORMAT, "clip": item.name, "result": RESULT,
                  "result_sha256": _result_digest(item.out_dir / RESULT),
                  "reviewer": reviewer, "time": stamp, "note": note,
                  "reviewed": all(r.decision for r in new), "interactions": [r.to_dict() for r in new],
                  "history": history}
        target = item.out_dir / REVIEW
        if target.is_symlink():
            raise ReviewError(f"{target} is a symbolic link; refusing to write through it")
        atomic_write_json(target, review)
        item.review = review
        return review


def summary(item: ReviewItem, index: int) -> dict:
    """One queue row for the page (JSON; every string is shown as text, never as markup)."""
    r = item.result
    cur = item.current()
    return {"id": index, "name": item.name, "status": r.status, "method": r.method,
            "vlm": r.vlm, "simulated": bool(r.simulated),
            "num_frames": item.num_frames, "fps": item.fps,
            "contact_frame": r.contact_frame, "separation_frame": r.separation_frame,
            "contact_time_s": r.contact_time_s, "separation_time_s": r.separation_time_s,
            "confidence": item.confidence.confidence,
            "questions": r.vlm_calls if r.vlm_calls is not None else r.calls.total if r.calls else None,
            "cost_usd": r.usd, "interactions": len(item.original),
            "reviewed": all(x.decision for x in cur),
            "decisions": [x.decision for x in cur], "has_frames": item.source is not None,
            "current": cur[0].to_dict(("contact_frame", "separation_frame")) if cur else {},
            "error": r.error}


PLOT_POINTS = 1200   # samples per curve sent to the page (a long recording's curve is max-pooled to this)


def _curve(values: Any, step: int) -> list[float | None] | None:
    if not isinstance(values, list) or not values:
        return None
    out: list[float | None] = []
    for i in range(0, len(values), step):
        chunk = [float(v) for v in values[i:i + step]
                 if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)]
        out.append(max(chunk) if chunk else None)   # the peak of each stretch: no movement is hidden
    return out


def plot_data(result: LocateResult) -> dict:
    """What the page's speed plot draws (it follows the selected interaction and its
    corrections): each hand's speed (`hand_speed` of a result of every interaction, else the
    track's curve as "any"), sampled every `step` frames, its unit, the scene cuts."""
    hand_speed = result.hand_speed or {}
    n = max((len(v) for v in [result.speed, *hand_speed.values()] if isinstance(v, list)), default=0)
    step = max(1, -(-n // PLOT_POINTS))
    curves = {}
    for h, v in hand_speed.items():
        c = _curve(v, step)
        if c is not None:
            curves[str(h)] = c
    any_ = _curve(result.speed, step)
    if any_ is not None:
        curves["any"] = any_
    cuts = [as_int(c.get("frame")) for c in result.cuts or [] if isinstance(c, dict)]
    return {"step": step, "unit": result.speed_unit, "curves": curves, "cuts": [c for c in cuts if c is not None]}


def detail(item: ReviewItem, index: int) -> dict:
    out = summary(item, index)
    conf = item.confidence.interactions
    out.update(original=item.original_rows(), current=[r.to_dict() for r in item.current()], note=item.note,
               history=item.history[-20:],
               confidence_detail=[c.to_dict() for c in conf],
               warnings=[str(w) for w in item.result.warnings][:20],
               speed_plot=bool((item.out_dir / "speed.png").is_file()), plot=plot_data(item.result))
    return out
