// Alarm detail: evidence picture, mini map with position, uncertainty ellipse and track
// path, the audit trail, export links; Confirm / False positive with their undo.
import * as L from "/static/vendor/leaflet/leaflet-src.esm.js";
import { undone, upsert } from "./alarms.js";
import { api } from "./api.js";
import { el, when } from "./dom.js";
import { ellipse } from "./geo.js";
import { colour } from "./palette.js";
import { offerUndo, undoButton } from "./undo.js";
import { capitalised, label, terms } from "./vocab.js";

let mini;
let group;

export async function showDetail(id) {
  const d = await api(`/alarms/${id}`);
  const a = d.alarm;
  document.getElementById("detail-title").textContent = `Alarm ${a.id}: ${label(a.kind)} (${label(a.status)})`;
  showActions(a);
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

// the alarm's dispositions while unresolved; once resolved here, its undo for the window
function showActions(a) {
  let box = document.getElementById("detail-actions");
  if (!box) {
    box = el("div", { id: "detail-actions", class: "actions" });
    document.getElementById("detail-title").after(box);
  }
  const again = (x) => { undone(x); showDetail(x.id); };
  if (a.status === "resolved") {
    box.replaceChildren(...[undoButton(a.id, again)].filter(Boolean));
    return;
  }
  const note = el("input", { class: "note", placeholder: "note", maxlength: 2000, "aria-label": `note for alarm ${a.id}` });
  const resolve = async (disposition) => {
    try {
      const x = await api(`/alarms/${a.id}/resolve`, { method: "POST", body: { disposition, note: note.value } });
      await offerUndo(a.id);
      upsert(x, false);
      await showDetail(a.id);
    } catch (e) {
      box.append(el("span", { class: "error" }, ` ${e.message}`));
    }
  };
  box.replaceChildren(note, ...terms("dispositions").map((d) => el("button",
    { class: "resolve", "data-disposition": d.value, onclick: () => resolve(d.value) }, capitalised(d.value))));
}
