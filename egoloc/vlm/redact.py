"""Scrubbing credentials out of text that came back from a server.

A careless or hostile server may quote the caller's key anywhere: in an error message, inside a
normal answer ("authorised with sk-...; Answer: 2"), as "Bearer <key>", masked ("sk-ab...wxyz"),
or base64/hex-encoded (HTTP Basic credentials). `Scrubber` replaces, in any text, every run of at
least `MIN_FRAGMENT` characters that is a piece of a secret (of `MIN_ENCODED_FRAGMENT` for its base64
and hex forms) with "***", so neither the whole key nor a recognisable part of it (its tail, a prefix, a
middle stretch) survives. Encoded forms need longer runs because they are made of digits and common
letters: four hex digits of a key ("7365") also occur in port numbers and counts; eight hold no more of
the key than four plain characters do.
Secrets shorter than `MIN_SECRET` characters are not scrubbed: they would match ordinary words.
"""
from __future__ import annotations

import base64
from typing import Iterable

MIN_SECRET = 6
MIN_FRAGMENT = 4
MIN_ENCODED_FRAGMENT = 8
MASK = "***"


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
        self.forms = sorted(plain | encoded, key=len, reverse=True)
        self._pieces = [p for p in (_Pieces(plain, MIN_FRAGMENT), _Pieces(encoded, MIN_ENCODED_FRAGMENT))
                        if p.forms]

    def __bool__(self) -> bool:
        return bool(self.forms)

    def __call__(self, text: str) -> str:
        if not self.forms or not text:
            return text
        n = len(text)
        covered = bytearray(n)
        for pieces in self._pieces:
            pieces.cover(text, covered)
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
