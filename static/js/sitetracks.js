// Site tracks on the map (issue 19): one machine seen by one or more cameras. Each gets a
// line of its recent path (stretches ending in a fused position solid, single-camera ones
// dashed), a marker at its newest position with its 1-sigma uncertainty circle, and a
// popup with its class, cameras (by name), how the position was found and its sigma.
// Loaded from GET /tracks (and each track's path from GET /tracks/{id}) at start and after
// a resync; a `track.updated` live event adds the new position at once. The popup also
// gives the ground speed (the server's motion filter) and a re-labelling hint (issue 21:
// a truck standing 10 minutes where digging is watched is a suspected excavator), which
// rings the marker in amber and arrives live as `track.hinted`.
import * as L from "/static/vendor/leaflet/leaflet-src.esm.js";
import { api } from "./api.js";
import { el, when } from "./dom.js";
import { has, t } from "./i18n.js";
import { colour } from "./palette.js";
import { className } from "./vocab.js";

const RECENT_MIN = 60; // tracks (and path points) of the last hour are drawn, as detections are
const PATH_MAX = 300; // points of one track's path at most
const TRACKS_MAX = 100; // tracks loaded at start
const SWEEP_MS = 60000; // tracks not seen for RECENT_MIN are taken off this often
const PANE = "site-tracks";
// a speed from fewer sightings of the motion filter is not shown (the server judges speed
// from as many: MIN_SPEED_UPDATES in app/rules/physics.py); sparse paths restart the filter
const SPEED_MIN_UPDATES = 4;

let group; // the map layer of all site tracks
let state; // the app's shared state: cameras (names), openDetail(id)
const shown = new Map(); // site track id -> { info, points, layer }
let loading = null;

const recentSince = () => new Date(Date.now() - RECENT_MIN * 60000).toISOString();
const sourceOf = (s) => (s === "fused" ? "fused" : "single");

function cameraNames(ids) {
  return (ids ?? []).map((id) => state?.cameras?.get(id)?.name ?? `#${id}`).join(t("sitetrack.sep"));
}

function sourceText(source, cameraIds) {
  return source === "fused"
    ? t("sitetrack.source_fused", { n: (cameraIds ?? []).length })
    : t("sitetrack.source_single");
}

// a hint in words (a hint the server learnt after this page: its wire name)
function hintText(hint, known = `sitetrack.hint_${hint}`) {
  return has(`sitetrack.hint_${hint}`) ? t(known) : hint;
}

// the popup: text nodes only (camera names are typed by people)
function popup(id) {
  const entry = shown.get(id);
  const info = entry.info;
  const last = entry.points.at(-1);
  const source = sourceOf(last?.source ?? info.last_source);
  const sigma = last?.sigma_m ?? info.last_sigma_m;
  const height = last?.height_m ?? info.last_height_m;
  const row = (key, ...value) => el("div", { class: "fact", "data-fact": key }, el("dt", {}, t(`sitetrack.${key}`)), el("dd", {}, ...value));
  const alarms = (info.open_alarm_ids ?? []).map((aid) => el("a", {
    href: "#", class: "site-track-alarm", "data-alarm": aid,
    onclick: (e) => { e.preventDefault(); state.openDetail?.(aid); },
  }, `#${aid}`));
  const rows = [
    row("class", className(info.cls)),
    row("cameras", cameraNames(info.camera_ids)),
    row("source", sourceText(source, last?.camera_ids ?? info.camera_ids)),
    row("sigma", sigma == null ? t("sitetrack.none") : t("sitetrack.sigma_m", { n: sigma.toFixed(1) })),
  ];
  if (height != null) rows.push(row("height", t("sitetrack.height_m", { n: height.toFixed(1) })));
  if (info.speed_mps != null && (info.speed_updates ?? 0) >= SPEED_MIN_UPDATES) {
    rows.push(row("speed", t("sitetrack.speed_mps", {
      n: info.speed_mps.toFixed(1), s: (info.speed_sigma_mps ?? 0).toFixed(1),
    })));
  }
  if (info.hint) {
    rows.push(el("div", { class: "fact site-track-hint", "data-fact": "hint", "data-hint": info.hint },
      el("dt", {}, t("sitetrack.hint")),
      el("dd", {}, hintText(info.hint),
        ...(info.hint_since ? [el("br"), el("span", { class: "since" }, t("sitetrack.hint_since", { at: when(info.hint_since) }))] : []))));
  }
  rows.push(row("last_seen", when(last?.captured_at ?? info.last_seen_at)));
  if (alarms.length) rows.push(row("alarms", ...alarms.flatMap((a, k) => (k ? [" ", a] : [a]))));
  return el("div", { class: "site-track-popup", "data-site-track": id },
    el("strong", {}, t("sitetrack.title", { id })), el("dl", { class: "facts" }, ...rows));
}

// Leaflet pans the map to a popup as it opens or changes: not when a live redraw reopens it
// or an answer refreshes it (the supervisor may be dragging the map)
function quietly(pop, fn) {
  const pan = pop.options.autoPan;
  pop.options.autoPan = false;
  try { fn(); } finally { pop.options.autoPan = pan; }
}

// an opened popup: the track's speed, hint and open alarms as the server has them now (live
// events carry positions, not the motion filter's speed); one request at a time per track,
// and one more after it when asked meanwhile; a changed hint redraws the ring
async function refresh(id) {
  const entry = shown.get(id);
  if (!entry) return;
  if (entry.refreshing) { entry.again = true; return; }
  entry.refreshing = true;
  try {
    const info = await api(`/tracks/${id}?limit=1`);
    delete info.points;
    delete info.points_truncated;
    if (shown.get(id) !== entry) return;
    const hintBefore = entry.info.hint ?? null;
    entry.info = { ...entry.info, ...info };
    if ((entry.info.hint ?? null) !== hintBefore) draw(id);
    else if (entry.popup?.isOpen()) quietly(entry.popup, () => entry.popup.update());
  } catch (err) {
    console.warn(`site track ${id} not refreshed: ${err.message}`);
  } finally {
    entry.refreshing = false;
    if (entry.again) { entry.again = false; refresh(id); }
  }
}

function mark(layer, id, extra = {}) {
  layer.on("add", () => {
    const e = layer.getElement?.();
    if (!e) return;
    e.setAttribute("data-site-track", id);
    for (const [k, v] of Object.entries(extra)) e.setAttribute(k, v);
  });
  return layer;
}

// the path as runs of one style: a stretch takes the source of the point it ends at
function runs(points) {
  const out = [];
  for (let k = 1; k < points.length; k++) {
    const s = sourceOf(points[k].source);
    const seg = [points[k - 1], points[k]].map((p) => [p.latitude, p.longitude]);
    const prev = out.at(-1);
    if (prev && prev.source === s) prev.latlngs.push(seg[1]);
    else out.push({ source: s, latlngs: seg });
  }
  return out;
}

function draw(id) {
  const entry = shown.get(id);
  // a popup being read stays open across a live redraw (and is refreshed as it reopens)
  const reading = entry.marker?.isPopupOpen() ?? false;
  entry.marker = null;
  entry.layer.clearLayers();
  const pts = entry.points;
  const last = pts.at(-1);
  const lat = last?.latitude ?? entry.info.last_latitude;
  const lon = last?.longitude ?? entry.info.last_longitude;
  if (lat == null || lon == null) return;
  const source = sourceOf(last?.source ?? entry.info.last_source);
  for (const r of runs(pts)) {
    mark(L.polyline(r.latlngs, {
      color: colour(`site-track-${r.source}`), weight: r.source === "fused" ? 3 : 2,
      dashArray: r.source === "fused" ? null : "5 5", opacity: 0.9, interactive: false, pane: PANE,
      className: `site-track-line site-track-${r.source}`,
    }), id, { "data-source": r.source }).addTo(entry.layer);
  }
  const sigma = last?.sigma_m ?? entry.info.last_sigma_m;
  if (sigma != null && sigma > 0) {
    mark(L.circle([lat, lon], {
      radius: sigma, color: colour(`site-track-${source}`), weight: 1, fillOpacity: 0.12,
      dashArray: source === "fused" ? null : "4 4", interactive: false, pane: PANE, className: "site-track-sigma",
    }), id, { "data-source": source, "data-sigma": sigma.toFixed(2) }).addTo(entry.layer);
  }
  // a ring larger than an alarm's marker, so it still shows around one at the same place
  entry.marker = mark(L.circleMarker([lat, lon], {
    radius: 9, weight: 3, color: colour(`site-track-${source}`), fillColor: colour(`site-track-${source}`),
    fillOpacity: 0.35, dashArray: source === "fused" ? null : "3 3", pane: PANE,
    className: `site-track-marker site-track-marker-${source}`,
  }), id, { "data-source": source, "data-points": pts.length })
    .bindPopup(entry.popup ??= L.popup({ minWidth: 220, maxWidth: 320, className: "site-track-popup-box" })
      .setContent(() => popup(id)))
    .on("popupopen", () => refresh(id))
    .bindTooltip(() => el("span", {}, t("sitetrack.tip", { cls: className(entry.info.cls), id, source: sourceText(source, last?.camera_ids ?? entry.info.camera_ids) }),
      entry.info.hint ? ` · ${hintText(entry.info.hint, "sitetrack.legend_hinted")}` : ""))
    .addTo(entry.layer);
  // a hinted track: an amber ring outside the marker (the popup says why)
  if (entry.info.hint) {
    mark(L.circleMarker([lat, lon], {
      radius: 14, weight: 2, color: colour("site-track-hinted"), fill: false, dashArray: "2 3",
      interactive: false, pane: PANE, className: "site-track-hinted",
    }), id, { "data-hint": entry.info.hint }).addTo(entry.layer);
  }
  if (reading) quietly(entry.popup, () => entry.marker.openPopup());
}

function entryOf(info) {
  let entry = shown.get(info.id);
  if (!entry) {
    entry = { info, points: [], layer: L.layerGroup().addTo(group) };
    shown.set(info.id, entry);
  } else {
    entry.info = { ...entry.info, ...info };
  }
  return entry;
}

// every site track of the last hour with its path (again after a resync)
export async function loadSiteTracks() {
  if (loading) return loading;
  loading = (async () => {
    const since = recentSince();
    const list = (await api(`/tracks?${new URLSearchParams({ since, limit: TRACKS_MAX })}`)).items;
    const details = await Promise.all(list.map((s) =>
      api(`/tracks/${s.id}?${new URLSearchParams({ since, limit: PATH_MAX })}`).catch(() => ({ ...s, points: [] }))));
    const keep = new Set(details.map((d) => d.id));
    for (const [id, entry] of shown) {
      if (!keep.has(id)) { entry.layer.remove(); shown.delete(id); }
    }
    for (const d of details) {
      const { points, ...info } = d;
      const entry = entryOf(info);
      entry.points = points ?? [];
      draw(d.id);
    }
  })().finally(() => { loading = null; });
  return loading;
}

// a new position (live): appended in time order, the track redrawn
export function noteTrackPoint(p) {
  const id = p?.site_track_id;
  if (id == null || p.latitude == null || p.longitude == null) return;
  const entry = entryOf({
    id, cls: p.cls, camera_ids: p.camera_ids,
    ...(shown.has(id) ? {} : { open_alarm_ids: [], last_sigma_m: p.sigma_m, last_source: p.source }),
  });
  const known = new Set([...(entry.info.camera_ids ?? []), ...(p.camera_ids ?? [])]);
  entry.info.camera_ids = [...known].sort((a, b) => a - b);
  entry.info.last_seen_at = p.captured_at;
  const pts = entry.points;
  let k = pts.length;
  const at = Date.parse(p.captured_at);
  while (k > 0 && Date.parse(pts[k - 1].captured_at) > at) k--;
  pts.splice(k, 0, p);
  if (pts.length > PATH_MAX) pts.splice(0, pts.length - PATH_MAX);
  draw(id);
}

// a track got a re-labelling hint (live): its site track is ringed and its popup says so;
// a track lost one (hint null): the server says whether another camera's still holds it
export function noteHint(h) {
  const entry = shown.get(h?.site_track_id);
  if (!entry) return;
  if (!h.hint) { refresh(h.site_track_id); return; }
  entry.info.hint = h.hint;
  entry.info.hint_since = h.hint_since;
  draw(h.site_track_id);
}

// an alarm of a shown track opened or changed: its popup lists the open ones
function noteAlarm(a) {
  const entry = shown.get(a?.site_track_id);
  if (!entry || a.id == null) return;
  const open = new Set(entry.info.open_alarm_ids ?? []);
  if (a.status === "open") open.add(a.id);
  else if (a.status) open.delete(a.id);
  entry.info.open_alarm_ids = [...open].sort((x, y) => x - y);
}

function sweep() {
  const cut = Date.now() - RECENT_MIN * 60000;
  for (const [id, entry] of shown) {
    const at = Date.parse(entry.points.at(-1)?.captured_at ?? entry.info.last_seen_at);
    if (!(at >= cut)) { entry.layer.remove(); shown.delete(id); }
  }
}

// the key to the site track styles, added to the map's legend
function legendRows() {
  const box = document.getElementById("map-legend");
  if (!box || box.querySelector("[data-site-track-legend]")) return;
  box.append(el("strong", { "data-site-track-legend": "" }, t("sitetrack.legend")));
  for (const s of ["fused", "single"]) {
    box.append(el("div", { "data-site-source": s },
      el("span", { class: `sw site-track-sw site-track-sw-${s}`, style: `border-color:${colour(`site-track-${s}`)}` }),
      t(`sitetrack.legend_${s}`)));
  }
  box.append(el("div", { "data-site-hint": "" },
    el("span", { class: "sw site-track-sw-hinted", style: `border-color:${colour("site-track-hinted")}` }),
    t("sitetrack.legend_hinted")));
}

// start: the map, the layer to draw in, the app's state; the live events through "pw:event"
export async function initSiteTracks(map, layer, appState) {
  group = layer;
  state = appState;
  // a pane of their own: over the licences, zones and camera footprints (which would take
  // the clicks), under the alarm and camera markers
  if (!map.getPane(PANE)) map.createPane(PANE).style.zIndex = 460;
  legendRows();
  document.addEventListener("pw:event", (e) => {
    const { type, data } = e.detail ?? {};
    if (type === "track.updated") noteTrackPoint(data);
    else if (type === "track.hinted") noteHint(data);
    else if (type === "alarm.raised" || type === "alarm.updated") noteAlarm(data);
    else if (type === "stream.resync") loadSiteTracks().catch((err) => console.warn(`site tracks not reloaded: ${err.message}`));
  });
  setInterval(sweep, SWEEP_MS);
  await loadSiteTracks().catch((err) => console.warn(`site tracks not loaded: ${err.message}`));
}
