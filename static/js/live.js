// Live video in the camera view: the camera's live source, relayed by the server as MJPEG
// (GET /api/v1/cameras/{id}/live.mjpeg, multipart/x-mixed-replace), read with fetch() and
// parsed here part by part. Each picture is decoded off screen (createImageBitmap) and drawn
// on the view's canvas with the overlay of its own PTZ (fetched again only when the PTZ
// changes) and the boxes of the detections of its moment (boxesAt: matched by capture
// time, held at most HOLD_MS, none from before the last PTZ change).
// A slow page skips pictures: only the newest one waiting is decoded. The badge says
// "stale" when no picture came for 2 frame intervals, and keeps an X-Live-Error part's
// error until a newer picture arrives.
//
// The stream runs only while the single view of that camera is on screen: a camera switch,
// the grid, another tab, a hidden browser tab or the "Live" switch turned off aborts the
// fetch, so that the server's viewer count drops and an unwatched camera is not streamed.
// What is drawn is on the canvas for tests: data-live="1", data-live-seq,
// data-live-captured-at, data-live-ptz (JSON native pan/tilt/zoom), data-live-overlay
// (ptzKey of the overlay drawn, "" when none), data-boxes.
import { api } from "./api.js";
import { el } from "./dom.js";
import { t } from "./i18n.js";
import { drawDetections, drawMark, drawOverlay, getMark, ptzKey, scaleFor, showCamera, showLiveFrame } from "./camera.js";

const STORE = "pitwatch.camera.live"; // "0": the switch was turned off in this browser
const CRLF2 = new Uint8Array([13, 10, 13, 10]);
const MAX_PART = 20 * 1024 * 1024; // a part declaring more is an error, not a buffer
const MAX_HEAD = 16384; // a part's delimiter and headers
const RETRY_MS = [1000, 2000, 5000, 10000];
const live = {
  state: null,
  id: null, // the camera being streamed (or retried), null when stopped
  ctrl: null, // AbortController of its fetch
  shows: null, // the camera whose live picture is on the canvas
  pending: null, // the newest picture not yet decoded: { head, body }
  decoding: false,
  overlays: new Map(), // ptzKey -> overlay (or null when it could not be had)
  overlayWanted: null, // the ptz whose overlay is on its way
  dets: [],
  detTimer: null,
  newestAt: null, // X-Captured-At (ms) of the newest picture part of this stream
  drawnAt: 0, // Date.now() when the last picture was drawn
  staleTimer: null,
  badgeAt: 0,
  attempt: 0, // failed connections in a row
  resume: null, // the camera to stream again when the browser tab is shown
};

function wantsLive() {
  try { return localStorage.getItem(STORE) !== "0"; } catch { return true; }
}

function canvas() { return document.getElementById("cam-canvas"); }

function badge() {
  // "LIVE · delay n ms" over the picture (made once, inside #cam-view)
  let b = document.getElementById("cam-live-badge");
  if (!b) {
    b = el("span", { id: "cam-live-badge", class: "live-badge", hidden: "" });
    document.getElementById("cam-view").append(b);
  }
  return b;
}

function say(text, kind = "") {
  const b = badge();
  b.textContent = text;
  b.dataset.state = kind;
  b.hidden = !text;
}

function toggle() {
  // the "Live" switch in the camera bar (made once)
  let b = document.getElementById("cam-live");
  if (!b) {
    b = el("button", { id: "cam-live", type: "button", class: "live-toggle", title: t("live.toggle_title"), "aria-pressed": "false", hidden: "" }, t("live.toggle"));
    document.querySelector("#tab-camera .cam-bar").append(b);
    b.onclick = () => {
      const on = b.getAttribute("aria-pressed") !== "true";
      try { localStorage.setItem(STORE, on ? "1" : "0"); } catch { /* storage off: this page only */ }
      const id = Number(document.getElementById("cam-select").value);
      if (!on) stopLive();
      b.setAttribute("aria-pressed", String(on));
      if (id) showCamera(live.state, id); // live again, or the latest stored frame
    };
  }
  return b;
}

// whether the live picture of camera `id` is on the canvas (the stored frames are not drawn)
export function liveShows(id) { return live.shows === id; }

// the single view shows camera `id`: stream it when it has a live source and the switch is
// on; any other camera's stream stops
export function syncLive(state, id) {
  live.state = state;
  const cam = state.cameras?.get(id);
  const b = toggle();
  b.hidden = !cam?.live_source;
  b.setAttribute("aria-pressed", String(Boolean(cam?.live_source) && wantsLive()));
  if (!cam?.live_source || !wantsLive()) return stopLive();
  if (document.hidden) { // streamed when the browser tab is shown again
    stopLive();
    live.resume = id;
    return;
  }
  if (live.id === id) return;
  stopLive();
  live.attempt = 0;
  start(id);
}

// stop streaming (the fetch aborted: the server forgets this viewer)
export function stopLive() {
  live.ctrl?.abort();
  clearTimeout(live.detTimer);
  clearInterval(live.staleTimer);
  Object.assign(live, {
    id: null, ctrl: null, pending: null, dets: [], overlayWanted: null, ptzKey: null, ptzSince: 0,
    newestAt: null, drawnAt: 0, staleTimer: null,
  });
  if (live.shows !== null) {
    live.shows = null;
    const c = canvas();
    for (const k of ["live", "liveSeq", "liveCapturedAt", "livePtz", "liveOverlay"]) delete c.dataset[k];
    document.getElementById("cam-view").classList.remove("cam-live");
  }
  say("");
}

function start(id) {
  const ctrl = new AbortController();
  clearInterval(live.staleTimer);
  Object.assign(live, { id, ctrl, newestAt: null, staleTimer: setInterval(checkStale, 250) });
  live.overlays.clear();
  say(t("live.connecting"), "connecting");
  // the detections are loaded when the first picture arrives (their window is its time)
  read(id, ctrl.signal).catch((e) => {
    const stopped = ctrl.signal.aborted;
    ctrl.abort(); // a failed parse must not leave the response open (a viewer on the server)
    if (stopped || live.ctrl !== ctrl) return;
    if (e.status === 409 || e.status === 404) return stopLive(); // no source (any more)
    say(t("live.error", { error: e.message }), "error");
    const wait = RETRY_MS[Math.min(live.attempt++, RETRY_MS.length - 1)];
    setTimeout(() => { if (live.ctrl === ctrl && !document.hidden) start(id); }, wait);
  });
}

function checkStale() {
  // no picture for 2 frame intervals: the badge says so (an error badge is kept)
  const state = badge().dataset.state;
  if (live.id === null || live.shows !== live.id || !live.drawnAt || (state !== "live" && state !== "stale")) return;
  const fps = live.state?.cameras?.get(live.id)?.live_max_fps || 5;
  const age = Date.now() - live.drawnAt;
  if (age > 2000 / fps) say(t("live.stale", { s: (age / 1000).toFixed(1) }), "stale");
}

// the bytes received and not yet parsed: one buffer, its capacity doubled when full
class Bytes {
  constructor() { this.buf = new Uint8Array(65536); this.start = 0; this.end = 0; }
  get length() { return this.end - this.start; }
  view() { return this.buf.subarray(this.start, this.end); }
  take(n) { this.start += n; }
  push(chunk) {
    if (this.end + chunk.length > this.buf.length) { // the unread bytes moved to the front
      const need = this.length + chunk.length;
      let cap = this.buf.length;
      while (cap < need) cap *= 2;
      if (cap === this.buf.length) this.buf.copyWithin(0, this.start, this.end);
      else { const next = new Uint8Array(cap); next.set(this.view()); this.buf = next; }
      this.end = this.length;
      this.start = 0;
    }
    this.buf.set(chunk, this.end);
    this.end += chunk.length;
  }
}

function malformed(why) { return new Error(t("live.malformed", { why })); }

function startsWith(buf, pat, at) {
  if (buf.length < at + pat.length) return false;
  for (let j = 0; j < pat.length; j++) if (buf[at + j] !== pat[j]) return false;
  return true;
}

function indexOf(buf, pat, from = 0) {
  outer: for (let i = from; i <= buf.length - pat.length; i++) {
    for (let j = 0; j < pat.length; j++) if (buf[i + j] !== pat[j]) continue outer;
    return i;
  }
  return -1;
}

async function read(id, signal) {
  const r = await fetch(`/api/v1/cameras/${id}/live.mjpeg`, { credentials: "same-origin", cache: "no-store", signal });
  if (!r.ok) {
    let detail = r.statusText;
    try { detail = (await r.json()).detail; } catch { /* not JSON */ }
    throw Object.assign(new Error(String(detail)), { status: r.status });
  }
  const m = /boundary="?([^";,\s]+)"?/i.exec(r.headers.get("content-type") ?? "");
  if (!m) throw malformed("Content-Type");
  const mark = new TextEncoder().encode(`--${m[1]}`); // the delimiter line (RFC 2046)
  const reader = r.body.getReader();
  const text = new TextDecoder();
  const bytes = new Bytes();
  let head = null; // the headers of the part whose body is awaited
  let n = 0;
  for (;;) {
    const { value, done } = await reader.read();
    if (done) throw new Error(t("live.ended"));
    bytes.push(value);
    for (;;) { // every whole part: "--boundary", headers, then Content-Length bytes
      if (!head) {
        const b = bytes.view();
        let i = 0;
        while (i < b.length && (b[i] === 13 || b[i] === 10)) i++; // the line end of the part before
        const end = indexOf(b, CRLF2, i);
        if (end < 0) {
          if (b.length - i > MAX_HEAD) throw malformed("headers");
          if (b.length - i >= mark.length && !startsWith(b, mark, i)) throw malformed("boundary");
          break;
        }
        if (!startsWith(b, mark, i)) throw malformed("boundary");
        if (b[i + mark.length] === 45) throw new Error(t("live.ended")); // "--boundary--": the last
        head = {};
        for (const line of text.decode(b.subarray(i + mark.length, end)).split("\r\n")) {
          const k = line.indexOf(":");
          if (k > 0) head[line.slice(0, k).trim().toLowerCase()] = line.slice(k + 1).trim();
        }
        n = Number(head["content-length"]);
        if (!Number.isInteger(n) || n < 0 || n > MAX_PART) throw malformed("Content-Length");
        bytes.take(end + 4);
      }
      if (bytes.length < n) break;
      const body = bytes.view().slice(0, n);
      bytes.take(n);
      const h = head;
      head = null;
      if (h["x-live-error"]) say(t("live.error", { error: h["x-live-error"] }), "error");
      else if ((h["content-type"] ?? "").startsWith("image/")) {
        const at = Date.parse(h["x-captured-at"]);
        const first = live.newestAt === null;
        if (Number.isFinite(at)) live.newestAt = Math.max(live.newestAt ?? at, at);
        if (first && live.newestAt !== null) loadDetections(id, signal);
        live.pending = { head: h, body };
        if (!live.decoding) decode(id, signal);
      }
    }
  }
}

async function decode(id, signal) {
  live.decoding = true;
  try {
    while (live.pending && !signal.aborted) {
      const { head, body } = live.pending;
      live.pending = null;
      let bmp;
      try {
        bmp = await createImageBitmap(new Blob([body], { type: "image/jpeg" }));
      } catch {
        continue; // a picture that does not decode is skipped
      }
      if (!signal.aborted && live.id === id) draw(id, head, bmp, signal);
      bmp.close();
    }
  } finally {
    live.decoding = false;
  }
}

function ptzOf(head) {
  try {
    const p = JSON.parse(head["x-ptz"] ?? "null");
    return p && [p.pan, p.tilt, p.zoom].every(Number.isFinite) ? { pan: p.pan, tilt: p.tilt, zoom: p.zoom } : null;
  } catch {
    return null;
  }
}

function overlayFor(id, ptz, signal) {
  // the overlay at this PTZ if known; else one fetch at a time, for the newest PTZ asked
  const key = ptzKey(ptz);
  if (live.overlays.has(key)) return live.overlays.get(key);
  if (live.overlayWanted) { live.overlayWanted = ptz; return null; }
  live.overlayWanted = ptz;
  api(`/cameras/${id}/overlay?${new URLSearchParams(ptz)}`, { signal })
    .then((ov) => live.overlays.set(key, ov))
    .catch(() => { if (!signal.aborted) live.overlays.set(key, null); })
    .finally(() => {
      const next = live.overlayWanted;
      live.overlayWanted = null;
      if (live.overlays.size > 50) live.overlays.delete(live.overlays.keys().next().value);
      if (!signal.aborted && next && ptzKey(next) !== key) overlayFor(id, next, signal);
    });
  return null;
}

function loadDetections(id, signal) {
  // the camera's detections of the minute before its newest picture (again when it reports
  // new ones): the picture's capture time, not this browser's clock, which may be off
  const since = new Date((live.newestAt ?? Date.now()) - 60000).toISOString();
  api(`/detections?${new URLSearchParams({ camera_id: id, since, limit: 200 })}`, { signal })
    .then((page) => { if (live.id === id) live.dets = page.items; })
    .catch(() => { /* no boxes until the next try */ });
}

document.addEventListener("pw:event", (e) => {
  if (e.detail?.type !== "detection.located" || e.detail.data?.camera_id !== live.id || !live.ctrl) return;
  if (live.detTimer) return;
  const { id, ctrl } = live;
  live.detTimer = setTimeout(() => { live.detTimer = null; if (live.ctrl === ctrl) loadDetections(id, ctrl.signal); }, 500);
});

// the boxes for a picture captured at `time` (ms): per track the newest detection captured
// no later than the picture (plus `half` a frame interval) and at most HOLD_MS before it,
// since the camera last changed its PTZ. A detector reports a few times a second at most,
// and its answer arrives after the picture: matching by capture time, the box a picture
// shows is the one of its own moment, never a later one, and a box outlives its detection
// by HOLD_MS at most.
const HOLD_MS = 2500;
function boxesAt(time, ptz, half) {
  const key = ptzKey(ptz);
  if (live.ptzKey !== key) Object.assign(live, { ptzKey: key, ptzSince: time });
  const newest = new Map();
  for (const d of live.dets) {
    const at = Date.parse(d.captured_at);
    if (at > time + half || at < time - HOLD_MS || at < live.ptzSince - half) continue;
    const track = d.track_id ?? `d${d.id}`;
    const had = newest.get(track);
    if (!had || at > had.at) newest.set(track, { at, d });
  }
  return [...newest.values()].map((x) => x.d);
}

function draw(id, head, bmp, signal) {
  const c = canvas();
  const cam = live.state.cameras.get(id);
  const w = cam?.image_width ?? bmp.width;
  const h = cam?.image_height ?? bmp.height;
  if (c.width !== w || c.height !== h) { c.width = w; c.height = h; }
  const ctx = c.getContext("2d");
  ctx.drawImage(bmp, 0, 0, w, h); // in the camera's frame pixels, as the overlay is
  const k = scaleFor(c, w);
  const ptz = ptzOf(head);
  const at = head["x-captured-at"];
  const time = Date.parse(at);
  let dets = [];
  let drawn = "";
  if (ptz) {
    const ov = overlayFor(id, ptz, signal);
    if (ov) { drawOverlay(ctx, ov, k); drawn = ptzKey(ptz); }
    dets = boxesAt(time, ptz, 500 / (cam?.live_max_fps || 5));
    drawDetections(ctx, dets, k);
    const m = getMark();
    if (m && m.cameraId === id && ptzKey(m.ptz) === ptzKey(ptz)) drawMark(ctx, m, k);
  }
  Object.assign(c.dataset, {
    live: "1", cameraId: String(id), liveSeq: head["x-frame-seq"] ?? "", liveCapturedAt: at ?? "",
    livePtz: JSON.stringify(ptz), liveOverlay: drawn, boxes: JSON.stringify(dets.map((d) => ({ id: d.id, camera_id: d.camera_id, bbox: d.bbox }))),
  });
  delete c.dataset.frameId;
  live.attempt = 0;
  if (live.shows !== id) {
    live.shows = id;
    const view = document.getElementById("cam-view");
    view.classList.add("cam-live");
    view.classList.remove("cam-switching");
    document.getElementById("cam-caption")?.setAttribute("hidden", "");
  }
  if (ptz) showLiveFrame(id, { frame_id: null, width: w, height: h, ptz, captured_at: at });
  const now = Date.now();
  live.drawnAt = now;
  if (now - live.badgeAt > 500 || badge().dataset.state !== "live") { // at most twice a second
    live.badgeAt = now;
    say(t("live.badge", { ms: Number.isFinite(time) ? Math.max(0, now - time) : "?" }), "live");
  }
}

// the browser tab hidden: stop; shown again: the view's camera streams again
document.addEventListener("visibilitychange", () => {
  if (document.hidden) {
    const id = live.id;
    stopLive();
    live.resume = id;
  } else if (live.resume && live.state && !document.getElementById("tab-camera").hidden
    && !document.getElementById("cam-single").hidden && Number(document.getElementById("cam-select").value) === live.resume) {
    syncLive(live.state, live.resume);
    live.resume = null;
  }
});

// the camera tab left (another tab chosen): stop
const tab = document.getElementById("tab-camera");
if (tab) new MutationObserver(() => { if (tab.hidden) stopLive(); }).observe(tab, { attributes: true, attributeFilter: ["hidden"] });
