"""Scrubbing credentials out of text that came back from a server.

A careless or hostile server may quote the caller's key anywhere: in an error message, inside a
normal answer ("authorised with sk-...; Answer: 2"), as "Bearer <key>", masked ("sk-ab...wxyz"),
or base64/hex-encoded (HTTP Basic credentials). `Scrubber` replaces, in any text, every run of at
least `MIN_FRAGMENT` characters that is a piece of a secret (or of its base64 or hex forms) with "***", so
neither the whole key nor a recognisable part of it (its tail, a prefix, a middle stretch) survives.
Secrets shorter than `MIN_SECRET` characters are not scrubbed: they would match ordinary words.
"""
from __future__ import annotations

import base64
from typing import Iterable

MIN_SECRET = 6
MIN_FRAGMENT = 4
MASK = "***"


def _forms(secret: str) -> set[str]:
    """The secret, its hex form, and the base64 text of any byte string containing it: at each of the three
    alignments, the stretch of base64 characters made of the secret's bits only (so the key
    inside "Basic base64(user:key)" or any other encoded blob is found too)."""
    raw = secret.encode("utf-8")
    forms = {secret, raw.hex(), raw.hex().upper()}
    for enc in (base64.b64encode, base64.urlsafe_b64encode):
        for o in range(3):
            b = enc(b"\0" * o + raw).decode("ascii")
            forms.add(b[-(-8 * o // 6):(8 * (o + len(raw))) // 6])
    return {f for f in forms if len(f) >= MIN_FRAGMENT}


class Scrubber:
    """`scrub(text)`: the text with every fragment of the secrets masked."""

    def __init__(self, secrets: Iterable[str] = ()):
        forms: set[str] = set()
        for s in secrets:
            if isinstance(s, str) and len(s) >= MIN_SECRET:
                forms |= _forms(s)
        self.forms = sorted(forms, key=len, reverse=True)
        self._grams = {f[i:i + MIN_FRAGMENT] for f in self.forms for i in range(len(f) - MIN_FRAGMENT + 1)}

    def __bool__(self) -> bool:
        return bool(self.forms)

    def _is_piece(self, s: str) -> bool:
        return any(s in f for f in self.forms)

    def __call__(self, text: str) -> str:
        if not self.forms or not text:
            return text
        n, k = len(text), MIN_FRAGMENT
        covered = bytearray(n)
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
