"""The speed plot of a result: the one picture that explains why the method chose what it did
(the speed curve, every round's keyframes, anchor, grid frames and answer, the found frames and,
for an annotated clip, the true ones; the scene cuts). A result of every interaction has one
panel per hand with each of its interactions shaded. `locate` writes it as speed.png; the report
embeds it."""
from __future__ import annotations

import io
import math
from pathlib import Path
from typing import Sequence

from ..result import LocateResult

COLORS = {"contact": "#1b7f3b", "separation": "#c2410c"}
HANDS = ("right", "left")


def speed_curve(result: LocateResult, out_dir: Path | None = None) -> tuple[list[float | None] | None, str | None]:
    """The result's speed curve and unit, else those of the track.json saved beside it (a result
    written without its curve)."""
    sp, unit = result.speed, result.speed_unit
    if sp is None and out_dir is not None:
        p = Path(out_dir) / "track.json"
        if p.exists():
            try:
                from ..cache import read_json

                d = read_json(p)
                if isinstance(d, dict):   # anything else is not a track: no curve
                    sp, unit = d.get("speed"), d.get("speed_unit", unit)
            except (OSError, ValueError):
                sp = None
    if not isinstance(sp, list):
        return None, unit
    return [float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) else None
            for v in sp], unit


def speed_plot_png(result: LocateResult | dict, speed: Sequence[float | None] | None,
                   unit: str | None) -> bytes | None:
    """The plot as PNG bytes (None without a speed curve: `speed_curve(result)` gives it). A
    result of every interaction gets one panel per hand (`hand_speed`), each interaction of that
    hand shaded and numbered; the scene cuts are dashed lines in every panel."""
    if isinstance(result, dict):
        result = LocateResult.from_dict(result)
    hands = _hand_panels(result)
    if hands:
        return _hands_plot(result, hands, unit)
    if not speed:
        return None
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fps = float(result.fps or 30.0)
    n = len(speed)
    ys = _values(speed)
    fig = Figure(figsize=(11, 3.9), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(111)
    ax.plot(range(n), ys, color="#33415c", lw=1.4, label="hand speed")
    once = _once()
    _rounds(ax, result.rounds, ys, _top(ax, ys), once)
    cf, sf = result.contact_frame, result.separation_frame
    if cf is not None and sf is not None and sf > cf:
        ax.axvspan(cf, sf, color="#1b7f3b", alpha=.07, label="in contact (found)")
    for f, ev in ((cf, "contact"), (sf, "separation")):
        if f is not None:
            ax.axvline(f, color=COLORS[ev], lw=2, label=f"{ev} = frame {f}")
    for ev, g in result.truth.items():
        ax.axvline(g, color=COLORS[ev], lw=1.2, ls="--", label=once(f"true {ev} = {g}"))
    _cuts(ax, result, once)
    _axes(ax, n, fps, unit)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.2), fontsize=8, ncol=5, frameon=False)
    fig.subplots_adjust(left=0.07, right=0.985, top=0.97, bottom=0.33)  # fixed: tight_layout costs 0.15 s a plot
    return _png(fig)


def _values(speed: Sequence[float | None]) -> list[float]:
    return [float("nan") if not isinstance(v, (int, float)) or isinstance(v, bool) else float(v) for v in speed]


def _once():
    labelled: set[str] = set()

    def once(lbl: str) -> str | None:
        if lbl in labelled:
            return None
        labelled.add(lbl)
        return lbl
    return once


def _top(ax, ys: list[float]) -> float:
    finite = [v for v in ys if math.isfinite(v)]
    top = max(finite) if finite else 1.0
    top = top if top > 0 else 1.0
    ax.set_ylim(bottom=-0.08 * top, top=top * 1.08)
    return top


def _rounds(ax, rounds, ys: list[float], top: float, once) -> None:
    """Every round's grid frames (a rug along the bottom), keyframes, anchor and answer."""
    n = len(ys)
    rug = {"contact": -0.03 * top, "separation": -0.055 * top}

    def y_at(f: int) -> float:
        return ys[f] if 0 <= f < n and math.isfinite(ys[f]) else 0.0

    for r in rounds:
        ev = r.event
        c = COLORS.get(ev, "#555")
        grid = [f for f in r.grid_frames if 0 <= f < n]
        keys = [f for f in r.keyframes if 0 <= f < n]
        if grid:  # a rug along the bottom: which frames the grid showed
            ax.plot(grid, [rug.get(ev, -0.04 * top)] * len(grid), linestyle="none", marker="|", markersize=9,
                    color=c, alpha=.7, label=once(f"grid frames ({ev})"))
        if keys:
            ax.scatter(keys, [y_at(f) for f in keys], s=34, facecolors="none", edgecolors=c,
                       label=once(f"keyframes ({ev})"))
        a = r.anchor
        if a is not None and 0 <= a < n:
            ax.scatter([a], [y_at(a)], s=70, marker="D", color=c, edgecolors="white", zorder=4,
                       label=once(f"anchor ({ev})"))
        ans = r.answered_frame
        if ans is not None and 0 <= ans < n:
            ax.scatter([ans], [y_at(ans)], s=130, marker="*", color="#f2b705", edgecolors=c, zorder=5,
                       label=once("VLM answer"))


def _cuts(ax, result: LocateResult, once) -> None:
    for c in result.cut_frames:
        ax.axvline(c, color="#5b6475", lw=1.2, ls=(0, (4, 3)), label=once("scene cut"))


def _axes(ax, n: int, fps: float, unit: str | None) -> None:
    from matplotlib.ticker import MaxNLocator

    ax.set_xlim(0, max(n - 1, 1))
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel(f"frame  ({fps:g} fps, {n / fps:.1f} s)")
    ax.set_ylabel(f"speed ({unit})" if unit else "speed")
    ax.grid(alpha=.25)


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


def _hand_panels(result: LocateResult) -> list[tuple[str | None, list[float]]]:
    """(hand, speed) per hand of a result of every interaction ([] for any other result)."""
    if result.interactions is None or not isinstance(result.hand_speed, dict):
        return []
    out = []
    for h in (*HANDS, *[k for k in result.hand_speed if k not in HANDS]):
        sp = result.hand_speed.get(h)
        if isinstance(sp, list) and sp:
            out.append((h, _values(sp)))
    return out


def _hands_plot(result: LocateResult, hands: list[tuple[str | None, list[float]]], unit: str | None) -> bytes:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fps = float(result.fps or 30.0)
    fig = Figure(figsize=(11, 1.2 + 2.5 * len(hands)), dpi=100)
    FigureCanvasAgg(fig)
    once = _once()
    inter = list(result.interactions or [])
    truth = list((result.ground_truth.interactions if result.ground_truth else None) or [])
    ax = None
    for p, (hand, ys) in enumerate(hands):
        ax = fig.add_subplot(len(hands), 1, p + 1, sharex=ax)
        n = len(ys)
        ax.plot(range(n), ys, color="#33415c", lw=1.3, label=once("hand speed"))
        top = _top(ax, ys)
        key = hand if hand in HANDS else None
        mine = [(k, it) for k, it in enumerate(inter) if (it.hand if it.hand in HANDS else None) == key]
        _rounds(ax, [r for _, it in mine for t in it.trials for r in t.rounds], ys, top, once)
        for k, it in mine:
            c, s = it.contact_frame, it.separation_frame
            if c is not None and s is not None and s > c:
                ax.axvspan(c, s, color="#1b7f3b", alpha=.12, label=once("in contact (found)"))
            for f, ev in ((c, "contact"), (s, "separation")):
                if f is not None:
                    ax.axvline(f, color=COLORS[ev], lw=1.6, label=once(f"{ev} (found)"))
            at = c if c is not None else s
            if at is not None:
                ax.text(at, top * 1.0, f" #{k}", fontsize=8, va="top", color="#1d2330")
        for t in truth:
            if t.hand not in (hand, None):
                continue
            for f, ev in ((t.contact_frame, "contact"), (t.separation_frame, "separation")):
                if f is not None:
                    ax.axvline(f, color=COLORS[ev], lw=1.0, ls="--", label=once(f"true {ev}"))
        _cuts(ax, result, once)
        _axes(ax, n, fps, unit)
        ax.set_ylabel(f"{hand or 'hand'} hand" + (f"\n({unit})" if unit else ""))
        if p < len(hands) - 1:
            ax.set_xlabel("")
    handles, labels = [], []
    for a in fig.axes:               # each label was given once, on the panel that drew it first
        hs, ls = a.get_legend_handles_labels()
        handles += hs
        labels += ls
    fig.legend(handles, labels, loc="lower center", fontsize=8, ncol=6, frameon=False)
    h = 1.2 + 2.5 * len(hands)
    fig.subplots_adjust(left=0.08, right=0.985, top=1 - 0.1 / h, bottom=1.1 / h, hspace=0.45)
    return _png(fig)
