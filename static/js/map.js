// The map: offline DEM hillshade base, optional tiles, mines by state, zones, cameras with
// a wedge for their view direction and their live footprint, recent located detections,
// open alarms.
import * as L from "/static/vendor/leaflet/leaflet-src.esm.js";
import { api } from "./api.js";
import { el } from "./dom.js";
import { ellipse, wedge } from "./geo.js";
import { colour, hasRelationColour, relationColour } from "./palette.js";
import { label, terms } from "./vocab.js";

let map;
const layers = {};
const cameraViews = new Map(); // camera id -> { key, shapes: [footprint, wedge] }
const alarmMarkers = new Map(); // open alarm id -> { marker, mineId }
const mineShapes = new Map(); // mine id -> { layer, mine }
const RECENT_MIN = 60; // detections of the last hour are drawn

function mineStyle(m, openMines) {
  if (openMines.has(m.id)) return { color: colour("mine-alarm"), weight: 3, fillOpacity: 0.25 };
  if (!m.licence_valid_today) return { color: colour("mine-expired"), weight: 2, dashArray: "6 4", fillOpacity: 0.1 };
  return { color: colour("mine-valid"), weight: 2, fillOpacity: 0.15 };
}

// the key to the detection colours: every relation of the vocabulary that has a colour
function legend() {
  const box = el("div", { class: "map-legend", id: "map-legend" }, el("strong", {}, "Detections"));
  for (const t of terms("relations").filter((r) => hasRelationColour(r.value))) {
    box.append(el("div", { "data-relation": t.value },
      el("span", { class: "sw", style: `background:${relationColour(t.value)}` }), t.label));
  }
  const control = L.control({ position: "bottomleft" });
  control.onAdd = () => { L.DomEvent.disableClickPropagation(box); return box; };
  return control;
}

export async function initMap(state) {
  map = L.map("map", { preferCanvas: false }).setView([0, 0], 2);
  const base = {};
  const dems = (await api("/dems")).items;
  for (const d of dems) {
    const [w, s, e, n] = d.bounds_wgs84;
    base[`Hillshade: ${d.name}`] = L.imageOverlay(`/api/v1/dems/${d.id}/hillshade.png`, [[s, w], [n, e]]);
  }
  const cfg = await api("/auth/ui-config");
  for (const t of cfg.tile_layers) {
    base[t.name] = L.tileLayer(t.url, { maxZoom: 19, attribution: t.attribution });
  }
  // the offline hillshade is the default; tile layers (they need the internet) only on request
  const offline = Object.entries(base).find(([name]) => name.startsWith("Hillshade"));
  if (offline) offline[1].addTo(map);
  for (const k of ["mines", "zones", "footprints", "cameras", "detections", "alarms", "picked", "edit"]) {
    layers[k] = L.layerGroup().addTo(map);
  }
  L.control.layers(base, {
    "Licensed areas": layers.mines, "Restricted zones": layers.zones, "Cameras": layers.cameras,
    "Camera footprints": layers.footprints, "Detections, last hour": layers.detections, "Open alarms": layers.alarms,
  }).addTo(map);
  legend().addTo(map);
  await refreshMap(state);
  const shown = [...layers.mines.getLayers(), ...layers.cameras.getLayers()];
  if (shown.length) map.fitBounds(L.featureGroup(shown).getBounds().pad(0.2));
}

export async function refreshMap(state) {
  const [mines, zones, cams, alarms] = await Promise.all([
    api("/mines?limit=500"), api("/restricted-zones?limit=500"), api("/cameras?limit=500"),
    api("/alarms?status=open&limit=500"),
  ]);
  state.mines = new Map(mines.items.map((m) => [m.id, m]));
  state.zones = new Map(zones.items.map((z) => [z.id, z]));
  state.cameras = new Map(cams.items.map((c) => [c.id, c]));
  const openMines = new Set(alarms.items.map((a) => a.mine_id).filter((x) => x));
  for (const k of ["mines", "zones", "cameras", "footprints", "alarms"]) layers[k].clearLayers();
  mineShapes.clear();
  cameraViews.clear();
  alarmMarkers.clear();
  const list = document.getElementById("mine-list");
  list.replaceChildren();
  for (const m of mines.items) {
    const g = L.geoJSON(m.licensed_area, { style: mineStyle(m, openMines) });
    g.bindTooltip(() => el("span", {}, `${m.name} (${m.licence_no})`));
    g.addTo(layers.mines);
    mineShapes.set(m.id, { layer: g, mine: m });
    const state_ = openMines.has(m.id) ? "open alarm" : m.licence_valid_today ? "" : "licence expired";
    list.append(el("li", { "data-mine": m.id, onclick: () => map.fitBounds(g.getBounds().pad(0.3)) },
      m.name, " ", el("small", {}, m.licence_no), state_ ? el("small", { class: "warn" }, ` ${state_}`) : ""));
  }
  for (const z of zones.items) {
    L.geoJSON(z.area, { style: { color: colour("zone"), weight: 2, fillOpacity: 0.15 } })
      .bindTooltip(() => el("span", {}, z.name)).addTo(layers.zones);
  }
  const clist = document.getElementById("camera-list");
  clist.replaceChildren();
  await Promise.all(cams.items.map((c) => drawCamera(c, clist)));
  for (const a of alarms.items) addAlarmMarker(a);
  await refreshDetections();
}

async function drawCamera(c, clist) {
  L.circleMarker([c.latitude, c.longitude], { radius: 7, color: colour("camera"), fillOpacity: 0.9, className: "camera-marker" })
    .bindTooltip(() => el("span", {}, c.name)).addTo(layers.cameras);
  clist.append(el("li", { "data-camera": c.id }, c.name, el("small", { class: "muted view" })));
  let f;
  try {
    if (!c.last_activity_at) throw new Error("never sent anything");
    f = await api(`/cameras/${c.id}/frames/latest`);
  } catch {
    clist.querySelector(`li[data-camera="${c.id}"] .view`).textContent = " no frame yet";
    return;
  }
  await showCameraView(c, f.ptz);
}

// the camera's footprint and view wedge for a PTZ (kept until the PTZ changes)
export async function showCameraView(c, ptz) {
  if (!c) return;
  const key = `${ptz.pan}/${ptz.tilt}/${ptz.zoom}`;
  const known = cameraViews.get(c.id);
  if (known?.key === key) return;
  const entry = { key, shapes: known?.shapes ?? [] };
  cameraViews.set(c.id, entry);
  const out = document.querySelector(`#camera-list li[data-camera="${c.id}"] .view`);
  try {
    const fp = await api(`/cameras/${c.id}/footprint?${new URLSearchParams(ptz)}`);
    if (cameraViews.get(c.id) !== entry) return; // a newer PTZ arrived meanwhile
    for (const s of entry.shapes) s.remove();
    const p = fp.properties;
    entry.shapes = [
      L.geoJSON(fp, { style: { color: colour("camera"), weight: 1, fillOpacity: 0.08 } }).addTo(layers.footprints),
      L.polygon(wedge(c.latitude, c.longitude, p.azimuth_deg, p.hfov_deg, Math.min(c.max_range_m, 1500)),
        { color: colour("camera"), weight: 2, fillOpacity: 0.35, className: "camera-wedge" })
        .bindTooltip(() => el("span", {}, `${c.name}: looking ${Math.round(p.azimuth_deg)}°, ${p.hfov_deg.toFixed(1)}° wide`))
        .addTo(layers.cameras),
    ];
    if (out) out.textContent = ` ${Math.round(p.azimuth_deg)}°`;
  } catch (e) {
    if (out) out.textContent = ` ${e.message}`;
  }
}

export async function refreshDetections() {
  // located detections of the last hour, coloured by their relation to the licences
  const since = new Date(Date.now() - RECENT_MIN * 60000).toISOString();
  const dets = (await api(`/detections?${new URLSearchParams({ since, limit: 500 })}`)).items;
  layers.detections.clearLayers();
  for (const d of dets) {
    if (d.latitude == null) continue;
    L.circleMarker([d.latitude, d.longitude], {
      radius: 4, weight: 1, color: colour("detection-outline"), fillColor: relationColour(d.relation),
      fillOpacity: 0.9, className: "det-marker",
    }).bindTooltip(() => el("span", {}, `${d.class} ${label(d.relation)} ${new Date(d.captured_at).toLocaleTimeString()}`))
      .addTo(layers.detections);
  }
}

function restyle() {
  // mines with an open alarm red, the open-alarm badge
  const open = new Set([...alarmMarkers.values()].map((x) => x.mineId).filter((x) => x));
  for (const { layer, mine } of mineShapes.values()) layer.setStyle(mineStyle(mine, open));
  document.getElementById("open-count").textContent = String(alarmMarkers.size);
}

// an alarm on the map while it is open; gone once acknowledged or resolved
export function showAlarm(a) {
  alarmMarkers.get(a.id)?.marker.remove();
  alarmMarkers.delete(a.id);
  if (a.status === "open" && a.latitude != null) {
    const icon = L.divIcon({ className: "", html: '<div class="alarm-marker"></div>', iconSize: [14, 14] });
    const marker = L.marker([a.latitude, a.longitude], { icon, title: `alarm ${a.id}` })
      .bindTooltip(() => el("span", {}, `alarm ${a.id}: ${label(a.kind)}`)).addTo(layers.alarms);
    alarmMarkers.set(a.id, { marker, mineId: a.mine_id });
  }
  restyle();
}

function addAlarmMarker(a) { showAlarm({ ...a, status: "open" }); }

export function markPoint(lat, lon, u) {
  layers.picked.clearLayers();
  L.circleMarker([lat, lon], { radius: 6, color: colour("picked"), className: "picked-point" }).addTo(layers.picked);
  if (u) L.polygon(ellipse(lat, lon, u), { color: colour("picked"), weight: 1, fillOpacity: 0.15 }).addTo(layers.picked);
}

export function getMap() { return map; }
export function editLayer() { return layers.edit; }
