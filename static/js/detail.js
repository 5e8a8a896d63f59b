// The alarm page: what a supervisor needs to decide without leaving it. The evidence frame
// and a zoomed crop of the machine; a mini map (the offline hillshade of the camera's DEM,
// licences by state, restricted zones, the position with its uncertainty ellipse, the
// track); the facts (mine, licence and its validity, camera, times, distance to the
// boundary in words, position in lat/lon and in the licence's CRS, ongoing or ended); the
// actions (acknowledge with a note, the dispositions, their undo); this alarm's evidence
// sheet and JSON; the track replay (replay.js).
import * as L from "/static/vendor/leaflet/leaflet-src.esm.js";
import { undone, upsert } from "./alarms.js";
import { api } from "./api.js";
import { lookControls } from "./look.js";
import { el, when } from "./dom.js";
import { ellipse } from "./geo.js";
import { has, language, t } from "./i18n.js";
import { colour } from "./palette.js";
import { showReplay, stopReplay } from "./replay.js";
import { offerUndo, undoButton } from "./undo.js";
import { label, terms } from "./vocab.js";
import { healthOf, healthSummary } from "./camhealth.js";
import { cameraList, showCameraEvidence } from "./cameraevidence.js";
import { elevationNote, elevationText } from "./elevation.js";
import { templateButton } from "./templatebutton.js";

let mini; // the Leaflet map, made once
const layers = {}; // base (hillshade), shapes (licences, zones), alarm (position, track), step
let hillshadeUrl = null;
let generation = 0; // the alarm page shown now; answers for an older one are dropped
let areas = null; // { at, mines, zones }: the licences and zones, kept for a minute
const AREAS_MS = 60000;
let shownId = null; // the alarm on the page
let liveTimer = null;

// a change of the alarm on the page (another supervisor, a new detection) shows at once
document.addEventListener("pw:event", (e) => {
  const { type, data } = e.detail ?? {};
  if (type !== "alarm.updated" || data?.id !== shownId || document.getElementById("tab-detail").hidden) return;
  if (liveTimer) return;
  liveTimer = setTimeout(() => {
    liveTimer = null;
    if (!document.getElementById("tab-detail").hidden) showDetail(shownId, { live: true }).catch(() => {});
  }, 1000);
});

// open the page of an alarm (again: after an action, its answer redraws it); `live`: a
// change that arrived over the stream redraws the facts, actions and trail only (the
// replay keeps its place, a typed note stays)
export async function showDetail(id, { live = false } = {}) {
  const gen = ++generation;
  const d = await api(`/alarms/${id}`);
  if (gen !== generation) return; // another alarm was opened meanwhile
  const a = d.alarm;
  shownId = a.id;
  const section = document.getElementById("tab-detail");
  section.dataset.alarm = a.id;
  section.dataset.state = d.ongoing ? "ongoing" : "ended";
  document.getElementById("detail-title").textContent = t("detail.title", { id: a.id, kind: label(a.kind), status: label(a.status) });
  const badge = document.getElementById("detail-state");
  badge.textContent = d.ongoing ? t("detail.ongoing") : t("detail.ended_short");
  badge.className = `pill ${d.ongoing ? "pill-ongoing" : "pill-ended"}`;
  showActions(a);
  showFacts(d);
  showAudit(d);
  if (live) return;
  showExports(d);
  showEvidence(d);
  showCameraEvidence(d); // every camera's picture of a machine several cameras saw
  await showMiniMap(d, gen);
  if (gen !== generation) return;
  stopReplay();
  if (a.kind === "camera_fault") { // no machine, no track: nothing to replay
    document.getElementById("detail-replay").replaceChildren(el("h3", {}, t("detail.replay_title")),
      el("p", { class: "muted" }, t("camhealth.no_replay")));
    return;
  }
  showReplay(document.getElementById("detail-replay"), a.id, { onStep: (s) => markStep(s) });
}

// ---- actions -------------------------------------------------------------------------

// acknowledge (while open) and the dispositions (until resolved); once resolved here,
// its undo for the window
function showActions(a) {
  const box = document.getElementById("detail-actions");
  const again = (x) => { undone(x); showDetail(x.id); };
  const error = el("p", { class: "error", role: "alert" });
  if (a.status === "resolved") {
    const undo = undoButton(a.id, again);
    const said = el("span", { class: "muted" }, t("detail.resolved_as", { disposition: label(a.disposition), by: a.resolved_by ?? "", at: when(a.resolved_at) }));
    box.replaceChildren(...[said, undo, error].filter(Boolean));
    return;
  }
  const typed = box.querySelector("#detail-note");
  const note = el("input", {
    class: "note", id: "detail-note", maxlength: 4000, placeholder: t("detail.note_placeholder"),
    "aria-label": t("detail.note_label", { id: a.id }), "data-alarm": a.id,
  });
  if (typed && typed.dataset.alarm === String(a.id)) note.value = typed.value; // kept over a redraw
  const act = async (what, body) => {
    for (const b of box.querySelectorAll("button")) b.disabled = true;
    error.textContent = "";
    try {
      const x = await api(`/alarms/${a.id}/${what}`, { method: "POST", body });
      if (what === "resolve") await offerUndo(a.id);
      upsert(x, false);
      note.value = ""; // said with this action: not kept for the next
      await showDetail(a.id);
    } catch (e) {
      error.textContent = t("detail.action_failed", { reason: e.message });
      for (const b of box.querySelectorAll("button")) b.disabled = false;
    }
  };
  const buttons = [];
  if (a.status === "open") {
    buttons.push(el("button", { class: "ack", type: "button", onclick: () => act("acknowledge", { note: note.value }) }, t("detail.acknowledge")));
  }
  // (a camera fault is confirmed as a fault, not as a violation)
  const words = (v) => (a.kind === "camera_fault" && has(`camhealth.resolve_${v}`) ? `camhealth.resolve_${v}` : `detail.resolve_${v}`);
  for (const d of terms("dispositions")) {
    buttons.push(el("button", { class: `resolve resolve-${d.value}`, type: "button", "data-disposition": d.value,
      onclick: () => act("resolve", { disposition: d.value, note: note.value }) }, t(words(d.value))));
  }
  const focused = typed != null && document.activeElement === typed;
  box.replaceChildren(note, ...buttons, error);
  if (focused) note.focus();
}

// ---- exports -------------------------------------------------------------------------

function showExports(d) {
  const sheet = document.getElementById("detail-sheet");
  sheet.href = `${d.sheet_url}?${new URLSearchParams({ lang: language() })}`;
  const json = document.getElementById("detail-json");
  json.href = d.export_url;
  json.setAttribute("download", `alarm-${d.alarm.id}.json`);
}

// ---- evidence ------------------------------------------------------------------------

function showEvidence(d) {
  const img = document.getElementById("detail-evidence");
  const link = document.getElementById("detail-evidence-link");
  const none = document.getElementById("detail-noevidence");
  img.hidden = !d.evidence_url;
  none.hidden = Boolean(d.evidence_url);
  // (a camera fault has no machine: no evidence frame, so no caption about one)
  document.querySelector(".detail-evidence figcaption").hidden = d.alarm.kind === "camera_fault";
  img.alt = t("detail.evidence");
  if (d.evidence_url) {
    img.src = d.evidence_url;
    link.href = d.evidence_url;
  } else {
    img.removeAttribute("src");
    link.removeAttribute("href");
  }
  const crop = document.getElementById("detail-crop");
  const fig = document.getElementById("detail-crop-figure");
  fig.hidden = !d.evidence_crop;
  if (d.evidence_crop) {
    const c = d.evidence_crop;
    crop.src = c.url;
    crop.alt = t("detail.crop_title");
    crop.width = c.width;
    crop.height = c.height;
    const [x0, , x1] = c.source_box;
    document.getElementById("detail-crop-caption").textContent = t("detail.crop_caption",
      { zoom: (c.width / (x1 - x0)).toFixed(1), box: c.source_box.join(", ") });
  } else {
    crop.removeAttribute("src");
  }
  // "add to templates": the machine's silhouette for the motion detector (issue 21)
  fig.querySelector(".tpl")?.remove();
  const opening = (d.detections ?? []).find((x) => x.id === d.evidence_crop?.detection_id);
  const add = d.evidence_crop ? templateButton(d.evidence_crop.detection_id, opening?.class) : null;
  if (add) fig.append(add);
}

// ---- facts ---------------------------------------------------------------------------

export function durationText(seconds) {
  let s = Math.max(0, Math.round(seconds));
  const h = Math.floor(s / 3600);
  const m = Math.floor((s % 3600) / 60);
  s %= 60;
  const parts = [];
  if (h) parts.push(t("detail.dur_h", { n: h }));
  if (h || m) parts.push(t("detail.dur_min", { n: m }));
  parts.push(t("detail.dur_s", { n: s }));
  return parts.join(" ");
}

// a signed distance to the licence boundary in words: positive outside, negative inside
export function distanceText(dist, nearest = false) {
  if (dist == null) return t("detail.distance_none");
  const n = Math.abs(dist).toFixed(0);
  if (Math.round(dist) > 0) return t(nearest ? "detail.distance_outside_nearest" : "detail.distance_outside", { n, signed: `+${n}` });
  if (Math.round(dist) < 0) return t("detail.distance_inside", { n, signed: `\u2212${n}` });
  return t("detail.distance_on");
}

function validity(m) {
  const open = t("detail.validity_open");
  const span = m.valid_from || m.valid_to
    ? t("detail.validity_span", { start: m.valid_from ?? open, end: m.valid_to ?? open }) : t("detail.validity_none");
  const today = m.licence_valid_today
    ? el("span", { class: "ok", "data-valid": "today" }, t("detail.valid_today"))
    : el("span", { class: "warn", "data-valid": "no" }, m.valid_to && m.valid_to < new Date().toISOString().slice(0, 10)
      ? t("detail.expired_today") : t("detail.not_yet_valid"));
  const atOpening = el("small", { class: "muted" }, t(m.licence_valid_at_opening ? "detail.valid_at_opening" : "detail.invalid_at_opening"));
  return [span, " ", today, el("br"), atOpening];
}

function crsText(p) {
  if (!p) return t("detail.crs_unknown");
  const digits = ["metre", "meter", "foot", "US survey foot"].includes(p.unit) ? 2 : 7;
  return `${p.crs}: x = ${p.x.toFixed(digits)}, y = ${p.y.toFixed(digits)} (${p.unit})`;
}

function fact(key, ...value) {
  return el("div", { class: "fact", "data-fact": key }, el("dt", {}, t(`detail.fact_${key}`)), el("dd", {}, ...value));
}

// a camera_fault: the camera, why it can't be trusted now, and a way to its health panel
function faultFacts(d) {
  const a = d.alarm;
  const open = () => {
    const sel = document.getElementById("cam-select");
    sel.value = String(a.camera_id);
    document.querySelector("#tabs button[data-tab=camera]")?.click();
  };
  return [fact("kind", label(a.kind)), fact("status", label(a.status), a.disposition ? ` \u00b7 ${label(a.disposition)}` : ""),
    fact("camera", d.camera?.name ?? `#${a.camera_id}`, " ",
      el("a", { href: "#", class: "camera-link", onclick: (e) => { e.preventDefault(); open(); } }, t("camhealth.open_camera"))),
    el("div", { class: "fact", "data-fact": "camera_health" }, el("dt", {}, t("camhealth.fact_health")),
      el("dd", {}, healthSummary(healthOf(a.camera_id)))),
    fact("first_seen", when(a.opened_at)), fact("last_seen", when(a.last_seen_at)),
    fact("duration", durationText(d.duration_s)),
    fact("state", d.ongoing ? el("span", { class: "pill pill-ongoing" }, t("detail.ongoing"))
      : t("detail.ended", { at: when(a.ended_at), reason: label(a.end_reason) })),
    ...(a.acknowledged_by ? [fact("acknowledged", `${a.acknowledged_by}, ${when(a.acknowledged_at)}`)] : []),
    ...(a.note ? [fact("note", a.note)] : [])];
}

function showFacts(d) {
  const a = d.alarm;
  if (a.kind === "camera_fault") {
    document.getElementById("detail-facts").replaceChildren(...faultFacts(d));
    return;
  }
  const m = d.mine;
  const rows = [fact("kind", label(a.kind)), fact("status", label(a.status),
    a.disposition ? ` \u00b7 ${label(a.disposition)}` : "")];
  if (m) {
    rows.push(fact("mine", m.name), fact("licence", m.licence_no), fact("validity", ...validity(m)));
    const elev = elevationText(m); // the licence's elevation limits (issue 19)
    if (elev) rows.push(fact("elevation", el("span", { title: elevationNote(m) || null }, elev)));
  } else {
    rows.push(fact("mine", el("span", { class: "warn" }, t("detail.no_mine"))));
  }
  if (d.zone) rows.push(fact("zone", d.zone.name));
  rows.push(
    fact("camera", d.camera?.name ?? `#${a.camera_id}`),
    ...(cameraList(d) ? [fact("cameras", cameraList(d))] : []),
    ...(a.site_track_id != null ? [fact("site_track", t("sitetrack.title", { id: a.site_track_id }))] : []),
    fact("first_seen", when(a.opened_at)),
    fact("last_seen", when(a.last_seen_at)),
    fact("duration", durationText(d.duration_s)),
    fact("state", d.ongoing
      ? el("span", { class: "pill pill-ongoing" }, t("detail.ongoing"))
      : t("detail.ended", { at: when(a.ended_at), reason: label(a.end_reason) })),
    fact("distance", el("strong", {}, distanceText(d.boundary_distance_m, !m)),
      el("br"), el("small", { class: "muted" }, t("detail.distance_sign"))),
  );
  if (d.last_boundary_distance_m != null && d.last_boundary_distance_m !== d.boundary_distance_m) {
    rows.push(fact("last_distance", distanceText(d.last_boundary_distance_m, !m)));
  }
  if (a.max_distance_outside_m != null) {
    rows.push(fact("max_outside", t("detail.max_outside", { n: a.max_distance_outside_m.toFixed(0) })));
  }
  rows.push(
    fact("position", `${a.latitude.toFixed(6)}, ${a.longitude.toFixed(6)} (WGS 84)`),
    fact("position_crs", crsText(d.position_in_licence_crs)),
    fact("detections", String(a.detection_count)),
  );
  if (a.incident_id != null) {
    rows.push(fact("incident", el("a", {
      href: `#incident-${a.incident_id}`, class: "incident-link", "data-incident": a.incident_id,
      onclick: (e) => {
        e.preventDefault();
        // the incident view opens it (it calls preventDefault); else its tab is shown
        const asked = new CustomEvent("pitwatch:open-incident", { detail: { id: a.incident_id }, cancelable: true });
        if (document.dispatchEvent(asked)) document.querySelector("#tabs button[data-tab=incidents]")?.click();
      },
    }, t("detail.incident_link", { id: a.incident_id }))));
  }
  if (a.acknowledged_by) rows.push(fact("acknowledged", `${a.acknowledged_by}, ${when(a.acknowledged_at)}`));
  if (a.note) rows.push(fact("note", a.note));
  // turn a camera to the alarm's position (users who may operate)
  const aim = lookControls(a.latitude, a.longitude, { target_kind: "alarm", target_id: a.id });
  document.getElementById("detail-facts").replaceChildren(...rows, ...(aim ? [aim] : []));
}

// ---- audit ---------------------------------------------------------------------------

// an audit step's action: its code label, else this page's own words, else the code
function actionText(action) {
  if (has(`code.${action}`)) return label(action);
  return has(`detail.audit_${action}`) ? t(`detail.audit_${action}`) : action;
}

function showAudit(d) {
  document.getElementById("detail-audit").replaceChildren(...d.audit.map((e) => el("li", {},
    el("time", {}, when(e.at)), " ", e.actor, " ", actionText(e.action),
    e.details?.disposition ? ` (${label(e.details.disposition)})` : "",
    e.details?.note ? ` \u2014 ${e.details.note}` : "")));
}

// ---- mini map ------------------------------------------------------------------------

async function knownAreas() {
  if (!areas || Date.now() - areas.at > AREAS_MS) {
    const [mines, zones] = await Promise.all([api("/mines?limit=500"), api("/restricted-zones?limit=500")]);
    areas = { at: Date.now(), mines: mines.items, zones: zones.items };
  }
  return areas;
}

function licenceStyle(m, own) {
  const expired = !m.licence_valid_today;
  return {
    color: colour(expired ? "licence-expired" : "licence-valid"), weight: own ? 3 : 1.5,
    dashArray: expired ? "6 4" : null, fillOpacity: own ? 0.15 : 0.06,
    className: `licence ${expired ? "licence-expired" : "licence-valid"}${own ? " licence-own" : ""}`,
  };
}

// the key to the mini map's shapes; folded on a phone-sized screen, a tap opens it
function miniLegend() {
  const box = el("details", { class: "mini-legend" }, el("summary", {}, t("detail.legend")));
  box.open = !matchMedia("(max-width: 700px)").matches;
  const row = (name, key, dashed = false) => el("div", { "data-legend": name },
    el("span", { class: `sw${dashed ? " dashed" : ""}`, style: `border-color:${colour(name)}` }), t(key));
  box.append(row("licence-valid", "detail.legend_valid"), row("licence-expired", "detail.legend_expired", true),
    row("zone", "detail.legend_zone"), row("alarm", "detail.legend_position"), row("track", "detail.legend_track"));
  const c = L.control({ position: "bottomleft" });
  c.onAdd = () => { L.DomEvent.disableClickPropagation(box); return box; };
  return c;
}

async function showMiniMap(d, gen) {
  if (!mini) {
    mini = L.map("detail-map", { maxZoom: 18, zoomSnap: 0.5 });
    layers.base = L.layerGroup().addTo(mini);
    layers.shapes = L.featureGroup().addTo(mini);
    layers.alarm = L.featureGroup().addTo(mini);
    layers.step = L.layerGroup().addTo(mini);
    L.control.scale({ metric: true, imperial: false, position: "bottomright", maxWidth: 120 }).addTo(mini);
    miniLegend().addTo(mini);
  }
  const a = d.alarm;
  // the offline hillshade of the camera's DEM (the same picture the main map uses)
  if (d.hillshade?.url !== hillshadeUrl) {
    layers.base.clearLayers();
    hillshadeUrl = d.hillshade?.url ?? null;
    if (d.hillshade) {
      const [w, s, e, n] = d.hillshade.bounds_wgs84;
      L.imageOverlay(d.hillshade.url, [[s, w], [n, e]], { className: "detail-hillshade" }).addTo(layers.base);
    }
  }
  layers.alarm.clearLayers();
  layers.step.clearLayers();
  const path = d.track_path.coordinates.map(([lon, lat]) => [lat, lon]);
  if (path.length > 1) L.polyline(path, { color: colour("track"), weight: 2, className: "track-path" }).addTo(layers.alarm);
  if (a.uncertainty) {
    L.polygon(ellipse(a.latitude, a.longitude, a.uncertainty),
      { color: colour("picked"), weight: 1, fillOpacity: 0.2, className: "uncertainty" }).addTo(layers.alarm);
  }
  L.circleMarker([a.latitude, a.longitude], { radius: 6, color: colour("alarm"), weight: 3, className: "alarm-position" })
    .bindTooltip(() => el("span", {}, t("detail.legend_position"))).addTo(layers.alarm);
  if (d.camera) {
    L.circleMarker([d.camera.latitude, d.camera.longitude], { radius: 5, color: colour("camera"), className: "detail-camera" })
      .bindTooltip(() => el("span", {}, d.camera.name)).addTo(layers.alarm);
  }
  const fit = () => {
    mini.invalidateSize();
    mini.fitBounds(layers.alarm.getBounds().pad(0.6), { maxZoom: 16 });
  };
  setTimeout(fit, 0);
  let known;
  try {
    known = await knownAreas();
  } catch {
    known = { mines: d.mine ? [d.mine] : [], zones: d.zone ? [d.zone] : [] };
  }
  if (gen !== generation) return;
  layers.shapes.clearLayers();
  const mines = known.mines.some((m) => m.id === d.mine?.id) ? known.mines : [...known.mines, ...(d.mine ? [d.mine] : [])];
  for (const m of mines) {
    const own = m.id === d.mine?.id;
    const src = own ? d.mine : m; // the alarm's own mine as the detail answer has it
    L.geoJSON(src.licensed_area, { style: licenceStyle(src, own) })
      .bindTooltip(() => el("span", {}, el("strong", {}, src.name), " ", src.licence_no)).addTo(layers.shapes);
  }
  for (const z of known.zones) {
    L.geoJSON(z.area, { style: { color: colour("zone"), weight: z.id === d.zone?.id ? 3 : 1.5, fillOpacity: 0.12, className: "zone" } })
      .bindTooltip(() => el("span", {}, z.name)).addTo(layers.shapes);
  }
  layers.alarm.eachLayer((l) => l.bringToFront?.());
}

// the replay's current detection on the mini map
function markStep(s) {
  if (!layers.step) return;
  layers.step.clearLayers();
  if (s?.latitude == null) return;
  L.circleMarker([s.latitude, s.longitude], { radius: 5, color: colour("ink"), fillColor: colour("picked"), fillOpacity: 1, weight: 2, className: "replay-position" })
    .addTo(layers.step);
}
