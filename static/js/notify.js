// Alerts for the supervisor: a sound and a desktop notification (Notification API) for each
// new or escalated incident, each a setting remembered per browser (localStorage). Sound is
// on unless switched off; desktop notifications are asked for when switched on. The header's
// bell button opens the settings.
import { t } from "./i18n.js";
import { label } from "./vocab.js";

const KEYS = { sound: "pitwatch.alert.sound", desktop: "pitwatch.alert.desktop" };
const DEFAULTS = { sound: true, desktop: false };
const QUIET_MS = 1500; // alerts closer together than this make one sound
const SAME_MS = 3000; // the same incident alerted twice within this: one alert
// a server that groups alarms into incidents alerts through the incident's events; an alarm
// with no incident id waits this long for its incident's event before alerting on its own
const GROUP_WAIT_MS = 2000;
const GROUP_BEFORE_MS = 10000; // an incident event this much earlier counts too

let options = {}; // { mineName(id), cameraName(id), open(what, id) }
let audio = null;
let lastSound = -Infinity;
const recent = new Map(); // "incident:7:violation" → time of its alert
const incidentsSeen = []; // { at, mine, tracks } of recent incident events

// a setting of this browser: "sound" or "desktop"
export function setting(name) {
  const v = localStorage.getItem(KEYS[name]);
  return v === null ? DEFAULTS[name] : v === "1";
}

function remember(name, on) {
  localStorage.setItem(KEYS[name], on ? "1" : "0");
}

function permission() {
  return typeof Notification === "undefined" ? "unsupported" : Notification.permission;
}

// the audio context, made (or woken) at a user gesture: browsers keep it silent before one
function context() {
  const Ctx = window.AudioContext ?? window.webkitAudioContext;
  if (!Ctx) return null;
  audio ??= new Ctx();
  if (audio.state === "suspended") audio.resume().catch(() => {});
  return audio;
}

function unlockOnGesture() {
  const wake = () => {
    if (!setting("sound")) return; // nothing to wake; the next gesture may
    context();
    for (const e of ["pointerdown", "keydown", "touchstart"]) window.removeEventListener(e, wake, true);
  };
  for (const e of ["pointerdown", "keydown", "touchstart"]) window.addEventListener(e, wake, true);
}

// two short tones, unless sound is off (or one sounded a moment ago); whether it sounded
export function beep({ force = false } = {}) {
  if (!force && !setting("sound")) return false;
  const now = performance.now();
  if (!force && now - lastSound < QUIET_MS) return false;
  lastSound = now;
  const ctx = context();
  if (!ctx) return false;
  // one oscillator per sound: a high tone, then a lower one, with a short gap
  const at = ctx.currentTime;
  const gain = ctx.createGain();
  gain.gain.setValueAtTime(0.2, at);
  gain.gain.setValueAtTime(0, at + 0.15);
  gain.gain.setValueAtTime(0.2, at + 0.2);
  gain.connect(ctx.destination);
  const o = ctx.createOscillator();
  o.frequency.setValueAtTime(880, at);
  o.frequency.setValueAtTime(660, at + 0.2);
  o.connect(gain);
  o.start(at);
  o.stop(at + 0.4);
  return true;
}

function distanceText(m) {
  return m == null || Number.isNaN(Number(m)) ? "" : t("notify.distance", { n: Math.round(Number(m)) });
}

// a desktop notification, if switched on and allowed; a click focuses this tab and opens `what`
function desktop(title, body, tag, what, id) {
  if (!setting("desktop") || permission() !== "granted") return false;
  let n;
  try {
    n = new Notification(title, { body, tag, renotify: true });
  } catch {
    return false; // e.g. a browser that only notifies through a service worker
  }
  n.onclick = () => {
    window.focus();
    n.close();
    if (what) options.open?.(what, id);
  };
  return true;
}

function once(key) {
  const now = Date.now();
  const was = recent.get(key);
  recent.set(key, now);
  for (const [k, at] of recent) if (now - at > 60000) recent.delete(k);
  return !(was && now - was < SAME_MS);
}

// a new or escalated incident: one sound, one notification (mine, kind, distance outside)
export function alertIncident(incident) {
  if (!incident?.id || !once(`incident:${incident.id}:${incident.level}:${incident.kind}`)) return;
  const mine = incident.mine_id ? options.mineName?.(incident.mine_id) ?? `#${incident.mine_id}` : "";
  const title = t(incident.level === "violation" ? "notify.title_violation" : "notify.title_warning",
    { kind: label(incident.kind) });
  const body = [mine, distanceText(incident.max_distance_outside_m)].filter(Boolean).join(" · ");
  beep();
  desktop(title, body, `incident-${incident.id}`, "incident", incident.id);
}

// any incident event (raised, escalated, updated, ended): the incident speaks for its alarms
export function noteIncident(incident) {
  if (!incident) return;
  const now = Date.now();
  incidentsSeen.push({ at: now, mine: incident.mine_id ?? null, tracks: incident.track_ids ?? [] });
  while (incidentsSeen.length && now - incidentsSeen[0].at > 60000) incidentsSeen.shift();
}

function grouped(alarm, since) {
  if (alarm.kind === "camera_fault") return false; // a camera's fault is in no incident
  return incidentsSeen.some((s) => s.at >= since && s.mine === (alarm.mine_id ?? null)
    && (!alarm.track_id || !s.tracks.length || s.tracks.includes(alarm.track_id)));
}

// a new alarm: alerted here only while it belongs to no incident (otherwise the incident's
// own event alerts or, for an acknowledged incident, rightly stays quiet: one excursion
// makes one sound). With a server that groups (opts.incidents) an alarm without an
// incident id waits a moment for its incident's event, which may follow it.
export function alertAlarm(alarm) {
  if (!alarm?.id || alarm.incident_id != null) return;
  if (!options.incidents) {
    alarmNow(alarm);
    return;
  }
  const since = Date.now() - GROUP_BEFORE_MS;
  setTimeout(() => { if (!grouped(alarm, since)) alarmNow(alarm); }, GROUP_WAIT_MS);
}

function alarmNow(alarm) {
  if (!once(`alarm:${alarm.id}`)) return;
  const mine = alarm.mine_id ? options.mineName?.(alarm.mine_id) ?? `#${alarm.mine_id}` : "";
  const cam = alarm.camera_id ? options.cameraName?.(alarm.camera_id) ?? "" : "";
  const title = t("notify.title_alarm", { kind: label(alarm.kind) });
  const fault = alarm.kind === "camera_fault"; // no machine: no mine, no distance
  const body = (fault ? [cam] : [mine, distanceText(alarm.max_distance_outside_m), cam]).filter(Boolean).join(" · ");
  beep();
  desktop(title, body, `alarm-${alarm.id}`, "alarm", alarm.id);
}

// what the panel says about desktop notifications
function desktopNote() {
  const p = permission();
  if (p === "unsupported") return t("notify.unsupported");
  if (p === "denied") return t("notify.denied");
  if (setting("desktop") && p === "granted") return t("notify.allowed");
  return "";
}

function render() {
  const sound = document.getElementById("notify-sound");
  const desk = document.getElementById("notify-desktop");
  if (!sound || !desk) return;
  sound.checked = setting("sound");
  desk.checked = setting("desktop") && permission() === "granted";
  desk.disabled = permission() === "unsupported";
  document.getElementById("notify-note").textContent = desktopNote();
  const bell = document.getElementById("notify-button");
  bell.dataset.sound = sound.checked ? "on" : "off";
  bell.dataset.desktop = desk.checked ? "on" : "off";
}

async function switchDesktop(on) {
  if (!on) {
    remember("desktop", false);
    render();
    return;
  }
  let p = permission();
  if (p === "default") {
    try {
      p = await Notification.requestPermission();
    } catch {
      p = permission();
    }
  }
  remember("desktop", p === "granted");
  render();
}

function togglePanel(open) {
  const panel = document.getElementById("notify-panel");
  const bell = document.getElementById("notify-button");
  panel.hidden = !open;
  bell.setAttribute("aria-expanded", String(open));
  if (open) render();
}

// wire the bell and its panel; `opts`: mineName(id), cameraName(id), open("incident"|"alarm", id),
// incidents (whether the server announces incident events)
export function initNotify(opts = {}) {
  options = opts;
  unlockOnGesture();
  const bell = document.getElementById("notify-button");
  const panel = document.getElementById("notify-panel");
  if (!bell || !panel) return;
  bell.onclick = (e) => { e.stopPropagation(); togglePanel(panel.hidden); };
  document.getElementById("notify-sound").onchange = (e) => {
    remember("sound", e.target.checked);
    if (e.target.checked) context(); // this change is a gesture: wake the audio now
    render();
  };
  document.getElementById("notify-desktop").onchange = (e) => switchDesktop(e.target.checked);
  document.getElementById("notify-test").onclick = () => {
    beep({ force: true });
    desktop(t("notify.test_title"), t("notify.test_body"), "pitwatch-test", null, null);
  };
  document.getElementById("notify-close").onclick = () => togglePanel(false);
  document.addEventListener("click", (e) => {
    if (!panel.hidden && !panel.contains(e.target) && e.target !== bell) togglePanel(false);
  });
  document.addEventListener("keydown", (e) => {
    if (e.key === "Escape" && !panel.hidden) { togglePanel(false); bell.focus(); }
  });
  render();
}
