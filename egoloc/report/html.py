"""Self-contained HTML reports: one page per clip, one index page per batch.

Everything a reader needs is inside the file (plots and images as base64 data URIs, CSS inline,
no JavaScript), so a report can be mailed, archived or opened from a cluster's shared disk with
no web server. The page is built only from what `result.json` records (and the images it names
under the clip's output folder), so a report can be regenerated from a finished run at any time.
"""
from __future__ import annotations

import base64
import html
import math
from pathlib import Path
from typing import Any, Iterable, Mapping
from urllib.parse import quote

from ..cache import atomic_write_text, to_json
from ..localize.confidence import JUDGE_RGB_CAUTION, without_caution
from ..result import LocateResult, Round
from .plot import speed_curve, speed_plot_png

__all__ = ["batch_report_html", "clip_report_html", "speed_plot_png", "write_batch_report", "write_clip_report"]

_CSS = """
body{font-family:-apple-system,Segoe UI,Helvetica,Arial,sans-serif;margin:0;background:#f4f5f7;color:#1d2330}
main{max-width:1180px;margin:0 auto;padding:18px 24px 40px}
h1{font-size:24px;margin:6px 0 4px}h2{font-size:18px;margin:26px 0 8px;border-bottom:1px solid #d5d9e0;padding-bottom:4px}
h3{font-size:15px;margin:14px 0 6px}
.sub{color:#5b6475;font-size:13px}
.banner{background:#b3261e;color:#fff;font-weight:700;letter-spacing:.06em;text-align:center;padding:8px;font-size:15px}
.banner.caution{background:#8a5a00;letter-spacing:0;font-weight:600}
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


def _verdict(v: bool | None, raw: str | None = None) -> str:
    """A discriminator's verdict (`Round.vlm_verdict` / `speed_verdict`): yes, no, or not asked
    (None; with the answer shown when one came back unusable)."""
    if v is None:
        if raw:
            return f'<span class="na">no usable answer</span> <code>{_e(raw)}</code>'
        return '<span class="na">not asked</span>'
    return '<span class="yes">yes</span>' if v else '<span class="no">no</span>'


def status_class(status: str | None) -> str:
    return {"ok": "ok", "error": "err", None: "muted"}.get(status, "warn")


def _badge(status: str | None) -> str:
    return f'<span class="badge {status_class(status)}">{_e(status or "unknown")}</span>'


def _card(k: str, v: str) -> str:
    return f'<div class="card"><div class="k">{_e(k)}</div><div class="v">{v}</div></div>'


# ---- clip report -----------------------------------------------------------------------------

def _round_html(r: Round, base: Path, t_i: int, interaction: int | None = None, hand: str | None = None) -> str:
    """One round: its grid beside what was asked and answered. The header names the
    interaction and hand (a result of every interaction), the event, the trial and the round;
    the element carries the same as data-* attributes, with the frames its grid lists."""
    ev = r.event
    frames = [int(f) for f in r.grid_frames]
    ans_tile, ans_frame = r.answered_tile, r.answered_frame
    rows = [
        ("event", _e(ev)),
        ("round", _e(r.round)),
        ("keyframes", _e(", ".join(map(str, r.keyframes))) or "&ndash;"),
        ("anchor", _fmt(r.anchor)),
        ("grid frames", _e(", ".join(f"{i + 1}:{f}" for i, f in enumerate(frames))) or "&ndash;"),
        ("VLM answer", f"tile {_fmt(ans_tile)} &rarr; frame {_fmt(ans_frame)}" if ans_tile is not None or ans_frame is not None
         else '<span class="no">none of the tiles (-1)</span>' if r.answer_none
         else '<span class="no">no answer</span>'),
        ("raw reply", f"<code>{_e(r.raw)}</code>" if r.raw else "&ndash;"),
        ("VLM discriminator", _verdict(r.vlm_verdict, r.vlm_raw)),
        ("speed discriminator", _verdict(r.speed_verdict) + (f" <span class='sub'>(speed {_fmt(r.speed, 3)})</span>"
                                                             if isinstance(r.speed, (int, float)) else "")),
        ("outcome", _e(r.outcome)),
    ]
    if r.window is not None:   # T-PIVOT's search window
        rows.insert(2, ("window", f"frames {_e(r.window[0])}..{_e(r.window[1])}"))
    if r.estimate is not None:
        rows.insert(6, ("estimate", f"frame {_fmt(r.estimate)} <span class='sub'>"
                                    f"({_e(r.estimate_source or 'answer')})</span>"))
    if r.error:
        rows.append(("call error", _e(r.error)))
    if r.cached:
        rows.append(("answer", "replayed from the response cache"))
    if r.grid_contains_truth is not None:
        rows.append(("grid contains true frame", _fmt(r.grid_contains_truth)))
    table = "".join(f"<tr><th>{k}</th><td>{v}</td></tr>" for k, v in rows)
    who = ""
    attrs = {"event": ev, "trial": t_i, "round": r.round, "frames": ",".join(map(str, frames))}
    if interaction is not None:
        who = f"Interaction {interaction} &middot; {_e(hand or 'hand')} hand &middot; "
        attrs.update(interaction=interaction, hand=hand or "hand")
    data = "".join(f' data-{k}="{_e(v)}"' for k, v in attrs.items())
    head = (f"{who}{_e(ev)} &middot; trial {t_i + 1} &middot; round {_e(r.round)}" if who else
            f"Trial {t_i + 1} &middot; {_e(ev)} &middot; round {_e(r.round)}")
    state = ""
    if r.state_image:
        state = (f'<figure>{_img(r.state_image, base, f"{ev} state question frame")}<figcaption>the frame the '
                 "state question showed</figcaption></figure>")
    return (f'<div class="round"{data}><div class="img">{_img(r.grid_image, base, f"{ev} grid")}{state}</div>'
            f'<div class="txt"><h3>{head}</h3>'
            f"<table>{table}</table></div></div>")


def _typed(result: LocateResult | dict) -> LocateResult:
    return result if isinstance(result, LocateResult) else LocateResult.from_dict(result)


def _mode(result: LocateResult) -> str:
    return str(result.mode if result.mode is not None else result.provenance.params.get("mode", "-"))


def _event_frame_pairs(result: LocateResult) -> list[tuple[str, int | None, str | None, str | None]]:
    """[(event, found frame, image of the frame before it, image of the found frame)]: the pair a
    reader checks each event against (the frame before may be missing: frame 0, older results)."""
    imgs = result.frame_images
    out = []
    for ev in ("contact", "separation"):
        before, at = imgs.get(f"{ev}_before"), imgs.get(ev)
        if before is None and at is None:
            continue
        out.append((ev, result.found[ev], before if isinstance(before, str) else None,
                    at if isinstance(at, str) else None))
    return out


def clip_report_html(result: LocateResult | dict, out_dir: Path, segment_mp4: str | None = None) -> str:
    """The clip report as one HTML string (images read from `out_dir`; `segment_mp4`: the
    in-contact segment's file name, when one was written)."""
    result = _typed(result)
    out_dir = Path(out_dir)
    name = result.clip or out_dir.name
    status = result.status
    speed, unit = speed_curve(result, out_dir)
    parts: list[str] = []
    if result.simulated:
        parts.append('<div class="banner">SIMULATED &mdash; answers come from the simulated observer (it reads the '
                     'ground truth); these numbers are not a VLM\'s</div>')
    cap = result.confidence_cap
    if cap is not None and cap.get("reason"):   # the offline judge on video without depth
        parts.append(f'<div class="banner caution">{_e(cap["reason"])}</div>')
    parts.append("<main>")
    parts.append(f"<h1>{_e(name)} {_badge(status)}</h1>")
    parts.append(f'<div class="sub">method <b>{_e(result.method)}</b> &middot; VLM <b>{_e(result.vlm)}</b>'
                 f' &middot; mode {_e(_mode(result))} &middot; {_fmt(result.num_frames)} frames at '
                 f'{_fmt(result.fps, 3)} fps</div>')
    if result.error:
        parts.append(f'<p class="warnbox"><b>error:</b> {_e(result.error)}</p>')
    warns = [str(w) for w in result.warnings if not (isinstance(cap, dict) and w == cap.get("reason"))]
    if warns:
        parts.append('<div class="warnbox"><b>input warnings</b><ul>' +
                     "".join(f"<li>{_e(w)}</li>" for w in warns) + "</ul></div>")
    if result.cuts:
        parts.append(f'<div class="sub">scene cuts at {_e(cuts_text(result))}</div>')
    cf, sf = result.contact_frame, result.separation_frame
    gt = result.truth
    every = result.interactions is not None
    if every:   # every interaction: how many, by status and hand (the first one is no headline)
        inter = list(result.interactions or [])
        by = {}
        for it in inter:
            by[it.status or "unknown"] = by.get(it.status or "unknown", 0) + 1
        cards = [_card("interactions", str(len(inter)) + (f' <span class="sub">({_e(", ".join(f"{v} {k}" for k, v in sorted(by.items())))})</span>'
                                                          if by else ""))]
        for h in [h for h in ("right", "left") if any(it.hand == h for it in inter)] + \
                 (["hand"] if any(it.hand not in ("right", "left") for it in inter) else []):
            cards.append(_card(f"{h} hand", str(sum((it.hand if it.hand in ("right", "left") else "hand") == h
                                                    for it in inter))))
        truth_n = len((result.ground_truth.interactions if result.ground_truth else None) or [])
        if truth_n:
            cards.append(_card("annotated", str(truth_n)))
    else:
        cards = [
            _card("contact frame", _fmt(cf) + (f' <span class="sub">({_fmt(result.contact_time_s)} s)</span>' if cf is not None else "")),
            _card("separation frame", _fmt(sf) + (f' <span class="sub">({_fmt(result.separation_time_s)} s)</span>' if sf is not None else "")),
        ]
        if gt:
            cards.append(_card("ground truth", f'{_fmt(gt.get("contact"))} / {_fmt(gt.get("separation"))}'))
    cost = result.usd
    cards += [_card("VLM calls", _fmt(result.vlm_calls)),
              _card("tokens in / out", f'{_fmt(result.prompt_tokens)} / {_fmt(result.completion_tokens)}'),
              _card("cost (USD)", _fmt(cost, 4) if cost is not None else "&ndash;")]
    secs = result.total_s
    if secs is not None:
        t = result.timings
        split = (f' <span class="sub">(track {_fmt(t.track_s, 1)}, localize {_fmt(t.localize_s, 1)})</span>'
                 if t.track_s is not None and t.localize_s is not None else "")
        cards.append(_card("seconds", _fmt(secs, 1) + split))
    parts.append('<div class="cards">' + "".join(cards) + "</div>")

    if result.interactions is not None:
        parts.append(interactions_html(result, out_dir))

    png = speed_plot_png(result, speed, unit)
    parts.append("<h2>Hand speed, samples and answers" + (" (one plot per hand)" if every else "") + "</h2>")
    if png:
        parts.append(f'<img class="plot" src="{_png_uri(png)}" alt="speed curve">')
    else:
        parts.append('<p class="na">no speed curve recorded</p>')

    if every:
        parts.append(_interaction_sections(result, out_dir))
        return _finish(result, parts, name, segment_mp4)
    pairs = _event_frame_pairs(result)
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

    trials = result.trials
    parts.append(f"<h2>Grids, answers and verdicts ({len(trials)} trial{'s' if len(trials) != 1 else ''})</h2>")
    if len(trials) > 1:
        rows = "".join(f"<tr><td class=n>{i + 1}</td><td class=n>{_fmt(t.contact_frame)}</td>"
                       f"<td class=n>{_fmt(t.separation_frame)}</td></tr>" for i, t in enumerate(trials))
        parts.append("<table><tr><th>trial</th><th>contact</th><th>separation</th></tr>" + rows + "</table>"
                     f'<p class="sub">reported frames: {_e(result.provenance.consensus or "consensus of the trials")}</p>')
    any_round, shown = False, 0
    for t_i, t in enumerate(trials):
        for r in t.rounds:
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
    return _finish(result, parts, name, segment_mp4)


def cuts_text(result: LocateResult) -> str:
    """The scene cuts as a reader sees them: "frames 36 (2.40 s), 128 (8.53 s)"."""
    items = [f"{c['frame']}" + (f" ({float(c['time_s']):.2f} s)" if isinstance(c.get("time_s"), (int, float)) else "")
             for c in result.cuts or [] if isinstance(c, dict) and c.get("frame") is not None]
    return ("frame " if len(items) == 1 else "frames ") + ", ".join(items) if items else ""


def _interaction_sections(result: LocateResult, out_dir: Path) -> str:
    """One section per interaction: its frames, the pair question that found each event, and
    every round of its grids, each headed by the interaction, hand and event it belongs to."""
    parts: list[str] = []
    shown = 0
    order = {"contact": 0, "separation": 1}
    inter = list(result.interactions or [])
    for k, it in enumerate(inter):
        hand = it.hand or "hand"
        parts.append(f'<h2 id="interaction-{k}">Interaction {k} &middot; {_e(hand)} hand {_badge(it.status)}</h2>')
        bits = []
        for name in ("contact", "separation"):
            f, t = getattr(it, f"{name}_frame"), getattr(it, f"{name}_time_s")
            bits.append(f"{name} {_fmt(f)}" + (f" ({_fmt(t)} s)" if f is not None else ""))
        parts.append(f'<div class="sub">{" &middot; ".join(bits)} &middot; confidence {_fmt(it.confidence)}</div>')
        figs = []
        for name in ("contact", "separation"):
            ev = it.events.get(name)
            if ev is None:
                continue
            if ev.image:
                figs.append(f"<figure>{_img(ev.image, out_dir, f'{name} frame')}<figcaption><b>frame {_fmt(ev.frame)} "
                            f"&middot; {_e(name)}</b></figcaption></figure>")
            pair = ev.pair or {}
            if pair.get("image"):
                fr = " and ".join(str(x) for x in pair.get("frames") or [])
                what = ("the state at frame 0" if ev.source == "start state" else f"frames {_e(fr)} side by side")
                figs.append(f"<figure>{_img(pair['image'], out_dir, f'{name} pair question')}<figcaption>"
                            f"the question that found the {_e(name)}: {what} &rarr; "
                            f"{_e(pair.get('answer') or 'no answer')}</figcaption></figure>")
        if figs:
            parts.append('<div class="frames">' + "".join(figs) + "</div>")
        rounds = sorted(((t_i, r) for t_i, t in enumerate(it.trials) for r in t.rounds),
                        key=lambda x: (order.get(x[1].event, 2), x[0], x[1].round))
        if not rounds:
            parts.append('<p class="na">no grid was shown for this interaction</p>')
        for t_i, r in rounds:
            if shown < MAX_ROUNDS_SHOWN:
                parts.append(_round_html(r, out_dir, t_i, k, it.hand))
            shown += 1
    if shown > MAX_ROUNDS_SHOWN:
        parts.append(f'<p class="sub">{shown - MAX_ROUNDS_SHOWN} more rounds are in result.json and their '
                     'images in grids/ (a long recording\'s page shows the first '
                     f'{MAX_ROUNDS_SHOWN})</p>')
    return "".join(parts)


def _finish(result: LocateResult, parts: list[str], name: str, segment_mp4: str | None) -> str:
    """The page's end: the in-contact segment's link, provenance and the clip path."""
    seg = segment_mp4
    if seg:
        parts.append(f'<p>in-contact segment: <a href="{_e(seg)}">{_e(seg)}</a></p>')
    parts.append("<h2>Provenance</h2>")
    prov = result.provenance.to_dict()
    if result.vlm_stats:
        prov["vlm_stats"] = result.vlm_stats
    parts.append(f"<details><summary>provenance: version {_e(prov.get('egoloc_version'))}, method "
                 f"{_e(result.method)}, VLM {_e(result.vlm)}, seed {_e(prov.get('seed'))} "
                 f"(click for every parameter)</summary><pre>{_e(to_json(prov))}</pre></details>")
    if result.clip_path:
        parts.append(f'<p class="sub">clip path: {_e(result.clip_path)}</p>')
    parts.append("</main>")
    title = f"EgoLoc: {name}"
    return _page(title, "".join(parts))


MAX_ROUNDS_SHOWN = 60   # grids drawn on one page (a recording with hundreds of interactions stays a few MB)
_STATUS_FILL = {"ok": "#2e7d32", "unpaired": "#e08a00", "error": "#b3261e"}


def timeline_svg(result: LocateResult | dict, width: int = 900) -> str:
    """Per hand, one row: each interaction found as a bar from contact to separation (an unpaired
    event as a marker), coloured by status; true interactions (annotated clips) as thin grey bars;
    the scene cuts as dashed lines across every row."""
    result = _typed(result)
    n = max(1, int(result.num_frames or 1))
    inter = list(result.interactions or [])
    truth = list((result.ground_truth.interactions if result.ground_truth else None) or [])
    hands = [h for h in ("right", "left") if any(i.hand == h for i in inter + truth)]
    hands += [None] if any(i.hand is None for i in inter + truth) else []
    hands = hands or list(result.hands or []) or ["right"]
    left, row_h = 60, 34
    scale = (width - left - 10) / n
    h_total = 20 + row_h * len(hands) + 18
    out = [f'<svg class="timeline" width="{width}" height="{h_total}" viewBox="0 0 {width} {h_total}" '
           'xmlns="http://www.w3.org/2000/svg" role="img" aria-label="interactions per hand">']
    fps = float(result.fps or 0) or None

    def x(f):
        return left + scale * min(max(int(f), 0), n)

    for r, h in enumerate(hands):
        y = 14 + r * row_h
        out.append(f'<text x="4" y="{y + 16}" font-size="12">{_e(h or "hand")}</text>')
        out.append(f'<rect x="{left}" y="{y}" width="{width - left - 10}" height="{row_h - 8}" fill="#f3f3f3"/>')
        for t in truth:
            if t.hand not in (h, None) or t.contact_frame is None:
                continue
            x0, x1 = x(t.contact_frame), x(t.separation_frame or n)
            out.append(f'<rect x="{x0:.1f}" y="{y + row_h - 12}" width="{max(1.0, x1 - x0):.1f}" height="3" '
                       f'fill="#777"><title>true {t.contact_frame}-{t.separation_frame}</title></rect>')
        for k, it in enumerate(inter):
            if it.hand != h:
                continue
            c, sep, st = it.contact_frame, it.separation_frame, it.status or "ok"
            fill = _STATUS_FILL.get(st, "#555")
            tip = f"#{k} {st}: contact {c}, separation {sep}, confidence {it.confidence}"
            if c is not None and sep is not None:
                out.append(f'<rect x="{x(c):.1f}" y="{y + 2}" width="{max(2.0, x(sep) - x(c)):.1f}" height="{row_h - 16}" '
                           f'fill="{fill}" opacity="0.85"><title>{_e(tip)}</title></rect>')
            for f, mark in ((c, "C"), (sep, "S")):
                if f is not None:
                    out.append(f'<line x1="{x(f):.1f}" x2="{x(f):.1f}" y1="{y}" y2="{y + row_h - 8}" stroke="{fill}" '
                               f'stroke-width="2"><title>{_e(tip)}</title></line>')
                    if c is None or sep is None:
                        out.append(f'<text x="{x(f) + 2:.1f}" y="{y + 12}" font-size="10" fill="{fill}">{mark}?</text>')
    for c in result.cut_frames:      # a new scene starts: no state change is looked for across it
        out.append(f'<line x1="{x(c):.1f}" x2="{x(c):.1f}" y1="8" y2="{14 + row_h * len(hands) - 6}" stroke="#5b6475" '
                   f'stroke-width="1.5" stroke-dasharray="4 3" class="cut" data-frame="{c}"><title>scene cut at frame '
                   f'{c}</title></line>')
        out.append(f'<text x="{x(c) + 2:.1f}" y="8" font-size="9" fill="#5b6475">cut {c}</text>')
    yb = 14 + row_h * len(hands) + 10
    for j in range(6):
        f = round(j * (n - 1) / 5)
        lab = f"{f}" + (f" ({f / fps:.1f} s)" if fps else "")
        out.append(f'<text x="{x(f) - (0 if j == 0 else 30 if j == 5 else 15):.1f}" y="{yb}" font-size="10" '
                   f'fill="#555">{_e(lab)}</text>')
    out.append("</svg>")
    return "".join(out)


def interactions_html(result: LocateResult | dict, out_dir: Path) -> str:
    """The interactions section: the per-hand timeline, then one row per interaction with its
    frames, times, status, confidence and the frame at each event."""
    result = _typed(result)
    inter = list(result.interactions or [])
    parts = [f"<h2>Interactions ({len(inter)})</h2>", timeline_svg(result),
             '<p class="sub">bars: contact to separation (green ok, orange unpaired: an event without a partner, '
             'red error); grey: the annotation, where there is one; dashed: a scene cut</p>']
    if not inter:
        parts.append('<p class="na">no interaction found</p>')
        return "".join(parts)
    rows = []
    for k, it in enumerate(inter):
        cells = []
        for name in ("contact", "separation"):
            f, t = getattr(it, f"{name}_frame"), getattr(it, f"{name}_time_s")
            ev = it.events.get(name)
            img = ev.image if ev is not None else None
            pic = thumb_img(Path(out_dir) / img, 180, f"{name} {f}") if img else ""
            cells.append(f"<td>{_fmt(f)}" + (f' <span class="sub">({_fmt(t)} s)</span>' if f is not None else "")
                         + (f"<br>{pic}" if pic else "") + "</td>")
        rows.append(f"<tr><td class=n><a href=\"#interaction-{k}\">{k}</a></td><td>{_e(it.hand or '-')}</td>"
                    f"<td>{_badge(it.status)}</td>{''.join(cells)}<td class=n>{_fmt(it.confidence)}</td></tr>")
    parts.append('<table class="inter"><tr><th>#</th><th>hand</th><th>status</th><th>contact</th><th>separation</th>'
                 "<th>confidence</th></tr>" + "".join(rows) + "</table>")
    return "".join(parts)


def _page(title: str, body: str) -> str:
    return (f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>{_e(title)}</title>"
            f"<meta name='viewport' content='width=device-width,initial-scale=1'><style>{_CSS}</style></head>"
            f"<body>{body}</body></html>\n")


def write_clip_report(result: LocateResult | dict, out_dir: Path, segment_mp4: str | None = None) -> Path:
    """Write out_dir/report.html for one clip's result (atomically) and return its path."""
    out_dir = Path(out_dir)
    path = out_dir / "report.html"
    atomic_write_text(path, clip_report_html(result, out_dir, segment_mp4))
    return path


# ---- batch report ----------------------------------------------------------------------------

def batch_report_html(results: Iterable[LocateResult | dict], out_dir: Path,
                      links: Mapping[str, str | None] | None = None, wall_s: float | None = None) -> str:
    """An index of a batch: one row per clip (linked to its own report: `links` by clip name,
    else OUT/<clip>/report.html where it exists) and the totals. `wall_s`, the batch's own
    duration, stands apart from the clips' summed time: with --jobs N they overlap."""
    results = [_typed(r) for r in results]
    out_dir = Path(out_dir)
    links = links or {}
    n = len(results)
    by_status: dict[str, int] = {}
    for r in results:
        by_status[r.status or "unknown"] = by_status.get(r.status or "unknown", 0) + 1
    calls = sum(int(r.vlm_calls or 0) for r in results)
    costs = [r.usd for r in results]
    cost = sum(c for c in costs if c is not None) if any(c is not None for c in costs) else None
    secs = [r.total_s for r in results]
    sim = any(r.simulated for r in results)
    parts = []
    if sim:
        parts.append('<div class="banner">SIMULATED &mdash; some results come from the simulated observer</div>')
    judged = sum(_judged_without_depth(r) for r in results)
    if judged:
        parts.append(f'<div class="banner caution">{judged} of {n} clips: {_e(JUDGE_RGB_CAUTION)}</div>')
    parts.append("<main><h1>EgoLoc batch</h1>")
    vlms = sorted({str(r.vlm) for r in results if r.vlm})
    methods = sorted({str(r.method) for r in results if r.method})
    parts.append(f'<div class="sub">{n} clips &middot; method {_e(", ".join(methods) or "-")} &middot; '
                 f'VLM {_e(", ".join(vlms) or "-")}</div>')
    cards = [_card("clips", str(n))] + [_card(k, str(v)) for k, v in sorted(by_status.items())]
    cards += [_card("VLM calls", str(calls)), _card("cost (USD)", _fmt(cost, 4) if cost is not None else "&ndash;")]
    if wall_s is not None:
        cards.append(_card("wall time (s)", _fmt(wall_s, 1)))
    if any(s is not None for s in secs):
        cards.append(_card("clip time (s)", _fmt(sum(s for s in secs if s is not None), 1)))
    parts.append('<div class="cards">' + "".join(cards) + "</div>")
    head = ("<tr><th>clip</th><th>contact frame</th><th>status</th><th>frames</th><th>fps</th><th>contact</th>"
            "<th>separation</th><th>in contact</th><th>calls</th><th>cost</th><th>seconds</th><th>note</th></tr>")
    rows = []
    for r in results:
        name = r.clip or "?"
        link = links.get(name) or (f"{name}/report.html" if (out_dir / str(name) / "report.html").exists() else None)
        cell = f'<a href="{_e(quote(str(link), safe="/"))}">{_e(name)}</a>' if link else _e(name)
        note = r.error or without_caution("; ".join(str(w) for w in r.warnings))
        c = r.usd
        rows.append(f"<tr><td>{cell}</td><td>{_thumb(r, out_dir)}</td><td>{_badge(r.status)}</td>"
                    f"<td class=n>{_fmt(r.num_frames)}</td>"
                    f"<td class=n>{_fmt(r.fps, 2)}</td><td class=n>{_fmt(r.contact_frame)}</td>"
                    f"<td class=n>{_fmt(r.separation_frame)}</td><td>{_segment_bar(r)}</td>"
                    f"<td class=n>{_fmt(r.vlm_calls)}</td>"
                    f"<td class=n>{_fmt(c, 4) if c is not None else '&ndash;'}</td>"
                    f"<td class=n>{_fmt(r.total_s, 1)}</td><td>{_e(note)}</td></tr>")
    parts.append("<table>" + head + "".join(rows) + "</table></main>")
    return _page("EgoLoc batch report", "".join(parts))


def _thumb(r: LocateResult, out_dir: Path, width: int = 120) -> str:
    """A small inline JPEG of the contact frame (a few kB: a 1,000-clip index stays a few MB)."""
    rel = r.frame_images.get("contact")
    if not isinstance(rel, str) or not rel:
        return ""
    p = Path(rel)
    if not p.is_absolute():
        p = out_dir / str(r.clip or "") / p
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


def _judged_without_depth(r: LocateResult) -> bool:
    """The offline judge answered this clip without depth (its result's cap, or the batch entry's warning)."""
    return r.confidence_cap is not None or any(JUDGE_RGB_CAUTION in str(w) for w in r.warnings)


def _segment_bar(r: LocateResult) -> str:
    """Where the in-contact segment lies in the clip, as a CSS bar (no image, no script)."""
    n, c, s = r.num_frames, r.contact_frame, r.separation_frame
    if not isinstance(n, int) or n <= 0 or c is None:
        return ""
    end = s if s is not None else n - 1
    left, width = 100.0 * c / n, max(1.0, 100.0 * (end - c + 1) / n)
    return (f'<div class="seg" title="frames {c}..{_e(s)} of {n}"><span style="left:{left:.1f}%;'
            f'width:{min(width, 100 - left):.1f}%"></span></div>')


def write_batch_report(results: list[LocateResult | dict], out_dir: Path,
                       links: Mapping[str, str | None] | None = None, wall_s: float | None = None) -> Path:
    """Write out_dir/report.html, the batch index, atomically; return its path."""
    out_dir = Path(out_dir)
    path = out_dir / "report.html"
    atomic_write_text(path, batch_report_html(results, out_dir, links, wall_s))
    return path
