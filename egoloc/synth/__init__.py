"""Synthetic RGB-D egocentric benchmark: a hand reaches, grasps, carries, places and releases an
object on a desk, seen by a head-mounted camera, ray cast on the CPU with Open3D.

`render_clip` writes one clip directory (format v1) with exact ground truth; `make_dataset` writes
several; `contact_sheet` draws a few clips as one PNG, `timeline_sheet` clips of several
interactions with a timeline per hand.
"""
from __future__ import annotations

from .contact import CONTACT_MM
from .dataset import make_dataset, render_clip

__all__ = ["CONTACT_MM", "contact_sheet", "make_dataset", "render_clip", "timeline_sheet"]


def contact_sheet(clips, out_png, **kw):
    """See egoloc.synth.sheet.contact_sheet."""
    from .sheet import contact_sheet as _cs

    return _cs(clips, out_png, **kw)


def timeline_sheet(clips, out_png, **kw):
    """See egoloc.synth.sheet.timeline_sheet."""
    from .sheet import timeline_sheet as _ts

    return _ts(clips, out_png, **kw)
