// "Look there": from the map-click popup (static/js/pick.js), an alarm or a licence corner,
// turn a PTZ camera to centre the point with a chosen field width. GET /cameras/look says
// for every camera whether it can see the point (in range, inside its DEM, not hidden by
// terrain, within its head's reach) and how steeply; each camera that can gets a button,
// the best one (least oblique) first, and the others say why not. A press queues the move
// (POST /cameras/look, scope operate); its state is followed (GET /cameras/{id}/commands)
// until the detector side reports it done, and the camera view switches to that camera so
// the picture is seen turning.
//
// A map click within SNAP_PX of a licence corner snaps to that corner (DESIGN: licence
// corners are surveyed points a supervisor checks first).
import { api } from "./api.js";
import { el } from "./dom.js";
import { t } from "./i18n.js";
import { getMap } from "./map.js";
import { revealCamera } from "./camera.js";

const WIDTHS = [30, 60, 100, 200, 500]; // metres across the picture at the point
const SNAP_PX = 12;
const FOLLOW_MS = 1000;
const FOLLOW_FOR_MS = 180000; // the command's time to be taken (60 s) and reported (120 s)
const DONE = new Set(["done", "failed", "superseded", "expired", "lost"]);
const look = { width: Number(localStorage.getItem("pw.lookWidth")) || 100, follow: null };
let appState = null; // the app's shared state: show(tab), cameras, mines

export function initLook(state) { appState = state; }

function canOperate() { return document.body.classList.contains("can-operate"); }

// the licence corner within SNAP_PX of a click, as { lat, lon, mine }, or null
export function snapCorner(lat, lon) {
  const map = getMap();
  const at = map.latLngToContainerPoint([lat, lon]);
  let best = null;
  for (const m of appState?.mines?.values() ?? []) {
    const g = m.licensed_area;
    if (!g) continue;
    const polys = g.type === "MultiPolygon" ? g.coordinates : [g.coordinates];
    for (const ring of polys.flat()) {
      for (const [x, y] of ring) {
        const d = at.distanceTo(map.latLngToContainerPoint([y, x]));
        if (d <= SNAP_PX && (!best || d < best.d)) best = { d, lat: y, lon: x, mine: m.name };
      }
    }
  }
  return best;
}

function rangeText(m) {
  return m < 1000 ? t("camera.range_m", { n: Math.round(m) }) : t("camera.range_km", { n: (m / 1000).toFixed(1) });
}

function reasonText(o) {
  // the server's reason code in the page's language; its English text as the tooltip
  return t(`look.code.${o.code}`, { camera: o.name, range: o.range_m == null ? "" : rangeText(o.range_m) });
}

function setStatus(box, text, state) {
  // in the popup, and in the camera tab's note line (the view switches there)
  const p = box.querySelector(".look-status");
  p.textContent = text;
  if (state) p.dataset.state = state; else delete p.dataset.state;
  const note = document.getElementById("cam-pick");
  if (note && box.dataset.commandId) note.textContent = text;
}

async function follow(box, cmd) {
  // the command's state until the detector side reports it (or a minute passes)
  clearInterval(look.follow);
  const until = Date.now() + FOLLOW_FOR_MS;
  look.follow = setInterval(async () => {
    if (Date.now() > until) { clearInterval(look.follow); return; }
    try {
      const items = (await api(`/cameras/${cmd.camera_id}/commands?limit=50`)).items;
      const c = items.find((i) => i.id === cmd.id);
      if (!c) return;
      setStatus(box, t(`look.status.${c.status}`, { camera: box.dataset.cameraName ?? "", error: c.error ?? "" }), c.status);
      if (DONE.has(c.status)) clearInterval(look.follow);
    } catch { /* the next tick tries again */ }
  }, FOLLOW_MS);
}

async function go(box, lat, lon, cameraId, target) {
  box.querySelectorAll("button").forEach((b) => { b.disabled = true; });
  setStatus(box, t("look.sending"), "sending");
  try {
    const r = await api("/cameras/look", {
      method: "POST",
      body: { camera_id: cameraId, longitude: lon, latitude: lat, field_width_m: look.width, ...target },
    });
    box.dataset.cameraName = r.option.name;
    box.dataset.commandId = r.command.id;
    setStatus(box, t("look.status.queued", { camera: r.option.name }), "queued");
    follow(box, r.command);
    appState?.show?.("camera");
    revealCamera(appState, r.command.camera_id);
  } catch (e) {
    // a move a moment ago, or a camera that cannot see it (another user's change): in words
    const why = e.status === 429 ? t("look.too_soon") : e.status === 409 ? t("look.cannot_now") : e.message;
    setStatus(box, t("look.failed", { error: why }), "failed");
    if (e.status === 409) fill(box, lat, lon, target); // what each camera can do now
  } finally {
    box.querySelectorAll("button").forEach((b) => { b.disabled = false; });
  }
}

async function fill(box, lat, lon, target) {
  const list = box.querySelector(".look-cams");
  list.replaceChildren(el("li", { class: "look-busy" }, t("look.busy")));
  let r;
  try {
    r = await api(`/cameras/look?longitude=${lon}&latitude=${lat}&field_width_m=${look.width}`);
  } catch (e) {
    list.replaceChildren(el("li", {}, t("look.failed", { error: e.message })));
    return;
  }
  list.replaceChildren();
  for (const o of r.options) {
    if (o.can_see) {
      const zoom = o.ptz ? ` · ${o.ptz.zoom.toFixed(1)}×` : "";
      const label = `${o.name} · ${rangeText(o.range_m)}${zoom}${o.camera_id === r.best_camera_id ? ` · ${t("look.best")}` : ""}`;
      list.append(el("li", {}, el("button", {
        type: "button", class: "look-go", "data-camera-id": o.camera_id,
        title: o.zoom_clamped ? t("look.clamped", { m: Math.round(o.field_width_m) }) : "",
        onclick: () => go(box, lat, lon, o.camera_id, target),
      }, label)));
    } else {
      list.append(el("li", { class: "look-no", "data-camera-id": o.camera_id, "data-code": o.code, title: o.reason ?? "" },
        reasonText(o)));
    }
  }
  if (r.best_camera_id == null) list.append(el("li", { class: "look-none" }, t("look.none")));
}

// the "look there" controls for a point (null for a user who may not move cameras)
export function lookControls(lat, lon, target = { target_kind: "map" }) {
  if (!canOperate()) return null;
  const widths = el("select", { class: "look-width", "aria-label": t("look.width") });
  for (const w of WIDTHS) widths.append(el("option", { value: w }, t("look.width_m", { n: w })));
  widths.value = String(WIDTHS.includes(look.width) ? look.width : 100);
  const box = el("div", { class: "look", "data-lat": lat, "data-lon": lon },
    el("h4", {}, t("look.title")),
    el("label", {}, `${t("look.width")} `, widths),
    el("ul", { class: "look-cams" }),
    el("p", { class: "look-status", role: "status" }));
  widths.addEventListener("change", () => {
    look.width = Number(widths.value);
    localStorage.setItem("pw.lookWidth", String(look.width));
    fill(box, lat, lon, target);
  });
  fill(box, lat, lon, target);
  return box;
}
