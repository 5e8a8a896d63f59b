// The camera view: the latest frame with the licence boundaries, restricted zones, the
// horizon and skyline, and the detection boxes drawn on a canvas, captioned with the
// frame's capture time and PTZ. The camera tab shows one camera ("single") or all of them
// (the grid of static/js/grid.js, drawn by the same functions exported here).
//
// Every load has a generation token: a camera switch (or a refresh) takes the next one and
// aborts the fetches of the one before, and an answer whose token is no longer the current
// one is dropped. The frame, its overlay and its detections are all fetched (and the JPEG
// decoded) before anything is drawn, then drawn in one go: until then the previous
// complete picture stays. What was drawn is on the canvas for tests: data-camera-id,
// data-frame-id, data-boxes (set only when a complete picture is drawn) and data-mark
// (the map point marked on it, see setMark).
import { api } from "./api.js";
import { el, when } from "./dom.js";
import { t } from "./i18n.js";
import { markPoint } from "./map.js";
import { pickPixel } from "./admin.js";
import { colour, overlayColour, relationColour } from "./palette.js";
import { className, label } from "./vocab.js";
import { markGrid, showGrid, stopGrid } from "./grid.js";
import { showPose } from "./pose.js";
import { showPatrol } from "./patrol.js";
import { liveShows, stopLive, syncLive } from "./live.js";
import { implausible, implausibleTooltip, measuredText, showImplausible, verdictLabel } from "./physics.js";

// Drawing. Everything is drawn in frame pixels; `k` scales line widths and text for a
// picture shown much smaller than its frame (a grid cell, a phone), see scaleFor.

// the `k` for a canvas showing a frame `width` pixels wide: text and lines about as large on
// screen as on a full-HD screen's single view, however small the picture is shown
export function scaleFor(canvas, width) {
  const shown = canvas.clientWidth;
  if (!shown) return 1;
  return Math.min(8, Math.max(1, (0.7 * width) / shown));
}

// a box's label: class and relation with the distance to the licence edge; for an
// implausible detection (drawn greyed) class, verdict and what was measured
export function boxText(d) {
  if (implausible(d)) return [className(d.class), verdictLabel(d.plausibility), measuredText(d)].filter(Boolean).join(" ");
  const b = d.boundary_distance_m ?? d.distance_m; // signed distance to the licence edge
  const dist = b == null ? "" : ` ${t("camera.box_distance", { n: `${b > 0 ? "+" : ""}${Math.round(b)}` })}`;
  return `${className(d.class)} ${label(d.relation)}${dist}`;
}

export function drawDetections(ctx, dets, k = 1) {
  // boxes of the detections sent with (or near) this frame, coloured by relation; an
  // implausible one (physics, issue 21: no alarm) grey, dashed and faint
  ctx.font = `${Math.round(18 * k)}px system-ui`;
  for (const d of dets) {
    const [x1, y1, x2, y2] = d.bbox;
    const grey = implausible(d);
    const c = grey ? colour("implausible") : relationColour(d.relation);
    ctx.save();
    ctx.globalAlpha = grey ? 0.65 : 1;
    ctx.setLineDash(grey ? [6 * k, 4 * k] : []);
    ctx.strokeStyle = c;
    ctx.lineWidth = 2 * k;
    ctx.strokeRect(x1, y1, x2 - x1, y2 - y1);
    ctx.setLineDash([]);
    const text = boxText(d);
    // above the box, moved left (or below it) where it would leave the picture
    const w = ctx.measureText(text).width + 8 * k;
    const lx = Math.max(0, Math.min(x1, ctx.canvas.width - w));
    const ly = y1 - 22 * k >= 0 ? y1 - 22 * k : y2 + 2 * k;
    ctx.fillStyle = colour("label-bg");
    ctx.fillRect(lx, ly, w, 20 * k);
    ctx.fillStyle = c;
    ctx.globalAlpha = grey ? 0.9 : 1; // a faint box, but its words legible
    ctx.fillText(text, lx + 4 * k, ly + 15 * k);
    ctx.restore();
  }
}

export function drawHorizon(ctx, ov, k = 1) {
  // the level line through the camera (dotted) and where the terrain meets the sky
  ctx.lineWidth = 1.5 * k;
  ctx.strokeStyle = colour("horizon");
  ctx.setLineDash([2 * k, 6 * k]);
  for (const line of ov.horizon ?? []) {
    ctx.beginPath();
    line.points.forEach(([u, v], i) => (i ? ctx.lineTo(u, v) : ctx.moveTo(u, v)));
    ctx.stroke();
  }
  ctx.setLineDash([]);
  ctx.strokeStyle = colour("skyline");
  ctx.beginPath();
  const gap = (1.6 * ov.image_width) / 63; // columns are ~W/63 apart; a wider gap is a break
  let prev = -Infinity;
  for (const [u, v] of ov.skyline ?? []) {
    if (u - prev > gap) ctx.moveTo(u, v); else ctx.lineTo(u, v);
    prev = u;
  }
  ctx.stroke();
}

// a licence's floor (issue 19): the terrain's contour at min_elevation_m inside the
// licence, always dashed (finer where terrain hides it), labelled with its elevation
function drawFloor(ctx, item, k) {
  ctx.strokeStyle = overlayColour(item.kind);
  ctx.lineWidth = 2 * k;
  let longest = null;
  for (const line of item.polylines) {
    if (!longest || line.points.length > longest.points.length) longest = line;
    for (let i = 0; i + 1 < line.points.length; i++) {
      ctx.setLineDash(line.visible[i] && line.visible[i + 1] ? [10 * k, 6 * k] : [3 * k, 6 * k]);
      ctx.beginPath();
      ctx.moveTo(...line.points[i]);
      ctx.lineTo(...line.points[i + 1]);
      ctx.stroke();
    }
  }
  ctx.setLineDash([]);
  if (!longest) return;
  const [u, v] = longest.points[Math.floor(longest.points.length / 2)];
  const text = t("elev.floor_label", { n: `${item.elevation_m > 0 ? "+" : ""}${Math.round(item.elevation_m * 10) / 10}` });
  ctx.font = `${Math.round(14 * k)}px system-ui`;
  ctx.fillStyle = colour("label-bg");
  ctx.fillRect(u + 4 * k, v - 18 * k, ctx.measureText(text).width + 8 * k, 18 * k);
  ctx.fillStyle = overlayColour(item.kind);
  ctx.fillText(text, u + 8 * k, v - 4 * k);
}

export function drawOverlay(ctx, ov, k = 1) {
  // licensed areas and restricted zones, dashed where terrain hides them; licence floors
  if (ctx.canvas?.dataset) ctx.canvas.dataset.floors = JSON.stringify(ov.items.filter((i) => i.kind === "floor_contour")
    .map((i) => ({ mine_id: i.mine_id, elevation_m: i.elevation_m, lines: i.polylines.length })));
  for (const item of ov.items) {
    if (item.kind === "floor_contour") { drawFloor(ctx, item, k); continue; }
    ctx.strokeStyle = overlayColour(item.kind);
    ctx.lineWidth = 3 * k;
    for (const line of item.polylines) {
      for (let i = 0; i + 1 < line.points.length; i++) {
        ctx.setLineDash(line.visible[i] && line.visible[i + 1] ? [] : [8 * k, 6 * k]);
        ctx.beginPath();
        ctx.moveTo(...line.points[i]);
        ctx.lineTo(...line.points[i + 1]);
        ctx.stroke();
      }
    }
  }
  drawHorizon(ctx, ov, k);
}

export function drawMark(ctx, { u, v, hidden }, k = 1) {
  // a crosshair where a map point falls in the picture; dashed, greyed and labelled when
  // terrain hides the point from this camera
  const c = colour(hidden ? "picked-hidden" : "picked");
  const r = 28 * k;
  ctx.strokeStyle = colour("label-bg");
  ctx.lineWidth = 6 * k;
  ctx.setLineDash(hidden ? [6 * k, 4 * k] : []);
  const cross = () => {
    ctx.beginPath();
    ctx.moveTo(u - r, v); ctx.lineTo(u - r / 4, v); ctx.moveTo(u + r / 4, v); ctx.lineTo(u + r, v);
    ctx.moveTo(u, v - r); ctx.lineTo(u, v - r / 4); ctx.moveTo(u, v + r / 4); ctx.lineTo(u, v + r);
    ctx.moveTo(u + r * 0.7, v); ctx.arc(u, v, r * 0.7, 0, 2 * Math.PI);
    ctx.stroke();
  };
  cross(); // a dark halo first, so the mark shows on any picture
  ctx.strokeStyle = c;
  ctx.lineWidth = 3 * k;
  cross();
  ctx.setLineDash([]);
  if (hidden) {
    const text = t("camera.mark_hidden");
    ctx.font = `${Math.round(16 * k)}px system-ui`;
    ctx.fillStyle = colour("label-bg");
    ctx.fillRect(u + r + 4 * k, v - 10 * k, ctx.measureText(text).width + 8 * k, 20 * k);
    ctx.fillStyle = c;
    ctx.fillText(text, u + r + 8 * k, v + 5 * k);
  }
}

// the map point marked in the pictures (a map click, static/js/pick.js): { cameraId, lon,
// lat, u, v, ptz, hidden } with (u, v) its pixel at that PTZ, or null
let mark = null;

export function getMark() { return mark; }

// cameras known to have sent a frame: active before sign-in, or a frame seen since; the
// others are not asked for one (a 404 for each would only fill the console)
const framed = new Set();
export function noteFramed(id) { framed.add(id); }
document.addEventListener("pw:event", (e) => {
  if (e.detail?.type === "camera.frame") noteFramed(e.detail.data?.camera_id);
});

export function mayHaveFrame(c) {
  return Boolean(c?.last_activity_at) || framed.has(c?.id);
}

// a PTZ as a key, rounded to 0.01° pan / tilt and 0.01 zoom: a head's jitter below that is
// the same view (the same overlay, mark and caption)
const hundredths = (x) => Math.round(x * 100) / 100 + 0; // + 0: no "-0"
export function ptzKey(ptz) { return `${hundredths(ptz.pan)}/${hundredths(ptz.tilt)}/${hundredths(ptz.zoom)}`; }

// mark a map point in camera `cameraId`'s picture; null clears it
export function setMark(m) {
  const before = mark;
  mark = m;
  markGrid(m?.cameraId ?? null);
  // the single view drops a mark that is gone (a new one comes with revealCamera's load)
  if (!m && before && mode === "single" && view.shown?.id === before.cameraId) load(appState, view.shown.id);
}

async function markAt(id, f, signal) {
  // the mark's pixel in this frame: as projected when its PTZ is the frame's, else again
  if (!mark || mark.cameraId !== id) return null;
  if (ptzKey(mark.ptz) === ptzKey(f.ptz)) return mark;
  const m = mark;
  const r = (await api(`/cameras/${id}/project`, {
    method: "POST", body: { ptz: f.ptz, points: [[m.lon, m.lat]] }, signal })).results[0];
  return r.in_frame ? { ...m, u: r.u, v: r.v, hidden: !r.visible } : null;
}

export function ptzText(ptz) {
  return t("camera.ptz", { pan: ptz.pan.toFixed(2), tilt: ptz.tilt.toFixed(2), zoom: ptz.zoom });
}

async function decoded(url, signal) {
  // the JPEG loaded and decoded off screen, so that showing it cannot flash
  const pic = new Image();
  const stop = () => { pic.src = ""; };
  signal.addEventListener("abort", stop, { once: true });
  pic.src = url;
  try {
    await pic.decode();
  } finally {
    signal.removeEventListener("abort", stop);
  }
  signal.throwIfAborted();
  return pic;
}

// everything a complete picture of camera `id` needs: its latest frame, the decoded JPEG,
// the overlay at the frame's PTZ, the frame's detections and the mark. `overlays` (a Map,
// optional) keeps overlays by camera and PTZ for `overlayTtlMs` (the grid's many cells).
export async function fetchPicture(id, signal, { overlays = null, overlayTtlMs = 60000 } = {}) {
  const f = await api(`/cameras/${id}/frames/latest`, { signal });
  const since = new Date(new Date(f.captured_at).getTime() - 60000).toISOString();
  const key = `${id}/${ptzKey(f.ptz)}`;
  const kept = overlays?.get(key);
  const fresh = kept && Date.now() - kept.at < overlayTtlMs ? kept.ov : null;
  const [pic, ov, near, m] = await Promise.all([
    decoded(f.url, signal),
    fresh ?? api(`/cameras/${id}/overlay?${new URLSearchParams(f.ptz)}`, { signal }),
    api(`/detections?${new URLSearchParams({ camera_id: id, since, limit: 200 })}`, { signal }),
    markAt(id, f, signal).catch((e) => { if (signal.aborted) throw e; return null; }),
  ]);
  if (overlays && !fresh) overlays.set(key, { at: Date.now(), ov });
  // the frame's own detections; for a frame posted without any, those within 5 s of it
  const own = near.items.filter((d) => d.frame_id === f.frame_id);
  const dets = own.length ? own
    : near.items.filter((d) => Math.abs(new Date(d.captured_at) - new Date(f.captured_at)) < 5000);
  return { id, f, pic, ov, dets, mark: m };
}

// draw a fetched picture on a canvas (sized to the frame, which also clears it), in one
// synchronous go, and say on the canvas what was drawn
export function drawFrame(canvas, { id, f, ov, dets, mark: m }, k = 1) {
  canvas.width = f.width;
  canvas.height = f.height;
  const ctx = canvas.getContext("2d");
  drawOverlay(ctx, ov, k);
  drawDetections(ctx, dets, k);
  if (m) drawMark(ctx, m, k);
  canvas.dataset.cameraId = String(id);
  canvas.dataset.frameId = f.frame_id;
  canvas.dataset.boxes = JSON.stringify(dets.map((d) => ({ id: d.id, camera_id: d.camera_id, bbox: d.bbox,
    ...(implausible(d) ? { plausibility: d.plausibility, greyed: true, label: boxText(d) } : {}) })));
  if (m) canvas.dataset.mark = JSON.stringify({ u: m.u, v: m.v, hidden: m.hidden });
  else delete canvas.dataset.mark;
}

// The single view and the tab's mode.

// the view's state: the current generation, its fetches, and the picture on screen
const view = {
  gen: 0,
  ctrl: null, // AbortController of the current generation's fetches
  loading: null, // camera id being loaded by the current generation, or null
  again: false, // a new frame of that camera arrived meanwhile: load once more after
  shown: null, // { id, frame } of the complete picture on screen
};
const MODE_KEY = "pitwatch.camera.mode";
let mode = localStorage.getItem(MODE_KEY) === "grid" ? "grid" : "single";
let appState = null;

export function cameraMode() { return mode; }

// the live picture on screen (static/js/live.js): clicks are located with its PTZ
export function showLiveFrame(id, f) {
  if (document.getElementById("cam-select").value !== String(id)) return;
  const before = view.shown?.id === id ? view.shown.frame?.ptz : null;
  view.shown = { id, frame: f };
  // the line under the picture follows the live picture's PTZ (a turn, a patrol stop)
  if (!before || ptzKey(before) !== ptzKey(f.ptz)) {
    const name = appState?.cameras?.get(id)?.name ?? `#${id}`;
    document.getElementById("cam-info").replaceChildren(el("span", {}, t("camera.info", { name, ptz: ptzText(f.ptz) })));
  }
}

function caption() {
  // the caption over the picture (made once, inside #cam-view)
  let c = document.getElementById("cam-caption");
  if (!c) {
    c = el("div", { id: "cam-caption", class: "cam-caption", hidden: true });
    document.getElementById("cam-view").append(c);
  }
  return c;
}

let shownDets = []; // the detections drawn on the single view's picture (for its tooltip)

function drawPicture(state, picture) {
  // the new frame and everything on it, in one synchronous go
  const { id, f, pic } = picture;
  if (liveShows(id)) return; // the live picture (static/js/live.js) is newer
  pic.id = "cam-img";
  pic.alt = t("camera.frame_alt");
  document.getElementById("cam-img").replaceWith(pic);
  const canvas = document.getElementById("cam-canvas");
  drawFrame(canvas, picture, scaleFor(canvas, f.width));
  shownDets = picture.dets;
  showImplausible(picture.dets);
  const name = state.cameras.get(id)?.name ?? `#${id}`;
  const cap = caption();
  cap.dataset.capturedAt = f.captured_at;
  cap.replaceChildren(el("span", { class: "cam-caption-name" }, name),
    el("time", { datetime: f.captured_at }, when(f.captured_at)), el("span", {}, ptzText(f.ptz)));
  cap.hidden = false;
  document.getElementById("cam-view").classList.remove("cam-switching");
  document.getElementById("cam-info").replaceChildren(el("span", {}, t("camera.info", { name, ptz: ptzText(f.ptz) })));
  view.shown = { id, frame: f };
  state.shownFrame = f;
  state.shownCamera = id;
}

function blank(state) {
  // no picture of the selected camera: show none rather than another camera's
  const canvas = document.getElementById("cam-canvas");
  document.getElementById("cam-img").removeAttribute("src");
  canvas.width = 0;
  for (const k of ["cameraId", "frameId", "boxes", "mark"]) delete canvas.dataset[k];
  shownDets = [];
  canvas.title = "";
  showImplausible([]);
  caption().hidden = true;
  document.getElementById("cam-view").classList.remove("cam-switching");
  view.shown = null;
  state.shownFrame = null;
  state.shownCamera = null;
}

async function load(state, id) {
  const gen = ++view.gen;
  view.ctrl?.abort();
  const ctrl = new AbortController();
  Object.assign(view, { ctrl, loading: id, again: false });
  const box = document.getElementById("cam-view");
  box.dataset.loading = String(id); // while a picture is on its way (tests wait on it)
  const switching = view.shown?.id !== id;
  if (switching) document.getElementById("cam-view").classList.add("cam-switching");
  showPose(id); // the health and pose panel beside it (loaded once per camera; live after)
  showPatrol(id); // its patrol under the picture
  syncLive(state, id); // its live video, when it has a live source
  try {
    const picture = await fetchPicture(id, ctrl.signal);
    if (gen !== view.gen) return; // superseded while the last answer was on its way
    drawPicture(state, picture);
  } catch (e) {
    if (gen !== view.gen || ctrl.signal.aborted) return; // superseded: not this view's error
    if (liveShows(id)) return; // no stored frame (yet), but the live picture is on screen
    if (switching) blank(state);
    document.getElementById("cam-info").textContent = t("camera.no_frame", { error: e.message });
  } finally {
    if (gen === view.gen) {
      const again = view.again;
      Object.assign(view, { ctrl: null, loading: null, again: false });
      if (again) load(state, id);
      else delete box.dataset.loading;
    }
  }
}

function select(id) {
  // camera `id` chosen in the tab's list (an entry made for a camera added since)
  const sel = document.getElementById("cam-select");
  if (![...sel.options].some((o) => o.value === String(id))) {
    sel.append(el("option", { value: id }, appState?.cameras.get(id)?.name ?? `#${id}`));
  }
  sel.value = String(id);
}

function applyMode() {
  // the switch's state and which of the two is shown
  for (const b of document.querySelectorAll("#cam-modes button")) {
    b.setAttribute("aria-pressed", String(b.dataset.mode === mode));
  }
  document.getElementById("cam-single").hidden = mode !== "single";
  document.getElementById("cam-grid").hidden = mode !== "grid";
}

// show the tab as one camera or as the grid of all; remembered in this browser
export function setCameraMode(state, m) {
  mode = m === "grid" ? "grid" : "single";
  localStorage.setItem(MODE_KEY, mode);
  applyMode();
  const sel = document.getElementById("cam-select");
  if (mode === "grid") {
    stopLive();
    view.ctrl?.abort(); // the single view's load is not wanted now
    view.gen++;
    Object.assign(view, { ctrl: null, loading: null, again: false });
    delete document.getElementById("cam-view").dataset.loading;
    return showGrid(state, sel.value ? Number(sel.value) : null);
  }
  stopGrid();
  return sel.value ? load(state, Number(sel.value)) : Promise.resolve();
}

// the single view of one camera (a grid cell clicked)
export function openSingle(state, id) {
  select(id);
  return setCameraMode(state, "single");
}

// wire the tab's controls once (at sign-in): the mode switch, and a camera chosen in the
// list shows that camera alone
export function initCameraTab(state) {
  appState = state;
  for (const b of document.querySelectorAll("#cam-modes button")) {
    b.onclick = () => setCameraMode(state, b.dataset.mode);
  }
  // in the capture phase: the mode is single before the list's own handler loads the camera
  document.getElementById("tab-camera").addEventListener("change", (e) => {
    if (e.target.id !== "cam-select" || mode !== "grid") return;
    mode = "single";
    localStorage.setItem(MODE_KEY, mode);
    stopGrid();
    applyMode();
  }, true);
  applyMode(); // nothing is loaded until the tab is shown
  clickable(state);
}

// the camera chosen to be shown (a switch, or the tab opened): supersedes any load in flight;
// in grid mode the grid is shown with that camera's cell as the chosen one
export function showCamera(state, id) {
  appState = state;
  clickable(state);
  if (mode === "grid") {
    select(id);
    return setCameraMode(state, "grid");
  }
  return load(state, id);
}

// a new frame of the shown camera: one load at a time, so a frame every 200 ms cannot
// starve the picture; a frame arriving during a load asks for one more load after it
export function refreshCamera(state, id) {
  if (mode === "grid") return Promise.resolve(); // the grid follows frames on its own
  if (view.loading === id) {
    view.again = true;
    return Promise.resolve();
  }
  return load(state, id);
}

// show camera `id` after setMark (single view: it is selected and loaded with the mark;
// grid: setMark has marked and redrawn its cell)
export function revealCamera(state, id) {
  select(id);
  if (mode === "grid") return Promise.resolve();
  return load(state, id);
}

function pickText(u, v) {
  return { u: u.toFixed(0), v: v.toFixed(0) };
}

function clickable(state) {
  // a click on the picture is located with the camera and PTZ of the picture on screen
  const canvas = document.getElementById("cam-canvas");
  if (canvas.onclick) return;
  implausibleTooltip(canvas, () => ({ frame: view.shown?.frame, dets: shownDets }));
  canvas.onclick = async (ev) => {
    const shown = view.shown;
    if (!shown) return;
    const { id, frame: f } = shown;
    // the clicked pixel, in frame pixels (the canvas is shown scaled)
    const r = canvas.getBoundingClientRect();
    const u = ((ev.clientX - r.left) / r.width) * f.width - 0.5;
    const v = ((ev.clientY - r.top) / r.height) * f.height - 0.5;
    if (!document.getElementById("admin-tab").hidden) pickPixel(state, id, f.ptz, u, v);
    const out = document.getElementById("cam-pick");
    let res;
    try {
      res = (await api(`/cameras/${id}/locate`, { method: "POST", body: { ptz: f.ptz, points: [[u, v]] } })).results[0];
    } catch (e) {
      if (view.shown?.id === id) out.textContent = t("camera.locate_failed", { error: e.message });
      return;
    }
    if (view.shown?.id !== id) return; // another camera is shown now: this answer is not about it
    if (res.status !== "located") {
      out.textContent = t("camera.pixel_status", { ...pickText(u, v), status: label(res.status) });
      return;
    }
    markPoint(res.latitude, res.longitude, res.uncertainty);
    out.textContent = t("camera.pixel_located", {
      ...pickText(u, v), lat: res.latitude.toFixed(5), lon: res.longitude.toFixed(5),
      range: Math.round(res.range_m), sigma: Math.round(res.uncertainty?.semi_major_m ?? 0),
    });
  };
}
