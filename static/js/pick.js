// A click on the map shows its point in the camera picture of the camera that sees it best.
//
// For every camera with a latest frame the point is projected with that frame's PTZ
// (POST /cameras/{id}/project). Of the cameras where it is in the frame and not hidden by
// terrain, the best is the nearest: /project gives no range (depth_m is along the optical
// axis), so the range is the horizontal distance from the camera's position to the point;
// cameras within RANGE_TIE_M of each other are ranked by how central the point is in their
// picture. If terrain hides it from all, the nearest camera with it in frame shows it,
// marked as hidden; if none has it in frame, no camera sees it. The camera tab switches to
// the chosen camera (in grid mode its cell is marked), a crosshair is drawn at (u, v), and
// a popup on the map says what was found with a button to open the camera view.
//
// The admin tools keep the click first: the polygon editor, the camera position picker
// (sites) and the reference-point pairing (admin). Each click takes a generation token and
// aborts the fetches of the one before: a slow answer of an earlier click is dropped.
import * as L from "/static/vendor/leaflet/leaflet-src.esm.js";
import { api } from "./api.js";
import { el } from "./dom.js";
import { t } from "./i18n.js";
import { getMap, markPoint } from "./map.js";
import { pickMap } from "./admin.js";
import { takeMapClick } from "./sites.js";
import { editing } from "./editor.js";
import { cameraMode, mayHaveFrame, revealCamera, setMark } from "./camera.js";
import { lookControls, snapCorner } from "./look.js";

const RANGE_TIE_M = 1; // ranges closer than this are a tie (cameras on one mast)
const EARTH_M = 6371008.8;
// what a click on these opens itself (a camera, an alarm): not a point to look for
const OWN_CLICK = ".camera-marker, .alarm-marker, .alarm-cluster, .leaflet-control";

const pick = { gen: 0, ctrl: null, popup: null };

function rad(d) { return (d * Math.PI) / 180; }

// horizontal distance (m) between two WGS84 points, haversine on the mean sphere
function groundRange(lat1, lon1, lat2, lon2) {
  const a = Math.sin(rad(lat2 - lat1) / 2) ** 2
    + Math.cos(rad(lat1)) * Math.cos(rad(lat2)) * Math.sin(rad(lon2 - lon1) / 2) ** 2;
  return 2 * EARTH_M * Math.asin(Math.min(1, Math.sqrt(a)));
}

function rangeText(m) {
  return m < 1000 ? t("camera.range_m", { n: Math.round(m) }) : t("camera.range_km", { n: (m / 1000).toFixed(1) });
}

async function seenBy(c, lat, lon, signal) {
  // where camera c's latest frame has the point, or null (no frame, no calibration, …)
  try {
    const f = await api(`/cameras/${c.id}/frames/latest`, { signal });
    const r = (await api(`/cameras/${c.id}/project`, {
      method: "POST", body: { ptz: f.ptz, points: [[lon, lat]] }, signal })).results[0];
    const off = Math.hypot(r.u / f.width - 0.5, r.v / f.height - 0.5); // 0 at the centre
    return { camera: c, frame: f, ...r, range: groundRange(c.latitude, c.longitude, lat, lon), off };
  } catch (e) {
    if (signal.aborted) throw e;
    return null;
  }
}

function best(list) {
  // the nearest; a tie in range goes to the camera with the point nearest its centre
  return [...list].sort((a, b) => (Math.abs(a.range - b.range) < RANGE_TIE_M ? a.off - b.off : a.range - b.range))[0];
}

function say(state, lat, lon, text, found, done = true, corner = null) {
  // the answer next to the point on the map, and in the camera tab (data-gen: the click it
  // answers, data-done once it is the answer and not the note that one is on its way)
  const map = getMap();
  document.getElementById("cam-pick").textContent = text;
  const body = el("div", { class: "pick-popup", id: "pick-popup", "data-gen": pick.gen, "data-done": done ? "1" : null },
    el("p", { class: "pick-text" }, text));
  if (found) {
    body.append(el("button", {
      type: "button", class: "pick-open", "data-camera-id": found,
      onclick: () => { map.closePopup(); state.show("camera"); },
    }, t("camera.pick_open")));
  }
  if (corner) body.prepend(el("p", { class: "pick-corner" }, t("look.corner", { mine: corner.mine })));
  // "look there": turn a camera to this point (users who may operate)
  const controls = done ? lookControls(lat, lon, corner ? { target_kind: "licence_corner" } : undefined) : null;
  if (controls) body.append(controls);
  pick.popup = L.popup({ className: "pick-popup-wrap", autoPan: true, maxWidth: 320 })
    .setLatLng([lat, lon]).setContent(body).openOn(map);
}

async function locate(state, lat, lon, corner = null) {
  const gen = ++pick.gen;
  pick.ctrl?.abort();
  const ctrl = new AbortController();
  pick.ctrl = ctrl;
  markPoint(lat, lon);
  say(state, lat, lon, t("camera.pick_busy"), null, false);
  let got;
  try {
    const cams = [...state.cameras.values()].filter(mayHaveFrame);
    got = (await Promise.all(cams.map((c) => seenBy(c, lat, lon, ctrl.signal)))).filter(Boolean);
  } catch (e) {
    if (gen !== pick.gen || ctrl.signal.aborted) return; // a newer click took over
    setMark(null);
    say(state, lat, lon, t("camera.pick_failed", { error: e.message }), null, true, corner);
    return;
  }
  if (gen !== pick.gen) return;
  pick.ctrl = null;
  if (!got.length) {
    setMark(null);
    say(state, lat, lon, t("camera.pick_no_frames"), null, true, corner);
    return;
  }
  const inFrame = got.filter((r) => r.in_frame);
  const seen = best(inFrame.filter((r) => r.visible));
  const hidden = seen ? null : best(inFrame);
  const chosen = seen ?? hidden;
  if (!chosen) {
    setMark(null);
    say(state, lat, lon, t("camera.pick_none"), null, true, corner);
    return;
  }
  const id = chosen.camera.id;
  setMark({ cameraId: id, lon, lat, u: chosen.u, v: chosen.v, ptz: chosen.frame.ptz, hidden: !seen });
  const vars = { camera: chosen.camera.name, range: rangeText(chosen.range), u: Math.round(chosen.u), v: Math.round(chosen.v) };
  let text = t(seen ? "camera.pick_seen" : "camera.pick_hidden", vars);
  if (cameraMode() === "grid") text += ` ${t("camera.pick_in_grid")}`;
  say(state, lat, lon, text, id, true, corner);
  revealCamera(state, id);
}

// a map click shows its point in the camera pictures, unless an admin tool takes it
export function initPick(state) {
  getMap().on("click", (e) => {
    const { lat, lng } = e.latlng;
    if (editing() || takeMapClick(lat, lng) || pickMap(lat, lng)) return;
    if (e.originalEvent?.target?.closest?.(OWN_CLICK)) return; // it opens a camera or an alarm
    const corner = snapCorner(lat, lng); // a click next to a licence corner is that corner
    if (corner) locate(state, corner.lat, corner.lon, corner);
    else locate(state, lat, lng);
  });
}
