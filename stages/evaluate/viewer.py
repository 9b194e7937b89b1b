"""``gnnnav view``: one rollout episode (or the same instance under two policies) as a
self-contained HTML page: the data embedded as JSON, plain JavaScript on a canvas, no network.

The page shows the map, the router graph, a fading trail per robot, each robot's waypoint, the
targets (filled once held) and, for GNN runs with a ``trace`` group, the communication edges of the
current round. A slider, play/pause and speed step through time; hovering a robot shows its id,
whether it has reached a target, its distance to the nearest free target and its waypoint.
The address may say where to open: ``#step=N&robot=I&comm=1`` (step N, robot I pinned, a layer on or
off by name: routers, trails, waypoints, comm).
"""

from __future__ import annotations

import html
import json

import numpy as np

from stages.evaluate.failures import failure_kind


def _pairs(mask: np.ndarray) -> list[list[int]]:
    return np.argwhere(mask).tolist()


def run_data(label: str, ep) -> dict:
    """The JSON the page draws for one episode: exact positions and targets (Python floats print
    exactly), the waypoints the policy named and, with a trace, the edges of each round."""
    run = {"label": label, "policy": ep.policy, "episode": ep.episode_id, "map": ep.map_id, "radius": ep.radius,
           "tol": ep.reach_tolerance, "steps": int(len(ep.controls)), "failure": ep.failure or "success",
           "kind": failure_kind(ep), "targets": ep.targets.tolist(), "positions": ep.positions.tolist(),
           "waypoints": None, "comm": None, "car": None}
    if ep.robot == "car" and ep.headings is not None:
        run["car"] = {"length": float(ep.attrs["length"]), "width": float(ep.attrs["width"]), "headings": ep.headings.round(4).tolist()}
    if ep.trace:
        t = ep.trace
        run["waypoints"] = {"every": t["comm_interval"], "points": t["waypoints"].astype(float).round(2).tolist()}
        run["comm"] = {"every": t["comm_interval"], "nodes": t["nodes"].astype(float).round(2).tolist(),
                       "node_edges": t["node_edges"].tolist(), "target_router": _pairs(t["target_router"]),
                       "robot_router": [_pairs(r) for r in t["robot_router"]],
                       "robot_target": [_pairs(r) for r in t["robot_target"]]}
    elif ep.expert_waypoints is not None:
        run["waypoints"] = {"every": 1, "points": ep.expert_waypoints.round(2).tolist()}
    return run


def page_data(runs: list[tuple[str, object]], m, graph=None) -> dict:
    """Everything the page embeds: the map, the router graph (optional) and one entry per run."""
    data = {"map": {"id": m.map_id, "width": m.width, "height": m.height,
                    "obstacles": [np.asarray(o, float).round(3).tolist() for o in m.obstacles]},
            "graph": None, "runs": [run_data(label, ep) for label, ep in runs]}
    if graph is not None:
        data["graph"] = {"routers": graph.router_positions.round(2).tolist(),
                         "paths": [np.asarray(p, float).round(2).tolist() for p in graph.edge_paths]}
    return data


def viewer_html(runs: list[tuple[str, object]], m, graph=None, title: str | None = None) -> str:
    """The page for ``runs`` ((label, Episode) pairs on map ``m``, one canvas each, one shared timeline)."""
    data = page_data(runs, m, graph)
    title = title or " vs ".join(f"{r['label']} {r['episode']}" for r in data["runs"]) + f" on map {m.map_id}"
    # "</" inside the JSON would end the script element early
    payload = json.dumps(data, separators=(",", ":")).replace("</", "<\\/")
    return _PAGE.replace("__TITLE__", html.escape(title)).replace("__DATA__", payload)


def embedded_data(page: str) -> dict:
    """The JSON a page embeds (the inverse of ``viewer_html``'s embedding; used by tests and tools)."""
    start = page.index('<script type="application/json" id="data">') + len('<script type="application/json" id="data">')
    return json.loads(page[start: page.index("</script>", start)].replace("<\\/", "</"))


_PAGE = r"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<title>__TITLE__</title>
<style>
body { font: 13px sans-serif; margin: 10px; color: #222; }
#bar { display: flex; flex-wrap: wrap; gap: 10px; align-items: center; margin-bottom: 8px; }
#slider { width: 420px; }
#runs { display: flex; flex-wrap: wrap; gap: 14px; }
.run h3 { font-size: 13px; margin: 4px 0; }
canvas { border: 1px solid #999; background: #fff; }
#tip { position: fixed; pointer-events: none; background: #fffbe6; border: 1px solid #998; padding: 4px 6px;
       font: 12px monospace; white-space: pre; display: none; }
</style></head>
<body>
<h2 style="font-size:15px;margin:2px 0 8px">__TITLE__</h2>
<div id="bar">
  <button id="play">play</button>
  <label>speed <select id="speed"><option>1</option><option selected>2</option><option>5</option><option>10</option><option>25</option></select> steps/frame</label>
  <input type="range" id="slider" min="0" value="0" step="1">
  <span id="stepinfo"></span>
  <label><input type="checkbox" id="l-routers" checked> routers</label>
  <label><input type="checkbox" id="l-trails" checked> trails</label>
  <label><input type="checkbox" id="l-waypoints" checked> waypoints</label>
  <label><input type="checkbox" id="l-comm"> communication edges</label>
</div>
<div id="runs"></div>
<p style="color:#555">Hover a robot for its state; click it to pin it (its edges only). Keys: space play/pause, arrows step. Red outline: a free target; small filled square: a held one.</p>
<div id="tip"></div>
<script type="application/json" id="data">__DATA__</script>
<script>
"use strict";
const D = JSON.parse(document.getElementById("data").textContent);
const W = D.map.width, H = D.map.height, RUNS = D.runs.length;
// the longer map side in pixels: 700, or less so that the runs fit side by side in the window
const SIZE = Math.max(300, Math.min(700, Math.floor((window.innerWidth - 40 - 14 * (RUNS - 1)) / RUNS) - 12));
const scale = SIZE / Math.max(W, H);
const slider = document.getElementById("slider"), info = document.getElementById("stepinfo");
const tip = document.getElementById("tip");
const layer = n => document.getElementById("l-" + n).checked;
const last = Math.max(...D.runs.map(r => r.positions.length - 1));
slider.max = last;
let pinned = null, playing = false;
const colour = (i, n) => `hsl(${Math.round(360 * i / Math.max(n, 1))},70%,45%)`;
const X = x => x * scale + 4, Y = y => (H - y) * scale + 4;

function at(run, k) { return run.positions[Math.min(k, run.positions.length - 1)]; }
function waypoint(run, k) {
  const w = run.waypoints; if (!w) return null;
  const r = Math.min(Math.floor(Math.min(k, run.steps - 1) / w.every), w.points.length - 1);
  return r >= 0 ? w.points[r] : null;
}
function status(run, k) {
  const p = at(run, k), t = run.targets, n = p.length;
  const d = p.map(a => t.map(b => Math.hypot(a[0] - b[0], a[1] - b[1])));
  const held = t.map((_, j) => d.some(row => row[j] < run.tol));
  const reached = d.map(row => Math.min(...row) < run.tol);
  const free = d.map(row => Math.min(Infinity, ...row.filter((_, j) => !held[j])));
  return { held, reached, free };
}
function line(ctx, pts) { ctx.beginPath(); pts.forEach((q, i) => i ? ctx.lineTo(X(q[0]), Y(q[1])) : ctx.moveTo(X(q[0]), Y(q[1]))); ctx.stroke(); }

function draw(view, k) {
  const run = view.run, ctx = view.ctx;
  ctx.clearRect(0, 0, view.canvas.width, view.canvas.height);
  ctx.fillStyle = "#9a9a9a"; ctx.strokeStyle = "#666"; ctx.lineWidth = 1;
  for (const o of D.map.obstacles) { ctx.beginPath(); o.forEach((q, i) => i ? ctx.lineTo(X(q[0]), Y(q[1])) : ctx.moveTo(X(q[0]), Y(q[1]))); ctx.closePath(); ctx.fill(); ctx.stroke(); }
  ctx.strokeStyle = "#333"; ctx.strokeRect(X(0), Y(H), W * scale, H * scale);
  if (layer("routers") && D.graph) {
    ctx.strokeStyle = "rgba(200,130,20,0.55)"; ctx.lineWidth = 1.5; D.graph.paths.forEach(p => line(ctx, p));
    ctx.fillStyle = "#f0ad4e"; ctx.strokeStyle = "#000"; ctx.lineWidth = 0.8;
    for (const q of D.graph.routers) { ctx.beginPath(); ctx.arc(X(q[0]), Y(q[1]), 5, 0, 7); ctx.fill(); ctx.stroke(); }
  }
  const p = at(run, k), n = p.length, st = status(run, k);
  if (layer("comm") && run.comm) {
    const c = run.comm, r = Math.min(Math.floor(Math.min(k, Math.max(run.steps - 1, 0)) / c.every), c.robot_router.length - 1);
    ctx.lineWidth = 1;
    ctx.strokeStyle = "rgba(40,160,70,0.35)";
    for (const [j, m] of c.target_router) if (pinned === null) line(ctx, [run.targets[j], c.nodes[m]]);
    for (const [i, m] of c.robot_router[r]) if (pinned === null || pinned === i) { ctx.strokeStyle = pinned === i ? colour(i, n) : "rgba(30,90,200,0.35)"; line(ctx, [p[i], c.nodes[m]]); }
    ctx.setLineDash([4, 3]);
    for (const [i, j] of c.robot_target[r]) if (pinned === null || pinned === i) { ctx.strokeStyle = "rgba(150,40,160,0.6)"; line(ctx, [p[i], run.targets[j]]); }
    ctx.setLineDash([]);
    ctx.fillStyle = "#555"; for (const q of c.nodes) { ctx.beginPath(); ctx.arc(X(q[0]), Y(q[1]), 2, 0, 7); ctx.fill(); }
  }
  if (layer("trails")) {
    const span = 200, chunk = 10;
    for (let i = 0; i < n; i++) for (let a = Math.max(0, k - span); a < k; a += chunk) {
      const b = Math.min(k, a + chunk), pts = [];
      for (let s = a; s <= b; s++) pts.push(at(run, s)[i]);
      ctx.globalAlpha = 0.15 + 0.85 * (b - Math.max(0, k - span)) / span; ctx.strokeStyle = colour(i, n); ctx.lineWidth = 2; line(ctx, pts);
    }
    ctx.globalAlpha = 1;
  }
  const w = layer("waypoints") ? waypoint(run, k) : null;
  for (let i = 0; i < n; i++) {
    const x = X(p[i][0]), y = Y(p[i][1]);
    if (w) { ctx.strokeStyle = colour(i, n); ctx.lineWidth = 1.5; arrow(ctx, x, y, X(w[i][0]), Y(w[i][1])); }
    let box = null;
    ctx.beginPath();
    if (run.car) {  // the car's rectangle; its front edge drawn thick below
      const h = run.car.headings[Math.min(k, run.car.headings.length - 1)][i], c = Math.cos(h), s = Math.sin(h);
      const a = run.car.length / 2 * scale, b = run.car.width / 2 * scale;
      // screen y points down: a heading h turns clockwise on screen
      box = [[a, b], [a, -b], [-a, -b], [-a, b]].map(([u, v]) => [x + u * c - v * s, y - (u * s + v * c)]);
      box.forEach(([px, py], j) => j ? ctx.lineTo(px, py) : ctx.moveTo(px, py)); ctx.closePath();
    } else ctx.arc(x, y, Math.max(run.radius * scale, 3), 0, 7);
    ctx.fillStyle = colour(i, n); ctx.fill();
    ctx.lineWidth = pinned === i ? 3 : 1; ctx.strokeStyle = st.reached[i] ? "#fff" : "#000"; ctx.stroke();
    if (box) { ctx.beginPath(); ctx.moveTo(box[0][0], box[0][1]); ctx.lineTo(box[1][0], box[1][1]); ctx.lineWidth = 3; ctx.strokeStyle = "#000"; ctx.stroke(); }
    ctx.fillStyle = "#000"; ctx.font = "10px sans-serif"; ctx.fillText(String(i), x + 7, y - 7);
  }
  // targets over the robots: a held one as a small filled square on its robot, a free one as an outline
  run.targets.forEach((t, j) => {
    ctx.lineWidth = 2; ctx.strokeStyle = "#c9302c"; ctx.fillStyle = "#c9302c";
    if (st.held[j]) { ctx.fillRect(X(t[0]) - 4, Y(t[1]) - 4, 8, 8); ctx.lineWidth = 1; ctx.strokeStyle = "#fff"; ctx.strokeRect(X(t[0]) - 4, Y(t[1]) - 4, 8, 8); }
    else ctx.strokeRect(X(t[0]) - 7, Y(t[1]) - 7, 14, 14);
  });
  const lost = st.reached.filter(v => !v).length;
  view.head.textContent = `${run.label}: episode ${run.episode}, ${run.kind || run.failure}` +
    ` | step ${Math.min(k, run.steps)}/${run.steps} | ${n - lost}/${n} robots on a target`;
}
function arrow(ctx, x0, y0, x1, y1) {
  const a = Math.atan2(y1 - y0, x1 - x0), L = Math.hypot(x1 - x0, y1 - y0); if (L < 1) return;
  ctx.beginPath(); ctx.moveTo(x0, y0); ctx.lineTo(x1, y1);
  ctx.lineTo(x1 - 7 * Math.cos(a - 0.4), y1 - 7 * Math.sin(a - 0.4)); ctx.moveTo(x1, y1);
  ctx.lineTo(x1 - 7 * Math.cos(a + 0.4), y1 - 7 * Math.sin(a + 0.4)); ctx.stroke();
}

const views = D.runs.map(run => {
  const box = document.createElement("div"); box.className = "run";
  const head = document.createElement("h3"); const canvas = document.createElement("canvas");
  canvas.width = Math.round(W * scale) + 8; canvas.height = Math.round(H * scale) + 8;
  box.append(head, canvas); document.getElementById("runs").append(box);
  const view = { run, canvas, head, ctx: canvas.getContext("2d") };
  canvas.addEventListener("mousemove", e => hover(view, e));
  canvas.addEventListener("mouseleave", () => { tip.style.display = "none"; });
  canvas.addEventListener("click", e => { const i = robotAt(view, e); pinned = (i === null || i === pinned) ? null : i; redraw(); });
  return view;
});
function robotAt(view, e) {
  const b = view.canvas.getBoundingClientRect(), mx = e.clientX - b.left, my = e.clientY - b.top;
  const p = at(view.run, +slider.value); let best = null, bd = Math.max(view.run.radius * scale, 6) + 4;
  p.forEach((q, i) => { const d = Math.hypot(X(q[0]) - mx, Y(q[1]) - my); if (d < bd) { bd = d; best = i; } });
  return best;
}
function hover(view, e) {
  const i = robotAt(view, e); if (i === null) { tip.style.display = "none"; return; }
  const k = +slider.value, run = view.run, p = at(run, k)[i], st = status(run, k), w = waypoint(run, k);
  let text = `robot ${i}  step ${Math.min(k, run.steps)}\nat (${p[0].toFixed(1)}, ${p[1].toFixed(1)})\nreached: ${st.reached[i]}\n` +
    `nearest free target: ${isFinite(st.free[i]) ? st.free[i].toFixed(1) : "none free"}`;
  if (w) text += `\n${run.comm ? "output" : "label"} waypoint: (${w[i][0].toFixed(1)}, ${w[i][1].toFixed(1)}), ${Math.hypot(w[i][0] - p[0], w[i][1] - p[1]).toFixed(1)} away`;
  if (run.comm) { const r = Math.min(Math.floor(Math.min(k, Math.max(run.steps - 1, 0)) / run.comm.every), run.comm.robot_router.length - 1);
    text += `\nhears ${run.comm.robot_router[r].filter(e => e[0] === i).length} routers, senses ${run.comm.robot_target[r].filter(e => e[0] === i).length} targets`; }
  tip.textContent = text; tip.style.display = "block"; tip.style.left = (e.clientX + 14) + "px"; tip.style.top = (e.clientY + 10) + "px";
}
function redraw() { const k = +slider.value; info.textContent = `step ${k} / ${last}`; views.forEach(v => draw(v, k)); document.title = `step ${k}`; }
slider.addEventListener("input", redraw);
["routers", "trails", "waypoints", "comm"].forEach(n => document.getElementById("l-" + n).addEventListener("change", redraw));
const play = document.getElementById("play");
function tick() {
  if (!playing) return;
  const k = Math.min(last, +slider.value + +document.getElementById("speed").value); slider.value = k; redraw();
  if (k >= last) { playing = false; play.textContent = "play"; return; }
  requestAnimationFrame(tick);
}
play.addEventListener("click", () => { playing = !playing; play.textContent = playing ? "pause" : "play"; if (playing) { if (+slider.value >= last) slider.value = 0; tick(); } });
document.addEventListener("keydown", e => {
  if (e.code === "Space") { e.preventDefault(); play.click(); }
  else if (e.target !== slider && (e.code === "ArrowRight" || e.code === "ArrowLeft")) { slider.value = +slider.value + (e.code === "ArrowRight" ? 1 : -1); redraw(); }
});
const hash = new URLSearchParams(location.hash.slice(1));
if (hash.has("step")) slider.value = Math.min(last, +hash.get("step"));
if (hash.has("robot")) pinned = +hash.get("robot");
for (const n of ["routers", "trails", "waypoints", "comm"]) if (hash.has(n)) document.getElementById("l-" + n).checked = hash.get(n) === "1";
redraw();
</script>
</body></html>
"""
