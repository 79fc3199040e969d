"""The speed plot of a result: the one picture that explains why the method chose what it did
(the speed curve, every round's keyframes, anchor, grid frames and answer, the found frames and,
for an annotated clip, the true ones). `locate` writes it as speed.png; the report embeds it."""
from __future__ import annotations

import io
import math
from pathlib import Path
from typing import Sequence

from ..result import LocateResult

COLORS = {"contact": "#1b7f3b", "separation": "#c2410c"}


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
    """The plot as PNG bytes (None without a speed curve: `speed_curve(result)` gives it)."""
    if isinstance(result, dict):
        result = LocateResult.from_dict(result)
    if not speed:
        return None
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.ticker import MaxNLocator

    fps = float(result.fps or 30.0)
    n = len(speed)
    ys = [float("nan") if v is None else float(v) for v in speed]
    fig = Figure(figsize=(11, 3.9), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(111)
    ax.plot(range(n), ys, color="#33415c", lw=1.4, label="hand speed")
    finite = [v for v in ys if math.isfinite(v)]
    top = max(finite) if finite else 1.0
    top = top if top > 0 else 1.0
    ax.set_ylim(bottom=-0.08 * top, top=top * 1.08)
    rug = {"contact": -0.03 * top, "separation": -0.055 * top}

    def y_at(f: int) -> float:
        return ys[f] if 0 <= f < n and math.isfinite(ys[f]) else 0.0

    labelled: set[str] = set()

    def once(lbl: str) -> str | None:
        if lbl in labelled:
            return None
        labelled.add(lbl)
        return lbl

    for r in result.rounds:
        ev = r.event
        c = COLORS.get(ev, "#555")
        grid = [f for f in r.grid_frames if 0 <= f < n]
        keys = [f for f in r.keyframes if 0 <= f < n]
        if grid:  # a rug along the bottom: which frames the grid showed
            ax.plot(grid, [rug[ev]] * len(grid), linestyle="none", marker="|", markersize=9,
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
    cf, sf = result.contact_frame, result.separation_frame
    if cf is not None and sf is not None and sf > cf:
        ax.axvspan(cf, sf, color="#1b7f3b", alpha=.07, label="in contact (found)")
    for f, ev in ((cf, "contact"), (sf, "separation")):
        if f is not None:
            ax.axvline(f, color=COLORS[ev], lw=2, label=f"{ev} = frame {f}")
    for ev, g in result.truth.items():
        ax.axvline(g, color=COLORS[ev], lw=1.2, ls="--", label=once(f"true {ev} = {g}"))
    ax.set_xlim(0, max(n - 1, 1))
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel(f"frame  ({fps:g} fps, {n / fps:.1f} s)")
    ax.set_ylabel(f"speed ({unit})" if unit else "speed")
    ax.grid(alpha=.25)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.2), fontsize=8, ncol=5, frameon=False)
    fig.subplots_adjust(left=0.07, right=0.985, top=0.97, bottom=0.33)  # fixed: tight_layout costs 0.15 s a plot
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()
