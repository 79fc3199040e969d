"""Accuracy against cost: SR@gamma against VLM questions per video, one panel per data set and
observer, one marker per method and setting, read from `egoloc evaluate` metrics.json files."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Mapping, Sequence

def _style(point: dict) -> tuple[str, str]:
    """(colour, marker): the method's own, else its sampling's; a method that fixes the speed
    mode (EgoLoc-2D) is drawn in the sampling's lighter shade."""
    from ..localize.methods import METHODS, SAMPLINGS

    m = METHODS.find(point.get("method") or "")
    if m is not None and m.plot_style is not None:
        return m.plot_style
    from ..localize.methods import Sampling

    s = SAMPLINGS.find(point.get("sampling") or "")
    colour, marker, colour_2d, marker_2d = s.plot_style if s is not None else Sampling.plot_style
    return (colour_2d, marker_2d) if m is not None and m.mode else (colour, marker)


def _baseline_style(point: dict) -> tuple[str, str] | None:
    from ..localize.methods import METHODS

    m = METHODS.find(point.get("method") or "")
    return m.plot_style if m is not None else None


def collect(metrics_files: Sequence[str | Path], gamma: int = 3) -> list[dict]:
    """One point per (file, method): label, questions per video (mean, median), SR@gamma."""
    from ..localize.methods import METHODS

    pts = []
    for f in metrics_files:
        m = json.loads(Path(f).read_text())
        for key, v in m["methods"].items():
            c = v.get("cost_per_video") or {}
            label = v.get("label", key).replace("N_adj=2, ", "").replace(" (N_adj=2)", "")
            params = v.get("params") or {}
            entry = METHODS.find(v.get("method") or "")
            if entry is not None and entry.plot_label is not None:
                label = entry.plot_label(entry.label if entry.plot_style else label, params)
            pts.append({"label": label, "method": v.get("method"), "sampling": params.get("sampling"),
                        "vlm": m.get("vlm"), "simulated": m.get("simulated"),
                        "questions_mean": c.get("questions_mean", (v.get("vlm_calls_per_video") or {}).get("mean")),
                        "questions_median": c.get("questions_median"),
                        "sr": (v.get(f"SR@{gamma}") or {}).get("mean"), "sr_std": (v.get(f"SR@{gamma}") or {}).get("std"),
                        "file": str(f)})
    return pts


def plot_questions_vs_sr(panels: Mapping[str, Sequence[str | Path]], out: str | Path, gamma: int = 3,
                         ncols: int = 3) -> Path:
    """`panels`: title -> metrics.json files; writes a PNG grid of panels to `out`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    titles = list(panels)
    nrows = (len(titles) + ncols - 1) // ncols
    fig, axes = plt.subplots(nrows, ncols, figsize=(4.2 * ncols, 3.4 * nrows), dpi=110, squeeze=False)
    handles: dict[str, object] = {}
    for ax, title in zip(axes.flat, titles):
        pts = collect(panels[title], gamma)
        series: dict[str, list[dict]] = {}     # a baseline's settings (T-PIVOT's iterations) joined by a line
        for p in pts:
            if _style(p) == _baseline_style(p):
                series.setdefault(p["method"], []).append(p)
        for ms in series.values():
            ms.sort(key=lambda p: p["questions_mean"])
            if len(ms) > 1:
                ax.plot([p["questions_mean"] for p in ms], [p["sr"] for p in ms], color=_style(ms[0])[0], lw=1,
                        alpha=0.6)
        for p in pts:
            col, mk = _style(p)
            h = ax.errorbar(p["questions_mean"], p["sr"], yerr=p["sr_std"] or 0, fmt=mk, color=col,
                            ms=11 if mk == "*" else 7, capsize=2, lw=0.8)
            handles.setdefault(p["label"], h)
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("VLM questions per video (mean)", fontsize=8)
        ax.set_ylabel(f"SR@{gamma}", fontsize=8)
        ax.set_ylim(-0.02, 1.02)
        ax.set_xlim(left=0)
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=7)
    for ax in list(axes.flat)[len(titles):]:
        ax.axis("off")
    fig.legend(list(handles.values()), list(handles), loc="lower center", ncol=min(6, len(handles)), fontsize=8,
               frameon=False)
    fig.tight_layout(rect=(0, 0.06, 1, 1))
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)
    return out
