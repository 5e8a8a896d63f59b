// Alarm detail: evidence picture, mini map with position, uncertainty ellipse and track
// path, the audit trail, export links.
import * as L from "/static/vendor/leaflet/leaflet-src.esm.js";
import { api } from "./api.js";
import { el, when } from "./dom.js";
import { ellipse } from "./geo.js";
import { colour } from "./palette.js";
import { label } from "./vocab.js";

let mini;
let group;

export async function showDetail(id) {
  const d = await api(`/alarms/${id}`);
  const a = d.alarm;
  document.getElementById("detail-title").textContent = `Alarm ${a.id}: ${label(a.kind)} (${label(a.status)})`;
  const img = document.getElementById("detail-evidence");
  const none = document.getElementById("detail-noevidence");
  img.hidden = !d.evidence_url;
  none.hidden = Boolean(d.evidence_url);
  if (d.evidence_url) img.src = d.evidence_url;
  if (!mini) {
    mini = L.map("detail-map");
    group = L.featureGroup().addTo(mini);
  }
  group.clearLayers();
  L.circleMarker([a.latitude, a.longitude], { radius: 6, color: colour("alarm") }).addTo(group);
  if (a.uncertainty) L.polygon(ellipse(a.latitude, a.longitude, a.uncertainty), { color: colour("picked"), weight: 1 }).addTo(group);
  const path = d.track_path.coordinates.map(([lon, lat]) => [lat, lon]);
  if (path.length > 1) L.polyline(path, { color: colour("track") }).addTo(group);
  const ol = document.getElementById("detail-audit");
  ol.replaceChildren(...d.audit.map((e) => el("li", {}, `${when(e.at)} ${e.actor} ${e.action}`,
    e.details?.note ? ` — ${e.details.note}` : "")));
  const q = new URLSearchParams({ camera_id: a.camera_id, kind: a.kind });
  document.getElementById("export-csv").href = `/api/v1/alarms/export.csv?${q}`;
  document.getElementById("export-geojson").href = `/api/v1/alarms/export.geojson?${q}`;
  setTimeout(() => { mini.invalidateSize(); mini.fitBounds(group.getBounds().pad(0.5), { maxZoom: 16 }); }, 0);
}
