// The health of every camera as the server judges it (GET /api/v1/cameras/health): green,
// amber or red with the reasons (offline, drifted, dark, blurred, …), from its frames, its
// picture checks and its pose error. Fetched once at sign-in, again every 60 s, and soon
// after a camera check or a camera_fault alarm arrives live; the map's markers and camera
// list (map.js) and the pose panel (pose.js) listen with onHealth().
import { api } from "./api.js";
import { has, t } from "./i18n.js";

export const STATES = ["green", "amber", "red"];
const EVERY_MS = 60000;
const SOON_MS = 800; // a burst of events makes one request

const byCamera = new Map(); // camera id -> HealthOut
const listeners = new Set();
let soonTimer = null;
let started = false;
let loading = null;

// the health of camera `id` (undefined until known)
export function healthOf(id) {
  return byCamera.get(Number(id));
}

// call fn(map) now (if known) and after every refresh; returns an unsubscribe
export function onHealth(fn) {
  listeners.add(fn);
  if (byCamera.size) fn(byCamera);
  return () => listeners.delete(fn);
}

// fetch it again now (one request at a time; a failure keeps the last answer)
export function refreshHealth() {
  if (loading) return loading;
  loading = api("/cameras/health")
    .then((r) => {
      byCamera.clear();
      for (const h of r.items ?? []) byCamera.set(h.camera_id, h);
      for (const fn of listeners) {
        try { fn(byCamera); } catch (e) { console.warn(`camera health not shown: ${e.message}`); }
      }
    })
    .catch((e) => console.warn(`camera health not loaded: ${e.message}`))
    .finally(() => { loading = null; });
  return loading;
}

function soon() {
  if (soonTimer) return;
  soonTimer = setTimeout(() => { soonTimer = null; refreshHealth(); }, SOON_MS);
}

// start following (once, after sign-in)
export function startHealth() {
  if (started) return refreshHealth();
  started = true;
  setInterval(refreshHealth, EVERY_MS);
  document.addEventListener("pw:event", (e) => {
    const { type, data } = e.detail ?? {};
    if (type === "camera.checked" || type === "stream.resync") soon();
    else if ((type === "alarm.raised" || type === "alarm.updated") && data?.kind === "camera_fault") soon();
  });
  return refreshHealth();
}

// a state in words ("fault", "attention", "ok")
export function stateText(state) {
  return STATES.includes(state) ? t(`camhealth.state.${state}`) : t("camhealth.state_unknown");
}

// a reason code in words (the code itself for one this page does not know yet)
export function reasonText(code) {
  return has(`camhealth.reason.${code}`) ? t(`camhealth.reason.${code}`) : String(code);
}

// the reasons of a health answer in words, joined ("" when there are none)
export function reasonsText(h) {
  return (h?.reasons ?? []).map(reasonText).join(t("camhealth.reason_sep"));
}

// a one-line summary for a tooltip: "fault: pose drifted (0.30°), picture too dark"
export function healthSummary(h) {
  if (!h) return t("camhealth.state_unknown");
  const why = (h.reasons ?? []).map((r) => (r === "drifted" && h.pose_error_deg != null
    ? t("camhealth.drifted_by", { n: h.pose_error_deg.toFixed(2) }) : reasonText(r))).join(t("camhealth.reason_sep"));
  return why ? t("camhealth.summary", { state: stateText(h.state), reasons: why }) : stateText(h.state);
}
