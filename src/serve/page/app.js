// lernr's map viewer: draws the map from /api/map and its layers, and calls the JSON API for queries, paths,
// renders, previews and questions. No framework, no build step. Canvas x follows grid rows (map x), canvas y
// grid columns (map z), as lernr's top-down pictures do.
"use strict";

const $ = (id) => document.getElementById(id);
const canvas = $("map-canvas");
const ctx = canvas.getContext("2d");

const state = {
  info: null,
  layers: {},            // name -> Image
  layer: "colour",
  box: null,             // {r0, q0, rows, cols, px}
  heat: null,            // {scores, range, label}
  candidates: [],        // [{item, index, position_m, score}]
  legs: [],              // [{points_m, goal_m}]
  pose: null,            // {x_m, z_m, yaw_deg} of the last render
  drag: null,            // {x_m, z_m, to: [x_m, z_m]} while choosing a heading
  lastQuery: "",
};

// Each kind of request counts its calls; an answer that arrives after a newer call of its kind is dropped (a slow
// preview must not draw its path over the candidates of a later query).
const seq = { results: 0, go: 0, render: 0 };

// ---- helpers ----

function message(text, isError) {
  const m = $("message");
  m.textContent = text || "";
  m.className = isError ? "error" : "";
}

async function api(method, path, body, contentType) {
  const opts = { method, headers: {} };
  if (body !== undefined) {
    if (contentType) {
      opts.headers["Content-Type"] = contentType;
      opts.body = body;
    } else {
      opts.headers["Content-Type"] = "application/json";
      opts.body = JSON.stringify(body);
    }
  }
  let resp;
  try {
    resp = await fetch(path, opts);
  } catch (e) {
    throw new Error("the server cannot be reached (" + e.message + ")");
  }
  const text = await resp.text();
  let data = null;
  try { data = text ? JSON.parse(text) : null; } catch (_) { data = null; }
  if (!resp.ok) {
    throw new Error((data && data.error) || (resp.status + " " + resp.statusText));
  }
  return data;
}

// Work in progress, by kind ("go", "render", …): the bar shows the latest; it hides when none is left.
const active = new Map();

function progress(key, text, fraction) {
  if (text === null) active.delete(key); else active.set(key, { text, fraction });
  const p = $("progress");
  if (!active.size) { p.hidden = true; return; }
  const last = Array.from(active.values()).pop();
  p.hidden = false;
  $("progress-text").textContent = Array.from(active.values()).map((a) => a.text).join(" · ");
  if (last.fraction === undefined || last.fraction === null) {
    p.classList.add("indeterminate");
  } else {
    p.classList.remove("indeterminate");
    $("progress-bar").style.width = Math.round(100 * Math.min(1, last.fraction)) + "%";
  }
}

// Shows `what` in progress when `promise` takes longer than 0.3 s.
async function withProgress(key, what, promise) {
  const timer = setTimeout(() => progress(key, what + "…", null), 300);
  try { return await promise; } finally { clearTimeout(timer); progress(key, null); }
}

// Polls a job until it is done; shows its progress meanwhile.
async function waitJob(id, what, key) {
  try {
    for (;;) {
      const job = await api("GET", "/api/jobs/" + id);
      if (job.state === "done") return job;
      if (job.state === "failed") throw new Error(job.error);
      const secs = job.elapsed_s.toFixed(1) + " s";
      if (job.state === "queued") {
        progress(key, what + ": waiting for the renderer (" + job.queue_position + " ahead), " + secs, null);
      } else if (job.progress.total > 0) {
        progress(key, what + ": " + job.progress.what + " " + job.progress.done + "/" + job.progress.total + ", " + secs,
          job.progress.done / job.progress.total);
      } else {
        progress(key, what + ": " + (job.progress.what || "working") + ", " + secs, null);
      }
      await new Promise((r) => setTimeout(r, 250));
    }
  } finally {
    progress(key, null);
  }
}

// Sets an image's source; a file that cannot be loaded (a job forgotten by the server) says so.
function showImage(img, url) {
  img.onerror = () => message("cannot load " + url + " (the server may have forgotten that job: do it again)", true);
  img.src = url;
}

function fileUrl(job, name) { return "/api/jobs/" + job.id + "/files/" + name; }

// ---- geometry: metres <-> canvas ----

function toCanvas(x_m, z_m) {
  const i = state.info, b = state.box;
  const r = x_m / i.cell_size_m + i.size_cells / 2;
  const q = z_m / i.cell_size_m + i.size_cells / 2;
  return [(r - b.r0) * b.px, (q - b.q0) * b.px];
}

function toMetres(cx, cy) {
  const i = state.info, b = state.box;
  const r = cx / b.px + b.r0, q = cy / b.px + b.q0;
  return [(r - i.size_cells / 2) * i.cell_size_m, (q - i.size_cells / 2) * i.cell_size_m];
}

// Heading of a direction in the map's x-z plane: lernr's yaw (0 looks along -z, 90 along -x).
function yawOf(dx, dz) { return Math.atan2(-dx, -dz) * 180 / Math.PI; }
function forwardOf(yawDeg) { const a = yawDeg * Math.PI / 180; return [-Math.sin(a), -Math.cos(a)]; }

// ---- drawing ----

function heatColour(t) {
  // A short perceptual ramp: dark blue -> teal -> yellow -> red.
  const stops = [[48, 18, 59], [40, 150, 200], [120, 220, 90], [250, 200, 40], [210, 30, 30]];
  const x = Math.max(0, Math.min(1, t)) * (stops.length - 1);
  const k = Math.min(stops.length - 2, Math.floor(x)), f = x - k;
  return stops[k].map((v, j) => Math.round(v + f * (stops[k + 1][j] - v)));
}

// An arrow from canvas point (x, y) along heading yawDeg, lenM metres long.
function arrow(x, y, yawDeg, lenM, colour) {
  const [fx, fz] = forwardOf(yawDeg);
  const cells = lenM / state.info.cell_size_m * state.box.px;
  const tx = x + fx * cells, ty = y + fz * cells;
  ctx.strokeStyle = colour; ctx.fillStyle = colour; ctx.lineWidth = 2.5;
  ctx.beginPath(); ctx.moveTo(x, y); ctx.lineTo(tx, ty); ctx.stroke();
  ctx.beginPath(); ctx.arc(x, y, 4, 0, 2 * Math.PI); ctx.fill();
  const a = Math.atan2(ty - y, tx - x);
  ctx.beginPath(); ctx.moveTo(tx, ty);
  ctx.lineTo(tx - 8 * Math.cos(a - 0.5), ty - 8 * Math.sin(a - 0.5));
  ctx.lineTo(tx - 8 * Math.cos(a + 0.5), ty - 8 * Math.sin(a + 0.5));
  ctx.closePath(); ctx.fill();
}

function draw() {
  const i = state.info, b = state.box;
  if (!i) return;
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  ctx.imageSmoothingEnabled = false;
  const img = state.layers[state.layer] || state.layers.occupancy;
  if (img) ctx.drawImage(img, b.r0, b.q0, b.rows, b.cols, 0, 0, b.rows * b.px, b.cols * b.px);
  if (state.heat && $("show-heat").checked) {
    const [lo, hi] = state.heat.range || [0, 1];
    const span = hi > lo ? hi - lo : 1;
    const s = i.size_cells;
    for (let r = b.r0; r < b.r0 + b.rows; r++) {
      for (let q = b.q0; q < b.q0 + b.cols; q++) {
        const v = state.heat.scores[r * s + q];
        if (v === null || v === undefined) continue;
        const t = (v - lo) / span;
        const [cr, cg, cb] = heatColour(t);
        ctx.fillStyle = "rgba(" + cr + "," + cg + "," + cb + "," + (0.05 + 0.7 * Math.pow(Math.max(0, t), 1.5)).toFixed(2) + ")";
        ctx.fillRect((r - b.r0) * b.px, (q - b.q0) * b.px, b.px, b.px);
      }
    }
  }
  if ($("show-walk").checked && i.walk_m_deg.length) {
    ctx.strokeStyle = "rgba(30, 90, 200, 0.8)"; ctx.lineWidth = 1.5;
    ctx.beginPath();
    i.walk_m_deg.forEach(([x, z], k) => {
      const [cx, cy] = toCanvas(x, z);
      if (k === 0) ctx.moveTo(cx, cy); else ctx.lineTo(cx, cy);
    });
    ctx.stroke();
    const last = i.walk_m_deg[i.walk_m_deg.length - 1];
    const [lx, ly] = toCanvas(last[0], last[1]);
    arrow(lx, ly, last[2], 1.2, "rgba(30, 90, 200, 1)");
  }
  state.legs.forEach((leg) => {
    ctx.strokeStyle = "#ff7f11"; ctx.lineWidth = 3;
    ctx.beginPath();
    leg.points_m.forEach(([x, z], k) => {
      const [cx, cy] = toCanvas(x, z);
      if (k === 0) ctx.moveTo(cx, cy); else ctx.lineTo(cx, cy);
    });
    ctx.stroke();
    if (leg.end) { const [ex, ey] = toCanvas(leg.end[0], leg.end[1]); arrow(ex, ey, leg.end[2], 0.9, "#ff7f11"); }
  });
  state.candidates.forEach((c, k) => {
    const [cx, cy] = toCanvas(c.position_m[0], c.position_m[1]);
    ctx.fillStyle = c.active ? "#ff006e" : "#d7263d";
    ctx.strokeStyle = "#fff"; ctx.lineWidth = 2;
    const radius = c.label.length > 1 ? 12 : 10;
    ctx.beginPath(); ctx.arc(cx, cy, radius, 0, 2 * Math.PI); ctx.fill(); ctx.stroke();
    ctx.fillStyle = "#fff"; ctx.font = (c.label.length > 1 ? "bold 10px" : "bold 12px") + " system-ui"; ctx.textAlign = "center"; ctx.textBaseline = "middle";
    ctx.fillText(String(c.label), cx, cy + 0.5);
  });
  const p = state.drag ? { x_m: state.drag.x_m, z_m: state.drag.z_m, yaw_deg: state.drag.yaw_deg } : state.pose;
  if (p) { const [px, py] = toCanvas(p.x_m, p.z_m); arrow(px, py, p.yaw_deg, 1.0, "#8338ec"); }
}

function legend() {
  const l = $("legend");
  const sw = (c, t) => '<span class="swatch" style="background:' + c + '"></span>' + t;
  let html = {
    occupancy: sw("#ebebe1", "free") + sw("#cdcdc3", "near an obstacle") + sw("#3c3c46", "obstacle") + sw("#ccc", "unknown"),
    observed: sw("#78aadc", "observed (holds RNR codes)") + sw("#ccc", "never seen"),
  }[state.layer] || sw("#ccc", "unknown") + " other cells: the mean colour seen there";
  html += sw("#1e5ac8", "walk") + sw("#d7263d", "candidates") + sw("#ff7f11", "path") + sw("#8338ec", "view");
  if (state.heat) {
    const [lo, hi] = state.heat.range || [0, 0];
    html += '<br>heatmap "' + escapeHtml(state.heat.label) + '": ' + lo.toFixed(3) + " (blue) to " + hi.toFixed(3) + " (red)";
  }
  l.innerHTML = html;
}

function escapeHtml(s) {
  return String(s).replace(/[&<>"']/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" }[c]));
}

// ---- loading ----

async function load() {
  const info = await api("GET", "/api/map");
  state.info = info;
  $("map-name").textContent = info.map;
  $("map-stats").textContent = info.frames + " frames, " + info.observed_cells + " observed cells of " +
    info.cell_size_m + " m" + (info.vl ? ", " + info.vl.backend + " (" + info.vl.mode + ")" : ", no vision-language channels");
  $("query-input").maxLength = info.limits.max_text_chars;
  $("ask-input").maxLength = info.limits.max_text_chars;
  $("candidates-input").max = String(info.limits.max_candidates);
  if (!info.queries) {
    ["query-input", "query-button", "ask-input", "ask-button"].forEach((id) => { $(id).disabled = true; });
    message("This map has no vision-language channels: queries are off, views and paths work.", false);
  } else if (!info.llm_available) {
    $("ask-input").placeholder = "no LLM: " + info.llm_problem;
  }
  if (!info.layers.includes("colour")) {
    state.layer = "occupancy";
    document.querySelector('input[name=layer][value=occupancy]').checked = true;
    document.querySelector('input[name=layer][value=colour]').disabled = true;
  }
  const [r0, r1, q0, q1] = info.known_bbox_cells;
  const margin = 2, s = info.size_cells;
  const box = { r0: Math.max(0, r0 - margin), q0: Math.max(0, q0 - margin) };
  box.rows = Math.min(s, r1 + margin + 1) - box.r0;
  box.cols = Math.min(s, q1 + margin + 1) - box.q0;
  box.px = Math.max(2, Math.floor(640 / Math.max(box.rows, box.cols)));
  state.box = box;
  canvas.width = box.rows * box.px;
  canvas.height = box.cols * box.px;
  await Promise.all(info.layers.map((name) => new Promise((resolve) => {
    const img = new Image();
    img.onload = () => { state.layers[name] = img; resolve(); };
    img.onerror = () => { message("cannot load the " + name + " layer", true); resolve(); };
    img.src = "/api/map/layers/" + name + ".png";
  })));
  legend();
  draw();
  canvas.dataset.ready = "true";
}

// ---- queries ----

function showResults(items, heatItem) {
  const list = $("candidates");
  list.innerHTML = "";
  state.candidates = [];
  state.legs = [];
  seq.go++;
  items.forEach((it, n) => {
    if (items.length > 1) {
      const title = document.createElement("li");
      title.className = "item-title";
      title.textContent = (n + 1) + ". " + it.query;
      list.appendChild(title);
    }
    it.candidates.forEach((c, k) => {
      const label = items.length > 1 ? (n + 1) + "." + (k + 1) : String(k + 1);
      const entry = { item: it.query, index: k + 1, label, position_m: c.position_m, score: c.score, searchable: it.searchable !== false };
      state.candidates.push(entry);
      const li = document.createElement("li");
      li.className = "candidate";
      li.dataset.item = it.query;
      li.dataset.index = String(k + 1);
      li.innerHTML = '<span class="num">' + label + "</span>" + escapeHtml(it.query) + " — (" +
        c.position_m[0].toFixed(2) + ", " + c.position_m[1].toFixed(2) + ") m, score " + c.score.toFixed(3);
      li.addEventListener("click", () => goTo(entry, li));
      list.appendChild(li);
    });
    if (!it.candidates.length) {
      const li = document.createElement("li");
      li.textContent = it.query + ": nothing observed matches";
      list.appendChild(li);
    }
  });
  const heat = heatItem || items[0];
  state.heat = heat ? { scores: heat.scores, range: heat.score_range, label: heat.query } : null;
  canvas.dataset.heatmap = heat ? heat.query : "";
  canvas.dataset.candidates = String(state.candidates.length);
  $("route-all").hidden = items.length < 2;
  legend();
  draw();
}

async function runQuery(text) {
  message("");
  const candidates = parseInt($("candidates-input").value, 10) || 1;
  const my = ++seq.results;
  const t0 = performance.now();
  try {
    const res = await withProgress("query", "searching", api("POST", "/api/query", { text, candidates }));
    if (my !== seq.results) return;
    state.lastQuery = text;
    showResults(res.items);
    message(res.items.map((i) => '"' + i.query + '": ' + i.candidates.length + " candidate(s)").join("; ") +
      " in " + Math.round(performance.now() - t0) + " ms. Click a candidate for the way there.");
  } catch (e) { message(e.message, true); }
}

async function runPictureQuery(file) {
  message("");
  const candidates = parseInt($("candidates-input").value, 10) || 1;
  const my = ++seq.results;
  try {
    const res = await withProgress("query", "searching with the picture",
      api("POST", "/api/query/image?label=" + encodeURIComponent(file.name) + "&candidates=" + candidates,
        file, file.type || "application/octet-stream"));
    if (my !== seq.results) return;
    state.lastQuery = null;
    res.items.forEach((i) => { i.searchable = false; });
    showResults(res.items);
    message("searched with the picture " + file.name + ". Click a candidate to look at it from the walk.");
  } catch (e) { message(e.message, true); }
}

// ---- the way to a candidate ----

async function goTo(entry, li) {
  document.querySelectorAll("#candidates li.candidate").forEach((el) => {
    el.classList.toggle("active", el.dataset.item === entry.item && el.dataset.index === String(entry.index));
  });
  state.candidates.forEach((c) => { c.active = c === entry; });
  draw();
  if (!entry.searchable) {
    // A picture has no words to plan a preview with: look at the candidate from the nearest pose of the walk.
    const walk = state.info.walk_m_deg;
    if (!walk.length) { message("the map has no walk to look from; click the map to look", true); return; }
    const [px, pz] = entry.position_m;
    const near = walk.reduce((best, p) => (Math.hypot(p[0] - px, p[1] - pz) < Math.hypot(best[0] - px, best[1] - pz) ? p : best));
    await renderAt(near[0], near[1], yawOf(px - near[0], pz - near[1]));
    return;
  }
  await runGo({ query: entry.item, candidate: entry.index }, '"' + entry.item + '" #' + entry.index);
}

async function runGo(request, what) {
  message("");
  const my = ++seq.go;
  try {
    const sub = await api("POST", "/api/go", request);
    const job = await waitJob(sub.job, "the way to " + what, "go");
    if (my !== seq.go) return;
    showPath(job);
    message("path to " + what + ": " + job.result.legs.map((l) => l.path.length_m.toFixed(1) + " m").join(" + ") +
      ", " + job.result.seconds.toFixed(1) + " s");
  } catch (e) { if (my === seq.go) message(e.message, true); }
}

let player = { frames: [], k: 0, timer: null };

function showPath(job) {
  const legs = job.result.legs;
  state.legs = legs.map((l) => {
    const last = l.poses_m_deg[l.poses_m_deg.length - 1];
    return { points_m: l.path.points_m, end: last };
  });
  draw();
  player.frames = [];
  legs.forEach((l) => l.views.forEach((v) => player.frames.push({ url: fileUrl(job, v), query: l.query })));
  const strip = $("path-frames");
  strip.innerHTML = "";
  player.frames.forEach((f, k) => {
    const img = document.createElement("img");
    showImage(img, f.url);
    img.alt = "view " + (k + 1);
    img.addEventListener("click", () => showFrame(k));
    strip.appendChild(img);
  });
  $("path-slider").max = String(Math.max(0, player.frames.length - 1));
  const last = legs[legs.length - 1];
  showImage($("saliency"), fileUrl(job, last.saliency));
  $("path-caption").textContent = last.query + ": facing " + last.heading_yaw_deg.toFixed(0) + "°, pitch " +
    last.heading_pitch_deg.toFixed(0) + "°, heading score " + last.heading_score.toFixed(3);
  $("path-panel").hidden = false;
  $("views-hint").hidden = true;
  $("path-panel").dataset.frames = String(player.frames.length);
  showFrame(0);
  play(true);
}

function showFrame(k) {
  if (!player.frames.length) return;
  player.k = Math.max(0, Math.min(player.frames.length - 1, k));
  showImage($("path-frame"), player.frames[player.k].url);
  $("path-slider").value = String(player.k);
  $("path-counter").textContent = (player.k + 1) + "/" + player.frames.length;
  document.querySelectorAll("#path-frames img").forEach((img, j) => img.classList.toggle("current", j === player.k));
}

function play(start) {
  clearInterval(player.timer);
  player.timer = null;
  $("path-play").textContent = "▶";
  if (!start) return;
  $("path-play").textContent = "❚❚";
  player.timer = setInterval(() => {
    if (player.k + 1 >= player.frames.length) { play(false); return; }
    showFrame(player.k + 1);
  }, 250);
}

// ---- a view from anywhere ----

async function renderAt(x_m, z_m, yaw_deg) {
  message("");
  state.pose = { x_m, z_m, yaw_deg };
  draw();
  const my = ++seq.render;
  try {
    const sub = await api("POST", "/api/render", { x_m, z_m, yaw_deg });
    const job = await waitJob(sub.job, "rendering the view", "render");
    if (my !== seq.render) return;
    showImage($("view-rgb"), fileUrl(job, job.result.rgb));
    showImage($("view-depth"), fileUrl(job, job.result.depth));
    $("view-caption").textContent = "(" + x_m.toFixed(2) + ", " + z_m.toFixed(2) + ") m, heading " +
      yaw_deg.toFixed(0) + "°; depth " + job.result.depth_range_m[0].toFixed(2) + "–" +
      job.result.depth_range_m[1].toFixed(2) + " m; rendered in " + job.result.render_s.toFixed(2) + " s" +
      (job.result.camera_cell_observed ? "" : ". The robot never saw this spot: the view shows only what the map knows of it.");
    $("view-panel").hidden = false;
    $("views-hint").hidden = true;
    $("view-panel").dataset.rendered = "true";
  } catch (e) { if (my === seq.render) message(e.message, true); }
}

function eventMetres(ev) {
  const rect = canvas.getBoundingClientRect();
  const cx = (ev.clientX - rect.left) * canvas.width / rect.width;
  const cy = (ev.clientY - rect.top) * canvas.height / rect.height;
  return toMetres(cx, cy);
}

// The candidate whose marker is under a canvas event, if any.
function markerAt(ev) {
  const rect = canvas.getBoundingClientRect();
  const cx = (ev.clientX - rect.left) * canvas.width / rect.width;
  const cy = (ev.clientY - rect.top) * canvas.height / rect.height;
  return state.candidates.find((c) => {
    const [mx, my] = toCanvas(c.position_m[0], c.position_m[1]);
    return Math.hypot(mx - cx, my - cy) <= 13;
  });
}

canvas.addEventListener("mousedown", (ev) => {
  if (!state.info || ev.button !== 0) return;
  ev.preventDefault();
  const marker = markerAt(ev);
  if (marker) { goTo(marker, null); return; }
  const [x, z] = eventMetres(ev);
  const previous = state.pose ? state.pose.yaw_deg : 0;
  state.drag = { x_m: x, z_m: z, yaw_deg: previous, moved: false };
  draw();
});
window.addEventListener("mousemove", (ev) => {
  if (!state.drag) return;
  const [x, z] = eventMetres(ev);
  const dx = x - state.drag.x_m, dz = z - state.drag.z_m;
  if (Math.hypot(dx, dz) > 0.15) { state.drag.yaw_deg = yawOf(dx, dz); state.drag.moved = true; }
  draw();
});
window.addEventListener("mouseup", (ev) => {
  if (!state.drag || ev.button !== 0) return;
  const d = state.drag;
  state.drag = null;
  renderAt(d.x_m, d.z_m, d.yaw_deg);
});

// ---- questions ----

async function runAsk(request) {
  message("");
  $("ask-answer").hidden = true;
  const my = ++seq.results;
  try {
    const sub = await api("POST", "/api/ask", { request });
    const job = await waitJob(sub.job, "asking", "ask");
    if (my !== seq.results) return;
    const r = job.result;
    const box = $("ask-answer");
    box.hidden = false;
    box.innerHTML = "<b>LLM</b> (" + r.llm_seconds.toFixed(1) + " s): " + escapeHtml(r.answer) + "<br><b>searched</b>: " +
      r.targets.map((t) => escapeHtml(t.item) + (t.searched !== t.item ? " → " + escapeHtml(t.searched) : "") +
        " (relevance " + t.relevance.toFixed(2) + ")").join(", ");
    const items = r.targets.map((t) => t.result);
    const first = r.targets.find((t) => t.searched === r.first_found);
    showResults(items, first ? first.result : null);
    state.lastQuery = r.targets.map((t) => t.searched).join(", ");
    message(r.first_found ? 'most relevant target found: "' + r.first_found + '"' : "none of the targets is on the map", !r.first_found);
  } catch (e) { if (my === seq.results) message(e.message, true); }
}

// ---- wiring ----

$("query-form").addEventListener("submit", (ev) => {
  ev.preventDefault();
  const text = $("query-input").value.trim();
  if (!text) { message("type what to look for", true); return; }
  runQuery(text);
});
$("ask-form").addEventListener("submit", (ev) => {
  ev.preventDefault();
  const text = $("ask-input").value.trim();
  if (!text) { message("type a question", true); return; }
  runAsk(text);
});
$("route-all").addEventListener("click", () => {
  if (state.lastQuery) runGo({ query: state.lastQuery }, '"' + state.lastQuery + '"');
});
// A picture dropped anywhere but the box is not opened by the browser (the page would be gone).
["dragover", "drop"].forEach((t) => window.addEventListener(t, (ev) => ev.preventDefault()));
const drop = $("drop-zone");
["dragenter", "dragover"].forEach((t) => drop.addEventListener(t, (ev) => { ev.preventDefault(); drop.classList.add("over"); }));
["dragleave", "drop"].forEach((t) => drop.addEventListener(t, () => drop.classList.remove("over")));
drop.addEventListener("drop", (ev) => {
  ev.preventDefault();
  const f = ev.dataTransfer.files[0];
  if (f) runPictureQuery(f);
});
$("picture-input").addEventListener("change", (ev) => { const f = ev.target.files[0]; if (f) runPictureQuery(f); });
document.querySelectorAll("input[name=layer]").forEach((el) => el.addEventListener("change", () => {
  state.layer = el.value; legend(); draw();
}));
$("show-walk").addEventListener("change", draw);
$("show-heat").addEventListener("change", draw);
$("path-slider").addEventListener("input", (ev) => { play(false); showFrame(parseInt(ev.target.value, 10)); });
$("path-play").addEventListener("click", () => {
  if (player.timer) { play(false); return; }
  if (player.k + 1 >= player.frames.length) showFrame(0);
  play(true);
});

load().catch((e) => message("cannot load the map: " + e.message, true));
