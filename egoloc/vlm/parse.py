"""The one answer parser. Models answer in many shapes ("3", "The answer is 3.", {"answer": 3},
"**Tile 3**", "Yes, they are touching"); every backend's raw text goes through here so a reply
means the same thing whoever produced it. Parsing never raises: an unreadable, ambiguous,
out-of-range or refused reply is a failure with a reason.
"""
from __future__ import annotations

import json
import re
from dataclasses import dataclass


@dataclass(frozen=True)
class ParsedTile:
    ok: bool
    tile: int | None = None      # 1-based tile number as shown on the grid
    none: bool = False           # the model said -1 / none of them
    error: str | None = None


@dataclass(frozen=True)
class ParsedState:
    ok: bool
    value: bool | None = None    # the answer to the question asked (yes = the state after the event)
    error: str | None = None


MAX_REPLY_CHARS = 20_000   # longer replies are cut: a rambling model must not make parsing slow

_REFUSAL = re.compile(
    r"\b(?:i\s*(?:can(?:no|')?t|am\s+(?:not\s+able|unable)\s+to|'m\s+(?:not\s+able|unable)\s+to|won't|will\s+not)"
    r"\s+(?:help|assist|comply|determine|answer|provide|identify|tell|analy[sz]e|process|view|make|say|decide)"
    r"|unable\s+to\s+(?:help|assist|determine|answer|tell)|i(?:'m|\s+am)\s+sorry|as\s+an\s+ai)\b", re.I)
# an integer that is not part of a decimal, a word, or a range like 1-4
_INT = re.compile(r"(?<![\w.\-])(-?\d{1,6})(?![\w]|\.\d|-\d)")
_CUE = r"(?:\s*(?:is|would\s+be|will\s+be|should\s+be|was|=|:|#|no\.?|number)\s*)*[\s*_`\"'(\[#:]*"
_ANSWER_CUE = re.compile(r"\b(?:final\s+answer|answer|answered)\b" + _CUE + r"(-?\d{1,6})\b", re.I)
_OTHER_CUE = re.compile(
    r"\b(?:number|choice|choose|chose|select|selected|pick|picked|tile|frame|image|picture|option)\b"
    + _CUE + r"(-?\d{1,6})\b", re.I)
_NONE_WORDS = re.compile(r"^\W*(?:none(?:\s+of\s+(?:them|the\s+\w+))?|n/?a|no\s+(?:frame|tile|answer))\W*$", re.I)
_JSON_KEYS = ("answer", "final_answer", "number", "tile", "choice", "frame", "index", "result", "value")


def _clean(text: object) -> str:
    s = text if isinstance(text, str) else ("" if text is None else str(text))
    s = s[:MAX_REPLY_CHARS]
    s = re.sub(r"```[a-zA-Z]*", " ", s)
    s = re.sub(r"<think>.*?</think>", " ", s, flags=re.S | re.I)   # reasoning models' scratchpad
    return s.strip()


def _json_value(s: str) -> object:
    """The answer field of a JSON object (or a bare JSON scalar) in the text, else None."""
    for m in re.finditer(r"\{[^{}]*\}", s):
        try:
            obj = json.loads(m.group(0))
        except (ValueError, RecursionError):
            continue
        if isinstance(obj, dict):
            low = {str(k).lower(): v for k, v in obj.items()}
            for k in _JSON_KEYS:
                if k in low:
                    return low[k]
    try:
        obj = json.loads(s)
    except (ValueError, RecursionError):
        return None
    return obj if isinstance(obj, (int, float, str, bool)) else None


def _as_int(v: object) -> int | None:
    if isinstance(v, bool):
        return None
    if isinstance(v, int):
        return v
    if isinstance(v, float) and v.is_integer() and abs(v) < 1e6:
        return int(v)
    if isinstance(v, str):
        m = re.fullmatch(r"\s*[#(\[]*\s*(-?\d{1,6})(?:\.0+)?\s*[)\].]*\s*", v)
        if m:
            return int(m.group(1))
    return None


def _check_tile(v: int, n: int) -> ParsedTile:
    if v == -1:
        return ParsedTile(ok=True, none=True)
    if 1 <= v <= n:
        return ParsedTile(ok=True, tile=v)
    return ParsedTile(ok=False, error=f"number {v} is out of range 1..{n}")


def _one(values: list[int]) -> int | None | str:
    distinct = list(dict.fromkeys(values))
    if not distinct:
        return None
    return distinct[0] if len(distinct) == 1 else "ambiguous"


def parse_tile(text: object, n_tiles: int) -> ParsedTile:
    """A tile number in 1..n_tiles, or none (-1); anything else is a failure."""
    try:
        return _parse_tile(text, int(n_tiles))
    except Exception as e:  # pragma: no cover - parsing must never take a run down
        return ParsedTile(ok=False, error=f"parser error: {type(e).__name__}")


def _parse_tile(text: object, n: int) -> ParsedTile:
    s = _clean(text)
    if not s:
        return ParsedTile(ok=False, error="empty reply")
    j = _as_int(_json_value(s))
    if j is not None:
        return _check_tile(j, n)
    first_line = s.splitlines()[0]
    lead = re.fullmatch(r"[\W_]*?(-?\d{1,6})[\W_]*", first_line)
    if lead and "\n" in s:                     # "3" on its own line, then an explanation
        return _check_tile(int(lead.group(1)), n)
    for cue in (_ANSWER_CUE, _OTHER_CUE):
        v = _one([int(m.group(1)) for m in cue.finditer(s)])
        if v == "ambiguous":
            break                         # fall through to the whole-text rule: different numbers -> failure
        if v is not None:
            return _check_tile(v, n)
    nums = [int(m.group(1)) for m in _INT.finditer(s)]
    if _REFUSAL.search(s):
        return ParsedTile(ok=False, error="the model declined to answer")
    v = _one(nums)
    if v is None:
        if _NONE_WORDS.match(s):
            return ParsedTile(ok=True, none=True)
        return ParsedTile(ok=False, error="no number in the reply")
    if v == "ambiguous":
        return ParsedTile(ok=False, error="several different numbers in the reply")
    return _check_tile(v, n)


_YES = {"yes", "y", "yeah", "yep", "true", "correct", "affirmative"}
_NO = {"no", "n", "nope", "false", "incorrect", "negative"}
_WORD = re.compile(r"[a-z]+")
# phrases that state the contact state itself; negations are matched (and removed) first
_M = r"(?:obvious|clear|any|direct|physical|visible)\s+"
_NEG_CONTACT = re.compile(rf"\b(?:not\s+(?:in\s+(?:{_M})?contact|touching|holding|grasping|gripping|in\s+touch)"
                          rf"|no\s+(?:{_M})?contact)\b", re.I)
_NEG_SEPARATION = re.compile(rf"\b(?:not\s+(?:separated|apart|in\s+(?:{_M})?separation)|no\s+(?:{_M})?(?:separation|gap))\b", re.I)
_SEPARATED = re.compile(rf"\b(?:separated|apart|in\s+(?:{_M})?separation|released|let\s+go)\b", re.I)
_CONTACT = re.compile(rf"\b(?:in\s+(?:{_M})?contact|touching|holding|grasping|gripping)\b", re.I)


def _stated_contact(s: str) -> bool | None:
    """True/False when the text states contact / separation (and not both), else None."""
    sep, con = bool(_NEG_CONTACT.search(s)), bool(_NEG_SEPARATION.search(s))
    rest = _NEG_SEPARATION.sub(" ", _NEG_CONTACT.sub(" ", s))
    sep |= bool(_SEPARATED.search(rest))
    con |= bool(_CONTACT.search(rest))
    return con if sep != con else None


def _as_bool(v: object) -> bool | None:
    if isinstance(v, bool):
        return v
    if isinstance(v, str):
        w = v.strip().strip(".!").lower()
        if w in _YES:
            return True
        if w in _NO:
            return False
    return None


def parse_state(text: object, event: str) -> ParsedState:
    """Yes/no to the discriminator question of `event`: for "contact", True = in obvious contact;
    for "separation", True = in obvious separation. Also reads "true/false" and statements of the
    state ("they are touching", "not in contact", "separated")."""
    try:
        return _parse_state(text, event)
    except Exception as e:  # pragma: no cover
        return ParsedState(ok=False, error=f"parser error: {type(e).__name__}")


def _from_state(in_contact: bool, event: str) -> ParsedState:
    return ParsedState(ok=True, value=in_contact if event == "contact" else not in_contact)


def _parse_state(text: object, event: str) -> ParsedState:
    s = _clean(text)
    if not s:
        return ParsedState(ok=False, error="empty reply")
    low = s.lower()
    words = _WORD.findall(low)
    lead = words[1] if words[:1] == ["answer"] and len(words) > 1 else (words[0] if words else "")
    if lead in _YES:
        return ParsedState(ok=True, value=True)
    if lead in _NO and not low.lstrip("*_`\"' ").startswith(("no contact", "no obvious", "no clear", "no visible", "no gap", "no separation", "no physical")):
        return ParsedState(ok=True, value=False)
    jv = _json_value(s)
    if jv is not None:
        b = _as_bool(jv)
        if b is not None:
            return ParsedState(ok=True, value=b)
    if "{" in s:
        for k, state in (("contact", True), ("in_contact", True), ("separated", False), ("separation", False)):
            m = re.search(r'"' + k + r'"\s*:\s*(true|false|"yes"|"no")', low)
            if m:
                return _from_state((m.group(1) in ("true", '"yes"')) == state, event)
    m = re.search(r"\banswer\b\W{0,4}(?:is\W{0,3})?([a-z]+)", low)
    if m and _as_bool(m.group(1)) is not None:
        return ParsedState(ok=True, value=_as_bool(m.group(1)))
    if _REFUSAL.search(s):
        return ParsedState(ok=False, error="the model declined to answer")
    bare = re.sub(r"[\W_]+", " ", low).strip()
    if bare in ("contact", "in contact", "touching", "obvious contact"):
        return _from_state(True, event)
    if bare in ("separation", "separated", "apart", "obvious separation", "in separation"):
        return _from_state(False, event)
    stated = _stated_contact(s)
    if stated is not None:
        return _from_state(stated, event)
    yn = {w in _YES for w in words if w in _YES or w in _NO}
    if len(yn) == 1:
        return ParsedState(ok=True, value=yn.pop())
    return ParsedState(ok=False, error="no clear yes or no in the reply")


@dataclass(frozen=True)
class ParsedPair:
    ok: bool
    value: str | None = None     # "contact" | "separation" | "neither"
    error: str | None = None


PAIR_VALUES = ("contact", "separation", "neither")
_PAIR_WORDS = {"contact": "contact", "contacted": "contact", "touch": "contact", "touching": "contact",
               "grasp": "contact", "separation": "separation", "separated": "separation", "release": "separation",
               "released": "separation", "neither": "neither", "none": "neither", "nothing": "neither"}


def parse_pair(text: object) -> ParsedPair:
    """The answer to the pair question: one of contact, separation or neither (also read from a
    JSON answer field, or as the one such word in the reply)."""
    try:
        s = _clean(text)
        if not s:
            return ParsedPair(ok=False, error="empty reply")
        jv = _json_value(s)
        if isinstance(jv, str) and _PAIR_WORDS.get(jv.strip().strip(".!").lower()):
            return ParsedPair(ok=True, value=_PAIR_WORDS[jv.strip().strip(".!").lower()])
        low = s.lower()
        if re.search(r"\bno\s+(?:change|event)\b", low):
            return ParsedPair(ok=True, value="neither")
        if _REFUSAL.search(s):
            return ParsedPair(ok=False, error="the model declined to answer")
        found = {_PAIR_WORDS[w] for w in _WORD.findall(low) if w in _PAIR_WORDS}
        if len(found) == 1:
            return ParsedPair(ok=True, value=found.pop())
        return ParsedPair(ok=False, error="no single answer of contact, separation or neither in the reply")
    except Exception as e:  # pragma: no cover
        return ParsedPair(ok=False, error=f"parser error: {type(e).__name__}")


# ---- the per-frame state question (docs/state-question.md) ---------------------------------

FRAME_STATES = ("free", "holding", "not_visible")


@dataclass(frozen=True)
class TileState:
    """One tile's answer: "free", "holding" (touching or holding `object`) or "not_visible"."""

    state: str
    object: str | None = None    # the short name (objects.short_name) of what it holds


@dataclass(frozen=True)
class ParsedStates:
    ok: bool
    states: tuple[TileState, ...] = ()   # one per tile, in tile order (all of them, or none)
    error: str | None = None


_NOT_VISIBLE = re.compile(r"^(?:not\s+visible|invisible|hidden|occluded|out\s+of\s+(?:view|frame|the\s+frame|sight)|"
                          r"not\s+(?:in\s+view|shown|seen|in\s+(?:the\s+)?(?:frame|picture|image))|"
                          r"(?:hand\s+)?not\s+visible|no\s+hand(?:\s+visible)?|cannot\s+(?:be\s+)?see(?:n)?|"
                          r"can'?t\s+(?:be\s+)?see(?:n)?)$")
_FREE = re.compile(r"^(?:free|empty|nothing|none|no\s+object|no\s+contact|not\s+(?:touching|holding)(?:\s+anything)?|"
                   r"touching\s+nothing|holding\s+nothing|idle|released|open)$")
_HOLD = re.compile(r"^(?:holding|touching|grasping|gripping|grabbing|carrying|pushing|pressing|in\s+contact\s+with|"
                   r"on|contact\s+with|contact)\s*[:\-]?\s+(.+)$")
# a tile marker at the start of a line or after a separator: "1:", "2.", "3)", "frame 4 -", "#5:", "**6**:";
# never across a line end ("holding black frame" then "2: free" is the object "black frame")
_MARK = re.compile(r"(?:^|(?<=[\n;,\s]))[\s*_`\-\u2022]*(?:(?:frame|tile|image|picture|no\.?)[ \t]*)?#?[ \t]*(\d{1,4})"
                   r"\s*[*_`]*\s*(?:[:=)\]]|\.(?!\d)|\s[-\u2013\u2014]|-(?=\s))", re.I)


def _tile_state(text: str) -> TileState | str:
    """One tile's words -> its state, or the reason they are not one."""
    from .objects import short_name

    w = re.sub(r"[*_`\"']+", " ", text).strip().strip(".!;,").strip()
    w = " ".join(w.lower().split())
    w = re.sub(r"^(?:(?:the\s+)?hand\s+)?is\s+", "", w)
    if _NOT_VISIBLE.match(w):
        return TileState("not_visible")
    if _FREE.match(w):
        return TileState("free")
    m = _HOLD.match(w)
    if m:
        name = short_name(re.split(r"[(,;\[]|\s[-\u2013\u2014]\s", m.group(1))[0])
        if name in (None, "nothing", "no object", "none"):
            return TileState("free") if name else f"{text.strip()[:40]!r} names no object"
        return TileState("holding", name)
    return f"{text.strip()[:40]!r} is not free, holding <object> or not visible"


def _json_states(s: str, n: int) -> list[tuple[int, str]] | None:
    """(tile, words) pairs from a JSON answer: {"1": "free", ...}, a list of n answers, a list of
    {"frame": k, "state": .., "object": ..}, or any of these under an answer key; None if not JSON."""
    m = re.search(r"[\[{].*[\]}]", s, re.S)
    if not m:
        return None
    try:
        obj = json.loads(m.group(0))
    except (ValueError, RecursionError):
        return None
    if isinstance(obj, dict):
        low = {str(k).lower(): v for k, v in obj.items()}
        for k in ("answer", "answers", "frames", "tiles", "states", "result"):
            if k in low and isinstance(low[k], (dict, list)):
                obj = low[k]
                break

    def words(v: object) -> str:
        if isinstance(v, dict):
            d = {str(k).lower(): x for k, x in v.items()}
            st = str(d.get("state", d.get("answer", "")))
            obj_name = d.get("object", d.get("name"))
            return f"{st} {obj_name}" if obj_name and st.strip().lower() in ("holding", "touching") else st
        return str(v)

    out: list[tuple[int, str]] = []
    if isinstance(obj, dict):
        for k, v in obj.items():
            t = _as_int(k)
            if t is None:
                return []
            out.append((t, words(v)))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            t = _as_int(v.get("frame", v.get("tile", i + 1))) if isinstance(v, dict) else i + 1
            if t is None:
                return []
            out.append((t, words(v)))
    else:
        return None
    return out


def parse_frame_states(text: object, n_tiles: int) -> ParsedStates:
    """The answer to the per-frame state question: one state for each of tiles 1..n_tiles.

    Strict: every tile exactly once ("N: free", "N: holding <object>", "N: not visible", one per
    line or separated by ';'; or the JSON forms of `_json_states`; or, without numbers, exactly
    n lines that are each a state). A missing tile, a tile twice, a number out of range, or
    words that are no state make the whole answer a failure, with the reason: a partial answer
    is not guessed at (the client re-asks once)."""
    try:
        return _parse_frame_states(text, int(n_tiles))
    except Exception as e:  # pragma: no cover - parsing must never take a run down
        return ParsedStates(ok=False, error=f"parser error: {type(e).__name__}")


def _parse_frame_states(text: object, n: int) -> ParsedStates:
    s = _clean(text)
    if not s:
        return ParsedStates(ok=False, error="empty reply")
    pairs = _json_states(s, n)
    if pairs is None or not pairs:
        marks = list(_MARK.finditer(s))
        if marks:
            pairs = []
            for k, m in enumerate(marks):
                end = marks[k + 1].start() if k + 1 < len(marks) else len(s)
                body = s[m.end():end]
                body = body.split("\n", 1)[0].strip().rstrip(";,")
                pairs.append((int(m.group(1)), body))
        else:
            lines = [x.strip() for x in s.splitlines() if x.strip()]
            got = [_tile_state(x) for x in lines]
            if len(lines) == n and all(isinstance(g, TileState) for g in got):
                return ParsedStates(ok=True, states=tuple(got))  # type: ignore[arg-type]
            if _REFUSAL.search(s):
                return ParsedStates(ok=False, error="the model declined to answer")
            return ParsedStates(ok=False, error=f"no numbered answers for the {n} frames in the reply")
    by: dict[int, TileState] = {}
    for t, body in pairs:
        if not 1 <= t <= n:
            return ParsedStates(ok=False, error=f"frame number {t} is out of range 1..{n}")
        st = _tile_state(body)
        if isinstance(st, str):
            return ParsedStates(ok=False, error=f"frame {t}: {st}")
        if t in by and by[t] != st:
            return ParsedStates(ok=False, error=f"two different answers for frame {t}")
        by[t] = st
    missing = [t for t in range(1, n + 1) if t not in by]
    if missing:
        shown = ", ".join(map(str, missing[:8])) + (" ..." if len(missing) > 8 else "")
        return ParsedStates(ok=False, error=f"no answer for frame{'s' if len(missing) > 1 else ''} {shown}")
    return ParsedStates(ok=True, states=tuple(by[t] for t in range(1, n + 1)))


def states_text(states: tuple[TileState, ...]) -> str:
    """Tile states in the answer format ("1: free", "2: holding red mug", "3: not visible")."""
    word = {"free": "free", "not_visible": "not visible"}
    return "\n".join(f"{k}: {word.get(t.state) or 'holding ' + str(t.object)}" for k, t in enumerate(states, 1))


def answer_text(parsed: ParsedTile | ParsedState | ParsedPair | ParsedStates) -> str:
    """A parsed answer in the words its parser reads back to the same answer ("3", "-1", "Yes",
    "No", "contact", "1: free\n2: holding mug"): what the response cache stores."""
    if isinstance(parsed, ParsedTile):
        return "-1" if parsed.none else str(parsed.tile)
    if isinstance(parsed, ParsedState):
        return "Yes" if parsed.value else "No"
    if isinstance(parsed, ParsedStates):
        return states_text(parsed.states)
    return str(parsed.value)
