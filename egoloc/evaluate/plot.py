"""Accuracy against cost: SR@gamma against VLM questions per video, one panel per data set and
observer, one marker per method and setting, read from `egoloc evaluate` metrics.json files."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Mapping, Sequence

def _style(label: str) -> tuple[str, str]:
    """(colour, marker) by method and sampling; EgoLoc-2D is drawn in a lighter shade."""
    if label.startswith("T-PIVOT"):
        return "#1f7a3a", "^"
    if label.startswith("Greedy"):
        return "#7a1f6e", "D"
    two_d = label.startswith("EgoLoc-2D")
    if "fast" in label:
        return ("#e8837c" if two_d else "#b3261e"), ("P" if two_d else "*")
    if "paper" in label:
        return ("#aaaaaa" if two_d else "#555555"), "s"
    return ("#7fa6e0" if two_d else "#1b57b5"), ("h" if two_d else "o")


def collect(metrics_files: Sequence[str | Path], gamma: int = 3) -> list[dict]:
    """One point per (file, method): label, questions per video (mean, median), SR@gamma."""
    pts = []
    for f in metrics_files:
        m = json.loads(Path(f).read_text())
        for key, v in m["methods"].items():
            c = v.get("cost_per_video") or {}
            label = v.get("label", key).replace("N_adj=2, ", "").replace(" (N_adj=2)", "")
            if v.get("method") == "greedy":
                label = f"{label} (whole clip, up to {(v.get('params') or {}).get('greedy_max_tiles', 36)} tiles)"
            it = (v.get("params") or {}).get("tpivot_iterations")
            if v.get("method") == "tpivot":
                label = f"T-PIVOT ({it or 4} it.)"
            pts.append({"label": label, "vlm": m.get("vlm"), "simulated": m.get("simulated"),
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
        tp = sorted((p for p in pts if p["label"].startswith("T-PIVOT")), key=lambda p: p["questions_mean"])
        if len(tp) > 1:
            ax.plot([p["questions_mean"] for p in tp], [p["sr"] for p in tp], color=_style("T-PIVOT")[0], lw=1, alpha=0.6)
        for p in pts:
            col, mk = _style(p["label"])
            name = "T-PIVOT (2-4 iterations)" if p["label"].startswith("T-PIVOT") else p["label"]
            h = ax.errorbar(p["questions_mean"], p["sr"], yerr=p["sr_std"] or 0, fmt=mk, color=col,
                            ms=11 if mk == "*" else 7, capsize=2, lw=0.8)
            handles.setdefault(name, h)
            if p["label"].startswith("T-PIVOT"):
                ax.annotate(p["label"][9:10], (p["questions_mean"], p["sr"]), fontsize=7,
                            xytext=(4, -9), textcoords="offset points", color=col)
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
