// The cameras' latest frames draped on the terrain (GET /cameras/{id}/frames/{frame}/ortho.png,
// app/api/ortho.py): one image overlay per camera in a pane of its own, over the base map and
// under the overlay pane where the licences, zones, footprints and detections are drawn.
// A still frame's camera.frame event (the live stream, through app.js's "pw:event") brings
// its picture; the resolution follows the map's zoom (fetched again after zooming, debounced;
// the server takes whole zoom levels only). "latest" is the newest still frame, server-side.
// A 503 (the server's map builds busy) is tried again after its Retry-After.
// Off by default; the layer switch and the opacity slider are remembered per browser.
import * as L from "/static/vendor/leaflet/leaflet-src.esm.js";
import { el } from "./dom.js";
import { t } from "./i18n.js";

const PANE = "drape";
const STORE_ON = "pitwatch.drape.on";
const STORE_OPACITY = "pitwatch.drape.opacity";
const ZOOM_WAIT_MS = 400; // after the last zoom step
const MAX_ZOOM = 18; // finer than a frame's own pixels is no use (the server caps at 2048 px)
const RETRY_MAX_S = 30;

let map;
let state;
let group;
let slider;
const shown = new Map(); // camera id -> { overlay, url, key, frameId, busy, again, retry }

function load(key, fallback) {
  try { return localStorage.getItem(key) ?? fallback; } catch { return fallback; } // storage may be off
}

function save(key, value) {
  try { localStorage.setItem(key, value); } catch { /* storage may be off */ }
}

function opacity() {
  const v = Number(load(STORE_OPACITY, "0.8"));
  return Number.isFinite(v) && v >= 0 && v <= 1 ? v : 0.8;
}

// the layer (in the layers control `control`), the slider, the live refresh
export function initDrape(m, control, appState) {
  map = m;
  state = appState;
  const pane = map.createPane(PANE);
  pane.style.zIndex = 350; // tilePane (base maps) is 200, overlayPane 400
  pane.style.pointerEvents = "none"; // clicks go to the map and the shapes above
  group = L.layerGroup();
  control.addOverlay(group, t("map.layer.drape"));
  slider = opacityControl();
  group.on("add", () => { save(STORE_ON, "1"); slider.addTo(map); refreshAll(); });
  group.on("remove", () => { save(STORE_ON, "0"); slider.remove(); clear(); });
  let timer = null;
  map.on("zoomend", () => {
    clearTimeout(timer);
    timer = setTimeout(() => { if (map.hasLayer(group)) refreshAll(); }, ZOOM_WAIT_MS);
  });
  document.addEventListener("pw:event", (e) => {
    const { type, data } = e.detail ?? {};
    // a slewing head's frame is blurred and its PTZ uncertain: the last still one stays
    if (type === "camera.frame" && data && !data.moving && map.hasLayer(group)) refresh(data.camera_id, data.frame_id);
  });
  if (load(STORE_ON, "0") === "1") group.addTo(map);
}

function opacityControl() {
  const input = el("input", { type: "range", id: "drape-opacity", min: 0, max: 100, step: 5, value: Math.round(opacity() * 100) });
  input.addEventListener("input", () => {
    const v = Number(input.value) / 100;
    save(STORE_OPACITY, String(v));
    for (const entry of shown.values()) entry.overlay?.setOpacity(v);
  });
  const box = el("div", { class: "map-legend drape-control" }, el("label", { for: "drape-opacity" }, t("drape.opacity")), input);
  const control = L.control({ position: "topright" });
  control.onAdd = () => { L.DomEvent.disableClickPropagation(box); L.DomEvent.disableScrollPropagation(box); return box; };
  return control;
}

// every camera that has sent something: the frame shown again at the new zoom, else its newest
function refreshAll() {
  for (const c of state.cameras?.values() ?? []) {
    if (!c.last_activity_at && !shown.has(c.id)) continue;
    refresh(c.id, shown.get(c.id)?.frameId ?? null);
  }
}

// one camera's frame (its newest when `frameId` is null) at the map's zoom; one request per
// camera at a time, the latest wish served after it
async function refresh(cameraId, frameId) {
  let entry = shown.get(cameraId);
  if (!entry) { entry = { overlay: null, url: null, key: null, frameId: null, busy: false, again: undefined, retry: null }; shown.set(cameraId, entry); }
  if (entry.busy) { entry.again = frameId; return; }
  clearTimeout(entry.retry); // this wish replaces one waiting to be tried again
  entry.retry = null;
  const zoom = Math.max(0, Math.min(Math.round(map.getZoom()), MAX_ZOOM)); // a whole level
  if (frameId && entry.key === `${frameId}@${zoom}`) return; // already shown
  entry.busy = true;
  try {
    const which = frameId ? `${frameId}/ortho.png` : "latest/ortho.png";
    const r = await fetch(`/api/v1/cameras/${cameraId}/frames/${which}?zoom=${zoom}`, { credentials: "same-origin" });
    if (!r.ok) {
      // no frame yet, no calibration, or a view of the sky only: nothing to drape
      if ([404, 409].includes(r.status)) drop(cameraId);
      if ([429, 503].includes(r.status)) retryLater(cameraId, frameId, r.headers.get("Retry-After"));
      return;
    }
    const b = (r.headers.get("X-Ortho-Bounds") ?? "").split(",").map(Number);
    const blob = await r.blob();
    if (b.length !== 4 || b.some((x) => !Number.isFinite(x))) return;
    if (!map.hasLayer(group) || shown.get(cameraId) !== entry) return; // switched off meanwhile
    const url = URL.createObjectURL(blob);
    const bounds = L.latLngBounds([b[0], b[1]], [b[2], b[3]]);
    if (entry.overlay) {
      entry.overlay.setUrl(url).setBounds(bounds);
    } else {
      entry.overlay = L.imageOverlay(url, bounds, { pane: PANE, opacity: opacity(), interactive: false, className: "drape-image" }).addTo(group);
    }
    if (entry.url) URL.revokeObjectURL(entry.url); // the element shows the new one now
    entry.url = url;
    entry.frameId = r.headers.get("X-Ortho-Frame-Id") ?? frameId;
    entry.key = `${entry.frameId}@${zoom}`;
    const img = entry.overlay.getElement();
    img?.setAttribute("data-camera", cameraId);
    img?.setAttribute("data-frame", entry.frameId ?? "");
  } catch (e) {
    console.warn(`camera ${cameraId}: picture not draped: ${e.message}`);
  } finally {
    entry.busy = false;
    if (entry.again !== undefined && shown.get(cameraId) === entry) {
      const next = entry.again;
      entry.again = undefined;
      refresh(cameraId, next);
    }
  }
}

// the same wish again after the server's Retry-After (seconds), unless another comes first
function retryLater(cameraId, frameId, after) {
  const entry = shown.get(cameraId);
  const s = Number(after);
  const wait = Math.min(Number.isFinite(s) && s > 0 ? s : 2, RETRY_MAX_S) * 1000;
  entry.retry = setTimeout(() => {
    if (map.hasLayer(group) && shown.get(cameraId) === entry) refresh(cameraId, frameId);
  }, wait);
}

function drop(cameraId) {
  const entry = shown.get(cameraId);
  if (!entry) return;
  clearTimeout(entry.retry);
  entry.overlay?.remove();
  if (entry.url) URL.revokeObjectURL(entry.url);
  shown.delete(cameraId);
}

function clear() {
  for (const id of [...shown.keys()]) drop(id);
}
