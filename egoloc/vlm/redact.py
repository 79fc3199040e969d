"""Scrubbing credentials out of text that came back from a server.

A careless or hostile server may quote the caller's key anywhere: in an error message, inside a
normal answer ("authorised with sk-...; Answer: 2"), as "Bearer <key>", masked ("sk-ab...wxyz"),
or base64/hex-encoded (HTTP Basic credentials), or disguised: percent- or backslash-escaped, in
fullwidth letters, cut into chunks by spaces or zero-width characters. `Scrubber` replaces, in any
text, every run of at
least `MIN_FRAGMENT` characters that is a piece of a secret (of `MIN_ENCODED_FRAGMENT` for its base64
and hex forms) with "***", so neither the whole key nor a recognisable part of it (its tail, a prefix, a
middle stretch) survives. Encoded forms need longer runs because they are made of digits and common
letters: four hex digits of a key ("7365") also occur in port numbers and counts; eight hold no more of
the key than four plain characters do.
Disguises are seen through by matching on the text's normal form as well (`normal_form`: escapes
decoded, NFKC, whitespace and zero-width characters dropped); what matches there is masked in the
text itself, with the spaces or invisible characters between the pieces, so the rest of the text
stays as it was and readable.
Secrets shorter than `MIN_SECRET` characters are not scrubbed: they would match ordinary words.
`kept_text` is the one rule for any server text EgoLoc keeps (result.json, reports, the response
cache): scrubbed, then cut to `KEPT_CHARS` characters.
"""
from __future__ import annotations

import base64
import codecs
import re
import unicodedata
from typing import Callable, Iterable

MIN_SECRET = 6
MIN_FRAGMENT = 4
MIN_ENCODED_FRAGMENT = 8
MASK = "***"
KEPT_CHARS = 300            # the most characters of any server text that is kept
_NORMAL_ROUNDS = 3          # escapes of escapes ("%2573") are decoded this many levels deep
_ESCAPE = re.compile(r"%[0-9A-Fa-f]{2}|\\x[0-9A-Fa-f]{2}|\\u[0-9A-Fa-f]{4}|\\U[0-9A-Fa-f]{8}")
_PLAIN = re.compile(r"[\x21-\x7e]*")


def _normal_round(text: str, spans: list[tuple[int, int]]) -> tuple[str, list[tuple[int, int]]]:
    """One round of `normal_form`: each output character with the span of the input it came from."""
    out: list[str] = []
    out_spans: list[tuple[int, int]] = []

    def emit(chars: str, span: tuple[int, int]) -> None:
        for ch in (chars if chars.isascii() else unicodedata.normalize("NFKC", chars)):
            if not (ch.isspace() or unicodedata.category(ch) in ("Cf", "Cc")):
                out.append(ch)
                out_spans.append(span)

    dec = codecs.getincrementaldecoder("utf-8")("replace")
    start = None                        # span start of the character being decoded from escaped bytes

    def flush() -> None:
        nonlocal start
        if start is not None:
            rest = dec.decode(b"", final=True)
            if rest:
                emit(rest, (start, last_end))
            dec.reset()
            start = None

    i, n, last_end = 0, len(text), 0
    while i < n:
        m = _ESCAPE.match(text, i) if text[i] in "%\\" else None
        if m is None:
            flush()
            emit(text[i], spans[i])
            i += 1
            continue
        esc, j = m.group(0), m.end()
        span = (spans[i][0], spans[j - 1][1])
        if esc[1] in "uU":              # a code point
            flush()
            cp = int(esc[2:], 16)
            emit(chr(cp) if cp <= 0x10FFFF and not 0xD800 <= cp < 0xE000 else "\ufffd", span)
        else:                           # a byte of UTF-8
            if start is None:
                start = span[0]
            last_end = span[1]
            got = dec.decode(bytes([int(esc[-2:], 16)]))
            if got:
                emit(got, (start, span[1]))
                start = None
        i = j
    flush()
    return "".join(out), out_spans


def normal_form(text: str) -> tuple[str, list[tuple[int, int]]]:
    """`text` with percent (%73) and backslash (\\x73, \\u0073) escapes decoded, NFKC-normalised
    (fullwidth and other compatibility letters become plain ones) and whitespace, zero-width and
    control characters dropped; with, for each of its characters, the span of `text` it stands for."""
    spans = [(i, i + 1) for i in range(len(text))]
    cur = text
    if _PLAIN.fullmatch(text):          # printable ASCII without spaces or escapes: already normal
        if "%" not in text and "\\" not in text:
            return text, spans
    for _ in range(_NORMAL_ROUNDS):
        nxt, spans = _normal_round(cur, spans)
        if nxt == cur:
            break
        cur = nxt
    return cur, spans


def _encoded_forms(secret: str) -> set[str]:
    """The secret's hex forms and the base64 text of any byte string containing it: at each of the three
    alignments, the stretch of base64 characters made of the secret's bits only (so the key
    inside "Basic base64(user:key)" or any other encoded blob is found too)."""
    raw = secret.encode("utf-8")
    forms = {raw.hex(), raw.hex().upper()}
    for enc in (base64.b64encode, base64.urlsafe_b64encode):
        for o in range(3):
            b = enc(b"\0" * o + raw).decode("ascii")
            forms.add(b[-(-8 * o // 6):(8 * (o + len(raw))) // 6])
    return {f for f in forms if len(f) >= MIN_ENCODED_FRAGMENT}


class _Pieces:
    """The runs of at least `k` characters that are pieces of any of `forms`."""

    def __init__(self, forms: set[str], k: int):
        self.k = k
        self.forms = sorted(forms, key=len, reverse=True)
        self._grams = {f[i:i + k] for f in self.forms for i in range(len(f) - k + 1)}

    def _is_piece(self, s: str) -> bool:
        return any(s in f for f in self.forms)

    def cover(self, text: str, covered: bytearray) -> None:
        n, k = len(text), self.k
        i = 0
        while i <= n - k:
            if text[i:i + k] not in self._grams:
                i += 1
                continue
            j = i + k
            while j < n and self._is_piece(text[i:j + 1]):
                j += 1
            covered[i:j] = b"\x01" * (j - i)
            i += 1


class Scrubber:
    """`scrub(text)`: the text with every fragment of the secrets masked."""

    def __init__(self, secrets: Iterable[str] = ()):
        plain: set[str] = set()
        encoded: set[str] = set()
        for s in secrets:
            if isinstance(s, str) and len(s) >= MIN_SECRET:
                plain.add(s)
                encoded |= _encoded_forms(s)
                norm = normal_form(s)[0]
                if len(norm) >= MIN_SECRET:     # a secret with spaces, as it looks in a normal form
                    plain.add(norm)
        self.forms = sorted(plain | encoded, key=len, reverse=True)
        self._pieces = [p for p in (_Pieces(plain, MIN_FRAGMENT), _Pieces(encoded, MIN_ENCODED_FRAGMENT))
                        if p.forms]

    def __bool__(self) -> bool:
        return bool(self.forms)

    def _cover(self, text: str) -> bytearray:
        covered = bytearray(len(text))
        for pieces in self._pieces:
            pieces.cover(text, covered)
        return covered

    def __call__(self, text: str) -> str:
        if not self.forms or not text:
            return text
        n = len(text)
        covered = self._cover(text)
        norm, spans = normal_form(text)
        if norm != text:                # a disguised piece: masked where it stands in `text`, with
            ncov = self._cover(norm)    # whatever was dropped between its characters
            prev = -2
            for k in range(len(norm)):
                if ncov[k]:
                    a, b = spans[k]
                    if prev == k - 1:
                        a = min(a, spans[k - 1][1])
                    covered[a:b] = b"\x01" * (b - a)
                    prev = k
        if not any(covered):
            return text
        out, i = [], 0
        while i < n:
            if covered[i]:
                while i < n and covered[i]:
                    i += 1
                out.append(MASK)
            else:
                out.append(text[i])
                i += 1
        return "".join(out)


def scrub_value(value, scrub: Scrubber):
    """`value` with every string in it (nested dicts/lists included) scrubbed."""
    if isinstance(value, str):
        return scrub(value)
    if isinstance(value, dict):
        return {k: scrub_value(v, scrub) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return type(value)(scrub_value(v, scrub) for v in value)
    return value


def kept_text(text: object, scrub: Callable[[str], str] | None = None, limit: int = KEPT_CHARS) -> str:
    """Server text as EgoLoc keeps it (a raw reply in result.json, a report or the response cache,
    a field of a reply): scrubbed by `scrub`, then cut to `limit` characters ("..." marks a cut)."""
    s = text if isinstance(text, str) else ("" if text is None else str(text))
    s = s[:limit * 4]                   # a fragment cut here is still masked (MIN_FRAGMENT)
    if scrub is not None:
        s = scrub(s)
    return s if len(s) <= limit else s[:limit - 3] + "..."
