"""Self-contained HTML reports: one page per clip, one index page per batch.

Everything a reader needs is inside the file (plots and images as base64 data URIs, CSS inline,
no JavaScript), so a report can be mailed, archived or opened from a cluster's shared disk with
no web server. The page is built only from what `result.json` records (and the images it names
under the clip's output folder), so a report can be regenerated from a finished run at any time.
"""
from __future__ import annotations

import base64
import html
import json
import math
from pathlib import Path
from typing import Any, Iterable, Sequence
from urllib.parse import quote

from ..cache import atomic_write_text, to_json
from . import fields as F

_CSS = """
body{font-family:-apple-system,Segoe UI,Helvetica,Arial,sans-serif;margin:0;background:#f4f5f7;color:#1d2330}
main{max-width:1180px;margin:0 auto;padding:18px 24px 40px}
h1{font-size:24px;margin:6px 0 4px}h2{font-size:18px;margin:26px 0 8px;border-bottom:1px solid #d5d9e0;padding-bottom:4px}
h3{font-size:15px;margin:14px 0 6px}
.sub{color:#5b6475;font-size:13px}
.banner{background:#b3261e;color:#fff;font-weight:700;letter-spacing:.06em;text-align:center;padding:8px;font-size:15px}
.badge{display:inline-block;border-radius:4px;padding:1px 8px;font-size:12px;font-weight:700;color:#fff;vertical-align:middle}
.ok{background:#1f7a3a}.warn{background:#b26a00}.err{background:#b3261e}.muted{background:#6b7280}
.cards{display:flex;flex-wrap:wrap;gap:10px;margin:12px 0}
.card{background:#fff;border:1px solid #d5d9e0;border-radius:6px;padding:8px 12px;min-width:120px}
.card .k{font-size:11px;color:#5b6475;text-transform:uppercase;letter-spacing:.04em}.card .v{font-size:20px;font-weight:600}
table{border-collapse:collapse;background:#fff;font-size:13px}
td,th{border:1px solid #d5d9e0;padding:4px 8px;text-align:left;vertical-align:top}th{background:#eceff3}
td.n{text-align:right;font-variant-numeric:tabular-nums}
img{max-width:100%;border:1px solid #c9ced6;border-radius:4px;background:#fff}
.frames{display:flex;flex-wrap:wrap;gap:14px}.frames figure{margin:0;flex:1 1 300px;max-width:560px}.frames img{width:100%}
.inter img{width:180px;display:block;margin-top:4px}.timeline{max-width:100%;height:auto}
figcaption{font-size:13px;color:#3b4455;margin-top:3px}
.round{display:flex;gap:16px;align-items:flex-start;background:#fff;border:1px solid #d5d9e0;border-radius:6px;padding:10px;margin:10px 0}
.round .img{flex:0 0 46%}.round .img img{width:100%}.round .txt{flex:1 1 auto;font-size:13px}
.yes{color:#1f7a3a;font-weight:700}.no{color:#b3261e;font-weight:700}.na{color:#6b7280}
pre{background:#fff;border:1px solid #d5d9e0;padding:8px;font-size:12px;overflow-x:auto;white-space:pre-wrap}
.warnbox{background:#fff6e0;border:1px solid #e8c46a;padding:6px 10px;border-radius:4px;font-size:13px}
a{color:#1b57b5}
img.plot{width:100%}
img.thumb{width:120px;border-radius:2px}
.seg{position:relative;width:160px;height:10px;background:#e3e6eb;border-radius:5px;margin-top:4px}.seg span{position:absolute;top:0;height:10px;background:#1f7a3a;border-radius:5px}
summary{cursor:pointer;font-size:13px;color:#3b4455;margin:4px 0}
"""


# ---- small helpers ---------------------------------------------------------------------------

def _e(v: Any) -> str:
    return html.escape("" if v is None else str(v))


EMBED_MAX_SIDE = 960   # px: the page shows grids at ~540 px and frames at ~560 px (x1.7 for HiDPI)
JPEG_QUALITY = 82


def data_uri(path: Path, max_side: int | None = EMBED_MAX_SIDE) -> str | None:
    """The file as a data URI (None when missing: a report never fails for one lost image).
    A raster image larger than `max_side` is shrunk to it, and embedded as JPEG when that is
    smaller than the file: a 1440x1080 clip's report stays a few hundred kB instead of MB. The
    full-size PNG the VLM saw stays beside the report."""
    try:
        data = Path(path).read_bytes()
    except OSError:
        return None
    suffix = Path(path).suffix.lower()
    if max_side is not None and suffix in (".png", ".jpg", ".jpeg"):
        try:
            import io

            from PIL import Image

            im = Image.open(io.BytesIO(data))
            shrink = max(im.size) > max_side
            if shrink or len(data) > 60_000:
                im = im.convert("RGB")
                if shrink:
                    im.thumbnail((max_side, max_side), Image.LANCZOS)
                buf = io.BytesIO()
                im.save(buf, format="JPEG", quality=JPEG_QUALITY, optimize=True)
                if shrink or buf.tell() < len(data):
                    return "data:image/jpeg;base64," + base64.b64encode(buf.getvalue()).decode("ascii")
        except Exception:  # an odd image: embed it as it is
            pass
    mime = {".png": "image/png", ".jpg": "image/jpeg", ".jpeg": "image/jpeg",
            ".gif": "image/gif", ".svg": "image/svg+xml"}.get(suffix, "application/octet-stream")
    return f"data:{mime};base64," + base64.b64encode(data).decode("ascii")


def _png_uri(png: bytes) -> str:
    return "data:image/png;base64," + base64.b64encode(png).decode("ascii")


def _img(path: str | Path | None, base: Path, alt: str) -> str:
    if not path:
        return f'<div class="na">({_e(alt)}: no image recorded)</div>'
    p = Path(path)
    uri = data_uri(p if p.is_absolute() else base / p)
    if uri is None:
        return f'<div class="na">({_e(alt)}: image {_e(path)} not found)</div>'
    return f'<img src="{uri}" alt="{_e(alt)}">'


def _fmt(v: Any, nd: int = 2) -> str:
    if v is None:
        return "&ndash;"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        if not math.isfinite(v):
            return "&ndash;"
        return f"{v:.{nd}f}"
    return _e(v)


def _verdict(v: Any, raw: str | None = None) -> str:
    if v is None:
        if raw:
            return f'<span class="na">no usable answer</span> <code>{_e(raw)}</code>'
        return '<span class="na">not asked</span>'
    if isinstance(v, dict):
        ok = v.get("ok", v.get("accepted", v.get("verdict")))
        note = v.get("detail") or v.get("reason") or v.get("answer") or ""
        return _verdict(ok) + (f" <span class='sub'>({_e(note)})</span>" if note not in ("", None) else "")
    if isinstance(v, str):
        low = v.strip().lower()
        if low in ("yes", "y", "true", "accept", "accepted", "pass", "ok"):
            return '<span class="yes">yes</span>'
        if low in ("no", "n", "false", "reject", "rejected", "fail"):
            return '<span class="no">no</span>'
        return _e(v)
    return '<span class="yes">yes</span>' if v else '<span class="no">no</span>'


def status_class(status: str | None) -> str:
    return {"ok": "ok", "error": "err", None: "muted"}.get(status, "warn")


def _badge(status: str | None) -> str:
    return f'<span class="badge {status_class(status)}">{_e(status or "unknown")}</span>'


def _card(k: str, v: str) -> str:
    return f'<div class="card"><div class="k">{_e(k)}</div><div class="v">{v}</div></div>'


# ---- the speed plot --------------------------------------------------------------------------

def speed_plot_png(result: dict, speed: Sequence[float | None] | None, unit: str | None) -> bytes | None:
    """The speed curve with every round's keyframes, anchor, grid frames and answer, and the final
    contact and separation frames: the one picture that explains why the method chose what it did."""
    if not speed:
        return None
    from matplotlib.figure import Figure
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    import io

    fps = float(result.get("fps") or 30.0)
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

    colors = {"contact": "#1b7f3b", "separation": "#c2410c"}
    labelled: set[str] = set()

    def once(lbl: str) -> str | None:
        if lbl in labelled:
            return None
        labelled.add(lbl)
        return lbl

    for t_i, trial in enumerate(F.trials(result)):
        for r in F.rounds(trial):
            ev = F.round_event(r)
            c = colors.get(ev, "#555")
            grid = [f for f in F.round_grid_frames(r) if 0 <= f < n]
            keys = [f for f in F.round_keyframes(r) if 0 <= f < n]
            if grid:  # a rug along the bottom: which frames the grid showed
                ax.plot(grid, [rug[ev]] * len(grid), linestyle="none", marker="|", markersize=9, color=c,
                        alpha=.7, label=once(f"grid frames ({ev})"))
            if keys:
                ax.scatter(keys, [y_at(f) for f in keys], s=34, facecolors="none", edgecolors=c,
                           label=once(f"keyframes ({ev})"))
            a = F.round_anchor(r)
            if a is not None and 0 <= a < n:
                ax.scatter([a], [y_at(a)], s=70, marker="D", color=c, edgecolors="white", zorder=4,
                           label=once(f"anchor ({ev})"))
            ans = F.round_answer_frame(r)
            if ans is not None and 0 <= ans < n:
                ax.scatter([ans], [y_at(ans)], s=130, marker="*", color="#f2b705", edgecolors=c, zorder=5,
                           label=once("VLM answer"))
    cf, sf = result.get("contact_frame"), result.get("separation_frame")
    if cf is not None and sf is not None and sf > cf:
        ax.axvspan(cf, sf, color="#1b7f3b", alpha=.07, label="in contact (found)")
    for f, ev in ((cf, "contact"), (sf, "separation")):
        if f is not None:
            ax.axvline(f, color=colors[ev], lw=2, label=f"{ev} = frame {f}")
    gt = F.ground_truth(result)
    for ev in ("contact", "separation"):
        g = gt.get(ev)
        if g is not None:
            ax.axvline(g, color=colors[ev], lw=1.2, ls="--", label=once(f"true {ev} = {g}"))
    ax.set_xlim(0, max(n - 1, 1))
    from matplotlib.ticker import MaxNLocator

    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel(f"frame  ({fps:g} fps, {n / fps:.1f} s)")
    ax.set_ylabel(f"speed ({unit})" if unit else "speed")
    ax.grid(alpha=.25)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.2), fontsize=8, ncol=5, frameon=False)
    fig.subplots_adjust(left=0.07, right=0.985, top=0.97, bottom=0.33)  # fixed: tight_layout costs 0.15 s a plot
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


# ---- clip report -----------------------------------------------------------------------------

def _round_html(r: dict, base: Path, t_i: int) -> str:
    ev = F.round_event(r)
    frames = F.round_grid_frames(r)
    ans_tile, ans_frame = F.round_answer_tile(r), F.round_answer_frame(r)
    vlm_v, speed_v = F.round_verdicts(r)
    rows = [
        ("event", _e(ev)),
        ("round", _e(F.round_index(r))),
        ("keyframes", _e(", ".join(map(str, F.round_keyframes(r)))) or "&ndash;"),
        ("anchor", _fmt(F.round_anchor(r))),
        ("grid frames", _e(", ".join(f"{i + 1}:{f}" for i, f in enumerate(frames))) or "&ndash;"),
        ("VLM answer", f"tile {_fmt(ans_tile)} &rarr; frame {_fmt(ans_frame)}" if ans_tile is not None or ans_frame is not None
         else '<span class="no">none of the tiles (-1)</span>' if r.get("answer_none")
         else '<span class="no">no answer</span>'),
        ("raw reply", f"<code>{_e(F.round_raw(r))}</code>" if F.round_raw(r) else "&ndash;"),
        ("VLM discriminator", _verdict(vlm_v, F.round_vlm_raw(r))),
        ("speed discriminator", _verdict(speed_v) + (f" <span class='sub'>(speed {_fmt(r.get('speed'), 3)})</span>"
                                                     if isinstance(r.get("speed"), (int, float)) else "")),
        ("outcome", _e(F.round_outcome(r))),
    ]
    if isinstance(r.get("window"), list) and len(r["window"]) == 2:   # T-PIVOT's search window
        rows.insert(2, ("window", f"frames {_e(r['window'][0])}..{_e(r['window'][1])}"))
    if r.get("estimate") is not None:
        rows.insert(6, ("estimate", f"frame {_fmt(r.get('estimate'))} <span class='sub'>"
                                    f"({_e(r.get('estimate_source') or 'answer')})</span>"))
    if r.get("error"):
        rows.append(("call error", _e(r.get("error"))))
    if r.get("cached"):
        rows.append(("answer", "replayed from the response cache"))
    if r.get("grid_contains_truth", r.get("contains_true_frame")) is not None:
        rows.append(("grid contains true frame", _fmt(r.get("grid_contains_truth", r.get("contains_true_frame")))))
    table = "".join(f"<tr><th>{k}</th><td>{v}</td></tr>" for k, v in rows)
    return (f'<div class="round"><div class="img">{_img(F.round_grid_image(r), base, f"{ev} grid")}</div>'
            f'<div class="txt"><h3>Trial {t_i + 1} &middot; {_e(ev)} &middot; round {_e(F.round_index(r))}</h3>'
            f"<table>{table}</table></div></div>")


def clip_report_html(result: dict, out_dir: Path) -> str:
    """The clip report as one HTML string (images read from `out_dir`)."""
    out_dir = Path(out_dir)
    name = result.get("clip") or out_dir.name
    status = result.get("status")
    speed, unit = F.speed_curve(result, out_dir)
    parts: list[str] = []
    if result.get("simulated"):
        parts.append('<div class="banner">SIMULATED &mdash; answers come from the simulated observer (it reads the '
                     'ground truth); these numbers are not a VLM\'s</div>')
    parts.append("<main>")
    parts.append(f"<h1>{_e(name)} {_badge(status)}</h1>")
    parts.append(f'<div class="sub">method <b>{_e(result.get("method"))}</b> &middot; VLM <b>{_e(result.get("vlm"))}</b>'
                 f' &middot; mode {_e(F.mode(result))} &middot; {_fmt(result.get("num_frames"))} frames at '
                 f'{_fmt(result.get("fps"), 3)} fps</div>')
    if result.get("error"):
        parts.append(f'<p class="warnbox"><b>error:</b> {_e(result.get("error"))}</p>')
    warns = F.warnings(result)
    if warns:
        parts.append('<div class="warnbox"><b>input warnings</b><ul>' +
                     "".join(f"<li>{_e(w)}</li>" for w in warns) + "</ul></div>")
    cf, sf = result.get("contact_frame"), result.get("separation_frame")
    gt = F.ground_truth(result)
    cards = [
        _card("contact frame", _fmt(cf) + (f' <span class="sub">({_fmt(result.get("contact_time_s"))} s)</span>' if cf is not None else "")),
        _card("separation frame", _fmt(sf) + (f' <span class="sub">({_fmt(result.get("separation_time_s"))} s)</span>' if sf is not None else "")),
    ]
    if gt:
        cards.append(_card("ground truth", f'{_fmt(gt.get("contact"))} / {_fmt(gt.get("separation"))}'))
    cost = F.cost(result)
    cards += [_card("VLM calls", _fmt(result.get("vlm_calls"))),
              _card("tokens in / out", f'{_fmt(result.get("prompt_tokens"))} / {_fmt(result.get("completion_tokens"))}'),
              _card("cost (USD)", _fmt(cost, 4) if cost is not None else "&ndash;")]
    secs = F.seconds(result)
    if secs is not None:
        t = result.get("timings") if isinstance(result.get("timings"), dict) else {}
        split = (f' <span class="sub">(track {_fmt(t.get("track_s"), 1)}, localize {_fmt(t.get("localize_s"), 1)})</span>'
                 if isinstance(t.get("track_s"), (int, float)) and isinstance(t.get("localize_s"), (int, float)) else "")
        cards.append(_card("seconds", _fmt(secs, 1) + split))
    parts.append('<div class="cards">' + "".join(cards) + "</div>")

    if isinstance(result.get("interactions"), list):
        parts.append(interactions_html(result, out_dir))

    png = speed_plot_png(result, speed, unit)
    parts.append("<h2>Hand speed, samples and answers</h2>")
    if png:
        parts.append(f'<img class="plot" src="{_png_uri(png)}" alt="speed curve">')
    else:
        parts.append('<p class="na">no speed curve recorded</p>')

    pairs = F.event_frame_pairs(result)
    parts.append("<h2>Found frames</h2>")
    if pairs:
        figs = []
        for ev, f, before, at in pairs:
            fb = f"frame {f - 1}" if f is not None and f > 0 else "the frame before"
            fa = f"frame {f}" if f is not None else ev
            if before:
                figs.append(f"<figure>{_img(before, out_dir, f'before {ev}')}<figcaption>{_e(fb)} &middot; "
                            f"before {_e(ev)}</figcaption></figure>")
            if at:
                figs.append(f"<figure>{_img(at, out_dir, ev)}<figcaption><b>{_e(fa)} &middot; {_e(ev)}</b>"
                            f"</figcaption></figure>")
            parts.append(f'<h3>{_e(ev)}</h3><div class="frames">' + "".join(figs) + "</div>")
            figs = []
    else:
        parts.append('<p class="na">no frame images recorded</p>')
    seg = result.get("segment_mp4")
    if seg:
        parts.append(f'<p>in-contact segment: <a href="{_e(seg)}">{_e(seg)}</a></p>')

    trials = F.trials(result)
    parts.append(f"<h2>Grids, answers and verdicts ({len(trials)} trial{'s' if len(trials) != 1 else ''})</h2>")
    if len(trials) > 1:
        rows = "".join(f"<tr><td class=n>{i + 1}</td><td class=n>{_fmt(t.get('contact_frame'))}</td>"
                       f"<td class=n>{_fmt(t.get('separation_frame'))}</td></tr>" for i, t in enumerate(trials))
        parts.append("<table><tr><th>trial</th><th>contact</th><th>separation</th></tr>" + rows + "</table>"
                     f'<p class="sub">reported frames: {_e(F.consensus_note(result))}</p>')
    any_round, shown = False, 0
    for t_i, t in enumerate(trials):
        for r in F.rounds(t):
            any_round = True
            if shown < MAX_ROUNDS_SHOWN:
                parts.append(_round_html(r, out_dir, t_i))
            shown += 1
    if shown > MAX_ROUNDS_SHOWN:
        parts.append(f'<p class="sub">{shown - MAX_ROUNDS_SHOWN} more rounds are in result.json and their '
                     'images in grids/ (a long recording\'s page shows the first '
                     f'{MAX_ROUNDS_SHOWN})</p>')
    if not any_round:
        parts.append('<p class="na">no VLM rounds recorded</p>')

    parts.append("<h2>Provenance</h2>")
    prov = dict(result.get("provenance") or {})
    stats = F.vlm_stats(result)
    if stats:
        prov["vlm_stats"] = stats
    parts.append(f"<details><summary>provenance: version {_e(prov.get('egoloc_version'))}, method "
                 f"{_e(result.get('method'))}, VLM {_e(result.get('vlm'))}, seed {_e(prov.get('seed'))} "
                 f"(click for every parameter)</summary><pre>{_e(to_json(prov))}</pre></details>")
    if result.get("clip_path"):
        parts.append(f'<p class="sub">clip path: {_e(result.get("clip_path"))}</p>')
    parts.append("</main>")
    title = f"EgoLoc: {name}"
    return _page(title, "".join(parts))


MAX_ROUNDS_SHOWN = 60   # grids drawn on one page (a recording with hundreds of interactions stays a few MB)
_STATUS_FILL = {"ok": "#2e7d32", "unpaired": "#e08a00", "error": "#b3261e"}


def timeline_svg(result: dict, width: int = 900) -> str:
    """Per hand, one row: each interaction found as a bar from contact to separation (an unpaired
    event as a marker), coloured by status; true interactions (annotated clips) as thin grey bars."""
    n = max(1, int(result.get("num_frames") or 1))
    inter = [i for i in result.get("interactions") or [] if isinstance(i, dict)]
    truth = [i for i in ((result.get("ground_truth") or {}).get("interactions") or []) if isinstance(i, dict)]
    hands = [h for h in ("right", "left") if any(i.get("hand") == h for i in inter + truth)]
    hands += [None] if any(i.get("hand") is None for i in inter + truth) else []
    hands = hands or list(result.get("hands") or []) or ["right"]
    left, row_h = 60, 34
    scale = (width - left - 10) / n
    h_total = 20 + row_h * len(hands) + 18
    out = [f'<svg class="timeline" width="{width}" height="{h_total}" viewBox="0 0 {width} {h_total}" '
           'xmlns="http://www.w3.org/2000/svg" role="img" aria-label="interactions per hand">']
    fps = float(result.get("fps") or 0) or None

    def x(f):
        return left + scale * min(max(int(f), 0), n)

    for r, h in enumerate(hands):
        y = 14 + r * row_h
        out.append(f'<text x="4" y="{y + 16}" font-size="12">{_e(h or "hand")}</text>')
        out.append(f'<rect x="{left}" y="{y}" width="{width - left - 10}" height="{row_h - 8}" fill="#f3f3f3"/>')
        for t in truth:
            if t.get("hand") not in (h, None) or t.get("contact_frame") is None:
                continue
            x0, x1 = x(t["contact_frame"]), x(t.get("separation_frame") or n)
            out.append(f'<rect x="{x0:.1f}" y="{y + row_h - 12}" width="{max(1.0, x1 - x0):.1f}" height="3" '
                       f'fill="#777"><title>true {t["contact_frame"]}-{t.get("separation_frame")}</title></rect>')
        for k, it in enumerate(inter):
            if it.get("hand") != h:
                continue
            c, sep, st = it.get("contact_frame"), it.get("separation_frame"), it.get("status") or "ok"
            fill = _STATUS_FILL.get(st, "#555")
            tip = f"#{k} {st}: contact {c}, separation {sep}, confidence {it.get('confidence')}"
            if c is not None and sep is not None:
                out.append(f'<rect x="{x(c):.1f}" y="{y + 2}" width="{max(2.0, x(sep) - x(c)):.1f}" height="{row_h - 16}" '
                           f'fill="{fill}" opacity="0.85"><title>{_e(tip)}</title></rect>')
            for f, mark in ((c, "C"), (sep, "S")):
                if f is not None:
                    out.append(f'<line x1="{x(f):.1f}" x2="{x(f):.1f}" y1="{y}" y2="{y + row_h - 8}" stroke="{fill}" '
                               f'stroke-width="2"><title>{_e(tip)}</title></line>')
                    if c is None or sep is None:
                        out.append(f'<text x="{x(f) + 2:.1f}" y="{y + 12}" font-size="10" fill="{fill}">{mark}?</text>')
    yb = 14 + row_h * len(hands) + 10
    for j in range(6):
        f = round(j * (n - 1) / 5)
        lab = f"{f}" + (f" ({f / fps:.1f} s)" if fps else "")
        out.append(f'<text x="{x(f) - (0 if j == 0 else 30 if j == 5 else 15):.1f}" y="{yb}" font-size="10" '
                   f'fill="#555">{_e(lab)}</text>')
    out.append("</svg>")
    return "".join(out)


def interactions_html(result: dict, out_dir: Path) -> str:
    """The interactions section: the per-hand timeline, then one row per interaction with its
    frames, times, status, confidence and the frame at each event."""
    inter = [i for i in result.get("interactions") or [] if isinstance(i, dict)]
    parts = [f"<h2>Interactions ({len(inter)})</h2>", timeline_svg(result),
             '<p class="sub">bars: contact to separation (green ok, orange unpaired: an event without a partner, '
             'red error); grey: the annotation, where there is one</p>']
    if not inter:
        parts.append('<p class="na">no interaction found</p>')
        return "".join(parts)
    rows = []
    for k, it in enumerate(inter):
        evs = it.get("events") or {}
        cells = []
        for name in ("contact", "separation"):
            f, t = it.get(f"{name}_frame"), it.get(f"{name}_time_s")
            img = (evs.get(name) or {}).get("image")
            pic = thumb_img(Path(out_dir) / img, 180, f"{name} {f}") if img else ""
            cells.append(f"<td>{_fmt(f)}" + (f' <span class="sub">({_fmt(t)} s)</span>' if f is not None else "")
                         + (f"<br>{pic}" if pic else "") + "</td>")
        rows.append(f"<tr><td class=n>{k}</td><td>{_e(it.get('hand') or '-')}</td>"
                    f"<td>{_badge(it.get('status'))}</td>{''.join(cells)}<td class=n>{_fmt(it.get('confidence'))}</td></tr>")
    parts.append('<table class="inter"><tr><th>#</th><th>hand</th><th>status</th><th>contact</th><th>separation</th>'
                 "<th>confidence</th></tr>" + "".join(rows) + "</table>")
    return "".join(parts)


def _page(title: str, body: str) -> str:
    return (f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>{_e(title)}</title>"
            f"<meta name='viewport' content='width=device-width,initial-scale=1'><style>{_CSS}</style></head>"
            f"<body>{body}</body></html>\n")


def write_clip_report(result: dict, out_dir: Path) -> Path:
    """Write out_dir/report.html for one clip's result (atomically) and return its path."""
    out_dir = Path(out_dir)
    path = out_dir / "report.html"
    atomic_write_text(path, clip_report_html(result, out_dir))
    return path


# ---- batch report ----------------------------------------------------------------------------

def batch_report_html(results: Iterable[dict], out_dir: Path) -> str:
    """An index of a batch: one row per clip (linked to its own report) and the totals."""
    results = list(results)
    out_dir = Path(out_dir)
    n = len(results)
    by_status: dict[str, int] = {}
    for r in results:
        by_status[r.get("status") or "unknown"] = by_status.get(r.get("status") or "unknown", 0) + 1
    calls = sum(int(r.get("vlm_calls") or 0) for r in results)
    costs = [F.cost(r) for r in results]
    cost = sum(c for c in costs if c is not None) if any(c is not None for c in costs) else None
    secs = [F.seconds(r) for r in results]
    sim = any(r.get("simulated") for r in results)
    parts = []
    if sim:
        parts.append('<div class="banner">SIMULATED &mdash; some results come from the simulated observer</div>')
    parts.append("<main><h1>EgoLoc batch</h1>")
    vlms = sorted({str(r.get("vlm")) for r in results if r.get("vlm")})
    methods = sorted({str(r.get("method")) for r in results if r.get("method")})
    parts.append(f'<div class="sub">{n} clips &middot; method {_e(", ".join(methods) or "-")} &middot; '
                 f'VLM {_e(", ".join(vlms) or "-")}</div>')
    cards = [_card("clips", str(n))] + [_card(k, str(v)) for k, v in sorted(by_status.items())]
    cards += [_card("VLM calls", str(calls)), _card("cost (USD)", _fmt(cost, 4) if cost is not None else "&ndash;")]
    if any(s is not None for s in secs):
        cards.append(_card("seconds", _fmt(sum(s for s in secs if s is not None), 1)))
    parts.append('<div class="cards">' + "".join(cards) + "</div>")
    head = ("<tr><th>clip</th><th>contact frame</th><th>status</th><th>frames</th><th>fps</th><th>contact</th>"
            "<th>separation</th><th>in contact</th><th>calls</th><th>cost</th><th>seconds</th><th>note</th></tr>")
    rows = []
    for r in results:
        name = r.get("clip") or "?"
        link = r.get("report") or (f"{name}/report.html" if (out_dir / str(name) / "report.html").exists() else None)
        cell = f'<a href="{_e(quote(str(link), safe="/"))}">{_e(name)}</a>' if link else _e(name)
        note = r.get("error") or "; ".join(F.warnings(r))
        c = F.cost(r)
        rows.append(f"<tr><td>{cell}</td><td>{_thumb(r, out_dir)}</td><td>{_badge(r.get('status'))}</td>"
                    f"<td class=n>{_fmt(r.get('num_frames'))}</td>"
                    f"<td class=n>{_fmt(r.get('fps'), 2)}</td><td class=n>{_fmt(r.get('contact_frame'))}</td>"
                    f"<td class=n>{_fmt(r.get('separation_frame'))}</td><td>{_segment_bar(r)}</td>"
                    f"<td class=n>{_fmt(r.get('vlm_calls'))}</td>"
                    f"<td class=n>{_fmt(c, 4) if c is not None else '&ndash;'}</td>"
                    f"<td class=n>{_fmt(F.seconds(r), 1)}</td><td>{_e(note)}</td></tr>")
    parts.append("<table>" + head + "".join(rows) + "</table></main>")
    return _page("EgoLoc batch report", "".join(parts))


def _thumb(r: dict, out_dir: Path, width: int = 120) -> str:
    """A small inline JPEG of the contact frame (a few kB: a 1,000-clip index stays a few MB)."""
    rel = dict(F.found_frame_images(r)).get("contact")
    if not rel:
        return ""
    p = Path(rel)
    if not p.is_absolute():
        p = out_dir / str(r.get("clip") or "") / p
    return thumb_img(p, width, "contact frame")


def thumb_img(p: Path, width: int, alt: str) -> str:
    """A small inline JPEG of an image file ("" when it cannot be read)."""
    try:
        import io

        from PIL import Image

        im = Image.open(p).convert("RGB")
        im.thumbnail((width, width * 4))
        buf = io.BytesIO()
        im.save(buf, format="JPEG", quality=80)
    except Exception:  # a missing or unreadable image: no thumbnail, never a broken index
        return ""
    uri = "data:image/jpeg;base64," + base64.b64encode(buf.getvalue()).decode("ascii")
    return f'<img class="thumb" src="{uri}" alt="{_e(alt)}">'


def _segment_bar(r: dict) -> str:
    """Where the in-contact segment lies in the clip, as a CSS bar (no image, no script)."""
    n, c, s = r.get("num_frames"), r.get("contact_frame"), r.get("separation_frame")
    if not isinstance(n, int) or n <= 0 or c is None:
        return ""
    end = s if s is not None else n - 1
    left, width = 100.0 * c / n, max(1.0, 100.0 * (end - c + 1) / n)
    return (f'<div class="seg" title="frames {c}..{_e(s)} of {n}"><span style="left:{left:.1f}%;'
            f'width:{min(width, 100 - left):.1f}%"></span></div>')


def write_batch_report(results: list[dict], out_dir: Path) -> Path:
    """Write out_dir/report.html, the batch index, atomically; return its path."""
    out_dir = Path(out_dir)
    path = out_dir / "report.html"
    atomic_write_text(path, batch_report_html(results, out_dir))
    return path


def _debug_dump(result: dict) -> str:  # pragma: no cover - a developer aid
    return json.dumps(result, indent=1, default=str)[:2000]
