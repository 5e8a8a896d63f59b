// Polygon editing on the map: drag a vertex to move it, click a midpoint handle to add
// one, right-click a vertex to remove it; while drawing, map clicks append vertices.
import * as L from "/static/vendor/leaflet/leaflet-src.esm.js";
import { el } from "./dom.js";
import { getMap, editLayer } from "./map.js";

let session = null;

export function editing() { return session !== null; }

const handle = (cls) => L.divIcon({ className: "", html: `<div class="${cls}"></div>`, iconSize: [12, 12] });

function redraw() {
  const s = session;
  const layer = editLayer();
  layer.clearLayers();
  if (s.ring.length >= 2) L.polygon(s.ring, { color: "#ffc04d", weight: 2, dashArray: "4 4", fillOpacity: 0.1 }).addTo(layer);
  s.ring.forEach((ll, i) => {
    const m = L.marker(ll, { draggable: true, icon: handle("vertex"), title: `vertex ${i + 1}` }).addTo(layer);
    m.on("drag", (e) => { s.ring[i] = e.target.getLatLng(); });
    m.on("dragend", redraw);
    m.on("contextmenu", () => { if (s.ring.length > 3) { s.ring.splice(i, 1); redraw(); } });
    if (s.ring.length >= 3 || i + 1 < s.ring.length) {
      const nx = s.ring[(i + 1) % s.ring.length];
      const mid = L.latLng((ll.lat + nx.lat) / 2, (ll.lng + nx.lng) / 2);
      L.marker(mid, { icon: handle("midpoint"), title: "add a vertex here" }).addTo(layer)
        .on("click", () => { s.ring.splice(i + 1, 0, mid); redraw(); });
    }
  });
  s.count.textContent = `${s.ring.length} vertices`;
}

function finish() {
  editLayer().clearLayers();
  getMap().off("click", session.onMapClick);
  session.bar.remove();
  session = null;
}

// Edit (or, with no geometry, draw) a polygon. Resolves with a GeoJSON Polygon or null.
export function editPolygon(title, geometry = null) {
  if (session) finish();
  const map = getMap();
  let ring = [];
  let holes = [];
  if (geometry) {
    if (geometry.type !== "Polygon") {
      return Promise.reject(new Error(`a ${geometry.type} cannot be edited on the map; import a file instead`));
    }
    ring = geometry.coordinates[0].slice(0, -1).map(([lon, lat]) => L.latLng(lat, lon));
    holes = geometry.coordinates.slice(1);
  }
  return new Promise((resolve) => {
    const count = el("span", { class: "muted" });
    const msg = el("span", { class: "error" });
    const save = () => {
      if (session.ring.length < 3) { msg.textContent = "a polygon needs at least 3 vertices"; return; }
      const outer = session.ring.map((p) => [p.lng, p.lat]);
      outer.push(outer[0]);
      finish();
      resolve({ type: "Polygon", coordinates: [outer, ...holes] });
    };
    const bar = el("div", { id: "edit-bar" },
      el("strong", {}, title), " ",
      el("span", { class: "muted" }, geometry ? "drag vertices, click ◦ to add, right-click to remove" : "click the map to place vertices"), " ",
      count, " ", el("button", { type: "button", id: "edit-save", onclick: save }, "Save"),
      el("button", { type: "button", id: "edit-cancel", onclick: () => { finish(); resolve(null); } }, "Cancel"), msg);
    document.getElementById("tab-map").append(bar);
    const onMapClick = (e) => { if (!geometry) { session.ring.push(e.latlng); redraw(); } };
    session = { ring, bar, count, onMapClick };
    map.on("click", onMapClick);
    redraw();
    if (ring.length) map.fitBounds(L.latLngBounds(ring).pad(0.4), { animate: false });
  });
}
