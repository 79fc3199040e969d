"""Object names in per-frame state answers, and how names are compared across questions.

A model names what a hand holds in its own words ("holding the red mug"). The words are model
text: `short_name` bounds and normalizes them (the scrubbed reply is all it reads): lower case,
leading articles and possessives dropped, punctuation and markdown dropped, at most
`MAX_NAME_WORDS` words and `MAX_NAME_CHARS` characters.

Names are compared by one simple rule, so that "cup" in one strip and "mug" in the next do not
become a separation and a contact (`ObjectNames`, one per clip):
- the first name given to an object is kept, and offered back by name in every later state
  question about the same clip ("Objects named before: red mug, glass"), so the model reuses it;
- a later name is that object when, normalized, it equals the kept name, or one of the two ends
  with the other's words ("mug" and "red mug"); the first kept name that matches wins;
- any other name is a new object.
"""
from __future__ import annotations

import re
import unicodedata

MAX_NAME_CHARS = 40
MAX_NAME_WORDS = 4
MAX_OFFERED = 8          # names offered back in a prompt (the first ones named)

_LEAD = {"the", "a", "an", "some", "his", "her", "their", "its", "this", "that", "one"}
_WORD = re.compile(r"[^\W_]+(?:[-'][^\W_]+)*")


def short_name(text: object) -> str | None:
    """The bounded, normalized name in `text` ("The RED mug." -> "red mug"), None if it holds no word."""
    if not isinstance(text, str):
        return None
    s = unicodedata.normalize("NFKC", text[:4 * MAX_NAME_CHARS]).lower()
    words = [w for w in _WORD.findall(s) if w.isprintable()]
    while words and words[0] in _LEAD:
        words = words[1:]
    words = words[:MAX_NAME_WORDS]
    if not words:
        return None
    name = " ".join(words)
    while len(name) > MAX_NAME_CHARS and len(words) > 1:
        words = words[:-1]
        name = " ".join(words)
    return name[:MAX_NAME_CHARS]


def same_object(a: str, b: str) -> bool:
    """Whether two normalized names name one object: equal, or one ends with the other's words."""
    wa, wb = a.split(), b.split()
    k = min(len(wa), len(wb))
    return k > 0 and wa[-k:] == wb[-k:]


class ObjectNames:
    """The objects named so far in one clip (both hands: an object may pass between them)."""

    def __init__(self) -> None:
        self._names: list[str] = []

    def reset(self) -> None:
        self._names = []

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self._names)

    def offered(self) -> tuple[str, ...]:
        """The names a prompt offers back (the first MAX_OFFERED)."""
        return tuple(self._names[:MAX_OFFERED])

    def resolve(self, name: str | None) -> str | None:
        """The kept name of the object `name` refers to; an unknown name is kept as a new object."""
        n = short_name(name) if name is not None else None
        if n is None:
            return None
        for k in self._names:
            if same_object(k, n):
                return k
        self._names.append(n)
        return n
