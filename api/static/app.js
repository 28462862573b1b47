// swarmplan dashboard: plain JavaScript and the vendored Leaflet, no build step, no CDN.
// The map is in true coordinates (WGS84 on Web Mercator); tiles only when the service has
// SWARMPLAN_TILES_URL, else a plain background with a scale bar and the cursor's coordinates.
// Live data: the /ws WebSocket (telemetry, events, progress); missions from /missions; a plan is
// previewed with POST /missions/preview before it flies.
"use strict";

const $ = (id) => document.getElementById(id);
const COLORS = ["#4cd787", "#3fb6ff", "#ffb547", "#ff7ad9", "#b48cff", "#5ce1e6", "#ff8c5c", "#c6e65c"];
const PAPER_STRATEGIC = [{ cell: [1, 3], demand: 3 }, { cell: [2, 0], demand: 2 }, { cell: [4, 3], demand: 2 }];
const ACTIVE = ["planned", "uploading", "flying"];
const state = {
  config: null,        // GET /dashboard/config
  draft: null,         // the area being planned: {polygon|null, lat, lon, width_m, height_m}
  strategic: PAPER_STRATEGIC.map((s) => ({ ...s })),
  preview: null,       // the last POST /missions/preview answer (for the current draft)
  view: "draft",       // "draft": the plan being made; "mission": the latest mission
  mission: null,       // the latest mission (MissionPublic)
  missionPolygons: {}, // mission id -> the polygon ring it was started with
  plan: null,          // GET /missions/{id}/plan of the latest mission
  missionGeo: null,    // {mission_id, version, geojson}: GET /missions/{id}/export?format=geojson
  vehicles: new Map(), // sysid -> vehicle (from /ws)
  tracks: new Map(),   // sysid -> [[lat, lon], ...] flown
  events: [],
  drawing: null,       // [[lat, lon], ...] while the area is being drawn
  edited: false,       // the operator changed the draft since the page loaded
  ws: null,
  frames: 0,
};
window.swarmplan = state; // for the browser tests and for curious operators

// ---- API key: from the URL fragment (#key=...) or localStorage ----------------------------
(function initKey() {
  const m = location.hash.match(/key=([^&]+)/);
  if (m) { localStorage.setItem("swarmplan.key", decodeURIComponent(m[1])); history.replaceState(null, "", location.pathname); }
  $("api-key").value = localStorage.getItem("swarmplan.key") || "";
  // reads need the key too (unless SWARMPLAN_PUBLIC_READS): a new key loads the page again
  $("api-key").addEventListener("change", (e) => { localStorage.setItem("swarmplan.key", e.target.value.trim()); location.reload(); });
})();

function authHeaders() {
  const k = $("api-key").value.trim();
  return k ? { Authorization: "Bearer " + k } : {};
}

// a browser cannot set Authorization on a WebSocket: the key goes as the subprotocol
// swarmplan.key.<base64url of the key>, beside "swarmplan", which the service picks
function wsProtocols() {
  const k = $("api-key").value.trim();
  if (!k) return ["swarmplan"];
  const b64 = btoa(String.fromCharCode(...new TextEncoder().encode(k))).replace(/\+/g, "-").replace(/\//g, "_").replace(/=+$/, "");
  return ["swarmplan", "swarmplan.key." + b64];
}

function showError(text) { $("error").textContent = text || ""; }
function notice(text) { $("notice").textContent = text || ""; }

async function api(method, path, body) {
  const res = await fetch(path, {
    method,
    headers: { "Content-Type": "application/json", ...authHeaders() },
    body: body === undefined ? undefined : JSON.stringify(body),
  });
  const data = await res.json().catch(() => ({}));
  if (!res.ok) { const e = new Error(data.detail || data.title || res.statusText); e.status = res.status; throw e; }
  return data;
}

// ---- geodesy: WGS84 local tangent plane at the area's south-west corner ------------------
// (the service's own geometry is in its GeoJSON; this draws the grid of a draft and a mission)
function radii(latDeg) {
  const a = 6378137.0, f = 1 / 298.257223563, e2 = f * (2 - f);
  const s = Math.sin(latDeg * Math.PI / 180), w = 1 - e2 * s * s;
  return [a * (1 - e2) / Math.pow(w, 1.5), a / Math.sqrt(w)];
}
function toLocal(lat, lon, o) {
  const [M, N] = radii(o.lat);
  return [((lon - o.lon) * Math.PI / 180) * N * Math.cos(o.lat * Math.PI / 180), ((lat - o.lat) * Math.PI / 180) * M];
}
function toLatLng(x, y, o) {
  const [M, N] = radii(o.lat);
  return [o.lat + (y / M) * 180 / Math.PI, o.lon + (x / (N * Math.cos(o.lat * Math.PI / 180))) * 180 / Math.PI];
}
const METERS_PER_DEG_LAT = 111320.0; // as the service grids a polygon's bounding box

function areaFromRing(ring) { // ring: [[lon, lat], ...] closed
  const lons = ring.map((p) => p[0]), lats = ring.map((p) => p[1]);
  const lon0 = Math.min(...lons), lon1 = Math.max(...lons), lat0 = Math.min(...lats), lat1 = Math.max(...lats);
  const mid = (lat0 + lat1) / 2 * Math.PI / 180;
  return { polygon: ring, lat: lat0, lon: lon0, width_m: (lon1 - lon0) * METERS_PER_DEG_LAT * Math.cos(mid), height_m: (lat1 - lat0) * METERS_PER_DEG_LAT };
}

function inRing(lat, lon, ring) { // ring: [[lon, lat], ...]; even-odd rule
  let inside = false;
  for (let i = 0, j = ring.length - 1; i < ring.length; j = i++) {
    const [xi, yi] = ring[i], [xj, yj] = ring[j];
    if ((yi > lat) !== (yj > lat) && lon < ((xj - xi) * (lat - yi)) / (yj - yi) + xi) inside = !inside;
  }
  return inside;
}

function grid() { // the grid being shown: {lat, lon, width_m, height_m, rows, cols}
  if (state.view === "mission" && state.mission) {
    const m = state.mission;
    return { lat: m.origin.lat, lon: m.origin.lon, width_m: m.width_m, height_m: m.height_m, rows: m.grid[0], cols: m.grid[1] };
  }
  const d = state.draft;
  return { lat: d.lat, lon: d.lon, width_m: d.width_m, height_m: d.height_m, rows: rowsCols()[0], cols: rowsCols()[1] };
}
function rowsCols() {
  const clamp = (v) => Math.max(1, Math.min(64, Math.round(Number(v) || 1)));
  return [clamp($("rows").value), clamp($("cols").value)];
}
function cellRing(g, r, c) { // [[lat, lon] x4] SW, SE, NE, NW
  const cw = g.width_m / g.cols, ch = g.height_m / g.rows;
  const x0 = c * cw, y0 = (g.rows - r - 1) * ch;
  return [[x0, y0], [x0 + cw, y0], [x0 + cw, y0 + ch], [x0, y0 + ch]].map(([x, y]) => toLatLng(x, y, g));
}
function cellCentre(g, r, c) {
  const cw = g.width_m / g.cols, ch = g.height_m / g.rows;
  return toLatLng((c + 0.5) * cw, (g.rows - r - 0.5) * ch, g);
}

// ---- the map ----------------------------------------------------------------------------
const map = L.map("map", { zoomSnap: 0.25, zoomControl: true, attributionControl: true, preferCanvas: false, maxZoom: 22 });
const layers = {
  area: L.layerGroup().addTo(map),
  cells: L.layerGroup().addTo(map),
  labels: L.layerGroup().addTo(map),
  routes: L.layerGroup().addTo(map),
  tracks: L.layerGroup().addTo(map),
  vehicles: L.layerGroup().addTo(map),
  drawing: L.layerGroup().addTo(map),
};
const markers = new Map(); // sysid -> L.marker
let drawnKey = ""; // what drawMissionIfChanged last drew
const trackLines = new Map(); // sysid -> L.polyline
L.control.scale({ imperial: false, maxWidth: 160 }).addTo(map);
const CursorControl = L.Control.extend({
  options: { position: "bottomright" },
  onAdd() { const d = L.DomUtil.create("div", "cursor-coords"); d.id = "cursor"; d.textContent = "–"; return d; },
});
new CursorControl().addTo(map);
map.on("mousemove", (e) => { $("cursor").textContent = `${e.latlng.lat.toFixed(6)}, ${e.latlng.lng.toFixed(6)}`; });
map.on("mouseout", () => { $("cursor").textContent = "–"; });
map.attributionControl.setPrefix('<a href="https://leafletjs.com">Leaflet</a>');

function setTiles(url) {
  if (url) {
    let host = url;
    try { host = new URL(url.replace(/\{[a-z]\}/g, "0"), location.href).host || "this server"; } catch (_) { /* a path */ }
    L.tileLayer(url, { maxZoom: 22, maxNativeZoom: 19, attribution: `tiles: ${host}` }).addTo(map);
    $("map").classList.remove("no-tiles");
  } else {
    $("map").classList.add("no-tiles"); // offline: a plain background, the scale bar and coordinates
  }
}

function tagPath(layer, attrs) { // data-* attributes on a vector layer's SVG path (tests, styling)
  const el = layer.getElement && layer.getElement();
  if (!el) return;
  for (const [k, v] of Object.entries(attrs)) el.setAttribute(`data-${k}`, v);
}

function fitArea() {
  const g = grid();
  const sw = toLatLng(0, 0, g), ne = toLatLng(g.width_m, g.height_m, g);
  map.fitBounds([sw, ne], { padding: [24, 24], maxZoom: 20 });
}

// ---- drawing the area, the cells, the routes ------------------------------------------
function strategicNow() { // [{cell, demand, remaining?}] of the view
  if (state.view === "mission" && state.mission) return state.mission.strategic;
  return state.strategic;
}

function viewGeoJSON() { // the service's GeoJSON of the view (preview, or the mission's export)
  if (state.view === "draft") return state.preview ? state.preview.geojson : null;
  const g = state.missionGeo;
  return g && state.mission && g.mission_id === state.mission.id ? g.geojson : null;
}

function areaRing() { // [[lat, lon], ...] of the view's area polygon, or null for the grid's rectangle
  let ring = null;
  if (state.view === "mission" && state.mission) {
    const m = state.mission;
    ring = m.area_polygon || state.missionPolygons[m.id] || null;
    if (ring && ring.coordinates) ring = ring.coordinates[0];
  } else if (state.draft.polygon) ring = state.draft.polygon;
  return ring ? ring.map((p) => [p[1], p[0]]) : null;
}

function geometry() { // {area: [[lat, lon]...], polygon: bool, cells: [{r, c, ring, inArea}]}
  const gj = viewGeoJSON();
  const ll = (ring) => ring.map((p) => [p[1], p[0]]);
  if (gj) {
    const out = { area: null, polygon: false, cells: [] };
    for (const f of gj.features) {
      const p = f.properties;
      if (p.kind === "area") { out.area = ll(f.geometry.coordinates[0]); out.polygon = p.source === "polygon"; }
      else if (p.kind === "cell") out.cells.push({ r: p.row, c: p.col, ring: ll(f.geometry.coordinates[0]).slice(0, 4), inArea: p.in_area !== false });
    }
    const ring = areaRing();
    if (!out.polygon && ring) { out.area = ring; out.polygon = true; } // a service that grids the bounding box only
    if (out.area && out.cells.length) return out;
  }
  const g = grid();
  const ring = areaRing();
  const cells = [];
  const poly = state.view === "draft" ? state.draft.polygon : null; // the service cuts the grid the same way
  const mask = state.view === "mission" && state.mission ? state.mission.in_area : null;
  for (let r = 0; r < g.rows; r++) {
    for (let c = 0; c < g.cols; c++) {
      const [lat, lon] = cellCentre(g, r, c);
      const inArea = mask ? mask[r][c] !== false : !poly || inRing(lat, lon, poly);
      cells.push({ r, c, ring: cellRing(g, r, c), inArea });
    }
  }
  return {
    area: ring || [toLatLng(0, 0, g), toLatLng(g.width_m, 0, g), toLatLng(g.width_m, g.height_m, g), toLatLng(0, g.height_m, g)],
    polygon: !!ring, cells,
  };
}

function drawArea() {
  drawnKey = ""; // whatever is drawn now, drawMissionIfChanged draws the mission again
  layers.area.clearLayers(); layers.cells.clearLayers(); layers.labels.clearLayers();
  const geo = geometry();
  const area = L.polygon(geo.area, { className: "area", interactive: false, fill: false }).addTo(layers.area);
  tagPath(area, { kind: geo.polygon ? "polygon" : "rectangle", corners: geo.polygon ? geo.area.length - 1 : 4 });
  const strat = new Map(strategicNow().map((s) => [`${s.cell[0]},${s.cell[1]}`, s]));
  const visits = state.view === "mission" && state.mission ? state.mission.visits : null;
  const maxV = visits ? Math.max(1, ...visits.flat()) : 1;
  for (const cell of geo.cells) {
    const { r, c } = cell;
    const key = `${r},${c}`;
    const v = visits && visits[r] ? visits[r][c] : 0;
    const s = strat.get(key);
    const cls = ["cell"];
    if (s) cls.push("strategic");
    if (!cell.inArea) cls.push("nofly");
    const poly = L.polygon(cell.ring, {
      className: cls.join(" "), weight: s ? 3 : 1, fillOpacity: v ? 0.15 + 0.6 * (v / maxV) : 0.05, fillColor: v ? "#1f6fa8" : "#9fb3c8",
    }).addTo(layers.cells);
    tagPath(poly, { cell: key, visits: v, strategic: s ? s.demand : 0, inArea: cell.inArea ? 1 : 0 });
    poly.on("click", () => onCellClick(r, c));
    if (s) {
      const left = s.remaining !== undefined ? s.remaining : s.demand;
      const centre = L.polygon(cell.ring).getBounds().getCenter();
      L.marker(centre, {
        interactive: false, keyboard: false,
        icon: L.divIcon({ className: "demand-label", html: `<span data-strategic="${key}" data-left="${left}">${left}/${s.demand}</span>`, iconSize: [56, 18], iconAnchor: [28, 9] }),
      }).addTo(layers.labels);
    }
  }
  drawRoutes();
}

function routesNow() { // [{sysid, latlngs}] of the view
  const out = [];
  const gj = viewGeoJSON();
  const fromGeo = gj ? gj.features.filter((f) => f.properties.kind === "route") : [];
  if (fromGeo.length || state.view === "draft") {
    for (const f of fromGeo) {
      const coords = f.geometry.type === "LineString" ? f.geometry.coordinates : [f.geometry.coordinates];
      out.push({ sysid: f.properties.sysid, latlngs: coords.map((p) => [p[1], p[0]]) });
    }
    return out;
  }
  const p = state.plan;
  if (!p || !state.mission || p.mission_id !== state.mission.id) return out;
  const g = grid();
  const bySlot = new Map(p.plan.uavs.map((u) => [u.id, u.cells]));
  for (const [sysid, slot] of Object.entries(p.roster)) {
    const cells = bySlot.get(slot) || [];
    out.push({ sysid: Number(sysid), latlngs: cells.map(([r, c]) => cellCentre(g, r, c)) });
  }
  return out;
}

function drawRoutes() {
  layers.routes.clearLayers();
  for (const r of routesNow()) {
    if (r.latlngs.length < 2) continue;
    const line = L.polyline(r.latlngs, { className: "route", color: COLORS[(r.sysid - 1) % COLORS.length], weight: 3, dashArray: "6 6", interactive: false }).addTo(layers.routes);
    tagPath(line, { sysid: r.sysid, points: r.latlngs.length });
  }
}

function redraw() { drawArea(); renderStrategicList(); }

// ---- vehicles on the map ------------------------------------------------------------------
function courseOf(pts) { // degrees from north over the last few metres of the flown track
  for (let k = pts.length - 2; k >= 0 && k >= pts.length - 8; k--) {
    const [x, y] = toLocal(pts[pts.length - 1][0], pts[pts.length - 1][1], { lat: pts[k][0], lon: pts[k][1] });
    if (Math.hypot(x, y) > 1.0) return (Math.atan2(x, y) * 180 / Math.PI + 360) % 360;
  }
  return null;
}

function vehicleHtml(v, heading) {
  const color = v.link_healthy ? COLORS[(v.sysid - 1) % COLORS.length] : "#777";
  const rot = heading === null || heading === undefined ? 0 : heading;
  const alt = v.relative_altitude_m !== null && v.relative_altitude_m !== undefined ? `${v.relative_altitude_m.toFixed(0)} m` : "– m";
  const bat = v.battery_fraction !== null && v.battery_fraction !== undefined ? `${(100 * v.battery_fraction).toFixed(0)} %` : "– %";
  return `<div class="uav${v.sysid % 2 ? "" : " below"}" data-sysid="${v.sysid}" data-lat="${v.lat}" data-lon="${v.lon}" data-heading="${heading === null ? "" : heading.toFixed(0)}">`
    + `<svg viewBox="-12 -12 24 24" width="26" height="26"><g transform="rotate(${rot.toFixed(1)})"><path d="M0,-10 L7,8 L0,4 L-7,8 Z" fill="${color}" stroke="#000" stroke-width="1"/></g></svg>`
    + `<span class="tag">#${v.sysid} ${alt} ${bat} ${v.mode}</span></div>`;
}

function drawVehicle(v) {
  if (v.lat === null || v.lon === null || v.lat === undefined) return;
  const pts = state.tracks.get(v.sysid) || [];
  const heading = v.heading_deg !== null && v.heading_deg !== undefined ? v.heading_deg : courseOf(pts);
  const icon = L.divIcon({ className: "uav-icon", html: vehicleHtml(v, heading), iconSize: [26, 26], iconAnchor: [13, 13] });
  let mk = markers.get(v.sysid);
  if (!mk) { mk = L.marker([v.lat, v.lon], { icon, keyboard: false, interactive: false }).addTo(layers.vehicles); markers.set(v.sysid, mk); }
  else { mk.setLatLng([v.lat, v.lon]); mk.setIcon(icon); }
  let line = trackLines.get(v.sysid);
  if (pts.length > 1) {
    if (!line) {
      line = L.polyline(pts, { className: "track", color: COLORS[(v.sysid - 1) % COLORS.length], weight: 2, opacity: 0.8, interactive: false }).addTo(layers.tracks);
      trackLines.set(v.sysid, line);
    } else line.setLatLngs(pts);
    tagPath(line, { sysid: v.sysid, points: pts.length });
  }
}

function clearTracks() { state.tracks.clear(); layers.tracks.clearLayers(); trackLines.clear(); }

function onVehicles(list) {
  for (const v of list) {
    state.vehicles.set(v.sysid, v);
    if (v.lat !== null && v.lon !== null && v.lat !== undefined) {
      const pts = state.tracks.get(v.sysid) || [];
      const last = pts[pts.length - 1];
      const moved = last ? Math.hypot(...toLocal(v.lat, v.lon, { lat: last[0], lon: last[1] })) : Infinity;
      if (moved > 0.5) pts.push([v.lat, v.lon]);
      if (pts.length > 2000) pts.shift();
      state.tracks.set(v.sysid, pts);
    }
    drawVehicle(v);
  }
  renderVehicles();
}

// ---- the side panel ---------------------------------------------------------------------
function renderMission() {
  const m = state.mission;
  const pill = $("mission-state");
  const active = !!m && ACTIVE.includes(m.state);
  $("abort").disabled = !active;
  $("start").disabled = active && m.state !== "planned";
  for (const a of $("m-export").querySelectorAll("a")) {
    if (m) a.href = `/missions/${m.id}/export?format=${a.dataset.format}`; else a.removeAttribute("href");
  }
  if (!m) { pill.textContent = "no mission"; pill.dataset.state = "none"; return; }
  pill.textContent = m.reason && m.reason !== m.state ? `${m.state} — ${m.reason}` : m.state;
  pill.dataset.state = m.state;
  $("m-id").textContent = `${m.id} (${m.planner}, plan v${m.plan_version})`;
  $("m-sat").textContent = (100 * m.demand_satisfaction).toFixed(1) + " %";
  $("m-cov").textContent = (100 * m.coverage).toFixed(1) + " %";
  $("m-energy").textContent = `${(m.energy_strategic_j / 1000).toFixed(1)} / ${(m.energy_non_strategic_j / 1000).toFixed(1)} kJ`;
  $("m-replans").textContent = `${m.replans} / ${m.uploads}`;
  const pr = state.plan && state.plan.mission_id === m.id ? state.plan.plan.predicted : null;
  $("m-predicted").textContent = pr ? `${(pr.energy_j / 1000).toFixed(1)} kJ / ${(100 * pr.demand_satisfaction).toFixed(1)} % / ${(100 * pr.coverage).toFixed(1)} % (plan v${state.plan.version})` : "–";
}

function renderStrategicList() {
  const ul = $("strategic-list");
  ul.replaceChildren();
  const editable = state.view === "draft";
  for (const s of strategicNow()) {
    const li = document.createElement("li");
    li.dataset.cell = `${s.cell[0]},${s.cell[1]}`;
    const name = document.createElement("span");
    name.textContent = `cell [${s.cell[0]}, ${s.cell[1]}]`;
    li.appendChild(name);
    if (editable) {
      const inp = document.createElement("input");
      Object.assign(inp, { type: "number", min: 1, max: 1000, value: s.demand, title: "demand (visits needed)" });
      inp.className = "demand-input";
      inp.addEventListener("change", () => { s.demand = Math.max(1, Math.min(1000, Math.round(Number(inp.value) || 1))); draftChanged(); });
      const rm = document.createElement("button");
      Object.assign(rm, { type: "button", textContent: "×", title: "not strategic" });
      rm.className = "secondary small";
      rm.addEventListener("click", () => { state.strategic = state.strategic.filter((x) => x !== s); draftChanged(); });
      li.append(" demand ", inp, rm);
    } else {
      const t = document.createElement("span");
      t.textContent = ` ${s.remaining !== undefined ? s.remaining : s.demand} of ${s.demand} left`;
      li.appendChild(t);
    }
    ul.appendChild(li);
  }
}

function renderPreview() {
  const p = state.view === "draft" ? state.preview : null;
  $("preview-info").hidden = !p;
  if (!p) return;
  $("p-energy").textContent = `${(p.energy_j / 1000).toFixed(1)} kJ`;
  $("p-sat").textContent = (100 * p.demand_satisfaction).toFixed(1) + " %";
  $("p-cov").textContent = (100 * p.coverage).toFixed(1) + " %";
  $("p-who").textContent = `${p.planner} / ${p.vehicles.join(", ")}${p.on_link.length < p.vehicles.length ? " (not all on the link)" : ""}`;
}

const vehicleRows = new Map(); // sysid -> <tr> (updated in place: buttons stay clickable)
function renderVehicles() {
  const body = $("vehicles").querySelector("tbody");
  for (const v of [...state.vehicles.values()].sort((a, b) => a.sysid - b.sysid)) {
    let tr = vehicleRows.get(v.sysid);
    if (!tr) {
      tr = document.createElement("tr");
      tr.dataset.sysid = v.sysid;
      for (let k = 0; k < 7; k++) tr.appendChild(document.createElement("td"));
      const td = document.createElement("td");
      for (const a of ["rtl", "land", "hold"]) {
        const b = document.createElement("button");
        Object.assign(b, { type: "button", textContent: a.toUpperCase() });
        b.className = "small cmd"; b.dataset.action = a;
        b.addEventListener("click", () => vehicleCommand(v.sysid, a));
        td.appendChild(b);
      }
      tr.appendChild(td);
      const rows = [...body.children];
      const after = rows.find((r) => Number(r.dataset.sysid) > v.sysid);
      body.insertBefore(tr, after || null);
      vehicleRows.set(v.sysid, tr);
    }
    const pts = state.tracks.get(v.sysid) || [];
    const hdg = v.heading_deg !== null && v.heading_deg !== undefined ? v.heading_deg : courseOf(pts);
    const cells = [v.sysid, v.cell ? v.cell.join(",") : "–", v.relative_altitude_m !== null && v.relative_altitude_m !== undefined ? v.relative_altitude_m.toFixed(0) : "–",
      hdg !== null ? (Math.round(hdg) % 360) + "°" : "–",
      v.battery_fraction !== null && v.battery_fraction !== undefined ? (100 * v.battery_fraction).toFixed(0) + " %" : "–", v.mode + (v.armed ? " (armed)" : ""),
      v.link_healthy ? "ok" : "lost"];
    cells.forEach((c, k) => { if (tr.children[k].textContent !== String(c)) tr.children[k].textContent = c; });
    tr.dataset.mode = v.mode;
  }
}

function addEvent(e) {
  if (state.events.some((x) => x.id === e.id)) return;
  state.events.push(e);
  if (state.events.length > 1000) state.events.shift();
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

// ---- confirmation -------------------------------------------------------------------------
function confirmAction(text) {
  const dlg = $("confirm");
  $("confirm-text").textContent = text;
  return new Promise((resolve) => {
    dlg.addEventListener("close", () => resolve(dlg.returnValue === "ok"), { once: true });
    dlg.returnValue = "";
    dlg.showModal();
  });
}

// ---- planning from the page -----------------------------------------------------------------
function defaultDraft() {
  const h = (state.config && state.config.home) || { lat: 25.3, lon: 51.5 };
  return { polygon: null, lat: h.lat, lon: h.lon, width_m: 440, height_m: 440 };
}

function setDraftArea(draft, why) {
  state.draft = draft;
  state.view = "draft";
  const [rows, cols] = rowsCols();
  state.strategic = state.strategic.filter((s) => s.cell[0] < rows && s.cell[1] < cols);
  draftChanged();
  fitArea();
  $("area-info").textContent = `${why}: ${draft.width_m.toFixed(0)} m × ${draft.height_m.toFixed(0)} m from ${draft.lat.toFixed(6)}, ${draft.lon.toFixed(6)} (south-west corner)`;
}

function draftChanged() { // any edit of the plan: the old preview no longer holds
  state.edited = true;
  state.preview = null;
  state.view = "draft";
  renderPreview();
  redraw();
}

function adoptMission() { // plan the next mission from the one on the map: its area, grid and strategic cells
  if (state.view !== "mission" || !state.mission) return;
  const m = state.mission;
  const geo = geometry();
  state.draft = { polygon: geo.polygon ? geo.area.map(([lat, lon]) => [lon, lat]) : null,
    lat: m.origin.lat, lon: m.origin.lon, width_m: m.width_m, height_m: m.height_m };
  const ring = state.draft.polygon;
  if (ring && (ring[0][0] !== ring[ring.length - 1][0] || ring[0][1] !== ring[ring.length - 1][1])) ring.push([...ring[0]]);
  $("rows").value = m.grid[0]; $("cols").value = m.grid[1];
  state.strategic = m.strategic.map((s) => ({ cell: [...s.cell], demand: s.demand }));
  state.view = "draft";
  $("area-info").textContent = `the area of mission ${m.id}: ${m.width_m.toFixed(0)} m × ${m.height_m.toFixed(0)} m`;
}

function onCellClick(r, c) {
  if (state.drawing) return; // the map's click adds a corner
  if (state.view !== "draft") {
    if (state.mission && ACTIVE.includes(state.mission.state)) return; // it is flying: not the plan
    adoptMission();
  }
  const k = state.strategic.findIndex((s) => s.cell[0] === r && s.cell[1] === c);
  const cell = geometry().cells.find((x) => x.r === r && x.c === c);
  if (k < 0 && cell && !cell.inArea) { showError(`cell [${r}, ${c}] is outside the area (no-fly): it cannot be strategic`); return; }
  showError("");
  if (k >= 0) state.strategic.splice(k, 1);
  else state.strategic.push({ cell: [r, c], demand: Math.max(1, Math.min(1000, Math.round(Number($("demand").value) || 1))) });
  draftChanged();
}

function startDrawing() {
  state.drawing = [];
  layers.drawing.clearLayers();
  map.doubleClickZoom.disable();
  $("map").classList.add("drawing");
  $("draw-area").disabled = true;
  $("finish-area").disabled = false;
  notice("click on the map to add the area's corners; Finish (or a click on the first corner) closes it");
}

function redrawDrawing() {
  layers.drawing.clearLayers();
  const pts = state.drawing || [];
  if (pts.length > 1) L.polyline(pts, { className: "drawing-line", dashArray: "4 4", interactive: false }).addTo(layers.drawing);
  pts.forEach((p, k) => {
    const mk = L.circleMarker(p, { radius: 5, className: k === 0 ? "vertex first" : "vertex", bubblingMouseEvents: false }).addTo(layers.drawing);
    if (k === 0) mk.on("click", () => finishDrawing());
  });
}

function finishDrawing() {
  const pts = state.drawing || [];
  if (pts.length < 3) { showError("area: give at least three corners"); return; }
  const ring = pts.map(([lat, lon]) => [lon, lat]);
  ring.push([...ring[0]]);
  stopDrawing();
  setDraftArea(areaFromRing(ring), `drawn area, ${pts.length} corners`);
}

function stopDrawing() {
  state.drawing = null;
  layers.drawing.clearLayers();
  map.doubleClickZoom.enable();
  $("map").classList.remove("drawing");
  $("draw-area").disabled = false;
  $("finish-area").disabled = true;
  notice("");
}

map.on("click", (e) => {
  if (!state.drawing) return;
  state.drawing.push([e.latlng.lat, e.latlng.lng]);
  redrawDrawing();
});

// GeoJSON (Polygon, MultiPolygon, Feature, FeatureCollection) or KML (first Polygon's outer ring)
function ringFromGeoJSON(doc) {
  const geoms = [];
  const walk = (o) => {
    if (!o || typeof o !== "object") return;
    if (o.type === "FeatureCollection") (o.features || []).forEach(walk);
    else if (o.type === "Feature") walk(o.geometry);
    else if (o.type === "GeometryCollection") (o.geometries || []).forEach(walk);
    else if (o.type === "Polygon") geoms.push(o.coordinates[0]);
    else if (o.type === "MultiPolygon") geoms.push(o.coordinates[0][0]);
  };
  walk(doc);
  if (!geoms.length) throw new Error("no Polygon in the GeoJSON");
  return geoms[0].map((p) => [Number(p[0]), Number(p[1])]);
}

function ringFromKML(text) {
  const xml = new DOMParser().parseFromString(text, "application/xml");
  if (xml.getElementsByTagName("parsererror").length) throw new Error("the KML is not well-formed XML");
  const polys = xml.getElementsByTagNameNS("*", "Polygon");
  if (!polys.length) throw new Error("no <Polygon> in the KML");
  const outer = polys[0].getElementsByTagNameNS("*", "outerBoundaryIs")[0] || polys[0];
  const coords = outer.getElementsByTagNameNS("*", "coordinates")[0];
  if (!coords) throw new Error("the KML Polygon has no <coordinates>");
  return coords.textContent.trim().split(/\s+/).map((t) => t.split(",").map(Number)).map((p) => [p[0], p[1]]);
}

function checkRing(ring) {
  for (const [k, p] of ring.entries()) {
    if (!(Number.isFinite(p[0]) && Number.isFinite(p[1]) && Math.abs(p[0]) <= 180 && Math.abs(p[1]) <= 90)) {
      throw new Error(`position ${k} is not [lon, lat]`);
    }
  }
  const last = ring[ring.length - 1];
  if (ring[0][0] !== last[0] || ring[0][1] !== last[1]) ring = [...ring, [...ring[0]]];
  if (ring.length < 4) throw new Error("the polygon needs at least three corners");
  return ring;
}

async function loadAreaFile(file) {
  showError("");
  try {
    const text = await file.text();
    const kml = /\.kml$/i.test(file.name) || text.trimStart().startsWith("<");
    const ring = checkRing(kml ? ringFromKML(text) : ringFromGeoJSON(JSON.parse(text)));
    stopDrawing();
    setDraftArea(areaFromRing(ring), `${file.name}, ${ring.length - 1} corners`);
  } catch (err) { showError(`area file ${file.name}: ${err.message || err}`); }
}

function missionBody(start) {
  const d = state.draft;
  const [rows, cols] = rowsCols();
  const body = {
    name: "from the dashboard",
    grid: { rows, cols },
    strategic: state.strategic.map((s) => ({ cell: s.cell, demand: s.demand })),
    planner: $("planner").value || undefined,
    t_max_s: Number($("t-max").value) || 200,
    start,
  };
  body.area = d.polygon ? { polygon: { type: "Polygon", coordinates: [d.polygon] } }
    : { origin: { lat: d.lat, lon: d.lon }, width_m: d.width_m, height_m: d.height_m };
  const n = Number($("n-vehicles").value);
  if (n > 0) body.n_vehicles = n;
  return body;
}

async function preview() {
  showError("");
  notice("planning the preview…");
  $("preview").disabled = true;
  try {
    if (!(state.mission && ACTIVE.includes(state.mission.state))) adoptMission();
    state.view = "draft";
    state.preview = await api("POST", "/missions/preview", missionBody(false));
    renderPreview();
    redraw();
    notice(`preview: ${state.preview.vehicles.length} routes by ${state.preview.planner} in ${state.preview.plan_s.toFixed(2)} s`);
  } catch (err) { showError("preview: " + (err.message || err)); notice(""); }
  finally { $("preview").disabled = false; }
}

async function startMission() {
  showError("");
  if (!(state.mission && ACTIVE.includes(state.mission.state))) adoptMission();
  const b = missionBody(true);
  const n = b.n_vehicles ? `${b.n_vehicles}` : "every";
  const ok = await confirmAction(`Start the mission? ${n} ${n === 1 ? "vehicle" : "vehicles"} on the link will take off and fly it `
    + `(planner ${b.planner}, ${b.grid.rows}×${b.grid.cols} cells, ${b.strategic.length} strategic).`);
  if (!ok) return;
  try {
    clearTracks();
    notice("");
    const m = await api("POST", "/missions", b);
    if (state.draft.polygon) state.missionPolygons[m.id] = state.draft.polygon;
    state.mission = m; state.view = "mission"; state.plan = null;
    $("events").replaceChildren(); state.events = [];
    renderMission(); renderPreview(); redraw(); refreshPlan();
  } catch (err) { showError("start: " + (err.message || err)); }
}

async function abortMission() {
  const m = state.mission;
  if (!m) return;
  showError("");
  const ok = await confirmAction(`Abort mission ${m.id}? Every vehicle of it returns to launch.`);
  if (!ok) return;
  try { state.mission = await api("POST", `/missions/${m.id}/abort`); renderMission(); redraw(); }
  catch (err) { showError("abort: " + (err.message || err)); }
}

async function vehicleCommand(sysid, action) {
  showError("");
  const what = { rtl: "return to launch", land: "land where it is", hold: "stop and hold its position" }[action];
  const ok = await confirmAction(`Vehicle ${sysid}: ${what}? A vehicle of the flying mission leaves its swarm; the others share its work.`);
  if (!ok) return;
  try {
    const r = await api("POST", `/vehicles/${sysid}/command`, { action });
    notice(`vehicle ${sysid}: ${action} ${r.result}${r.accepted ? "" : " (refused)"}`);
    const tr = vehicleRows.get(sysid);
    if (tr) tr.dataset.lastCommand = `${action}:${r.result}`;
  } catch (err) { showError(`vehicle ${sysid} ${action}: ${err.message || err}`); }
}

// ---- data -------------------------------------------------------------------------------
let refreshing = null, refreshAgain = false, firstLoad = true;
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
      const isNew = !state.mission || state.mission.id !== m.id;
      if (isNew) { $("events").replaceChildren(); state.events = []; }
      const replanned = isNew || !state.plan || state.plan.version !== m.plan_version;
      state.mission = m;
      if (isNew && (ACTIVE.includes(m.state) || firstLoad) && state.view === "draft" && !state.preview && !state.edited) {
        state.view = "mission"; // the latest mission, as the page opens or when one starts elsewhere
      }
      for (const e of m.events) addEvent(e);
      if (replanned) await refreshPlan();
    }
    firstLoad = false;
    renderMission();
    if (state.view === "mission") drawMissionIfChanged(); else renderStrategicList();
  } catch (err) { showError(String(err.message || err)); }
}

function drawMissionIfChanged() { // a 64 x 64 grid is 4096 paths: redraw only what changed
  const m = state.mission;
  const key = JSON.stringify([m.id, m.plan_version, m.visits, m.strategic, !!state.missionGeo, state.view]);
  if (key === drawnKey && layers.cells.getLayers().length) { renderStrategicList(); return; }
  redraw();
  drawnKey = key;
}

async function refreshPlan() { // the mission's plan, and its GeoJSON export (area, cells, routes)
  const m = state.mission;
  if (!m) return;
  try { state.plan = await api("GET", `/missions/${m.id}/plan`); }
  catch (err) { if (err.status !== 404) showError("plan: " + (err.message || err)); }
  try {
    const gj = await api("GET", `/missions/${m.id}/export?format=geojson`);
    state.missionGeo = { mission_id: m.id, version: state.plan ? state.plan.version : null, geojson: gj };
  } catch (err) { state.missionGeo = null; } // a service without the export: the page's own grid
  renderMission();
  if (state.view === "mission") drawArea();
}

function connect() {
  const proto = location.protocol === "https:" ? "wss:" : "ws:";
  const ws = new WebSocket(`${proto}//${location.host}/ws`, wsProtocols());
  state.ws = ws;
  ws.onopen = () => { $("link").textContent = "live"; $("link").dataset.state = "live"; };
  ws.onclose = () => { $("link").textContent = "reconnecting…"; $("link").dataset.state = "down"; setTimeout(connect, 1000); };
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
    state.config = await api("GET", "/dashboard/config");
  } catch (err) { showError("config: " + (err.message || err)); state.config = { tiles_url: null, home: { lat: 25.3, lon: 51.5 }, planners: [], planner: "" }; }
  setTiles(state.config.tiles_url);
  for (const p of state.config.planners) {
    const o = document.createElement("option"); o.value = o.textContent = p; if (p === state.config.planner) o.selected = true; $("planner").appendChild(o);
  }
  state.draft = defaultDraft();
  $("area-info").textContent = `default area: 440 m × 440 m at home (${state.draft.lat}, ${state.draft.lon})`;
  redraw();
  fitArea();
  try {
    const h = await api("GET", "/health");
    $("link").textContent = `link ${h.link}, ${h.vehicles} ${h.vehicles === 1 ? "vehicle" : "vehicles"}`;
  } catch (err) { showError(String(err.message || err)); }
  await refreshMission();
  if (state.view === "mission") fitArea();
  connect();
  setInterval(refreshMission, 2000);
}

$("draw-area").addEventListener("click", startDrawing);
$("finish-area").addEventListener("click", finishDrawing);
$("clear-area").addEventListener("click", () => { stopDrawing(); setDraftArea(defaultDraft(), "default area at home"); });
$("area-file").addEventListener("change", (e) => { const f = e.target.files[0]; if (f) loadAreaFile(f); e.target.value = ""; });
for (const id of ["rows", "cols"]) $(id).addEventListener("change", () => {
  const [rows, cols] = rowsCols();
  state.strategic = state.strategic.filter((s) => s.cell[0] < rows && s.cell[1] < cols);
  draftChanged();
});
for (const id of ["planner", "n-vehicles", "t-max"]) $(id).addEventListener("change", () => { state.preview = null; renderPreview(); if (state.view === "draft") drawRoutes(); });
// exports are reads: a plain link would carry no key, so the file is fetched with it and saved
$("m-export").addEventListener("click", async (e) => {
  const a = e.target.closest("a[href]");
  if (!a) return;
  e.preventDefault();
  try {
    const res = await fetch(a.getAttribute("href"), { headers: authHeaders() });
    if (!res.ok) { const d = await res.json().catch(() => ({})); throw new Error(d.detail || res.statusText); }
    const name = (/filename="([^"]+)"/.exec(res.headers.get("Content-Disposition") || "") || [])[1] || "mission";
    const url = URL.createObjectURL(await res.blob());
    const save = document.createElement("a");
    save.href = url; save.download = name; document.body.appendChild(save); save.click(); save.remove();
    setTimeout(() => URL.revokeObjectURL(url), 10_000);
  } catch (err) { showError("export: " + (err.message || err)); }
});
$("preview").addEventListener("click", preview);
$("start").addEventListener("click", startMission);
$("abort").addEventListener("click", abortMission);
document.addEventListener("keydown", (e) => { if (e.key === "Escape" && state.drawing) stopDrawing(); });

init();
