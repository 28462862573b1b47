// swarmplan dashboard: plain JavaScript, no build step.
// Live data: the /ws WebSocket (telemetry, events, progress); mission details from /missions.
"use strict";

const $ = (id) => document.getElementById(id);
const SVG_NS = "http://www.w3.org/2000/svg";
const COLORS = ["#4cd787", "#3fb6ff", "#ffb547", "#ff7ad9", "#b48cff", "#5ce1e6", "#ff8c5c", "#c6e65c"];
const state = {
  area: null,          // {lat, lon, width_m, height_m, rows, cols, strategic}
  mission: null,       // the latest mission (MissionPublic)
  vehicles: new Map(), // sysid -> vehicle
  tracks: new Map(),   // sysid -> [[x, y], ...] local metres
  events: [],
  ws: null,
  frames: 0,
};
window.swarmplan = state; // for the browser test and for curious operators

// ---- API key: from the URL fragment (#key=...) or localStorage ----------------------------
(function initKey() {
  const m = location.hash.match(/key=([^&]+)/);
  if (m) { localStorage.setItem("swarmplan.key", decodeURIComponent(m[1])); history.replaceState(null, "", location.pathname); }
  $("api-key").value = localStorage.getItem("swarmplan.key") || "";
  $("api-key").addEventListener("change", (e) => localStorage.setItem("swarmplan.key", e.target.value.trim()));
})();

function authHeaders() {
  const k = $("api-key").value.trim();
  return k ? { Authorization: "Bearer " + k } : {};
}

function showError(text) { $("error").textContent = text || ""; }

async function api(method, path, body) {
  const res = await fetch(path, {
    method,
    headers: { "Content-Type": "application/json", ...authHeaders() },
    body: body === undefined ? undefined : JSON.stringify(body),
  });
  const data = await res.json().catch(() => ({}));
  if (!res.ok) throw new Error(data.detail || data.title || res.statusText);
  return data;
}

// ---- geodesy: WGS84 local tangent plane, as mavlink_bridge.geodesy ------------------------
function toLocal(lat, lon, o) {
  const a = 6378137.0, f = 1 / 298.257223563, e2 = f * (2 - f);
  const s = Math.sin(o.lat * Math.PI / 180), w = 1 - e2 * s * s;
  const M = a * (1 - e2) / Math.pow(w, 1.5), N = a / Math.sqrt(w);
  const x = ((lon - o.lon) * Math.PI / 180) * N * Math.cos(o.lat * Math.PI / 180);
  const y = ((lat - o.lat) * Math.PI / 180) * M;
  return [x, y];
}

// ---- drawing ----------------------------------------------------------------------------
function el(name, attrs, parent) {
  const e = document.createElementNS(SVG_NS, name);
  for (const [k, v] of Object.entries(attrs || {})) e.setAttribute(k, v);
  if (parent) parent.appendChild(e);
  return e;
}

function draw() {
  const svg = $("map");
  const A = state.area;
  if (!A) return;
  const W = 500, H = 500 * A.height_m / A.width_m;
  svg.setAttribute("viewBox", `0 0 ${W} ${H}`);
  svg.replaceChildren();
  const sx = W / A.width_m, sy = H / A.height_m;
  const cw = W / A.cols, ch = H / A.rows;
  const m = state.mission;
  const visits = m ? m.visits : null;
  const maxV = visits ? Math.max(1, ...visits.flat()) : 1;
  const grid = el("g", { id: "grid" }, svg);
  for (let r = 0; r < A.rows; r++) {
    for (let c = 0; c < A.cols; c++) {
      const v = visits ? visits[r][c] : 0;
      const t = v / maxV;
      const fill = v ? `rgba(31,111,168,${0.2 + 0.75 * t})` : "#0b1014";
      const rect = el("rect", { x: c * cw, y: r * ch, width: cw, height: ch, fill, class: "cell", "data-cell": `${r},${c}`, "data-visits": v }, grid);
      if (v) el("title", {}, rect).textContent = `${v} visit(s)`;
      if (v) { const t2 = el("text", { x: c * cw + 4, y: r * ch + 13 }, grid); t2.textContent = v; }
    }
  }
  for (const s of A.strategic) {
    const [r, c] = s.cell;
    el("rect", { x: c * cw + 2, y: r * ch + 2, width: cw - 4, height: ch - 4, class: "strategic", "data-strategic": `${r},${c}` }, grid);
    const left = s.remaining !== undefined ? s.remaining : s.demand;
    const t = el("text", { x: c * cw + cw / 2, y: r * ch + ch / 2 + 4, "text-anchor": "middle", class: "demand" }, grid);
    t.textContent = `${left} of ${s.demand} left`;
  }
  const layer = el("g", { id: "uavs" }, svg);
  for (const [sysid, pts] of state.tracks) {
    const color = COLORS[(sysid - 1) % COLORS.length];
    if (pts.length > 1) {
      el("polyline", { class: "track", stroke: color, points: pts.map(([x, y]) => `${x * sx},${H - y * sy}`).join(" ") }, layer);
    }
    const v = state.vehicles.get(sysid);
    if (!v || v.lat === null) continue;
    const [x, y] = pts[pts.length - 1];
    const g = el("g", { class: "uav", "data-sysid": sysid, "data-x": x.toFixed(1), "data-y": y.toFixed(1) }, layer);
    el("circle", { cx: x * sx, cy: H - y * sy, r: 7, fill: v.link_healthy ? color : "#666" }, g);
    const t = el("text", { x: x * sx + 9, y: H - y * sy - 6 }, g);
    t.textContent = sysid;
  }
}

function renderMission() {
  const m = state.mission;
  const pill = $("mission-state");
  if (!m) { pill.textContent = "no mission"; pill.dataset.state = "none"; $("abort").disabled = true; return; }
  pill.textContent = m.reason && m.reason !== m.state ? `${m.state} — ${m.reason}` : m.state;
  pill.dataset.state = m.state;
  $("abort").disabled = !["planned", "uploading", "flying"].includes(m.state);
  $("m-id").textContent = `${m.id} (${m.planner}, plan v${m.plan_version})`;
  $("m-sat").textContent = (100 * m.demand_satisfaction).toFixed(1) + " %";
  $("m-cov").textContent = (100 * m.coverage).toFixed(1) + " %";
  $("m-energy").textContent = `${(m.energy_strategic_j / 1000).toFixed(1)} / ${(m.energy_non_strategic_j / 1000).toFixed(1)} kJ`;
  $("m-replans").textContent = `${m.replans} / ${m.uploads}`;
}

function renderVehicles() {
  const body = $("vehicles").querySelector("tbody");
  body.replaceChildren();
  for (const v of [...state.vehicles.values()].sort((a, b) => a.sysid - b.sysid)) {
    const tr = document.createElement("tr");
    tr.dataset.sysid = v.sysid;
    const cells = [v.sysid, v.cell ? v.cell.join(",") : "–", v.relative_alt_m !== null ? v.relative_alt_m.toFixed(0) : "–",
      v.battery_fraction !== null ? (100 * v.battery_fraction).toFixed(0) + " %" : "–", v.mode + (v.armed ? " (armed)" : ""),
      v.link_healthy ? "ok" : "lost"];
    for (const c of cells) { const td = document.createElement("td"); td.textContent = c; tr.appendChild(td); }
    body.appendChild(tr);
  }
}

function addEvent(e) {
  if (state.events.some((x) => x.id === e.id)) return;
  state.events.push(e);
  const li = document.createElement("li");
  li.dataset.kind = e.kind;
  const time = new Date(e.at).toLocaleTimeString();
  li.innerHTML = `<span class="kind"></span> <span class="who"></span> <span class="why"></span> <small></small>`;
  li.querySelector(".kind").textContent = e.kind;
  li.querySelector(".who").textContent = e.sysid ? `#${e.sysid}` : "";
  li.querySelector(".why").textContent = e.reason;
  li.querySelector("small").textContent = time;
  $("events").prepend(li);
  while ($("events").children.length > 200) $("events").lastChild.remove();
}

// ---- data -------------------------------------------------------------------------------
function setAreaFromMission(m) {
  state.area = { lat: m.origin.lat, lon: m.origin.lon, width_m: m.width_m, height_m: m.height_m, rows: m.grid[0], cols: m.grid[1], strategic: m.strategic };
}

let refreshing = null, refreshAgain = false;
function refreshMission() {  // at most one request in flight; a request during it runs once after
  if (refreshing) { refreshAgain = true; return refreshing; }
  refreshing = doRefreshMission().finally(() => {
    refreshing = null;
    if (refreshAgain) { refreshAgain = false; setTimeout(refreshMission, 250); }
  });
  return refreshing;
}

async function doRefreshMission() {
  try {
    const list = await api("GET", "/missions?limit=1");
    if (list.data.length) {
      const m = await api("GET", `/missions/${list.data[0].id}`);
      if (!state.mission || state.mission.id !== m.id) { $("events").replaceChildren(); state.events = []; }
      state.mission = m;
      setAreaFromMission(m);
      for (const e of m.events) addEvent(e);
    }
    renderMission();
    draw();
  } catch (err) { showError(String(err.message || err)); }
}

function onVehicles(list) {
  for (const v of list) {
    state.vehicles.set(v.sysid, v);
    if (!state.area || v.lat === null || v.lon === null) continue;
    const p = toLocal(v.lat, v.lon, state.area);
    const pts = state.tracks.get(v.sysid) || [];
    const last = pts[pts.length - 1];
    if (!last || Math.hypot(last[0] - p[0], last[1] - p[1]) > 0.5) pts.push(p);
    if (pts.length > 600) pts.shift();
    state.tracks.set(v.sysid, pts);
  }
  renderVehicles();
  draw();
}

function connect() {
  const proto = location.protocol === "https:" ? "wss:" : "ws:";
  const ws = new WebSocket(`${proto}//${location.host}/ws`);
  state.ws = ws;
  ws.onopen = () => { $("link").textContent = "live"; };
  ws.onclose = () => { $("link").textContent = "reconnecting…"; setTimeout(connect, 1000); };
  ws.onmessage = (msg) => {
    const d = JSON.parse(msg.data);
    state.frames += 1;
    if (d.type === "telemetry" || d.type === "hello") onVehicles(d.vehicles);
    else if (d.type === "event") { addEvent(d.event); if (d.event.mission_id) refreshMission(); }
    else if (d.type === "mission" || d.type === "progress") refreshMission();
  };
}

async function init() {
  try {
    const h = await api("GET", "/health");
    $("link").textContent = `link ${h.link}, ${h.vehicles} vehicle(s)`;
    for (const p of h.planners) {
      const o = document.createElement("option"); o.value = o.textContent = p; if (p === h.planner) o.selected = true; $("planner").appendChild(o);
    }
    if (h.home) state.area = { lat: h.home.lat, lon: h.home.lon, width_m: 440, height_m: 440, rows: 5, cols: 5, strategic: [] };
  } catch (err) { showError(String(err.message || err)); }
  await refreshMission();
  connect();
  setInterval(refreshMission, 2000);
}

$("start").addEventListener("click", async () => {
  showError("");
  try {
    state.tracks.clear();
    const m = await api("POST", "/missions", { planner: $("planner").value, name: "from the dashboard" });
    state.mission = m; setAreaFromMission(m); renderMission(); draw();
  } catch (err) { showError("start: " + (err.message || err)); }
});

$("abort").addEventListener("click", async () => {
  if (!state.mission) return;
  showError("");
  try { state.mission = await api("POST", `/missions/${state.mission.id}/abort`); renderMission(); }
  catch (err) { showError("abort: " + (err.message || err)); }
});

init();
