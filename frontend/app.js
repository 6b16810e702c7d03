/* FSD pit wall page: REST calls to /api, telemetry from /ws, canvases for the map, gauges and plot. */
"use strict";

const CONE_COLORS = { 0: "#9ca3af", 1: "#facc15", 2: "#3b82f6", 3: "#fb923c", 4: "#f97316" };
const PLOT_WINDOW_S = 60;
const TOKEN_KEY = "fsd.token";

const S = {
  info: null,
  missions: null,
  tracks: null,
  params: [],
  paramsVersion: -1,
  showAll: false,
  tel: null,
  track: null,
  map: null,
  run: -1,
  trail: [],
  plot: [],
  ws: null,
  wsBackoff: 500,
  selecting: false,
  dirty: true,
};

const $ = (id) => document.getElementById(id);

/* ------------------------------------------------------------------------ REST */
function token() { return localStorage.getItem(TOKEN_KEY) || ""; }

async function api(method, path, body) {
  const headers = { "Accept": "application/json" };
  if (method !== "GET") {
    headers["Authorization"] = "Bearer " + token();
    if (body !== undefined) headers["Content-Type"] = "application/json";
  }
  let res;
  try {
    res = await fetch(path, { method, headers, body: body === undefined ? undefined : JSON.stringify(body) });
  } catch (err) {
    toast(`${method} ${path}: ${err}`, true);
    return { ok: false, status: 0, data: null };
  }
  let data = null;
  try { data = await res.json(); } catch (_) { data = null; }
  if (!res.ok) {
    toast(errorText(res.status, data), true);
    if (res.status === 401) $("token-input").focus();
  }
  return { ok: res.ok, status: res.status, data };
}

function errorText(status, data) {
  if (status === 401) return "401: enter the pit wall's token (top right)";
  const d = data && data.detail;
  if (Array.isArray(d)) return `${status}: ` + d.map((e) => `${(e.loc || []).slice(-1)[0]}: ${e.msg}`).join("; ");
  return `${status}: ${d || "request failed"}`;
}

let toastTimer = null;
function toast(text, err) {
  const el = $("toast");
  el.textContent = text;
  el.className = "toast " + (err ? "err" : "ok");
  clearTimeout(toastTimer);
  toastTimer = setTimeout(() => { el.textContent = ""; }, 6000);
}

/* ------------------------------------------------------------------ top bar */
async function loadInfo() {
  const r = await api("GET", "/api/info");
  if (!r.ok) return;
  S.info = r.data;
  const sim = S.info.mode === "sim";
  $("mode-badge").textContent = sim ? `sim ×${S.info.sim_speed}` : "car";
  $("track-field").style.display = sim ? "" : "none";
  $("sim-buttons").style.display = sim ? "" : "none";
  const frame = $("viser-frame");
  if (S.info.viser_port) {
    const url = `${location.protocol}//${location.hostname}:${S.info.viser_port}/`;
    $("viser-link").href = url;
    frame.dataset.src = url;
  } else {
    $("viser-link").style.display = "none";
    $("viser-off").style.display = "flex";
    frame.style.display = "none";
  }
}

async function loadMissions() {
  const r = await api("GET", "/api/missions");
  if (!r.ok) return;
  S.missions = r.data;
  const sel = $("mission-select");
  sel.innerHTML = "";
  for (const m of r.data.missions) {
    const o = document.createElement("option");
    o.value = m.name;
    o.textContent = m.name.replace("_", " ") + (m.fits_track ? "" : " (other track)");
    o.disabled = !m.fits_track;
    sel.appendChild(o);
  }
  sel.value = r.data.selected;
}

async function loadTracks() {
  if (!S.info || S.info.mode !== "sim") return;
  const r = await api("GET", "/api/tracks");
  if (!r.ok) return;
  S.tracks = r.data;
  const sel = $("track-select");
  sel.innerHTML = "";
  for (const t of r.data.tracks) {
    const o = document.createElement("option");
    o.value = t.name;
    o.textContent = `${t.name} · ${t.kind} · ${Math.round(t.lap_length_m)} m`;
    sel.appendChild(o);
  }
  sel.value = r.data.selected;
}

async function selectMission() {
  const sel = $("mission-select");
  const r = await api("POST", "/api/missions/select", { mission: sel.value });
  if (r.ok) toast(`mission ${sel.value} selected`);
  await loadMissions();
}

async function selectTrack() {
  const sel = $("track-select");
  const r = await api("POST", "/api/tracks/select", { track: sel.value });
  if (r.ok) toast(`track ${sel.value}`);
  await loadTracks();
  await loadMissions();
}

async function simAction(action) {
  const r = await api("POST", `/api/sim/${action}`);
  if (r.ok) toast(`${action}: ${r.data.detail}`);
}

/* ------------------------------------------------------------------ params */
async function loadParams() {
  const r = await api("GET", "/api/params");
  if (!r.ok) return;
  S.params = r.data.params;
  S.paramsVersion = r.data.version;
  renderParams();
}

function groupOf(path) {
  const parts = path.split(".");
  return parts.slice(0, Math.max(1, parts.length - 1)).join(".");
}

function renderParams() {
  const box = $("params");
  box.innerHTML = "";
  const groups = new Map();
  for (const p of S.params) {
    if (!S.showAll && !p.tunable) continue;
    const g = groupOf(p.path);
    if (!groups.has(g)) groups.set(g, []);
    groups.get(g).push(p);
  }
  for (const [g, list] of groups) {
    const div = document.createElement("div");
    div.className = "param-group";
    const h = document.createElement("h4");
    h.textContent = g;
    div.appendChild(h);
    for (const p of list) div.appendChild(paramRow(p));
    box.appendChild(div);
  }
  updateApply();
}

function paramRow(p) {
  const row = document.createElement("div");
  row.className = "param" + (p.tunable ? "" : " readonly");
  const name = document.createElement("span");
  name.className = "name";
  name.textContent = p.path.split(".").slice(-1)[0];
  const range = p.min !== null || p.max !== null ? ` [${p.min ?? "−∞"}, ${p.max ?? "∞"}]` : "";
  name.title = `${p.path}${range}${p.unit ? " " + p.unit : ""}\n${p.description}`;
  const input = document.createElement("input");
  input.dataset.path = p.path;
  if (typeof p.value === "boolean") {
    input.type = "checkbox";
    input.checked = p.value;
  } else if (typeof p.value === "number" || (p.value === null && /float|int/.test(p.type))) {
    input.type = "number";
    input.value = p.value ?? "";
    if (p.value === null) input.placeholder = `${p.effective ?? ""} (rule)`;
    if (p.min !== null) input.min = p.min;
    if (p.max !== null) input.max = p.max;
    input.step = p.type === "int" ? "1" : "any";
  } else {
    input.type = "text";
    input.value = Array.isArray(p.value) ? JSON.stringify(p.value) : String(p.value ?? "");
  }
  input.disabled = !p.tunable;
  input.dataset.orig = input.type === "checkbox" ? String(p.value) : input.value;
  input.addEventListener("input", () => {
    const now = input.type === "checkbox" ? String(input.checked) : input.value;
    input.classList.toggle("dirty", now !== input.dataset.orig);
    input.classList.toggle("invalid", input.type === "number" && !input.checkValidity());
    input.title = "";
    updateApply();
  });
  const unit = document.createElement("span");
  unit.className = "unit";
  unit.textContent = p.unit;
  row.append(name, input, unit);
  return row;
}

function dirtyInputs() { return [...document.querySelectorAll("#params input.dirty")]; }
function updateApply() { $("btn-apply").disabled = dirtyInputs().length === 0; }

async function applyParams() {
  const changes = {};
  for (const input of dirtyInputs()) {
    if (input.type === "checkbox") changes[input.dataset.path] = input.checked;
    else if (input.type === "number") {
      if (input.value === "") continue;  // an unset setting cannot be set back to unset here
      changes[input.dataset.path] = Number(input.value);
    }
    else changes[input.dataset.path] = input.value;
  }
  const r = await api("PATCH", "/api/params", { changes });
  if (r.ok) {
    toast(`applied ${Object.keys(r.data.applied).join(", ")} → ${r.data.nodes.join(", ") || "no node"}`);
    await loadParams();
  } else if (r.status === 422 && r.data && Array.isArray(r.data.detail)) {
    for (const e of r.data.detail) {
      const path = (e.loc || []).slice(-1)[0];
      const input = document.querySelector(`#params input[data-path="${CSS.escape(path)}"]`);
      if (input) { input.classList.add("invalid"); input.title = e.msg; }
    }
  }
}

async function saveParams() {
  const r = await api("POST", "/api/params/save");
  if (r.ok) toast(`saved ${Object.keys(r.data.saved).length} edits to ${r.data.path}`);
}

/* --------------------------------------------------------------- telemetry */
function connect() {
  const proto = location.protocol === "https:" ? "wss" : "ws";
  const ws = new WebSocket(`${proto}://${location.host}/ws`);
  S.ws = ws;
  ws.onopen = () => { $("conn").className = "conn conn-up"; S.wsBackoff = 500; };
  ws.onclose = () => {
    $("conn").className = "conn conn-down";
    setTimeout(connect, S.wsBackoff);
    S.wsBackoff = Math.min(5000, S.wsBackoff * 2);
  };
  ws.onmessage = (ev) => {
    const msg = JSON.parse(ev.data);
    if (msg.type === "telemetry") onTelemetry(msg);
    else if (msg.type === "track") onTrack(msg);
    else if (msg.type === "map") { S.map = msg; S.dirty = true; }
  };
}

function onTrack(msg) {
  S.dirty = true;
  S.track = msg;
  S.map = null;
  resetRun(msg.run);
}

function resetRun(run) {
  S.run = run;
  S.trail = [];
  S.plot = [];
}

function onTelemetry(m) {
  if (m.run !== S.run) resetRun(m.run);
  S.tel = m;
  const pose = m.pose || m.true_pose;
  if (pose) {
    const last = S.trail[S.trail.length - 1];
    if (!last || Math.hypot(pose.x - last[0], pose.y - last[1]) > 0.25) S.trail.push([pose.x, pose.y]);
    if (S.trail.length > 4000) S.trail.splice(0, S.trail.length - 4000);
  }
  if (m.t !== null) {
    S.plot.push([m.t, m.speed_mps, m.target_speed_mps]);
    while (S.plot.length && S.plot[0][0] < m.t - PLOT_WINDOW_S) S.plot.shift();
  }
  updateText(m);
  S.dirty = true;
}

function setPill(el, text, cls) {
  el.textContent = text;
  el.className = "v pill " + (cls || "");
}

function updateText(m) {
  const as = m.as || { state: "off", assi: "off", ebs: "unavailable", cause: "", faults: [] };
  $("assi-lamp").className = "assi assi-" + as.assi;
  $("as-state").textContent = as.state;
  $("as-cause").textContent = m.go_pending ? "go pending: waiting in AS Ready" : as.cause;
  $("as-cause").title = as.cause;
  setPill($("ebs"), as.ebs, as.ebs === "armed" ? "ok" : as.ebs === "triggered" ? "bad" : "warn");
  setPill($("asms"), m.asms_on === null ? "—" : m.asms_on ? "on" : "off", m.asms_on ? "ok" : "");
  $("clock").textContent = m.t !== null ? m.t.toFixed(1) + " s" : "—";
  const faults = $("faults");
  const fk = as.faults.join(",");
  if (faults.dataset.k !== fk) {
    faults.dataset.k = fk;
    faults.innerHTML = "";
    for (const f of as.faults) {
      const s = document.createElement("span");
      s.className = "fault";
      s.textContent = f;
      faults.appendChild(s);
    }
  }
  const off = as.state === "off";
  $("mission-select").disabled = !off;
  $("track-select").disabled = !off;
  $("btn-go").disabled = !(as.state === "off" || as.state === "ready") || m.go_pending;
  if (m.mission && $("mission-select").value !== m.mission && !S.selecting) $("mission-select").value = m.mission;

  const pose = m.pose || m.true_pose;
  $("pose-x").textContent = pose ? pose.x.toFixed(1) : "—";
  $("pose-y").textContent = pose ? pose.y.toFixed(1) : "—";
  $("pose-yaw").textContent = pose ? ((pose.yaw * 180) / Math.PI).toFixed(0) + "°" : "—";
  $("target").textContent = m.target_speed_mps !== null ? m.target_speed_mps.toFixed(1) : "—";
  $("torque").textContent = m.torque_nm !== null ? m.torque_nm.toFixed(0) + " Nm" : "—";
  $("brake").textContent = m.brake !== null ? (m.brake * 100).toFixed(0) + " %" : "—";
  $("torque-bar").style.width = `${Math.min(100, Math.max(0, (m.torque_nm || 0) / 13.65))}%`;
  $("brake-bar").style.width = `${Math.min(100, Math.max(0, (m.brake || 0) * 100))}%`;

  $("lap-count").textContent = m.lap;
  $("lap-target").textContent = m.laps_target ?? "–";
  setPill($("run-status"), m.status, m.status === "finished" ? "ok" : m.status === "running" ? "" : "bad");
  $("cones-hit").textContent = m.cones_hit ?? "—";
  $("penalty").textContent = m.penalty_s !== null && m.penalty_s !== undefined ? m.penalty_s.toFixed(1) + " s" : "—";
  const key = m.lap_times_s.join(",");
  const tb = $("lap-table");
  if (tb.dataset.k !== key) {
    tb.dataset.k = key;
    tb.innerHTML = "";
    const best = m.lap_times_s.length ? Math.min(...m.lap_times_s) : null;
    m.lap_times_s.forEach((lt, i) => {
      const tr = document.createElement("tr");
      if (lt === best) tr.className = "best";
      tr.innerHTML = `<td>${i + 1}</td><td>${lt.toFixed(3)}</td><td>${lt === best ? "best" : "+" + (lt - best).toFixed(3)}</td>`;
      tb.appendChild(tr);
    });
  }
}

/* ----------------------------------------------------------------- canvases */
function fitCanvas(c) {
  const dpr = window.devicePixelRatio || 1;
  const w = Math.max(1, Math.round(c.clientWidth * dpr));
  const h = Math.max(1, Math.round(c.clientHeight * dpr));
  if (c.width !== w || c.height !== h) { c.width = w; c.height = h; }
  const ctx = c.getContext("2d");
  ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
  return [ctx, c.clientWidth, c.clientHeight];
}

function mapBounds() {
  const pts = [];
  if (S.track && S.track.cones) pts.push(...S.track.cones.xy);
  else if (S.map) pts.push(...S.map.xy);
  const pose = S.tel && (S.tel.pose || S.tel.true_pose);
  if (pose) pts.push([pose.x, pose.y]);
  if (!pts.length) return [-20, -20, 20, 20];
  let [x0, y0, x1, y1] = [Infinity, Infinity, -Infinity, -Infinity];
  for (const [x, y] of pts) { x0 = Math.min(x0, x); y0 = Math.min(y0, y); x1 = Math.max(x1, x); y1 = Math.max(y1, y); }
  const pad = Math.max(4, 0.04 * Math.max(x1 - x0, y1 - y0));
  return [x0 - pad, y0 - pad, x1 + pad, y1 + pad];
}

function drawMap() {
  const c = $("map");
  if (!c.classList.contains("active")) return;
  const [ctx, w, h] = fitCanvas(c);
  ctx.fillStyle = "#0c1116";
  ctx.fillRect(0, 0, w, h);
  const [x0, y0, x1, y1] = mapBounds();
  const k = Math.min(w / (x1 - x0), h / (y1 - y0));
  const ox = (w - k * (x1 - x0)) / 2, oy = (h - k * (y1 - y0)) / 2;
  const P = (x, y) => [ox + k * (x - x0), h - (oy + k * (y - y0))];
  drawGrid(ctx, w, h, k, P, x0, y0, x1, y1);

  if (S.track && S.track.centerline && S.track.centerline.length > 1) {
    ctx.strokeStyle = "#1f2a36";
    ctx.lineWidth = Math.max(6, 3.2 * k);
    ctx.lineJoin = "round";
    polyline(ctx, S.track.centerline.map(([x, y]) => P(x, y)), S.track.kind === "closed");
    ctx.stroke();
  }
  for (const [name, col] of [["start_line", "#f8fafc"], ["finish_line", "#94a3b8"]]) {
    const l = S.track && S.track[name];
    if (l && l.length === 2) {
      ctx.strokeStyle = col; ctx.lineWidth = 3; ctx.setLineDash(name === "finish_line" ? [4, 3] : []);
      polyline(ctx, l.map(([x, y]) => P(x, y)), false); ctx.stroke(); ctx.setLineDash([]);
    }
  }
  const r = Math.max(1.5, 0.25 * k);
  if (S.track && S.track.cones) {
    ctx.globalAlpha = S.map ? 0.28 : 0.85;
    drawCones(ctx, S.track.cones.xy, S.track.cones.colors, P, r);
    ctx.globalAlpha = 1;
  }
  if (S.map) drawCones(ctx, S.map.xy, S.map.colors, P, r * 1.15, true);

  if (S.trail.length > 1) {
    ctx.strokeStyle = "rgba(239, 68, 68, 0.8)"; ctx.lineWidth = 2;
    polyline(ctx, S.trail.map(([x, y]) => P(x, y)), false); ctx.stroke();
  }
  const tel = S.tel;
  if (tel && tel.path && tel.path.xy.length > 1) {
    ctx.strokeStyle = tel.path.kind === "raceline" ? "#e879f9" : "#4ade80";
    ctx.lineWidth = 2.5;
    polyline(ctx, tel.path.xy.map(([x, y]) => P(x, y)), false); ctx.stroke();
  }
  if (tel && tel.true_pose && tel.pose) drawCar(ctx, tel.true_pose, P, k, "rgba(148,163,184,0.6)", false);
  const pose = tel && (tel.pose || tel.true_pose);
  if (pose) drawCar(ctx, pose, P, k, "#ef4444", true);
}

function drawGrid(ctx, w, h, k, P, x0, y0, x1, y1) {
  const step = [5, 10, 20, 50, 100].find((s) => s * k > 40) || 200;
  ctx.strokeStyle = "#141c24"; ctx.lineWidth = 1;
  ctx.beginPath();
  for (let x = Math.ceil(x0 / step) * step; x <= x1; x += step) { const [px] = P(x, 0); ctx.moveTo(px, 0); ctx.lineTo(px, h); }
  for (let y = Math.ceil(y0 / step) * step; y <= y1; y += step) { const [, py] = P(0, y); ctx.moveTo(0, py); ctx.lineTo(w, py); }
  ctx.stroke();
  ctx.fillStyle = "#4b5563"; ctx.font = "11px system-ui";
  ctx.fillText(`grid ${step} m`, 8, h - 8);
}

function polyline(ctx, pts, closed) {
  ctx.beginPath();
  pts.forEach(([x, y], i) => (i ? ctx.lineTo(x, y) : ctx.moveTo(x, y)));
  if (closed) ctx.closePath();
}

function drawCones(ctx, xy, colors, P, r, outline) {
  for (let i = 0; i < xy.length; i++) {
    const [px, py] = P(xy[i][0], xy[i][1]);
    ctx.fillStyle = CONE_COLORS[colors[i]] || CONE_COLORS[0];
    ctx.beginPath();
    ctx.arc(px, py, colors[i] === 4 ? r * 1.3 : r, 0, 2 * Math.PI);
    ctx.fill();
    if (outline) { ctx.strokeStyle = "rgba(0,0,0,.6)"; ctx.lineWidth = 1; ctx.stroke(); }
  }
}

function drawCar(ctx, pose, P, k, color, solid) {
  const [px, py] = P(pose.x, pose.y);
  const L = Math.max(14, 2.9 * k), W = Math.max(7, 1.4 * k);
  ctx.save();
  ctx.translate(px, py);
  ctx.rotate(-pose.yaw);
  ctx.beginPath();
  ctx.moveTo(0.62 * L, 0);
  ctx.lineTo(-0.38 * L, 0.5 * W);
  ctx.lineTo(-0.28 * L, 0);
  ctx.lineTo(-0.38 * L, -0.5 * W);
  ctx.closePath();
  if (solid) {
    ctx.fillStyle = color; ctx.shadowColor = "rgba(239,68,68,.6)"; ctx.shadowBlur = 10; ctx.fill();
    ctx.shadowBlur = 0; ctx.strokeStyle = "#fff"; ctx.lineWidth = 1.2; ctx.stroke();
  } else {
    ctx.strokeStyle = color; ctx.lineWidth = 1.5; ctx.stroke();
  }
  ctx.restore();
}

function drawSpeedGauge() {
  const [ctx, w, h] = fitCanvas($("speed-gauge"));
  ctx.clearRect(0, 0, w, h);
  const tel = S.tel;
  const v = tel && tel.speed_mps !== null ? Math.max(0, tel.speed_mps) : 0;
  const target = tel && tel.target_speed_mps !== null ? tel.target_speed_mps : null;
  const vmax = 25;
  const cx = w / 2, cy = h - 22, R = Math.min(w / 2 - 14, h - 34);
  const a0 = Math.PI, a = (x) => a0 + Math.PI * Math.min(1, Math.max(0, x / vmax));
  ctx.lineCap = "round";
  ctx.lineWidth = 14;
  ctx.strokeStyle = "#243040";
  ctx.beginPath(); ctx.arc(cx, cy, R, a0, 2 * Math.PI); ctx.stroke();
  const grad = ctx.createLinearGradient(cx - R, 0, cx + R, 0);
  grad.addColorStop(0, "#22d3ee"); grad.addColorStop(1, "#3b82f6");
  ctx.strokeStyle = grad;
  ctx.beginPath(); ctx.arc(cx, cy, R, a0, a(v)); ctx.stroke();
  if (target !== null) {
    const t = a(target);
    ctx.strokeStyle = "#fb923c"; ctx.lineWidth = 3;
    ctx.beginPath(); ctx.moveTo(cx + (R - 12) * Math.cos(t), cy + (R - 12) * Math.sin(t));
    ctx.lineTo(cx + (R + 12) * Math.cos(t), cy + (R + 12) * Math.sin(t)); ctx.stroke();
  }
  ctx.fillStyle = "#6b7785"; ctx.font = "10px system-ui"; ctx.textAlign = "center";
  for (let s = 0; s <= vmax; s += 5) {
    const t = a(s);
    ctx.fillText(String(s), cx + (R - 24) * Math.cos(t), cy + (R - 24) * Math.sin(t) + 3);
  }
  ctx.fillStyle = "#e6edf3"; ctx.font = "bold 30px system-ui";
  ctx.fillText(v.toFixed(1), cx, cy - 16);
  ctx.fillStyle = "#8b98a5"; ctx.font = "11px system-ui";
  ctx.fillText(`m/s · ${(v * 3.6).toFixed(0)} km/h`, cx, cy + 2);
}

function drawSteerGauge() {
  const [ctx, w, h] = fitCanvas($("steer-gauge"));
  ctx.clearRect(0, 0, w, h);
  const tel = S.tel;
  const steer = tel && tel.steer_rad !== null ? tel.steer_rad : 0;
  const cmd = tel && tel.steer_cmd_rad !== null ? tel.steer_cmd_rad : null;
  const lim = 0.4;
  const cx = w / 2, cy = h + 30, R = h - 4;
  const ang = (s) => -Math.PI / 2 - (Math.max(-lim, Math.min(lim, s)) / lim) * (Math.PI / 3);
  ctx.lineCap = "round";
  ctx.strokeStyle = "#243040"; ctx.lineWidth = 10;
  ctx.beginPath(); ctx.arc(cx, cy, R, -Math.PI / 2 - Math.PI / 3, -Math.PI / 2 + Math.PI / 3); ctx.stroke();
  const drawNeedle = (s, col, width, len) => {
    const t = ang(s);
    ctx.strokeStyle = col; ctx.lineWidth = width;
    ctx.beginPath(); ctx.moveTo(cx, cy); ctx.lineTo(cx + len * Math.cos(t), cy + len * Math.sin(t)); ctx.stroke();
  };
  if (cmd !== null) drawNeedle(cmd, "#fb923c", 2, R + 6);
  drawNeedle(steer, "#e6edf3", 4, R - 4);
  ctx.fillStyle = "#111820";
  ctx.beginPath(); ctx.arc(cx, cy, R - 30, Math.PI, 2 * Math.PI); ctx.fill();
  ctx.fillStyle = "#e6edf3"; ctx.font = "bold 18px system-ui"; ctx.textAlign = "center";
  const deg = (steer * 180) / Math.PI;
  ctx.fillText(`${deg >= 0 ? "L" : "R"} ${Math.abs(deg).toFixed(1)}°`, cx, h - 22);
  ctx.fillStyle = "#8b98a5"; ctx.font = "10px system-ui";
  ctx.fillText("steering · command", cx, h - 8);
}

function drawPlot() {
  const [ctx, w, h] = fitCanvas($("speed-plot"));
  ctx.clearRect(0, 0, w, h);
  const data = S.plot;
  const left = 34, bottom = 16, top = 4;
  const tEnd = data.length ? data[data.length - 1][0] : 0;
  const t0 = data.length ? Math.max(tEnd - PLOT_WINDOW_S, data[0][0]) : 0;
  const span = Math.max(20, tEnd - t0);
  let vmax = 5;
  for (const d of data) vmax = Math.max(vmax, d[1] || 0, d[2] || 0);
  vmax = Math.ceil((vmax * 1.1) / 5) * 5;
  const X = (t) => left + ((t - t0) / span) * (w - left - 6);
  const Y = (v) => h - bottom - (v / vmax) * (h - bottom - top);
  ctx.strokeStyle = "#202a35"; ctx.fillStyle = "#6b7785"; ctx.font = "10px system-ui"; ctx.lineWidth = 1;
  for (let v = 0; v <= vmax; v += vmax / 5) {
    ctx.beginPath(); ctx.moveTo(left, Y(v)); ctx.lineTo(w - 6, Y(v)); ctx.stroke();
    ctx.textAlign = "right"; ctx.fillText(v.toFixed(0), left - 6, Y(v) + 3);
  }
  ctx.textAlign = "center";
  const tick = span > 30 ? 10 : 5;
  for (let t = Math.ceil(t0 / tick) * tick; t <= t0 + span; t += tick) {
    if (X(t) < w - 18) ctx.fillText(`${t.toFixed(0)} s`, X(t), h - 3);
  }
  const line = (idx, col, width) => {
    ctx.strokeStyle = col; ctx.lineWidth = width; ctx.beginPath();
    let started = false;
    for (const d of data) {
      if (d[idx] === null || d[idx] === undefined) { started = false; continue; }
      const [px, py] = [X(d[0]), Y(d[idx])];
      if (started) ctx.lineTo(px, py); else { ctx.moveTo(px, py); started = true; }
    }
    ctx.stroke();
  };
  line(2, "#fb923c", 1.5);
  line(1, "#3fb6ff", 2);
}

// the canvases redraw at most this often: the telemetry text follows every 20 Hz message, the drawings do not
// need to, and a laptop (or several pages on one machine) keeps its CPU
const MAX_DRAW_HZ = 10;
let lastDrawMs = 0;

function frame(nowMs) {
  if (S.dirty && nowMs - lastDrawMs >= 1000 / MAX_DRAW_HZ - 1) {
    lastDrawMs = nowMs;
    S.dirty = false;
    drawMap();
    drawSpeedGauge();
    drawSteerGauge();
    drawPlot();
  }
  requestAnimationFrame(frame);
}

/* ------------------------------------------------------------------ health */
async function pollHealth() {
  const r = await fetch("/api/health").then((x) => x.json()).catch(() => null);
  if (r) {
    const nodes = r.nodes.filter((n) => n.steps > 0).map((n) => `${n.name} ${n.p50_ms.toFixed(2)}/${n.p99_ms.toFixed(1)} ms`).join(" · ");
    const err = r.errors.length ? ` · ${r.errors.length} node errors` : "";
    $("health").textContent = `${r.status} · ${r.track || "car"} · ${nodes} · ws ${r.ws_clients}${err}${r.session_error ? " · " + r.session_error : ""}`;
    if (r.settings_version !== S.paramsVersion && dirtyInputs().length === 0) loadParams();
  }
  setTimeout(pollHealth, 2000);
}

/* -------------------------------------------------------------------- init */
function bind() {
  const tokenInput = $("token-input");
  tokenInput.value = token();
  tokenInput.addEventListener("change", () => { localStorage.setItem(TOKEN_KEY, tokenInput.value.trim()); toast("token stored in this browser"); });
  $("mission-select").addEventListener("change", async () => { S.selecting = true; await selectMission(); S.selecting = false; });
  $("track-select").addEventListener("change", selectTrack);
  $("btn-go").addEventListener("click", () => simAction("go"));
  $("btn-stop").addEventListener("click", () => simAction("stop"));
  $("btn-reset").addEventListener("click", () => simAction("reset"));
  $("btn-apply").addEventListener("click", applyParams);
  $("btn-save").addEventListener("click", saveParams);
  window.addEventListener("resize", () => { S.dirty = true; });
  $("show-all").addEventListener("change", (e) => { S.showAll = e.target.checked; renderParams(); });
  for (const tab of document.querySelectorAll(".tab")) {
    tab.addEventListener("click", () => {
      for (const t of document.querySelectorAll(".tab")) t.classList.toggle("active", t === tab);
      for (const v of document.querySelectorAll(".view")) v.classList.toggle("active", v.dataset.view === tab.dataset.view);
      const f = $("viser-frame");
      if (tab.dataset.view === "viser" && f.dataset.src && !f.src) f.src = f.dataset.src;
    });
  }
}

async function init() {
  bind();
  await loadInfo();
  await Promise.all([loadMissions(), loadTracks(), loadParams()]);
  connect();
  pollHealth();
  requestAnimationFrame(frame);
}

init();
