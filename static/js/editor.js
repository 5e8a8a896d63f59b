// Polygon editing on the map: drag a vertex to move it, click a midpoint handle to add
// one, right-click a vertex to remove it; while drawing, map clicks append vertices.
// Every part of a MultiPolygon is editable at once; holes are kept as they are.
import * as L from "/static/vendor/leaflet/leaflet-src.esm.js";
import { el } from "./dom.js";
import { t } from "./i18n.js";
import { getMap, editLayer } from "./map.js";
import { colour } from "./palette.js";

let session = null;

export function editing() { return session !== null; }

const handle = (cls) => L.divIcon({ className: "", html: `<div class="${cls}"></div>`, iconSize: [12, 12] });

function drawPart(layer, ring, closed) {
  if (ring.length >= 2) L.polygon(ring, { color: colour("editing"), weight: 2, dashArray: "4 4", fillOpacity: 0.1 }).addTo(layer);
  ring.forEach((ll, i) => {
    const m = L.marker(ll, { draggable: true, icon: handle("vertex"), title: t("editor.vertex", { n: i + 1 }) }).addTo(layer);
    m.on("drag", (e) => { ring[i] = e.target.getLatLng(); });
    m.on("dragend", redraw);
    m.on("contextmenu", () => { if (ring.length > 3) { ring.splice(i, 1); redraw(); } });
    if (closed || i + 1 < ring.length) {
      const nx = ring[(i + 1) % ring.length];
      const mid = L.latLng((ll.lat + nx.lat) / 2, (ll.lng + nx.lng) / 2);
      L.marker(mid, { icon: handle("midpoint"), title: t("editor.add_here") }).addTo(layer)
        .on("click", () => { ring.splice(i + 1, 0, mid); redraw(); });
    }
  });
}

function redraw() {
  const layer = editLayer();
  layer.clearLayers();
  for (const p of session.parts) drawPart(layer, p.ring, p.ring.length >= 3);
  const n = session.parts.reduce((k, p) => k + p.ring.length, 0);
  session.count.textContent = t("editor.count", { n }) + (session.parts.length > 1 ? t("editor.parts", { n: session.parts.length }) : "");
}

function finish() {
  editLayer().clearLayers();
  getMap().off("click", session.onMapClick);
  session.bar.remove();
  session = null;
}

const toLatLngs = (ring) => ring.slice(0, -1).map(([lon, lat]) => L.latLng(lat, lon));

function toGeometry(parts) {
  const polys = parts.map((p) => {
    const outer = p.ring.map((q) => [q.lng, q.lat]);
    outer.push(outer[0]);
    return [outer, ...p.holes];
  });
  return polys.length === 1 ? { type: "Polygon", coordinates: polys[0] } : { type: "MultiPolygon", coordinates: polys };
}

// Edit (or, with no geometry, draw) a polygon. Resolves with GeoJSON geometry or null.
export function editPolygon(title, geometry = null) {
  if (session) finish();
  const map = getMap();
  let parts = [];
  if (geometry?.type === "Polygon") parts = [geometry.coordinates];
  else if (geometry?.type === "MultiPolygon") parts = geometry.coordinates;
  else if (geometry) return Promise.reject(new Error(t("editor.not_editable", { type: geometry.type })));
  parts = parts.map((rings) => ({ ring: toLatLngs(rings[0]), holes: rings.slice(1) }));
  const drawing = !geometry;
  if (drawing) parts = [{ ring: [], holes: [] }];
  return new Promise((resolve) => {
    const count = el("span", { class: "muted" });
    const msg = el("span", { class: "error" });
    const save = () => {
      if (session.parts.some((p) => p.ring.length < 3)) { msg.textContent = t("editor.min3"); return; }
      const g = toGeometry(session.parts);
      finish();
      resolve(g);
    };
    const bar = el("div", { id: "edit-bar" },
      el("strong", {}, title), " ",
      el("span", { class: "muted" }, drawing ? t("editor.draw_help") : t("editor.edit_help")), " ",
      count, " ", el("button", { type: "button", id: "edit-save", onclick: save }, t("editor.save")),
      el("button", { type: "button", id: "edit-cancel", onclick: () => { finish(); resolve(null); } }, t("editor.cancel")), msg);
    document.getElementById("tab-map").append(bar);
    const onMapClick = (e) => { if (drawing) { session.parts[0].ring.push(e.latlng); redraw(); } };
    session = { parts, bar, count, onMapClick };
    map.on("click", onMapClick);
    redraw();
    const all = parts.flatMap((p) => p.ring);
    if (all.length) map.fitBounds(L.latLngBounds(all).pad(0.4), { animate: false });
  });
}
