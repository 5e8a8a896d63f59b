// Entry point: sign-in, tabs, live events.
import { api } from "./api.js";
import { el } from "./dom.js";
import { initMap, showAlarm, showCameraView, getMap, refreshDetections, noteFrame } from "./map.js";
import { loadAlarms, upsert } from "./alarms.js";
import { loadIncidents, reloadIncidents, openIncident } from "./incidents.js";
import { connect } from "./health.js";
import { alertAlarm, alertIncident, initNotify, noteIncident } from "./notify.js";
import { initPhone } from "./phone.js";
import { showCamera, refreshCamera, initCameraTab } from "./camera.js";
import { initPick } from "./pick.js";
import { initLook } from "./look.js";
import { showDetail } from "./detail.js";
import { drawChart } from "./charts.js";
import { initAdmin } from "./admin.js";
import { initSites } from "./sites.js";
import { loadVocabulary, terms } from "./vocab.js";
import { initI18n, setTimeZone } from "./i18n.js";
import { showLanguageSwitch, showWho, signInError } from "./header.js";

const state = {};

function show(tab) {
  for (const b of document.querySelectorAll("#tabs button")) b.classList.toggle("active", b.dataset.tab === tab);
  for (const s of document.querySelectorAll(".tab")) s.hidden = s.id !== `tab-${tab}`;
  if (tab === "map") getMap()?.invalidateSize();
  if (tab === "charts") drawChart(state);
  if (tab === "camera") {
    const sel = document.getElementById("cam-select");
    if (sel.value) showCamera(state, Number(sel.value));
  }
}

let detTimer = null;
function soon(fn, ms) {
  // at most one refresh per `ms` however many frames arrive
  if (detTimer) return;
  detTimer = setTimeout(() => { detTimer = null; fn(); }, ms);
}

// the live events, through the connection of static/js/health.js (its state in the header,
// retries, the banner; a reconnection reloads the lists). Each event is also dispatched on
// document as "pw:event" ({ type, data }) for modules that follow the stream on their own.
function live() {
  document.getElementById("status").hidden = false;
  const types = new Set(terms("live_events").map((x) => x.value));
  initNotify({
    incidents: types.has("incident.raised"), // alarms then alert through their incidents
    mineName: (id) => state.mines?.get(id)?.name,
    cameraName: (id) => state.cameras?.get(id)?.name,
    open: (what, id) => {
      if (what === "alarm") state.openDetail(id);
      else if (state.openIncident) state.openIncident(id);
      else if (document.getElementById("tab-incidents")) show("incidents");
    },
  });
  initPhone();
  // (a server gone again meanwhile is the indicator's news, not an error of the page)
  const detections = () => refreshDetections().catch((e) => console.warn(`detections not reloaded: ${e.message}`));
  const resync = () => {
    loadAlarms(state).catch((e) => console.warn(`alarm list not reloaded: ${e.message}`));
    reloadIncidents().catch((e) => console.warn(`incident list not reloaded: ${e.message}`));
    soon(detections, 500);
  };
  const handlers = {
    "alarm.raised": (a) => {
      upsert(a, true);
      showAlarm(a);
      alertAlarm(a); // only while the alarm has no incident: the incident's event alerts
    },
    "alarm.updated": (a) => {
      upsert(a, false);
      if (a.status) showAlarm(a);
    },
    // a new incident or one that got worse: the supervisor is alerted (sound, notification)
    "incident.raised": (i) => { noteIncident(i); alertIncident(i); },
    "incident.escalated": (i) => { noteIncident(i); alertIncident(i); },
    // (an acknowledged incident's new episode: no alert, and none for its alarm either)
    "incident.updated": (i) => noteIncident(i),
    "incident.ended": (i) => noteIncident(i),
    // the server could not replay everything missed while disconnected: reload the lists
    "stream.resync": resync,
    // the credentials behind the stream were revoked or expired
    "stream.closed": () => { conn.close(); location.reload(); },
    "camera.frame": (f) => {
      soon(detections, 3000);
      showCameraView(state.cameras.get(f.camera_id), f.ptz);
      noteFrame(f); // the camera's health colour
      const sel = document.getElementById("cam-select");
      if (!document.getElementById("tab-camera").hidden && Number(sel.value) === f.camera_id) refreshCamera(state, f.camera_id);
    },
  };
  const on = {};
  for (const type of new Set([...Object.keys(handlers), ...types])) {
    on[type] = (data) => {
      try {
        handlers[type]?.(data);
      } finally {
        document.dispatchEvent(new CustomEvent("pw:event", { detail: { type, data } }));
      }
    };
  }
  const conn = connect("/api/v1/events", on, { onResync: resync, onSignedOut: () => location.reload() });
  state.connection = conn;
}

async function start(me) {
  document.getElementById("signin").hidden = true;
  document.getElementById("app").hidden = false;
  document.getElementById("tabs").hidden = false;
  setTimeZone((await api("/auth/ui-config").catch(() => ({}))).time_zone); // times in the site's zone
  showWho(me); // name, language switch, sign-out
  for (const b of document.querySelectorAll("#tabs button")) b.onclick = () => show(b.dataset.tab);
  await loadVocabulary(); // legends, filters and labels are built from it
  await initMap(state);
  const sel = document.getElementById("cam-select");
  for (const c of state.cameras.values()) sel.append(el("option", { value: c.id }, c.name));
  sel.onchange = () => showCamera(state, Number(sel.value));
  state.show = show;
  state.openDetail = async (id) => { show("detail"); await showDetail(id); };
  document.getElementById("detail-back").onclick = () => show("alarms");
  await loadAlarms(state);
  state.openIncident = (id) => { show("incidents"); openIncident(id); };
  // the alarm page's link to its incident
  document.addEventListener("pitwatch:open-incident", (e) => { e.preventDefault(); state.openIncident(Number(e.detail.id)); });
  await loadIncidents(state);
  // a mail's link: index.html#incident-12 opens that incident (app/services/mail_items.py)
  const linked = /^#incident-(\d+)$/.exec(location.hash);
  if (linked) state.openIncident(Number(linked[1]));
  const admin = (me.scopes ?? []).includes("admin");
  document.getElementById("admin-tab").hidden = !admin;
  document.body.classList.toggle("can-operate", admin || (me.scopes ?? []).includes("operate"));
  if (admin) await Promise.all([initAdmin(), initSites(state)]);
  initCameraTab(state); // the camera tab: single view or grid of all cameras
  initPick(state); // a map click shows its point in the picture of the camera that sees it best
  initLook(state); // "look there": turn a camera to a point (map click, alarm, licence corner)
  live();
  document.body.dataset.ready = "1";
}

async function main() {
  await initI18n().catch((e) => console.warn(`language catalogue not loaded: ${e.message}`));
  try {
    if (!document.cookie.includes("pitwatch_csrf=")) throw new Error("not signed in");
    await start(await api("/auth/me"));
  } catch {
    document.getElementById("signin").hidden = false;
    showLanguageSwitch();
    document.getElementById("signin-form").onsubmit = async (ev) => {
      ev.preventDefault();
      const f = new FormData(ev.target);
      try {
        await api("/auth/login", { method: "POST", body: { username: f.get("username"), password: f.get("password") } });
        await start(await api("/auth/me"));
      } catch (e) {
        document.getElementById("signin-error").textContent = signInError(e);
      }
    };
  }
}

main();
