"""Self-contained HTML report of one closed-loop run (no CDN, no network: data, CSS and JS inline).

Shows the trajectory (3D, drag to rotate, and top view), positions, attitude, rates, inputs,
current, SOC and solve times against time, fallback periods shaded, and a time slider that draws
the NMPC's predicted trajectory of each control step over the flown one (the report's MATLAB
slider, Fig. 13). The slider position can be set from the URL (``report.html#step=40`` or
``#t=1.2``), which is how the headless-browser check drives it.
"""

# ruff: noqa: E501  (the page's JavaScript and CSS are embedded below as strings, at their own width)
from __future__ import annotations

import html
import json
import math
from pathlib import Path

import numpy as np
import pandas as pd

from ..io.atomic import write_text
from ..vehicle import quaternion as quat
from ..vehicle.model import IP

MAX_POINTS = 4000  # plant samples kept per series (decimated beyond)


def _clean(a, nd=5):
    """List of rounded floats with NaN/inf as null (valid JSON)."""
    a = np.asarray(a, float)
    with np.errstate(over="ignore"):  # rounding 1e308 overflows to inf: nulled below
        r = np.round(a, nd)
    out = r.tolist()
    if np.all(np.isfinite(r)):
        return out

    def fix(v):
        if isinstance(v, list):
            return [fix(w) for w in v]
        return v if v is not None and math.isfinite(v) else None

    return fix(out)


def report_data(
    df: pd.DataFrame,
    controls: pd.DataFrame,
    steps: list,
    *,
    events: list | None = None,
    notes: list | None = None,
    metrics: dict | None = None,
    meta: dict | None = None,
    deadline_ms: float | None = None,
) -> dict:
    """The JSON the page is drawn from (plant series, control steps, predictions, events)."""
    stride = max(1, int(math.ceil(len(df) / MAX_POINTS)))
    d = df.iloc[::stride]
    q = d[["qw", "qx", "qy", "qz"]].to_numpy()
    eul = np.degrees(np.array([quat.to_euler(qi) for qi in q])) if len(q) else np.zeros((0, 3))
    plant = {"t": _clean(d["t_s"], 4)}
    for c in ("pn_m", "pe_m", "pd_m", "vn_mps", "ve_mps", "vd_mps", "wx_radps", "wy_radps",
              "wz_radps", "soc_pct", "current_a", "dR", "dP", "dF", "dFdiff",
              "ref_pn_m", "ref_pe_m", "ref_pd_m"):  # fmt: skip
        if c in d:
            plant[c] = _clean(d[c])
    plant["roll_deg"], plant["pitch_deg"], plant["yaw_deg"] = (
        _clean(eul[:, i], 3) for i in range(3)
    )

    ctrl = {"t": _clean(controls["t_s"], 4) if len(controls) else []}
    for c in ("solve_ms", "latency_s"):
        if c in controls:
            ctrl[c] = _clean(controls[c], 4)
    ctrl["mode"] = [str(m) for m in controls["mode"]] if "mode" in controls else []
    preds = []
    for info in steps:
        px, pt = info.get("predicted_x"), info.get("predicted_t")
        if px is None or pt is None:
            preds.append(None)
            continue
        px = np.asarray(px, float)
        preds.append({"t": _clean(pt, 4), "p": _clean(px[:, IP], 4)})
    return {
        "meta": _finite(meta or {}),
        "metrics": _finite(metrics or {}),
        "plant": plant,
        "controls": ctrl,
        "predictions": preds,
        "events": _finite(events or []),
        "notes": _finite(notes or []),
        "deadline_ms": deadline_ms,
    }


def _finite(v):
    """``v`` with every non-finite float (an unsettled run's settling time, a prediction that
    did not run) as None, recursively: the page's data must be valid JSON."""
    if isinstance(v, dict):
        return {k: _finite(w) for k, w in v.items()}
    if isinstance(v, list | tuple):
        return [_finite(w) for w in v]
    if isinstance(v, float | np.floating):
        return float(v) if math.isfinite(v) else None
    return v


def render(data: dict, title: str = "energympc run") -> str:
    """The HTML page for ``data`` (from :func:`report_data`)."""
    blob = json.dumps(data, allow_nan=False, separators=(",", ":"))
    blob = blob.replace("</", "<\\/")  # never close the script element from inside the data
    return (
        _TEMPLATE.replace("__TITLE__", html.escape(title))
        .replace("__CSS__", _CSS)
        .replace("__JS__", _JS)
        .replace("__DATA__", blob)
    )


def write_report(path: str | Path, result, *, title="energympc run", **kwargs) -> Path:
    """Write the report of a :class:`~energympc.simulation.SimResult` atomically."""
    data = report_data(result.df, result.controls, result.steps, **kwargs)
    return write_text(path, render(data, title))


_TEMPLATE = """<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<title>__TITLE__</title>
<style>__CSS__</style></head>
<body>
<header><h1>__TITLE__</h1><div id="meta"></div></header>
<section id="summary"></section>
<section id="slider-box">
  <button id="play" type="button">&#9654;</button>
  <input id="slider" type="range" min="0" max="0" value="0" step="1">
  <span id="readout">&nbsp;</span>
</section>
<section class="row">
  <div class="card"><h2>Trajectory 3D <small>(drag to rotate)</small></h2><div id="view3d"></div></div>
  <div class="card"><h2>Top view (north up)</h2><div id="top"></div></div>
</section>
<section id="plots"></section>
<section class="card"><h2>Supervisor events</h2><div id="events"></div></section>
<footer>Self-contained report written by energympc; shaded bands: controller in fallback (PID).
Dashed blue: the NMPC prediction at the selected control step.</footer>
<script id="data" type="application/json">__DATA__</script>
<script>__JS__</script>
</body></html>
"""

_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Helvetica,Arial,sans-serif;margin:0;
 background:#f6f7f9;color:#1d232b}
header{background:#1d3557;color:#fff;padding:10px 18px}h1{margin:0;font-size:20px}
#meta{font-size:12px;opacity:.85;margin-top:3px}
h2{font-size:14px;margin:4px 0 6px}h2 small{font-weight:normal;color:#666}
section{margin:8px 14px}.row{display:flex;gap:10px;flex-wrap:wrap}
.card{background:#fff;border:1px solid #dde1e6;border-radius:6px;padding:6px 10px}
#plots{display:grid;grid-template-columns:repeat(auto-fill,minmax(440px,1fr));gap:10px}
#summary table{border-collapse:collapse;font-size:12px;background:#fff}
#summary td{border:1px solid #dde1e6;padding:3px 8px}#summary td:first-child{color:#555}
#slider-box{display:flex;align-items:center;gap:10px;background:#fff;border:1px solid #dde1e6;
 border-radius:6px;padding:6px 10px;position:sticky;top:0;z-index:2}
#slider{flex:1}#readout{font:12px ui-monospace,Menlo,Consolas,monospace;min-width:430px}
svg text{font-size:10px;fill:#444}.axis{stroke:#999;stroke-width:1}.grid{stroke:#eee}
.shade{fill:#e63946;opacity:.13}.cursor{stroke:#1d3557;stroke-width:1;stroke-dasharray:3 2}
.pred{fill:none;stroke:#1f77b4;stroke-width:2;stroke-dasharray:5 3}
#events table{border-collapse:collapse;font-size:12px}#events td,#events th{border:1px solid
 #dde1e6;padding:2px 8px}footer{font-size:11px;color:#666;margin:8px 14px 20px}
.legend{font-size:11px}
"""

_JS = r"""
"use strict";
const D = JSON.parse(document.getElementById("data").textContent);
const P = D.plant, C = D.controls, PR = D.predictions;
const NS = "http://www.w3.org/2000/svg";
const COLORS = ["#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#17becf"];
function el(tag, attrs, parent) {
  const e = document.createElementNS(NS, tag);
  for (const k in attrs) e.setAttribute(k, attrs[k]);
  if (parent) parent.appendChild(e);
  return e;
}
function finite(v) { return v !== null && isFinite(v); }
function range(arrs) {
  let lo = Infinity, hi = -Infinity;
  for (const a of arrs) for (const v of a) if (finite(v)) { if (v < lo) lo = v; if (v > hi) hi = v; }
  if (!isFinite(lo)) { lo = 0; hi = 1; }
  if (hi - lo < 1e-9) { lo -= 0.5; hi += 0.5; }
  const pad = 0.05 * (hi - lo); return [lo - pad, hi + pad];
}
function ticks(lo, hi, n) {
  const step = Math.pow(10, Math.floor(Math.log10((hi - lo) / n)));
  const m = [1, 2, 5, 10].find(f => (hi - lo) / (f * step) <= n) * step;
  const out = []; for (let v = Math.ceil(lo / m) * m; v <= hi + 1e-12; v += m) out.push(+v.toFixed(10));
  return out;
}
function path(xs, ys, sx, sy) {
  let d = "", pen = false;
  for (let i = 0; i < xs.length; i++) {
    if (!finite(xs[i]) || !finite(ys[i])) { pen = false; continue; }
    d += (pen ? "L" : "M") + sx(xs[i]).toFixed(1) + "," + sy(ys[i]).toFixed(1); pen = true;
  }
  return d;
}
// Fallback periods [t0, t1] from the per-step mode of the controls.
const shades = [];
(function () {
  let start = null;
  for (let i = 0; i < C.t.length; i++) {
    const fb = C.mode[i] === "fallback";
    if (fb && start === null) start = C.t[i];
    if (!fb && start !== null) { shades.push([start, C.t[i]]); start = null; }
  }
  if (start !== null) shades.push([start, P.t[P.t.length - 1]]);
})();

const plots = [];
function timePlot(title, series, opts) {
  opts = opts || {};
  const W = 440, H = 190, L = 46, R = 8, T = 18, B = 22;
  const card = document.createElement("div"); card.className = "card";
  card.innerHTML = "<h2>" + title + "</h2>"; document.getElementById("plots").appendChild(card);
  const svg = el("svg", {width: W, height: H, viewBox: `0 0 ${W} ${H}`}, card);
  const t0 = P.t[0], t1 = P.t[P.t.length - 1];
  const yr = opts.yrange || range(series.map(s => s.y).concat(opts.hline ? [[opts.hline]] : []));
  const sx = t => L + (t - t0) / (t1 - t0 || 1) * (W - L - R);
  const sy = y => H - B - (y - yr[0]) / (yr[1] - yr[0]) * (H - T - B);
  for (const [a, b] of shades) el("rect", {class: "shade", x: sx(a), y: T, width: Math.max(1, sx(b) - sx(a)), height: H - T - B}, svg);
  for (const v of ticks(yr[0], yr[1], 5)) {
    el("line", {class: "grid", x1: L, x2: W - R, y1: sy(v), y2: sy(v)}, svg);
    el("text", {x: L - 4, y: sy(v) + 3, "text-anchor": "end"}, svg).textContent = v;
  }
  for (const v of ticks(t0, t1, 8)) {
    el("text", {x: sx(v), y: H - 8, "text-anchor": "middle"}, svg).textContent = v;
  }
  el("line", {class: "axis", x1: L, x2: L, y1: T, y2: H - B}, svg);
  el("line", {class: "axis", x1: L, x2: W - R, y1: H - B, y2: H - B}, svg);
  el("text", {x: W - R, y: H - 8, "text-anchor": "end"}, svg).textContent = "t [s]";
  if (opts.hline !== undefined && opts.hline !== null)
    el("line", {x1: L, x2: W - R, y1: sy(opts.hline), y2: sy(opts.hline), stroke: "#e63946", "stroke-dasharray": "4 3"}, svg);
  let lx = L + 4;
  series.forEach((s, i) => {
    const c = s.color || COLORS[i % COLORS.length];
    el("path", {d: path(s.t || P.t, s.y, sx, sy), fill: "none", stroke: c, "stroke-width": s.w || 1.3,
                "stroke-dasharray": s.dash || ""}, svg);
    const lt = el("text", {x: lx, y: 12, fill: c, class: "legend"}, svg); lt.textContent = s.name;
    if (s.name) lx += 14 + 6.5 * s.name.length;
  });
  const cursor = el("line", {class: "cursor", x1: L, x2: L, y1: T, y2: H - B}, svg);
  const overlay = el("g", {}, svg);
  const p = {svg, sx, sy, cursor, overlay, t0, t1, opts};
  plots.push(p); return p;
}
function has(k) { return P[k] !== undefined; }
const posPlot = timePlot("Position [m] (solid: flown, thin: reference)", [
  {name: "north", y: P.pn_m, color: COLORS[0]}, {name: "east", y: P.pe_m, color: COLORS[1]},
  {name: "down", y: P.pd_m, color: COLORS[2]},
  {name: "ref", y: P.ref_pn_m, color: COLORS[0], w: 0.7, dash: "2 2"},
  {name: "", y: P.ref_pe_m, color: COLORS[1], w: 0.7, dash: "2 2"},
  {name: "", y: P.ref_pd_m, color: COLORS[2], w: 0.7, dash: "2 2"}]);
posPlot.pred = true;
timePlot("Attitude [deg]", [{name: "roll", y: P.roll_deg}, {name: "pitch", y: P.pitch_deg}, {name: "yaw", y: P.yaw_deg}]);
timePlot("Velocity [m/s]", [{name: "vn", y: P.vn_mps}, {name: "ve", y: P.ve_mps}, {name: "vd", y: P.vd_mps}]);
timePlot("Body rates [rad/s]", [{name: "wx", y: P.wx_radps}, {name: "wy", y: P.wy_radps}, {name: "wz", y: P.wz_radps}]);
timePlot("Inputs (applied)", [{name: "dR", y: P.dR}, {name: "dP", y: P.dP}, {name: "dF", y: P.dF}, {name: "dFdiff", y: P.dFdiff}]);
if (has("current_a")) timePlot("Battery current [A]", [{name: "I", y: P.current_a, color: "#ff7f0e"}]);
if (has("soc_pct")) timePlot("State of charge [%]", [{name: "SOC", y: P.soc_pct, color: "#2ca02c"}],
  {hline: D.meta.battery_reserve_pct === undefined ? null : D.meta.battery_reserve_pct});
if (C.solve_ms) timePlot("Solve time per control step [ms] (red: deadline)",
  [{name: "solve", t: C.t, y: C.solve_ms, color: "#1f77b4"}], {hline: D.deadline_ms});

// --- 3D view (orthographic, NED drawn with up = -down) ---------------------------------------
const V = {az: -0.9, el: 0.45, W: 520, H: 360};
const v3 = el("svg", {width: V.W, height: V.H, viewBox: `0 0 ${V.W} ${V.H}`, id: "svg3d"}, document.getElementById("view3d"));
const allN = P.pn_m.concat(P.ref_pn_m || []), allE = P.pe_m.concat(P.ref_pe_m || []),
      allU = P.pd_m.map(v => finite(v) ? -v : v);
const rn = range([allN]), re = range([allE]), ru = range([allU.concat([0])]);
const cN = (rn[0] + rn[1]) / 2, cE = (re[0] + re[1]) / 2, cU = (ru[0] + ru[1]) / 2;
const span = Math.max(rn[1] - rn[0], re[1] - re[0], ru[1] - ru[0], 0.5);
function proj(n, e, u) {
  // world (east = x right, north = y into screen, up = z) rotated by azimuth and elevation
  const x = e - cE, y = n - cN, z = u - cU;
  const ca = Math.cos(V.az), sa = Math.sin(V.az), ce = Math.cos(V.el), se = Math.sin(V.el);
  const x1 = ca * x - sa * y, y1 = sa * x + ca * y;
  const sc = 0.8 * Math.min(V.W, V.H) / span;
  return [V.W / 2 + sc * x1, V.H / 2 - sc * (ce * z - se * y1)];
}
function path3(n, e, u) {
  let d = "", pen = false;
  for (let i = 0; i < n.length; i++) {
    if (!finite(n[i]) || !finite(e[i]) || !finite(u[i])) { pen = false; continue; }
    const [a, b] = proj(n[i], e[i], u[i]); d += (pen ? "L" : "M") + a.toFixed(1) + "," + b.toFixed(1); pen = true;
  }
  return d;
}
const g3 = el("g", {}, v3), g3pred = el("g", {}, v3);
function draw3d() {
  g3.innerHTML = "";
  // ground grid at u = 0
  const gs = ticks(Math.min(rn[0], re[0]) - 0.5, Math.max(rn[1], re[1]) + 0.5, 6);
  for (const v of gs) {
    el("path", {d: path3([gs[0], gs[gs.length - 1]], [v, v], [0, 0]), class: "grid", stroke: "#ddd"}, g3);
    el("path", {d: path3([v, v], [gs[0], gs[gs.length - 1]], [0, 0]), class: "grid", stroke: "#ddd"}, g3);
  }
  const o = [cN, cE, 0], L = span / 4;
  [["N", [L, 0, 0], "#d62728"], ["E", [0, L, 0], "#2ca02c"], ["Up", [0, 0, L], "#9467bd"]].forEach(([nm, d, c]) => {
    el("path", {d: path3([o[0], o[0] + d[0]], [o[1], o[1] + d[1]], [0, d[2]]), stroke: c, "stroke-width": 1.5}, g3);
    const [a, b] = proj(o[0] + d[0], o[1] + d[1], d[2]);
    el("text", {x: a + 3, y: b, fill: c}, g3).textContent = nm;
  });
  if (P.ref_pn_m) el("path", {d: path3(P.ref_pn_m, P.ref_pe_m, P.ref_pd_m.map(v => -v)), fill: "none", stroke: "#999", "stroke-dasharray": "3 3"}, g3);
  el("path", {d: path3(P.pn_m, P.pe_m, allU), fill: "none", stroke: "#d62728", "stroke-width": 1.6}, g3);
  drawPred();
}
let dragging = null;
v3.addEventListener("mousedown", e => { dragging = [e.clientX, e.clientY, V.az, V.el]; });
window.addEventListener("mouseup", () => { dragging = null; });
window.addEventListener("mousemove", e => {
  if (!dragging) return;
  V.az = dragging[2] + (e.clientX - dragging[0]) * 0.01;
  V.el = Math.max(-1.5, Math.min(1.5, dragging[3] + (e.clientY - dragging[1]) * 0.01));
  draw3d();
});

// --- top view --------------------------------------------------------------------------------
const TW = 380, TH = 360, TL = 44, TB = 26;
const topSvg = el("svg", {width: TW, height: TH, viewBox: `0 0 ${TW} ${TH}`, id: "svgtop"}, document.getElementById("top"));
const half = Math.max(rn[1] - rn[0], re[1] - re[0], 0.5) / 2;
const ts = (TH - TB - 10) / (2 * half);
const tx = e => TL + (TW - TL - 10) / 2 + (e - cE) * ts, ty = n => (TH - TB) / 2 + 5 - (n - cN) * ts;
for (const v of ticks(cE - half, cE + half, 6)) { el("line", {class: "grid", x1: tx(v), x2: tx(v), y1: 5, y2: TH - TB}, topSvg);
  el("text", {x: tx(v), y: TH - TB + 12, "text-anchor": "middle"}, topSvg).textContent = v; }
for (const v of ticks(cN - half, cN + half, 6)) { el("line", {class: "grid", x1: TL, x2: TW - 10, y1: ty(v), y2: ty(v)}, topSvg);
  el("text", {x: TL - 4, y: ty(v) + 3, "text-anchor": "end"}, topSvg).textContent = v; }
el("text", {x: TW - 10, y: TH - 4, "text-anchor": "end"}, topSvg).textContent = "east [m]";
el("text", {x: 4, y: 12}, topSvg).textContent = "north [m]";
if (P.ref_pn_m) el("path", {d: path(P.ref_pe_m, P.ref_pn_m, tx, ty), fill: "none", stroke: "#999", "stroke-dasharray": "3 3"}, topSvg);
el("path", {d: path(P.pe_m, P.pn_m, tx, ty), fill: "none", stroke: "#d62728", "stroke-width": 1.6}, topSvg);
const topPred = el("polyline", {class: "pred", id: "pred-top", points: ""}, topSvg);
const topDot = el("circle", {r: 4, fill: "#1d3557", cx: -10, cy: -10}, topSvg);

// --- slider ----------------------------------------------------------------------------------
const slider = document.getElementById("slider"), readout = document.getElementById("readout");
slider.max = Math.max(0, C.t.length - 1);
function nearestPlant(t) { let lo = 0, hi = P.t.length - 1;
  while (hi - lo > 1) { const m = (lo + hi) >> 1; if (P.t[m] <= t) lo = m; else hi = m; } return lo; }
function drawPred() {
  const k = +slider.value, pr = PR[k];
  g3pred.innerHTML = "";
  if (pr) el("path", {class: "pred", id: "pred-3d", d: path3(pr.p.map(r => r[0]), pr.p.map(r => r[1]), pr.p.map(r => -r[2]))}, g3pred);
  const t = C.t[k] === undefined ? 0 : C.t[k], i = nearestPlant(t);
  const [a, b] = proj(P.pn_m[i], P.pe_m[i], -P.pd_m[i]);
  el("circle", {r: 4, fill: "#1d3557", cx: a, cy: b}, g3pred);
}
function update() {
  const k = +slider.value, t = C.t[k] === undefined ? 0 : C.t[k], pr = PR[k];
  for (const p of plots) {
    const x = p.sx(t); p.cursor.setAttribute("x1", x); p.cursor.setAttribute("x2", x);
    p.overlay.innerHTML = "";
    if (p.pred && pr) [0, 1, 2].forEach(j => el("path", {class: "pred", d: path(pr.t, pr.p.map(r => r[j]), p.sx, p.sy), stroke: COLORS[j]}, p.overlay));
  }
  topPred.setAttribute("points", pr ? pr.p.map(r => tx(r[1]).toFixed(1) + "," + ty(r[0]).toFixed(1)).join(" ") : "");
  topPred.setAttribute("data-npts", pr ? pr.p.length : 0);
  const i = nearestPlant(t); topDot.setAttribute("cx", tx(P.pe_m[i])); topDot.setAttribute("cy", ty(P.pn_m[i]));
  drawPred();
  const sm = C.solve_ms ? C.solve_ms[k] : null;
  readout.textContent = `step ${k}/${slider.max}  t = ${t.toFixed(3)} s  mode ${C.mode[k] || "-"}  solve ${finite(sm) ? sm.toFixed(2) : "-"} ms  prediction ${pr ? pr.p.length + " nodes" : "none"}`;
  readout.setAttribute("data-step", k);
}
slider.addEventListener("input", update);
let timer = null;
document.getElementById("play").addEventListener("click", () => {
  if (timer) { clearInterval(timer); timer = null; return; }
  timer = setInterval(() => { if (+slider.value >= +slider.max) { clearInterval(timer); timer = null; return; }
    slider.value = +slider.value + 1; update(); }, 40);
});
function fromHash() {
  const h = new URLSearchParams(location.hash.slice(1));
  if (h.has("step")) slider.value = Math.min(+slider.max, Math.max(0, parseInt(h.get("step")) || 0));
  else if (h.has("t")) { const t = parseFloat(h.get("t")); let k = 0;
    while (k < C.t.length - 1 && C.t[k + 1] <= t + 1e-9) k++; slider.value = k; }
  update();
}
window.addEventListener("hashchange", fromHash);

// --- summary, meta, events -------------------------------------------------------------------
document.getElementById("meta").textContent = Object.entries(D.meta).map(([k, v]) => k + ": " + v).join("  |  ");
const keys = ["tracking_rms_m", "final_position_error_m", "charge_used_mah", "soc_final_pct", "energy_used_wh",
  "peak_current_a", "solve_ms_median", "solve_ms_p99", "deadline_misses", "fallback_time_s", "max_tilt_deg"];
const tb = keys.filter(k => D.metrics[k] !== undefined && D.metrics[k] !== null)
  .map(k => `<td>${k}</td><td>${typeof D.metrics[k] === "number" ? +D.metrics[k].toFixed(4) : D.metrics[k]}</td>`);
let rows = ""; for (let i = 0; i < tb.length; i += 4) rows += "<tr>" + tb.slice(i, i + 4).join("") + "</tr>";
document.getElementById("summary").innerHTML = "<table>" + rows + "</table>";
function esc(s) { return String(s).replace(/[&<>]/g, c => ({"&": "&amp;", "<": "&lt;", ">": "&gt;"}[c])); }
const evs = D.events.map(e => `<tr><td>${e.t_s.toFixed(3)}</td><td>${esc(e.mode)}</td><td>${esc(e.reason)}</td><td>${e.duration_s === null ? "-" : e.duration_s.toFixed(3)}</td></tr>`)
  .concat(D.notes.map(n => `<tr><td>${(+n.t_s).toFixed(3)}</td><td>reference</td><td>${esc(n.event)}</td><td>-</td></tr>`));
document.getElementById("events").innerHTML = evs.length ? "<table><tr><th>t [s]</th><th>mode</th><th>reason</th><th>duration [s]</th></tr>" + evs.join("") + "</table>" : "none: the NMPC was in control throughout";
draw3d(); fromHash();
document.body.setAttribute("data-ready", "1");
"""
