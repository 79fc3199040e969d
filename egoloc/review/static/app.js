// EgoLoc review page. All text from the server is put in the page with textContent, never as markup.
"use strict";

const EVENTS = ["contact", "separation"];
const HALF = 4;                      // thumbnails on each side of the selected frame
const S = { clips: [], idx: 0, d: null, cur: [], note: "", inter: 0, ev: "contact", chain: Promise.resolve() };

const $ = (id) => document.getElementById(id);
function el(tag, props, ...kids) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(props || {})) {
    if (k === "text") e.textContent = v;
    else if (k === "cls") e.className = v;
    else if (k.startsWith("on")) e.addEventListener(k.slice(2), v);
    else e.setAttribute(k, v);
  }
  for (const k of kids) if (k) e.appendChild(k);
  return e;
}
const fmtFrame = (f, fps) => (f === null || f === undefined) ? "\u2014" :
  (fps ? `${f} (${(f / fps).toFixed(2)} s)` : String(f));
const fmtNum = (v, d) => (v === null || v === undefined) ? "\u2014" : Number(v).toFixed(d);

async function api(path, body) {
  const opt = body === undefined ? {} : {
    method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(body) };
  const r = await fetch("api/" + path, opt);
  const j = await r.json().catch(() => ({ error: `HTTP ${r.status}` }));
  if (!r.ok) throw new Error(j.error || `HTTP ${r.status}`);
  return j;
}

function say(msg, bad) {
  const m = $("message");
  m.textContent = msg || "";
  m.className = bad ? "bad" : "";
}

// ---- queue --------------------------------------------------------------------------------
const MARK = { accepted: "\u2713 accepted", corrected: "\u270e corrected", rejected: "\u2717 no interaction" };
const SIGN = { accepted: "\u2713", corrected: "\u270e", rejected: "\u2717" };
function reviewText(c) {
  if (!c.decisions.some((x) => x)) return "";
  const ds = [...new Set(c.decisions.filter((x) => x))].map((x) => SIGN[x] || x).join("");
  const f = c.current || {};
  const fr = c.decisions.includes("corrected") && f.contact_frame !== null ? ` ${f.contact_frame}\u2013${f.separation_frame}` : "";
  return (c.reviewed ? "" : "\u2026") + ds + fr;
}
function renderRows() {
  const tb = $("rows");
  tb.textContent = "";
  S.clips.forEach((c, i) => {
    const tr = el("tr", { cls: (i === S.idx ? "sel " : "") + (c.reviewed ? "done" : ""), "data-id": String(c.id),
      onclick: () => select(i) },
      el("td", { cls: "name", text: c.name }), el("td", { text: c.status || "?" }),
      el("td", { text: fmtFrame(c.contact_frame, c.fps) }), el("td", { text: fmtFrame(c.separation_frame, c.fps) }),
      el("td", { cls: "conf", text: fmtNum(c.confidence, 2) }),
      el("td", { text: c.questions === null ? "\u2014" : String(c.questions) }),
      el("td", { text: c.cost_usd === null ? "\u2014" : "$" + fmtNum(c.cost_usd, 4) }),
      el("td", { cls: "rev", text: reviewText(c), title: c.decisions.map((x) => MARK[x] || "not reviewed").join(", ") }));
    tb.appendChild(tr);
  });
  const done = S.clips.filter((c) => c.reviewed).length;
  $("progress").textContent = `${done}/${S.clips.length} reviewed`;
  const sel = tb.children[S.idx];
  if (sel) sel.scrollIntoView({ block: "nearest" });
}

// ---- one clip -----------------------------------------------------------------------------
async function select(i, inter) {
  if (i < 0 || i >= S.clips.length) return;
  await S.chain;                      // a pending save of the previous clip lands first
  S.idx = i;
  renderRows();
  const c = S.clips[i];
  try {
    S.d = await api(`clip/${c.id}`);
  } catch (e) { say(`cannot load ${c.name}: ${e.message}`, true); return; }
  S.cur = S.d.current.map((r) => ({ ...r }));
  S.note = S.d.note || "";
  S.inter = inter !== undefined ? inter : Math.max(0, S.cur.findIndex((r) => !r.decision));
  S.ev = "contact";
  say("");
  renderDetail();
}

function fieldOf(ev) { return ev + "_frame"; }
function activeFrame() {
  const r = S.cur[S.inter];
  const f = r[fieldOf(S.ev)];
  if (f !== null && f !== undefined) return f;
  const o = r[fieldOf(S.ev === "contact" ? "separation" : "contact")];
  if (o !== null && o !== undefined) return o;
  return Math.floor((S.d.num_frames || 1) / 2);
}

function frameUrl(f, w) { return `api/clip/${S.d.id}/frame/${f}.jpg?w=${w}`; }

function renderDetail() {
  const d = S.d;
  $("clipname").textContent = d.name;
  const bits = [`status ${d.status || "?"}`, `${d.num_frames ?? "?"} frames`, d.fps ? `${d.fps} fps` : "",
    `confidence ${fmtNum(d.confidence, 2)}`, `${d.questions ?? "\u2014"} questions`,
    d.cost_usd !== null ? `cost $${fmtNum(d.cost_usd, 4)}` : "", d.method || "", d.vlm || "",
    d.simulated ? "SIMULATED observer" : ""].filter((x) => x);
  $("meta").textContent = bits.join(" \u00b7 ");
  const tabs = $("inters");
  tabs.textContent = "";
  if (S.cur.length > 1) {
    S.cur.forEach((r, k) => tabs.appendChild(el("button", { type: "button", role: "tab",
      cls: (k === S.inter ? "sel " : "") + (r.decision ? "done" : ""),
      text: `#${k + 1}${r.hand ? " " + r.hand : ""}${r.decision ? " " + (MARK[r.decision] || "") : ""}`,
      onclick: () => { S.inter = k; renderDetail(); } })));
  }
  const r = S.cur[S.inter];
  const o = d.original[S.inter];
  const box = $("events");
  box.textContent = "";
  box.className = r.rejected ? "rejected" : "";
  box.style.setProperty("--shape", S.shape || "4 / 3");
  if (r.rejected) box.appendChild(el("p", { cls: "none", text: "marked: no interaction (x to undo)" }));
  if (!d.has_frames) box.appendChild(el("p", { cls: "bad", text: "the clip's frames were not found (pass --data DIR)" }));
  for (const ev of EVENTS) {
    const f = r[fieldOf(ev)];
    const of = o[fieldOf(ev)];
    const active = ev === S.ev;
    const centre = active ? activeFrame() : (f ?? of ?? Math.floor((d.num_frames || 1) / 2));
    const head = el("div", { cls: "evhead" },
      el("strong", { text: ev }), el("span", { cls: "frame", text: " " + fmtFrame(f, d.fps) }),
      el("span", { cls: "orig", text: (f !== of ? `  (result: ${fmtFrame(of, d.fps)})` : "") }));
    const strip = el("div", { cls: "strip" });
    const n = d.num_frames || 0;
    for (let k = centre - HALF; k <= centre + HALF; k++) {
      if (k < 0 || k >= n) { strip.appendChild(el("div", { cls: "thumb empty" })); continue; }
      const img = keepShape(el("img", { src: frameUrl(k, 160), alt: `frame ${k}`, loading: "lazy" }));
      const cls = "thumb" + (k === f ? " cur" : "") + (k === of ? " res" : "");
      strip.appendChild(el("div", { cls, title: `frame ${k}`, "data-frame": String(k),
        onclick: () => { S.ev = ev; setFrame(k); } }, img, el("span", { text: String(k) })));
    }
    const big = d.has_frames && n ? el("img", { cls: "big", src: frameUrl(Math.min(n - 1, Math.max(0, centre)), 640),
      alt: `${ev} frame` }) : null;
    box.appendChild(el("div", { cls: "event" + (active ? " active" : ""), "data-event": ev,
      onclick: () => { if (S.ev !== ev) { S.ev = ev; renderDetail(); } } }, head, strip, big));
  }
  const fi = $("frameinput");
  if (document.activeElement !== fi) fi.value = String(r[fieldOf(S.ev)] ?? "");
  fi.max = String((d.num_frames || 1) - 1);
  const note = $("note");
  if (document.activeElement !== note) note.value = S.note;
  const extra = $("extra");
  extra.textContent = "";
  const plot = speedPlot();
  if (plot) extra.appendChild(plot);
  for (const w of d.warnings || []) extra.appendChild(el("p", { cls: "warn", text: w }));
  if (d.error) extra.appendChild(el("p", { cls: "bad", text: d.error }));
}

// Frames arrive after the page is laid out: their boxes take the clip's shape from the first
// frame that loads (CSS --shape), and keep it for the next renders.
function keepShape(img) {
  img.addEventListener("load", () => {
    if (!img.naturalWidth || !img.naturalHeight) return;
    const shape = `${img.naturalWidth} / ${img.naturalHeight}`;
    if (S.shape !== shape) { S.shape = shape; $("events").style.setProperty("--shape", shape); }
  });
  return img;
}

// ---- the speed plot -----------------------------------------------------------------------
// The selected interaction's hand (the track's curve when the result has one curve), its frames
// as they stand now, corrections included (the result's frames dashed where they differ), and
// the scene cuts. Redrawn with every change.
const SVGNS = "http://www.w3.org/2000/svg";
const EVCOLOUR = { contact: "#1b7f3b", separation: "#c2410c" };
function svg(tag, attrs, text) {
  const e = document.createElementNS(SVGNS, tag);
  for (const [k, v] of Object.entries(attrs || {})) e.setAttribute(k, String(v));
  if (text !== undefined) e.textContent = text;
  return e;
}
function speedPlot() {
  const d = S.d;
  const p = d.plot || {};
  const curves = p.curves || {};
  const r = S.cur[S.inter];
  const o = d.original[S.inter];
  const name = r.hand && curves[r.hand] ? r.hand : (curves.any ? "any" : Object.keys(curves)[0]);
  const ys = name ? curves[name] : null;
  if (!ys || !ys.length) return null;
  const step = p.step || 1;
  const n = Math.max(2, d.num_frames || ys.length * step);
  const W = 640, H = 150, L = 8, R = 8, T = 14, B = 18;
  const top = Math.max(1e-9, ...ys.filter((v) => v !== null));
  const X = (f) => L + (W - L - R) * Math.min(Math.max(f, 0), n - 1) / (n - 1);
  const Y = (v) => T + (H - T - B) * (1 - v / top);
  const c = r.contact_frame, s = r.separation_frame;
  const has = (f) => f !== null && f !== undefined;
  const g = svg("svg", { id: "speedplot", class: "speed", viewBox: `0 0 ${W} ${H}`, width: W, height: H, role: "img",
    "aria-label": `${r.hand || "hand"} speed, interaction ${S.inter + 1}`, "data-interaction": S.inter,
    "data-hand": r.hand || "", "data-curve": name, "data-contact": has(c) ? c : "", "data-separation": has(s) ? s : "" });
  g.appendChild(svg("rect", { x: 0, y: 0, width: W, height: H, fill: "#fff", stroke: "#ccc" }));
  if (has(c) && has(s) && s > c) {
    g.appendChild(svg("rect", { id: "plotspan", x: X(c).toFixed(1), y: T, width: Math.max(1, X(s) - X(c)).toFixed(1),
      height: H - T - B, fill: "#1b7f3b", "fill-opacity": 0.13, "data-contact": c, "data-separation": s }));
  }
  for (const f of p.cuts || []) {
    g.appendChild(svg("line", { class: "cut", "data-frame": f, x1: X(f), x2: X(f), y1: T, y2: H - B, stroke: "#5b6475",
      "stroke-dasharray": "4 3" }));
  }
  let pts = [];
  const flush = () => {
    if (pts.length > 1) g.appendChild(svg("polyline", { points: pts.join(" "), fill: "none", stroke: "#33415c", "stroke-width": 1.3 }));
    pts = [];
  };
  ys.forEach((v, i) => { if (v === null) flush(); else pts.push(`${X(i * step).toFixed(1)},${Y(v).toFixed(1)}`); });
  flush();
  for (const ev of EVENTS) {
    const f = r[fieldOf(ev)], of = o[fieldOf(ev)];
    if (has(of) && of !== f) {
      g.appendChild(svg("line", { class: "orig", "data-event": ev, "data-frame": of, x1: X(of), x2: X(of), y1: T, y2: H - B,
        stroke: EVCOLOUR[ev], "stroke-dasharray": "2 2" }));
    }
    if (has(f)) {
      g.appendChild(svg("line", { class: "cur", "data-event": ev, "data-frame": f, x1: X(f), x2: X(f), y1: T, y2: H - B,
        stroke: EVCOLOUR[ev], "stroke-width": 2 }));
    }
  }
  const unit = p.unit ? ` (${p.unit})` : "";
  g.appendChild(svg("text", { x: L + 2, y: 11, "font-size": 11, fill: "#333" },
    `${name === "any" ? "hand" : name} speed${unit} \u00b7 interaction #${S.inter + 1}` +
    (has(c) || has(s) ? ` \u00b7 ${has(c) ? c : "?"}\u2013${has(s) ? s : "?"}` : "")));
  g.appendChild(svg("text", { x: L, y: H - 4, "font-size": 10, fill: "#555" }, "0"));
  g.appendChild(svg("text", { x: W - R - 40, y: H - 4, "font-size": 10, fill: "#555" }, String(n - 1)));
  return g;
}

// ---- changes ------------------------------------------------------------------------------
function save() {
  const c = S.clips[S.idx];
  const body = { interactions: S.cur.map((r) => ({ contact_frame: r.contact_frame, separation_frame: r.separation_frame,
    accepted: !!r.accepted, rejected: !!r.rejected })), note: S.note };
  $("saved").textContent = "saving\u2026";
  S.chain = S.chain.then(() => api(`clip/${c.id}/review`, body)).then((j) => {
    const k = S.clips.findIndex((x) => x.id === j.clip.id);
    if (k >= 0) S.clips[k] = j.clip;
    if (S.d && S.d.id === j.detail.id) {
      S.d = j.detail;
      j.detail.current.forEach((r, i) => { S.cur[i].decision = r.decision; });
    }
    $("saved").textContent = "saved";
    renderRows();
    if (S.d) renderDetail();
  }).catch((e) => {
    $("saved").textContent = "not saved";
    say(`not saved: ${e.message}`, true);
    if (S.d && S.d.id === c.id) { S.cur = S.d.current.map((r) => ({ ...r })); renderDetail(); }
  });
  return S.chain;
}

function setFrame(f) {
  const r = S.cur[S.inter];
  const n = S.d.num_frames || 0;
  f = Math.max(0, Math.min(n - 1, Math.round(f)));
  const other = S.ev === "contact" ? r.separation_frame : r.contact_frame;
  if (other !== null && other !== undefined && (S.ev === "contact" ? f >= other : f <= other)) {
    say(S.ev === "contact" ? `contact must come before separation (${other})` : `separation must come after contact (${other})`, true);
    return;
  }
  say("");
  if (r[fieldOf(S.ev)] === f) { renderDetail(); return; }
  r[fieldOf(S.ev)] = f;
  r.accepted = true;                   // a correction is a review
  renderDetail();
  save();
}
function move(delta) { setFrame(activeFrame() + delta); }

function nextUnreviewed() {
  const k = S.cur.findIndex((r, i) => i > S.inter && !r.decision);
  if (k >= 0) { S.inter = k; S.ev = "contact"; renderDetail(); return; }
  const n = S.clips.length;
  for (let s = 1; s <= n; s++) {
    const i = (S.idx + s) % n;
    if (!S.clips[i].reviewed) { select(i); return; }
  }
  if (S.idx + 1 < n) select(S.idx + 1);
  say("every clip is reviewed");
}
function accept() {
  const r = S.cur[S.inter];
  if (!r.rejected && (r.contact_frame === null || r.separation_frame === null)) {
    say("set both frames (g to type one) or mark no interaction (x)", true);
    return;
  }
  r.accepted = true;
  save().then(() => nextUnreviewed());
}
function toggleReject() {
  const r = S.cur[S.inter];
  r.rejected = !r.rejected;
  r.accepted = true;
  renderDetail();
  save();
}
function reset() {
  const o = S.d.original[S.inter];
  const r = S.cur[S.inter];
  const f = o[fieldOf(S.ev)];
  if (r[fieldOf(S.ev)] === f) return;
  r[fieldOf(S.ev)] = f;
  renderDetail();
  save();
}

// ---- keys ---------------------------------------------------------------------------------
function onKey(e) {
  const t = e.target;
  if (t && t.id === "frameinput") {
    if (e.key === "Enter") {
      e.preventDefault();
      const v = t.value.trim();
      if (/^\d+$/.test(v)) setFrame(parseInt(v, 10)); else say("type a whole frame number", true);
      t.blur();
    } else if (e.key === "Escape") { t.blur(); renderDetail(); }
    return;
  }
  if (t && t.id === "note") {
    if (e.key === "Escape" || (e.key === "Enter" && (e.ctrlKey || e.metaKey))) { e.preventDefault(); t.blur(); }
    return;
  }
  if (e.altKey || e.ctrlKey || e.metaKey) return;
  if (!S.d && !["j", "k", "ArrowDown", "ArrowUp", "?"].includes(e.key)) return;
  const k = e.key;
  let done = true;
  if (k === "j" || k === "ArrowDown") select(Math.min(S.clips.length - 1, S.idx + 1));
  else if (k === "k" || k === "ArrowUp") select(Math.max(0, S.idx - 1));
  else if (k === "ArrowRight" || k === "l" || k === "L") move(e.shiftKey || k === "L" ? 10 : 1);
  else if (k === "ArrowLeft" || k === "h" || k === "H") move(e.shiftKey || k === "H" ? -10 : -1);
  else if (k === "c") { S.ev = "contact"; renderDetail(); }
  else if (k === "s") { S.ev = "separation"; renderDetail(); }
  else if (k === "e") { S.ev = S.ev === "contact" ? "separation" : "contact"; renderDetail(); }
  else if (k === "n") { if (S.inter + 1 < S.cur.length) { S.inter++; renderDetail(); } }
  else if (k === "p") { if (S.inter > 0) { S.inter--; renderDetail(); } }
  else if (k === "Enter" || k === "a") accept();
  else if (k === "x") toggleReject();
  else if (k === "u") reset();
  else if (k === "g") { const fi = $("frameinput"); fi.value = ""; fi.focus(); }
  else if (k === "m") $("note").focus();
  else if (k === "?") $("help").hidden = !$("help").hidden;
  else done = false;
  if (done) e.preventDefault();
}

async function start() {
  document.addEventListener("keydown", onKey);
  $("accept").addEventListener("click", accept);
  $("reject").addEventListener("click", toggleReject);
  $("reset").addEventListener("click", reset);
  $("helpbtn").addEventListener("click", () => { $("help").hidden = !$("help").hidden; });
  const note = $("note");
  let timer = null;
  note.addEventListener("input", () => {
    S.note = note.value;
    clearTimeout(timer);
    timer = setTimeout(save, 400);
  });
  note.addEventListener("blur", () => { clearTimeout(timer); if (S.d && S.note !== (S.d.note || "")) save(); });
  try {
    const j = await api("clips");
    S.clips = j.clips;
    $("who").textContent = `reviewer: ${j.reviewer}`;
  } catch (e) { say(`cannot load the clips: ${e.message}`, true); return; }
  renderRows();
  if (S.clips.length) await select(0);
  document.body.setAttribute("data-ready", "1");
}
start();
