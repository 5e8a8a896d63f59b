// The map: offline DEM hillshade base, optional tiles, mines by state with their names,
// zones, cameras filled by the age of their newest frame and ringed by their health (green,
// amber, red: static/js/camhealth.js) with a wedge for their view direction and their live
// footprint, recent located detections, site tracks (static/js/sitetracks.js), open alarms (clustered
// where they pile up), a legend and a scale bar. A click on an alarm opens its detail, on a
// camera (marker or side-panel entry) the camera view.
import * as L from "/static/vendor/leaflet/leaflet-src.esm.js";
import { markerClusterGroup } from "/static/vendor/leaflet.markercluster/markercluster.js";
import { api } from "./api.js";
import { el, htmlText, when, whenShort } from "./dom.js";
import { ellipse, wedge } from "./geo.js";
import { t } from "./i18n.js";
import { colour, hasRelationColour, relationColour } from "./palette.js";
import { className, label, terms } from "./vocab.js";
import { STATES, healthOf, healthSummary, onHealth, reasonsText, startHealth, stateText } from "./camhealth.js";
import { initDrape } from "./drape.js";
import { implausible, reasonText } from "./physics.js";
import { initSiteTracks } from "./sitetracks.js";
import { elevationNote, elevationText } from "./elevation.js";
import { volumesButton } from "./volumes.js";

let map;
let state; // the app's shared state: show(tab), openDetail(id), cameras, mines
const layers = {};
const cameraViews = new Map(); // camera id -> { key, shapes: [footprint, wedge] }
const alarmMarkers = new Map(); // open alarm id -> { marker, mineId }
const mineShapes = new Map(); // mine id -> { layer, mine }
const RECENT_MIN = 60; // detections of the last hour are drawn
const cameraMarks = new Map(); // camera id -> { marker, camera, lastFrameAt (ms or null) }
// a camera's health by the age of its newest frame: online under 2 min, stale under 10 min,
// offline after that or with no frame at all
const HEALTH = [["online", 2 * 60000], ["stale", 10 * 60000]];
const HEALTH_STATES = ["online", "stale", "offline"];
const healthLabel = (h) => t(`map.health.${h}`);
const HEALTH_EVERY_MS = 1000; // ages are re-judged (and the shown age ticks) this often; frames update them live too

function mineStyle(m, openMines) {
  if (openMines.has(m.id)) return { color: colour("mine-alarm"), weight: 3, fillOpacity: 0.25 };
  if (!m.licence_valid_today) return { color: colour("mine-expired"), weight: 2, dashArray: "6 4", fillOpacity: 0.1 };
  return { color: colour("mine-valid"), weight: 2, fillOpacity: 0.15 };
}

// the key to the detection colours (every relation of the vocabulary that has a colour) and
// to the camera health colours; folded away on a phone-sized screen, a tap opens it
function legend() {
  const box = el("details", { class: "map-legend", id: "map-legend" },
    el("summary", {}, t("map.legend")), el("strong", {}, t("map.detections")));
  box.open = !matchMedia("(max-width: 700px)").matches;
  for (const r of terms("relations").filter((x) => hasRelationColour(x.value))) {
    box.append(el("div", { "data-relation": r.value },
      el("span", { class: "sw", style: `background:${relationColour(r.value)}` }), r.label));
  }
  box.append(el("strong", {}, t("map.cameras")));
  for (const h of HEALTH_STATES) {
    box.append(el("div", { "data-health": h },
      el("span", { class: "sw cam", style: `background:${colour(`cam-${h}`)}` }), healthText(h)));
  }
  // the ring: the server's judgement of the camera (picture, pose, frames)
  box.append(el("strong", {}, t("camhealth.legend")));
  for (const s of STATES) {
    box.append(el("div", { "data-state": s },
      el("span", { class: "sw ring", style: `border-color:${colour(`cam-health-${s}`)}` }), t(`camhealth.legend_${s}`)));
  }
  const control = L.control({ position: "bottomleft" });
  control.onAdd = () => { L.DomEvent.disableClickPropagation(box); return box; };
  return control;
}

function healthText(h) {
  return t(`map.health_key.${h}`);
}

export async function initMap(appState) {
  state = appState;
  // a maxZoom of its own (the clustering needs one; the tile layers go to 19)
  map = L.map("map", { preferCanvas: false, maxZoom: 19 }).setView([0, 0], 2);
  const base = {};
  const dems = (await api("/dems")).items;
  let offline = null; // the first DEM's hillshade
  for (const d of dems) {
    const [w, s, e, n] = d.bounds_wgs84;
    if (d.base_dem_id) continue; // a survey patch of a base DEM: not a base map of its own
    const shade = htmlText(t("map.hillshade", { name: d.name })); // the switcher takes HTML
    base[shade] = L.imageOverlay(`/api/v1/dems/${d.id}/hillshade.png`, [[s, w], [n, e]], { pane: "tilePane" }); // a base map: under the draped frames
    offline ??= base[shade];
  }
  const cfg = await api("/auth/ui-config");
  for (const tl of cfg.tile_layers) {
    base[htmlText(tl.name)] = L.tileLayer(tl.url, { maxZoom: 19, attribution: tl.attribution });
  }
  // the offline hillshade is the default; tile layers (they need the internet) only on request
  if (offline) offline.addTo(map);
  // mine labels above the shapes but under the markers, so they never hide an alarm
  map.createPane("mine-labels").style.zIndex = 450;
  for (const k of ["mines", "zones", "footprints", "cameras", "detections", "sitetracks", "picked", "edit"]) {
    layers[k] = L.layerGroup().addTo(map);
  }
  // open alarms of one spot (the flood of one machine's excursions) merge into a counted
  // cluster; a click zooms in, and at the deepest zoom spreads them out to be clicked
  layers.alarms = markerClusterGroup({
    // no animation: while it runs the plugin marks the whole map pane, and every marker
    // (the editor's vertex handles too) would slide for 0.3 s after each zoom
    animate: false,
    maxClusterRadius: 40, showCoverageOnHover: false, spiderfyOnMaxZoom: true,
    spiderLegPolylineOptions: { weight: 1.5, color: colour("ink"), opacity: 0.6 },
    iconCreateFunction: (cluster) => {
      const n = cluster.getChildCount();
      return L.divIcon({ className: "alarm-cluster", iconSize: [34, 34],
        html: el("div", { "data-count": n, title: t("map.cluster", { n }) }, el("span", {}, n)) });
    },
  }).addTo(map);
  const switcher = L.control.layers(base, Object.fromEntries(["mines", "zones", "cameras", "footprints", "detections", "sitetracks", "alarms"]
    .map((k) => [t(`map.layer.${k}`), layers[k]]))).addTo(map);
  legend().addTo(map);
  map.on("zoomend", declutter);
  L.control.scale({ metric: true, imperial: false, position: "bottomright", maxWidth: 160 }).addTo(map);
  setInterval(judgeCameras, HEALTH_EVERY_MS);
  onHealth(() => { for (const entry of cameraMarks.values()) paintCamera(entry); });
  await refreshMap(state);
  startHealth(); // every 60 s and after each camera check
  await initSiteTracks(map, layers.sitetracks, state); // machines across cameras (static/js/sitetracks.js)
  const shown = [...layers.mines.getLayers(), ...layers.cameras.getLayers()];
  if (shown.length) map.fitBounds(L.featureGroup(shown).getBounds().pad(0.2));
  initDrape(map, switcher, state); // the cameras' frames on the terrain (static/js/drape.js)
}

export async function refreshMap() {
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
  cameraMarks.clear();
  alarmMarkers.clear();
  const list = document.getElementById("mine-list");
  list.replaceChildren();
  for (const m of mines.items) {
    // the mine's name on its licence, always shown (text nodes: a name is never markup)
    const g = L.geoJSON(m.licensed_area, {
      style: mineStyle(m, openMines),
      onEachFeature: (_f, shape) => shape.bindTooltip(
        el("span", { "data-mine": m.id }, el("strong", {}, m.name), " ", el("small", {}, m.licence_no),
          ...elevationLine(m)),
        { permanent: true, direction: "center", className: "mine-label", interactive: false, pane: "mine-labels" }),
    });
    g.addTo(layers.mines);
    mineShapes.set(m.id, { layer: g, mine: m });
    const state_ = openMines.has(m.id) ? t("map.open_alarm") : m.licence_valid_today ? "" : t("map.licence_expired");
    list.append(el("li", { "data-mine": m.id, onclick: () => map.fitBounds(g.getBounds().pad(0.3)) },
      m.name, " ", el("small", {}, m.licence_no), state_ ? el("small", { class: "warn" }, ` ${state_}`) : "",
      ...elevationLine(m), ...volumesButton(m, map)));
  }
  for (const z of zones.items) {
    L.geoJSON(z.area, { style: { color: colour("zone"), weight: 2, fillOpacity: 0.15 } })
      .bindTooltip(() => el("span", {}, z.name)).addTo(layers.zones);
  }
  const clist = document.getElementById("camera-list");
  clist.replaceChildren();
  await Promise.all(cams.items.map((c) => drawCamera(c, clist)));
  for (const a of alarms.items) addAlarmMarker(a);
  declutter();
  await refreshDetections();
}

// a licence's elevation limits under its name (issue 19), when it has any (a text node)
function elevationLine(m) {
  const text = elevationText(m);
  return text ? [el("br"), el("small", { class: "mine-elev", "data-elevation": m.id, title: elevationNote(m) || null }, text)] : [];
}

// the camera tab with this camera, as if chosen there
function openCamera(id) {
  const sel = document.getElementById("cam-select");
  if (![...sel.options].some((o) => o.value === String(id))) {
    sel.append(el("option", { value: id }, state.cameras.get(id)?.name ?? `#${id}`));
  }
  sel.value = String(id);
  state.show("camera");
}

function ageHealth(lastFrameAt) {
  if (lastFrameAt == null) return "offline";
  const age = Date.now() - lastFrameAt;
  return HEALTH.find(([, limit]) => age < limit)?.[0] ?? "offline";
}

function ageText(lastFrameAt) {
  if (lastFrameAt == null) return t("map.no_frame");
  const s = Math.max(0, Math.round((Date.now() - lastFrameAt) / 1000));
  if (s < 120) return t("map.age_s", { n: s });
  if (s < 7200) return t("map.age_min", { n: Math.round(s / 60) });
  return t("map.age_h", { n: Math.round(s / 3600) });
}

// colour a camera's marker and list entry by the age of its newest frame
function judgeCamera(entry) {
  const h = ageHealth(entry.lastFrameAt);
  if (entry.health !== h) {
    entry.health = h;
    entry.marker.setStyle({ fillColor: colour(`cam-${h}`) });
  }
  entry.marker.getElement()?.setAttribute("data-health", h);
  const li = document.querySelector(`#camera-list li[data-camera="${entry.camera.id}"]`);
  if (li) {
    li.dataset.health = h;
    li.title = t("map.camera_health", { health: healthLabel(h), age: ageText(entry.lastFrameAt) })
      + (entry.lastFrameAt == null ? "" : ` (${when(new Date(entry.lastFrameAt))})`);
    const dot = li.querySelector(".cam-dot");
    if (dot) dot.style.background = colour(`cam-${h}`);
    const age = li.querySelector(".age");
    const text = ` ${t("map.camera_health", { health: healthLabel(h), age: ageText(entry.lastFrameAt) })}`; // shown: a phone has no hover
    if (age && age.textContent !== text) age.textContent = text;
  }
}

// ring a camera's marker and badge its list entry with its health (green, amber, red) and
// the reasons (shown: a phone has no hover)
function paintCamera(entry) {
  const h = healthOf(entry.camera.id);
  const s = STATES.includes(h?.state) ? h.state : null;
  if (entry.state !== s) {
    entry.state = s;
    entry.marker.setStyle({ color: s ? colour(`cam-health-${s}`) : colour("camera") });
  }
  const path = entry.marker.getElement();
  if (path) { if (s) path.setAttribute("data-state", s); else path.removeAttribute("data-state"); }
  const li = document.querySelector(`#camera-list li[data-camera="${entry.camera.id}"]`);
  if (!li) return;
  if (s) li.dataset.state = s; else delete li.dataset.state;
  const badge = li.querySelector(".cam-state");
  badge.hidden = !s;
  badge.className = `cam-state${s ? ` cam-state-${s}` : ""}`;
  badge.textContent = s ? stateText(s) : "";
  badge.title = healthSummary(h);
  const why = li.querySelector(".cam-reasons");
  why.textContent = s && s !== "green" ? reasonsText(h) : "";
}

function judgeCameras() {
  for (const entry of cameraMarks.values()) judgeCamera(entry);
}

// a new frame of a camera (live event): its health follows at once
export function noteFrame(f) {
  const entry = cameraMarks.get(f.camera_id);
  const at = Date.parse(f.captured_at);
  if (!entry || Number.isNaN(at)) return;
  if (entry.lastFrameAt == null || at > entry.lastFrameAt) entry.lastFrameAt = at;
  judgeCamera(entry);
}

async function drawCamera(c, clist) {
  // the blue ring says camera, the fill its health
  const entry = { camera: c, lastFrameAt: null };
  entry.marker = L.circleMarker([c.latitude, c.longitude], {
    radius: 8, weight: 3, color: colour("camera"), fillColor: colour("cam-offline"), fillOpacity: 0.95,
    className: "camera-marker",
  }).bindTooltip(() => el("span", {}, t("map.camera_tip", { name: c.name, health: healthLabel(ageHealth(entry.lastFrameAt)), age: ageText(entry.lastFrameAt) }),
    el("br"), healthSummary(healthOf(c.id))))
    .on("click", () => openCamera(c.id))
    .on("add", () => { judgeCamera(entry); paintCamera(entry); }); // the layer switch makes a new element
  cameraMarks.set(c.id, entry);
  entry.marker.addTo(layers.cameras);
  clist.append(el("li", { "data-camera": c.id, tabindex: 0, role: "button", onclick: () => openCamera(c.id),
    onkeydown: (e) => { if (e.key === "Enter" || e.key === " ") { e.preventDefault(); openCamera(c.id); } } },
  el("span", { class: "cam-dot" }), c.name, el("span", { class: "cam-state", hidden: "" }),
  el("small", { class: "muted age" }), el("small", { class: "muted view" }), el("small", { class: "cam-reasons" })));
  judgeCamera(entry);
  paintCamera(entry);
  let f;
  try {
    if (!c.last_activity_at) throw new Error("never sent anything");
    f = await api(`/cameras/${c.id}/frames/latest`);
  } catch {
    clist.querySelector(`li[data-camera="${c.id}"] .view`).textContent = ""; // its age says "no frame yet"
    return;
  }
  noteFrame(f);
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
        .bindTooltip(() => el("span", {}, t("map.looking", { name: c.name, az: Math.round(p.azimuth_deg), fov: p.hfov_deg.toFixed(1) })))
        .addTo(layers.cameras),
    ];
    cameraMarks.get(c.id)?.marker.bringToFront(); // the camera stays clickable over its wedge
    if (out) out.textContent = ` ${Math.round(p.azimuth_deg)}°`;
  } catch (e) {
    if (out) out.textContent = ` ${t("common.error_prefix")} ${e.message}`;
  }
}

export async function refreshDetections() {
  // located detections of the last hour, coloured by their relation to the licences
  const since = new Date(Date.now() - RECENT_MIN * 60000).toISOString();
  const dets = (await api(`/detections?${new URLSearchParams({ since, limit: 500 })}`)).items;
  layers.detections.clearLayers();
  for (const d of dets) {
    if (d.latitude == null) continue;
    // an implausible detection (physics, issue 21: no alarm) greyed, its verdict in the tip
    const grey = implausible(d);
    L.circleMarker([d.latitude, d.longitude], {
      radius: 4, weight: 1, color: colour("detection-outline"),
      fillColor: grey ? colour("implausible") : relationColour(d.relation),
      fillOpacity: grey ? 0.45 : 0.9, dashArray: grey ? "2 2" : null,
      className: grey ? "det-marker det-implausible" : "det-marker",
    }).bindTooltip(() => el("span", { title: when(d.captured_at) },
      t("map.detection_tip", { cls: className(d.class), relation: label(d.relation), at: whenShort(d.captured_at) }),
      grey ? ` \u00b7 ${reasonText(d)}` : ""))
      .addTo(layers.detections);
  }
}

// mine labels that would overlap one already shown are hidden (a mine with an open alarm
// is labelled first); they come back as the map zooms in
function declutter() {
  const open = new Set([...alarmMarkers.values()].map((x) => x.mineId));
  const order = [...mineShapes.values()].sort((a, b) => open.has(b.mine.id) - open.has(a.mine.id));
  const shown = [];
  for (const { layer } of order) {
    for (const shape of layer.getLayers()) {
      const tip = shape.getTooltip()?.getElement();
      if (!tip) continue;
      tip.classList.remove("mine-label-crowded");
      const r = tip.getBoundingClientRect();
      const hit = shown.some((o) => r.left < o.right && o.left < r.right && r.top < o.bottom && o.top < r.bottom);
      tip.classList.toggle("mine-label-crowded", hit);
      if (!hit) shown.push(r);
    }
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
  const old = alarmMarkers.get(a.id);
  if (old?.marker) layers.alarms.removeLayer(old.marker); // (a clustered marker is not on the map itself)
  alarmMarkers.delete(a.id);
  if (a.status === "open" && a.kind === "camera_fault") {
    // at the camera itself: its red ring says it, a marker would hide the camera
    alarmMarkers.set(a.id, { marker: null, mineId: null });
  } else if (a.status === "open" && a.latitude != null) {
    const icon = L.divIcon({ className: "", html: el("div", { class: "alarm-marker", "data-alarm": a.id }), iconSize: [14, 14] });
    const marker = L.marker([a.latitude, a.longitude], { icon, title: t("map.alarm_title", { id: a.id }) })
      .bindTooltip(() => el("span", {}, t("map.alarm_tip", { id: a.id, kind: label(a.kind) })))
      .on("click", () => state.openDetail(a.id)); // the same detail as the alarm list opens
    layers.alarms.addLayer(marker);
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
