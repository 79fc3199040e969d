"""result.json as typed records: `LocateResult` and the records inside it (docs/formats.md).

The localizer writes a result through `LocateResult.to_dict()`; the report, evaluation and the
batch summary read one back through `LocateResult.from_dict()` / `read_result()`, so no reader
guesses key names. Each record keeps the keys it does not know (`extra`) and, when read from a
file, the file's key order (`layout`): reading and writing back gives the same keys, values and
order, for every shape a result takes (one interaction, every interaction, a failed clip) and
for files written before `schema_version` existed (version 1). A newer version than this code
knows, or a file that is not a result, is a `ResultError` (one line, exit status 2).
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Callable, ClassVar

from .errors import InputError

#: the result.json schema this code writes; a file without the field is version 1
SCHEMA_VERSION = 1


class ResultError(InputError):
    """A result.json that cannot be read: malformed, or written by a newer schema."""


# ---- value checks ----------------------------------------------------------------------------

def _is_num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def as_int(v: Any) -> int | None:
    """An integer field of a record (None for null, booleans and non-numbers): a strategy's
    own keys may hold NumPy integers until written."""
    if v is None or isinstance(v, bool):
        return None
    try:
        return int(v)
    except (TypeError, ValueError):
        return None


_KINDS: dict[str, tuple[Callable[[Any], bool], str]] = {
    "int": (lambda v: isinstance(v, int) and not isinstance(v, bool), "an integer"),
    "num": (_is_num, "a number"),
    "str": (lambda v: isinstance(v, str), "a string"),
    "bool": (lambda v: isinstance(v, bool), "true or false"),
    "list": (lambda v: isinstance(v, list), "a list"),
    "dict": (lambda v: isinstance(v, dict), "an object"),
    "any": (lambda v: True, "anything"),
}


def _check(v: Any, kind: str, where: str) -> Any:
    """`kind` is a _KINDS name, "?" appended where null is allowed."""
    nullable = kind.endswith("?")
    ok, what = _KINDS[kind.rstrip("?")]
    if v is None and nullable:
        return None
    if not ok(v):
        raise ResultError(f"{where}: must be {what}{' or null' if nullable else ''} (got {json.dumps(v)[:40]})")
    return v


# ---- the record machinery --------------------------------------------------------------------

class _Record:
    """Typed fields named like their JSON keys; `KINDS` checks each on reading, `NESTED` parses
    records inside it. `extra`: keys this code does not know; `layout`: the key order of the
    dict it was read from (None: made in code, written in the writer's order, `OPTIONAL` keys
    left out while None)."""

    KINDS: ClassVar[dict[str, str]] = {}
    NESTED: ClassVar[dict[str, Callable[[Any, str], Any]]] = {}
    OPTIONAL: ClassVar[frozenset[str]] = frozenset()

    @classmethod
    def _keys(cls) -> tuple[str, ...]:
        return tuple(f.name for f in fields(cls) if f.name not in ("extra", "layout"))  # type: ignore[arg-type]

    @classmethod
    def from_dict(cls, d: Any, where: str = "result"):
        if not isinstance(d, dict):
            raise ResultError(f"{where}: must be a JSON object (got {type(d).__name__})")
        known = set(cls._keys())
        kw: dict[str, Any] = {}
        for k in known & d.keys():
            v = d[k]
            kind = cls.KINDS.get(k)
            if kind:
                _check(v, kind, f"{where}.{k}")
            if k in cls.NESTED and v is not None:
                v = cls.NESTED[k](v, f"{where}.{k}")
            kw[k] = v
        return cls(**kw, extra={k: v for k, v in d.items() if k not in known}, layout=tuple(d))  # type: ignore[call-arg]

    def _canonical(self) -> list[str]:
        return [k for k in self._keys() if not (k in self.OPTIONAL and getattr(self, k) is None)] + list(self.extra)

    def to_dict(self) -> dict:
        keys = list(self.layout) if self.layout is not None else self._canonical()  # type: ignore[attr-defined]
        if self.layout is not None:   # optional keys set since it was read
            keys += [k for k in self.OPTIONAL if k not in self.layout and getattr(self, k) is not None]  # type: ignore[attr-defined]
        names = set(self._keys())
        out: dict[str, Any] = {}
        for k in keys:
            if k in names:
                out[k] = _dump(getattr(self, k))
            elif k in self.extra:  # type: ignore[attr-defined]
                out[k] = self.extra[k]  # type: ignore[attr-defined]
        return out


def _dump(v: Any) -> Any:
    if isinstance(v, _Record):
        return v.to_dict()
    if isinstance(v, BracketRecord):
        return v.to_json()
    if isinstance(v, list):
        return [_dump(x) for x in v]
    if isinstance(v, dict):
        return {k: _dump(x) for k, x in v.items()}
    return v


def _list_of(cls) -> Callable[[Any, str], list]:
    def parse(v: Any, where: str) -> list:
        _check(v, "list", where)
        return [cls.from_dict(x, f"{where}[{i}]") for i, x in enumerate(v)]
    return parse


def _dict_of(cls) -> Callable[[Any, str], dict]:
    def parse(v: Any, where: str) -> dict:
        _check(v, "dict", where)
        return {k: cls.from_dict(x, f"{where}.{k}") for k, x in v.items()}
    return parse


def _one(cls) -> Callable[[Any, str], Any]:
    return lambda v, where: cls.from_dict(v, where)


_EXTRA = dict(default_factory=dict, repr=False, compare=False)
_LAYOUT = dict(default=None, repr=False, compare=False)


# ---- rounds ----------------------------------------------------------------------------------

@dataclass
class Round(_Record):
    """One localizer call and what followed it (one entry of a trial's `rounds`). The strategy's
    own keys (keyframes and anchor for EgoLoc, window for T-PIVOT, ...) sit in `strategy`, written
    right after `round`."""

    event: str
    round: int
    grid_frames: list[int]
    strategy: dict[str, Any] = field(default_factory=dict)   # keyframes/anchor (egoloc), window (tpivot) ...
    grid_image: str | None = None          # path relative to the output folder
    answer_ok: bool = False
    answer_tile: int | None = None         # 1-based; None when none/failed
    answer_frame: int | None = None
    answer_none: bool = False              # the model said no tile fits (-1)
    raw: str | None = None
    error: str | None = None
    cached: bool = False
    estimate: int | None = None            # the frame this round proposes
    estimate_source: str = "answer"        # "answer" | "anchor: none" | "anchor: error" | ...
    vlm_verdict: bool | None = None        # discriminator: True = the state after the event is visible
    vlm_raw: str | None = None
    speed: float | None = None
    speed_verdict: bool | None = None      # within the slowest mu_vel of the clip
    accepted: bool | None = None           # None: not checked (feedback off or last round)
    outcome: str = ""
    image_size: list[int] | None = None       # [w, h] of the grid image sent (cost accounting)
    state_image_size: list[int] | None = None  # [w, h] of the discriminator's frame, when asked
    state_image: str | None = None             # that frame as shown, relative to the output folder (saved runs)
    tile_size: list[int] | None = None         # [w, h] of each grid tile as sent (crops on)
    tile_crops: list[list[int] | None] | None = None   # per tile: its crop [x0, y0, x1, y1) in frame px,
                                                       # null = the whole frame (crops on)
    state_crop: list[int] | None = None        # the discriminator frame's crop (crops on, hand tracked)
    grid_contains_truth: bool | None = None   # filled AFTER localization, for reporting only
    grid_distance_to_truth: int | None = None
    layout: tuple[str, ...] | None = field(**_LAYOUT)

    KINDS: ClassVar[dict[str, str]] = {
        "event": "str", "round": "int", "grid_frames": "list", "grid_image": "str?", "answer_tile": "int?",
        "answer_frame": "int?", "estimate": "int?", "vlm_verdict": "bool?", "speed_verdict": "bool?",
        "accepted": "bool?", "speed": "num?", "image_size": "list?", "state_image_size": "list?",
        "state_image": "str?", "raw": "str?", "vlm_raw": "str?", "error": "str?", "tile_size": "list?",
        "tile_crops": "list?", "state_crop": "list?"}
    # written only when saved (state_image) or when tiles may be crops (the rest)
    OPTIONAL: ClassVar[frozenset[str]] = frozenset({"state_image", "tile_size", "tile_crops", "state_crop"})

    @property
    def extra(self) -> dict[str, Any]:
        return self.strategy

    def place(self, frame: int, speed) -> None:
        """This round's estimate, with the hand's speed there (None where it is unknown)."""
        v = float(speed[frame])
        self.estimate = frame
        self.speed = v if math.isfinite(v) else None

    @classmethod
    def _keys(cls) -> tuple[str, ...]:
        return tuple(f.name for f in fields(cls) if f.name not in ("strategy", "layout"))

    @classmethod
    def from_dict(cls, d: Any, where: str = "round") -> "Round":
        if not isinstance(d, dict):
            raise ResultError(f"{where}: must be a JSON object (got {type(d).__name__})")
        for k in ("event", "round", "grid_frames"):
            if k not in d:
                raise ResultError(f"{where}: no '{k}'")
        known = set(cls._keys())
        for k, kind in cls.KINDS.items():
            if k in d:
                _check(d[k], kind, f"{where}.{k}")
        return cls(**{k: d[k] for k in known & d.keys()}, strategy={k: v for k, v in d.items() if k not in known},
                   layout=tuple(d))

    def _canonical(self) -> list[str]:
        rest = [k for k in self._keys() if k not in ("event", "round")
                and not (k in self.OPTIONAL and getattr(self, k) is None)]
        return ["event", "round", *self.strategy, *rest]

    # what the readers need, named once
    @property
    def keyframes(self) -> list[int]:
        return [int(f) for f in self.strategy.get("keyframes") or []]

    @property
    def anchor(self) -> int | None:
        a = self.strategy.get("anchor")
        return int(a) if isinstance(a, int) and not isinstance(a, bool) else None

    @property
    def window(self) -> list[int] | None:
        w = self.strategy.get("window")
        return w if isinstance(w, list) and len(w) == 2 else None

    @property
    def edge_anchor(self) -> int | None:
        """The speed prior's frame the search placed its first grid by (fast, adaptive)."""
        return as_int(self.strategy.get("edge_anchor"))

    @property
    def exact(self) -> bool:
        """The answer left a single frame possible (a bracket search pinned it)."""
        return self.strategy.get("exact") is True

    @property
    def stride(self) -> int | None:
        """The largest gap between the grid's pictures, where the strategy records it."""
        return as_int(self.strategy.get("stride"))

    @property
    def answered_tile(self) -> int | None:
        """The tile the answer names (None: none of the tiles, or no usable answer)."""
        return None if self.answer_none else self.answer_tile

    @property
    def answered_frame(self) -> int | None:
        """The frame the answer names (None: none of the tiles, or no usable answer)."""
        if self.answer_none:
            return None
        if self.answer_frame is not None:
            return int(self.answer_frame)
        t = self.answer_tile
        return int(self.grid_frames[t - 1]) if t is not None and 1 <= t <= len(self.grid_frames) else None

    @property
    def asked_discriminator(self) -> bool:
        """Whether the round asked the VLM discriminator (a second question)."""
        return self.vlm_verdict is not None or self.vlm_raw is not None


# ---- trials and interactions -----------------------------------------------------------------

@dataclass
class TrialInteraction(_Record):
    """One interaction as one trial found it (a trial's `interactions`)."""

    hand: str | None = None
    contact_frame: int | None = None
    separation_frame: int | None = None
    extra: dict[str, Any] = field(**_EXTRA)
    layout: tuple[str, ...] | None = field(**_LAYOUT)

    KINDS: ClassVar[dict[str, str]] = {"hand": "str?", "contact_frame": "int?", "separation_frame": "int?"}


@dataclass
class Trial(_Record):
    """One trial (a `trials` entry): its frames, status per event and rounds. A trial of every
    interaction lists them in `interactions`; its top-level frames are the first one's."""

    trial: int | None = None
    seed: int | None = None
    contact_frame: int | None = None
    separation_frame: int | None = None
    contact_status: str | None = None
    separation_status: str | None = None
    notes: list[str] | None = None
    interactions: list[TrialInteraction] | None = None
    rounds: list[Round] = field(default_factory=list)
    contact_file: str | None = None
    separation_file: str | None = None
    extra: dict[str, Any] = field(**_EXTRA)
    layout: tuple[str, ...] | None = field(**_LAYOUT)

    KINDS: ClassVar[dict[str, str]] = {
        "trial": "int?", "seed": "int?", "contact_frame": "int?", "separation_frame": "int?",
        "contact_status": "str?", "separation_status": "str?", "notes": "list?", "contact_file": "str?",
        "separation_file": "str?"}
    NESTED: ClassVar[dict] = {"rounds": _list_of(Round), "interactions": _list_of(TrialInteraction)}
    OPTIONAL: ClassVar[frozenset[str]] = frozenset({"contact_status", "separation_status", "notes", "interactions",
                                                    "contact_file", "separation_file"})
    #: the key order of a one-interaction trial (its file names may be null: a video)
    ONE: ClassVar[tuple[str, ...]] = ("trial", "seed", "contact_frame", "separation_frame", "contact_status",
                                      "separation_status", "notes", "rounds", "contact_file", "separation_file")
    #: the key order of a trial of one interaction of many (an `interactions` entry's `trials`)
    OF_INTERACTION: ClassVar[tuple[str, ...]] = ("trial", "rounds", "contact_frame", "contact_status",
                                                 "separation_frame", "separation_status")

    @property
    def questions(self) -> int:
        """VLM questions the trial asked: one per grid shown, one more per discriminator."""
        return sum(1 for r in self.rounds if r.grid_frames) + sum(1 for r in self.rounds if r.asked_discriminator)


@dataclass
class EventRecord(_Record):
    """One event found of one hand (`events`, and each interaction's `events`)."""

    hand: str | None = None
    event: str | None = None
    frame: int | None = None
    time_s: float | None = None
    bracket: list[int] | None = None
    source: str | None = None
    status: str | None = None
    pair: dict | None = None
    confidence: float | None = None        # `events` entries only
    image: str | None = None               # the frame's picture, when saved
    extra: dict[str, Any] = field(**_EXTRA)
    layout: tuple[str, ...] | None = field(**_LAYOUT)

    KINDS: ClassVar[dict[str, str]] = {"hand": "str?", "event": "str?", "frame": "int?", "time_s": "num?",
                                       "status": "str?", "confidence": "num?", "image": "str?"}
    OPTIONAL: ClassVar[frozenset[str]] = frozenset({"confidence", "image"})


@dataclass
class Interaction(_Record):
    """One interaction found (`interactions`, sorted by contact frame)."""

    hand: str | None = None
    contact_frame: int | None = None
    separation_frame: int | None = None
    contact_time_s: float | None = None
    separation_time_s: float | None = None
    status: str | None = None
    trials: list[Trial] = field(default_factory=list)
    confidence: float | None = None
    contact_confidence: float | None = None
    separation_confidence: float | None = None
    events: dict[str, EventRecord] = field(default_factory=dict)
    extra: dict[str, Any] = field(**_EXTRA)
    layout: tuple[str, ...] | None = field(**_LAYOUT)

    KINDS: ClassVar[dict[str, str]] = {
        "hand": "str?", "contact_frame": "int?", "separation_frame": "int?", "contact_time_s": "num?",
        "separation_time_s": "num?", "status": "str?", "confidence": "num?", "contact_confidence": "num?",
        "separation_confidence": "num?"}
    NESTED: ClassVar[dict] = {"trials": _list_of(Trial), "events": _dict_of(EventRecord)}


@dataclass(frozen=True)
class BracketRecord:
    """One bracket a hand's recording was cut into (`brackets`: {hand: [[start, end, kind]]}):
    frames [start, end] holding at most one state change; `kind` says how its ends were cut."""

    start: int
    end: int
    kind: str

    def to_json(self) -> list:
        return [self.start, self.end, self.kind]

    @classmethod
    def from_json(cls, v: Any, where: str) -> "BracketRecord":
        if not (isinstance(v, list) and len(v) == 3 and _KINDS["int"][0](v[0]) and _KINDS["int"][0](v[1])
                and isinstance(v[2], str)):
            raise ResultError(f"{where}: must be [start, end, kind] (got {json.dumps(v)[:40]})")
        return cls(v[0], v[1], v[2])


def _brackets(v: Any, where: str) -> dict[str, list[BracketRecord]]:
    _check(v, "dict", where)
    out = {}
    for h, brs in v.items():
        _check(brs, "list", f"{where}.{h}")
        out[h] = [BracketRecord.from_json(b, f"{where}.{h}[{i}]") for i, b in enumerate(brs)]
    return out


# ---- truth, cost, provenance -----------------------------------------------------------------

@dataclass
class GroundTruth(_Record):
    """The annotation, when the run was given one (evaluation and reporting only; read after
    localization)."""

    contact_frame: int | None = None
    separation_frame: int | None = None
    note: str | None = None
    interactions: list[TrialInteraction] | None = None
    extra: dict[str, Any] = field(**_EXTRA)
    layout: tuple[str, ...] | None = field(**_LAYOUT)

    KINDS: ClassVar[dict[str, str]] = {"contact_frame": "int?", "separation_frame": "int?", "note": "str?"}
    NESTED: ClassVar[dict] = {"interactions": _list_of(TrialInteraction)}
    OPTIONAL: ClassVar[frozenset[str]] = frozenset({"contact_frame", "separation_frame", "interactions"})

    def frames(self) -> dict[str, int]:
        """{event: true frame} of the events the annotation gives."""
        return {ev: f for ev, f in (("contact", self.contact_frame), ("separation", self.separation_frame))
                if f is not None}


@dataclass
class GridRecall(_Record):
    """How often the grids shown held the true frame (annotated clips): the fraction of grids
    within gamma frames of it, per event, and of the first round's grids."""

    grids: int = 0
    exact: float | None = None
    within_1: float | None = None
    within_2: float | None = None
    within_3: float | None = None
    contact: float | None = None
    separation: float | None = None
    first_round: float | None = None
    extra: dict[str, Any] = field(**_EXTRA)
    layout: tuple[str, ...] | None = field(**_LAYOUT)

    KINDS: ClassVar[dict[str, str]] = {"grids": "int", **{k: "num?" for k in (
        "exact", "within_1", "within_2", "within_3", "contact", "separation", "first_round")}}


@dataclass
class ModelCost(_Record):
    image_tokens: int | None = None
    prompt_tokens: int | None = None
    completion_tokens: int | None = None
    usd: float | None = None
    extra: dict[str, Any] = field(**_EXTRA)
    layout: tuple[str, ...] | None = field(**_LAYOUT)

    KINDS: ClassVar[dict[str, str]] = {"image_tokens": "int?", "prompt_tokens": "int?",
                                       "completion_tokens": "int?", "usd": "num?"}


@dataclass
class VLMCost(_Record):
    """What the questions asked would cost on each priced model (egoloc.vlm.accounting), whichever
    backend answered them."""

    questions: int = 0
    models: dict[str, ModelCost] = field(default_factory=dict)
    prices_per_mtok: dict[str, list[float]] = field(default_factory=dict)
    prices_as_of: str | None = None
    extra: dict[str, Any] = field(**_EXTRA)
    layout: tuple[str, ...] | None = field(**_LAYOUT)

    KINDS: ClassVar[dict[str, str]] = {"questions": "int", "models": "dict", "prices_per_mtok": "dict",
                                       "prices_as_of": "str?"}
    NESTED: ClassVar[dict] = {"models": _dict_of(ModelCost)}


@dataclass
class Provenance(_Record):
    """What made the result: version, method, backend, mode, parameters, seeds, prompts, track."""

    egoloc_version: str | None = None
    method: str | None = None
    vlm: dict | None = None
    mode: str | None = None
    params: dict = field(default_factory=dict)
    seed: int | None = None
    trial_seeds: list[int] | None = None
    consensus: str | None = None
    prompts: dict | None = None
    distinct_pictures: int | None = None
    track: dict | None = None
    extra: dict[str, Any] = field(**_EXTRA)
    layout: tuple[str, ...] | None = field(**_LAYOUT)

    KINDS: ClassVar[dict[str, str]] = {"egoloc_version": "str?", "method": "str?", "vlm": "dict?", "mode": "str?",
                                       "params": "dict", "trial_seeds": "list?", "consensus": "str?",
                                       "prompts": "dict?", "track": "dict?"}
    OPTIONAL: ClassVar[frozenset[str]] = frozenset({"method", "vlm", "mode", "trial_seeds", "consensus", "prompts",
                                                    "distinct_pictures", "track"})

    @property
    def hand(self) -> str | None:
        """The hand the track followed ("right"/"left"), when it says."""
        t = self.track or {}
        for h in (t.get("hand"), (t.get("params") or {}).get("hand")):
            if h in ("right", "left"):
                return h
        return None


@dataclass
class Calls(_Record):
    localizer: int = 0
    discriminator: int = 0
    total: int = 0
    extra: dict[str, Any] = field(**_EXTRA)
    layout: tuple[str, ...] | None = field(**_LAYOUT)

    KINDS: ClassVar[dict[str, str]] = {"localizer": "int", "discriminator": "int", "total": "int"}


@dataclass
class Timings(_Record):
    track_s: float | None = None
    localize_s: float | None = None
    total_s: float | None = None
    extra: dict[str, Any] = field(**_EXTRA)
    layout: tuple[str, ...] | None = field(**_LAYOUT)

    KINDS: ClassVar[dict[str, str]] = {"track_s": "num?", "localize_s": "num?", "total_s": "num?"}


# ---- the result ------------------------------------------------------------------------------

@dataclass
class LocateResult(_Record):
    """One clip's result.json (docs/formats.md)."""

    schema_version: int = SCHEMA_VERSION
    clip: str | None = None
    clip_path: str | None = None
    method: str | None = None
    vlm: str | None = None
    simulated: bool = False
    status: str = "ok"
    error: str | None = None
    contact_frame: int | None = None
    separation_frame: int | None = None
    contact_file: str | None = None
    separation_file: str | None = None
    contact_time_s: float | None = None
    separation_time_s: float | None = None
    fps: float | None = None
    num_frames: int | None = None
    vlm_calls: int = 0
    prompt_tokens: int | None = None
    completion_tokens: int | None = None
    trials: list[Trial] = field(default_factory=list)
    provenance: Provenance = field(default_factory=Provenance)
    mode: str | None = None
    calls: Calls | None = None
    vlm_stats: dict | None = None
    cost_usd: float | None = None
    cost: VLMCost | None = None
    latency_s: float | None = None
    grid_recall: GridRecall | None = None
    timings: Timings | None = None
    speed: list[float | None] | None = None
    speed_unit: str | None = None
    frame_images: dict[str, str] = field(default_factory=dict)
    speed_plot: str | None = None
    warnings: list[str] = field(default_factory=list)
    ground_truth: GroundTruth | None = None
    interactions: list[Interaction] | None = None
    events: list[EventRecord] | None = None
    brackets: dict[str, list[BracketRecord]] | None = None   # per hand ("hand": a track of one unnamed hand)
    hands: list[str | None] | None = None  # the hands searched, in order (None: a track of one unnamed hand)
    hand_speed: dict | None = None
    coverage: dict | None = None            # every interaction: where each hand's state was observed
    cuts: list[dict] | None = None          # scene cuts the track found: [{"frame", "time_s"}] (none: left out)
    extra: dict[str, Any] = field(**_EXTRA)
    layout: tuple[str, ...] | None = field(**_LAYOUT)

    KINDS: ClassVar[dict[str, str]] = {
        "schema_version": "int", "clip": "str?", "clip_path": "str?", "method": "str?", "vlm": "str?",
        "simulated": "bool", "status": "str", "error": "str?", "contact_frame": "int?", "separation_frame": "int?",
        "contact_file": "str?", "separation_file": "str?", "contact_time_s": "num?", "separation_time_s": "num?",
        "fps": "num?", "num_frames": "int?", "vlm_calls": "int?", "prompt_tokens": "int?",
        "completion_tokens": "int?", "trials": "list", "provenance": "dict", "mode": "str?", "calls": "dict?",
        "vlm_stats": "dict?", "cost_usd": "num?", "cost": "dict?", "latency_s": "num?", "grid_recall": "dict?",
        "timings": "dict?", "speed": "list?", "speed_unit": "str?", "frame_images": "dict?", "speed_plot": "str?",
        "warnings": "list?", "ground_truth": "dict?", "interactions": "list?", "events": "list?",
        "brackets": "dict?", "hands": "list?", "hand_speed": "dict?", "coverage": "dict?", "cuts": "list?"}
    NESTED: ClassVar[dict] = {
        "trials": _list_of(Trial), "provenance": _one(Provenance), "calls": _one(Calls), "cost": _one(VLMCost),
        "grid_recall": _one(GridRecall), "timings": _one(Timings), "ground_truth": _one(GroundTruth),
        "interactions": _list_of(Interaction), "events": _list_of(EventRecord), "brackets": _brackets}
    OPTIONAL: ClassVar[frozenset[str]] = frozenset({"error", "ground_truth", "interactions", "events", "brackets",
                                                    "hands", "hand_speed", "coverage", "cuts"})
    #: the key order of a clip that failed before it was localized (egoloc.batch)
    FAILED: ClassVar[tuple[str, ...]] = (
        "schema_version", "clip", "method", "vlm", "simulated", "status", "error", "contact_frame",
        "separation_frame", "contact_time_s", "separation_time_s", "fps", "num_frames", "vlm_calls",
        "prompt_tokens", "completion_tokens", "trials", "clip_path", "provenance")

    @classmethod
    def from_dict(cls, d: Any, where: str = "result") -> "LocateResult":
        if not isinstance(d, dict):
            raise ResultError(f"{where}: not a result (a JSON object is expected, got {type(d).__name__})")
        v = d.get("schema_version", 1)
        _check(v, "int", f"{where}: schema_version")
        if v > SCHEMA_VERSION:
            raise ResultError(f"{where}: result schema version {v} is newer than this egoloc reads "
                              f"({SCHEMA_VERSION}); upgrade egoloc")
        if v < 1:
            raise ResultError(f"{where}: unknown result schema version {v}")
        if "status" not in d:
            raise ResultError(f"{where}: not a result (no 'status')")
        res = super().from_dict(d, where)
        if res.frame_images is None:
            res.frame_images = {}
        if res.warnings is None:
            res.warnings = []
        if "schema_version" not in d:   # version 1 written before the field: it is added on writing
            res.layout = ("schema_version", *res.layout)
        return res

    @classmethod
    def failed(cls, **kw: Any) -> "LocateResult":
        """The result of a clip that failed before localization (status "error", the message in `error`)."""
        return cls(status="error", layout=cls.FAILED, **kw)

    # ---- what readers ask, named once
    @property
    def found(self) -> dict[str, int | None]:
        return {"contact": self.contact_frame, "separation": self.separation_frame}

    @property
    def truth(self) -> dict[str, int]:
        """{event: true frame} when the result records the annotation; {} otherwise."""
        return self.ground_truth.frames() if self.ground_truth else {}

    @property
    def rounds(self) -> list[Round]:
        return [r for t in self.trials for r in t.rounds]

    @property
    def cut_frames(self) -> list[int]:
        """The first frame of every new scene the track found (`cuts`), in order."""
        return sorted(int(c["frame"]) for c in self.cuts or []
                      if isinstance(c, dict) and isinstance(c.get("frame"), int) and not isinstance(c["frame"], bool))

    @property
    def usd(self) -> float | None:
        """What the VLM calls cost by the backend's own count (priced backends), when it says."""
        v = self.cost_usd if self.cost_usd is not None else (self.vlm_stats or {}).get("cost_usd")
        return float(v) if _is_num(v) else None

    @property
    def total_s(self) -> float | None:
        return self.timings.total_s if self.timings else None

    @property
    def confidence_cap(self) -> dict | None:
        """{"value", "reason"}: the most any confidence of this result may be (the offline judge
        without depth), when it records one."""
        cap = self.extra.get("confidence_cap")
        return cap if isinstance(cap, dict) else None

    @property
    def hand(self) -> str | None:
        """The hand a one-interaction result is about, when the track says."""
        h = self.extra.get("hand")
        return h if h in ("right", "left") else self.provenance.hand


def read_result(path: str | Path) -> LocateResult:
    """A result.json from disk; ResultError (one line naming the file) when it is not one."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ResultError(f"{p}: no such file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ResultError(f"{p}: cannot read ({getattr(e, 'strerror', None) or e})") from None
    try:
        d = json.loads(text)
    except (ValueError, RecursionError) as e:
        raise ResultError(f"{p}: not JSON ({' '.join(str(e).split())[:80]})") from None
    return LocateResult.from_dict(d, str(p))
