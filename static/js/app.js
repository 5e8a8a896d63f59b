// Entry point: sign-in, tabs, live events.
import { api } from "./api.js";
import { el } from "./dom.js";
import { initMap, showAlarm, showCameraView, getMap, refreshDetections, noteFrame } from "./map.js";
import { loadAlarms, upsert, beep } from "./alarms.js";
import { showCamera, refreshCamera, markPixel } from "./camera.js";
import { showDetail } from "./detail.js";
import { drawChart } from "./charts.js";
import { initAdmin, pickMap } from "./admin.js";
import { initSites, takeMapClick } from "./sites.js";
import { editing } from "./editor.js";
import { loadVocabulary } from "./vocab.js";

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

function live() {
  const es = new EventSource("/api/v1/events");
  es.addEventListener("alarm.raised", (e) => {
    const a = JSON.parse(e.data);
    upsert(a, true);
    showAlarm(a);
    beep();
  });
  es.addEventListener("alarm.updated", (e) => {
    const a = JSON.parse(e.data);
    upsert(a, false);
    if (a.status) showAlarm(a);
  });
  // the server could not replay everything missed while disconnected: reload the lists
  es.addEventListener("stream.resync", () => { loadAlarms(state); soon(refreshDetections, 500); });
  // the credentials behind the stream were revoked or expired
  es.addEventListener("stream.closed", () => { es.close(); location.reload(); });
  es.addEventListener("camera.frame", (e) => {
    const f = JSON.parse(e.data);
    soon(refreshDetections, 3000);
    showCameraView(state.cameras.get(f.camera_id), f.ptz);
    noteFrame(f); // the camera's health colour
    const sel = document.getElementById("cam-select");
    if (!document.getElementById("tab-camera").hidden && Number(sel.value) === f.camera_id) refreshCamera(state, f.camera_id);
  });
}

async function start(me) {
  document.getElementById("signin").hidden = true;
  document.getElementById("app").hidden = false;
  document.getElementById("tabs").hidden = false;
  const who = document.getElementById("who");
  who.replaceChildren(el("span", {}, `${me.name} (${me.role ?? me.kind})`),
    el("button", { id: "signout", onclick: async () => { await api("/auth/logout", { method: "POST" }); location.reload(); } }, "Sign out"));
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
  const admin = (me.scopes ?? []).includes("admin");
  document.getElementById("admin-tab").hidden = !admin;
  document.body.classList.toggle("can-operate", admin || (me.scopes ?? []).includes("operate"));
  if (admin) await Promise.all([initAdmin(), initSites(state)]);
  getMap().on("click", async (e) => {
    const { lat, lng } = e.latlng;
    if (editing() || takeMapClick(lat, lng) || pickMap(lat, lng) || !state.shownFrame) return;
    // where this map point falls in the picture of the camera shown in the camera tab
    const f = state.shownFrame;
    const cam = state.shownCamera;
    const r = (await api(`/cameras/${cam}/project`, {
      method: "POST", body: { ptz: f.ptz, points: [[lng, lat]] } })).results[0];
    const out = document.getElementById("cam-pick");
    if (r.in_frame) {
      if (!markPixel(r.u, r.v, cam)) return; // another camera is shown now
      out.textContent = `map point → pixel (${Math.round(r.u)}, ${Math.round(r.v)})${r.visible ? "" : ", hidden by terrain"}`;
    } else {
      out.textContent = "that map point is outside the picture";
    }
  });
  live();
  document.body.dataset.ready = "1";
}

async function main() {
  try {
    if (!document.cookie.includes("pitwatch_csrf=")) throw new Error("not signed in");
    await start(await api("/auth/me"));
  } catch {
    document.getElementById("signin").hidden = false;
    document.getElementById("signin-form").onsubmit = async (ev) => {
      ev.preventDefault();
      const f = new FormData(ev.target);
      try {
        await api("/auth/login", { method: "POST", body: { username: f.get("username"), password: f.get("password") } });
        await start(await api("/auth/me"));
      } catch (e) {
        document.getElementById("signin-error").textContent = e.message;
      }
    };
  }
}

main();
