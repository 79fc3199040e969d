"""Colour words: the one map from an RGB colour to the word a person would use for it.

The synthetic scenes name their objects with it ("red box"), from hues at the middle of each
word's range, and the offline judge names what a hand holds from the pixels it sees, so a word
survives shading (which keeps hue) and the camera's noise.
"""
from __future__ import annotations

import colorsys

#: (word, hue range in degrees [lo, hi)); red wraps around 0
HUES: tuple[tuple[str, float, float], ...] = (
    ("red", -15.0, 15.0), ("orange", 15.0, 42.0), ("yellow", 42.0, 70.0), ("green", 70.0, 160.0),
    ("cyan", 160.0, 200.0), ("blue", 200.0, 255.0), ("purple", 255.0, 290.0), ("pink", 290.0, 345.0),
)
GREYS_BELOW_SATURATION = 0.18


def hue_of(word: str) -> float:
    """The hue (0..1) at the middle of a colour word's range."""
    for w, lo, hi in HUES:
        if w == word:
            return ((lo + hi) / 2 % 360) / 360
    raise KeyError(word)


def color_name(rgb) -> str:
    """The colour word of an RGB colour (0..1 or 0..255 floats)."""
    r, g, b = (float(x) for x in rgb)
    if max(r, g, b) > 1.0:
        r, g, b = r / 255, g / 255, b / 255
    h, s, v = colorsys.rgb_to_hsv(r, g, b)
    if s < GREYS_BELOW_SATURATION or v < 0.12:
        return "black" if v < 0.25 else "grey" if v < 0.75 else "white"
    deg = h * 360
    deg = deg - 360 if deg >= 345 else deg
    for w, lo, hi in HUES:
        if lo <= deg < hi:
            return w
    return "red"
