// The camera view: the latest frame with the licence boundaries, restricted zones, the
// horizon and skyline, and the detection boxes drawn on a canvas, captioned with the
// frame's capture time and PTZ.
//
// Every load has a generation token: a camera switch (or a refresh) takes the next one and
// aborts the fetches of the one before, and an answer whose token is no longer the current
// one is dropped. The frame, its overlay and its detections are all fetched (and the JPEG
// decoded) before anything is drawn, then drawn in one go: until then the previous
// complete picture stays. What was drawn is on the canvas for tests: data-camera-id,
// data-frame-id and data-boxes (set only when a complete picture is drawn).
import { api } from "./api.js";
import { el } from "./dom.js";
import { markPoint } from "./map.js";
import { pickPixel } from "./admin.js";
import { colour, overlayColour, relationColour } from "./palette.js";
import { label } from "./vocab.js";

function drawDetections(ctx, dets) {
  // boxes of the detections sent with (or near) this frame, coloured by relation
  ctx.setLineDash([]);
  ctx.font = "18px system-ui";
  for (const d of dets) {
    const [x1, y1, x2, y2] = d.bbox;
    const c = relationColour(d.relation);
    ctx.strokeStyle = c;
    ctx.lineWidth = 2;
    ctx.strokeRect(x1, y1, x2 - x1, y2 - y1);
    const b = d.boundary_distance_m ?? d.distance_m; // signed distance to the licence edge
    const dist = b == null ? "" : ` ${b > 0 ? "+" : ""}${Math.round(b)} m`;
    const text = `${d.class} ${label(d.relation)}${dist}`;
    ctx.fillStyle = colour("label-bg");
    ctx.fillRect(x1, y1 - 22, ctx.measureText(text).width + 8, 20);
    ctx.fillStyle = c;
    ctx.fillText(text, x1 + 4, y1 - 7);
  }
}

function drawHorizon(ctx, ov) {
  // the level line through the camera (dotted) and where the terrain meets the sky
  ctx.lineWidth = 1.5;
  ctx.strokeStyle = colour("horizon");
  ctx.setLineDash([2, 6]);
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

// the view's state: the current generation, its fetches, and the picture on screen
const view = {
  gen: 0,
  ctrl: null, // AbortController of the current generation's fetches
  loading: null, // camera id being loaded by the current generation, or null
  again: false, // a new frame of that camera arrived meanwhile: load once more after
  shown: null, // { id, frame } of the complete picture on screen
};

function two(n) {
  return String(n).padStart(2, "0");
}

// an instant as "YYYY-MM-DD HH:MM:SS UTC+08:00" in the browser's time zone
export function localTime(iso) {
  const d = new Date(iso);
  const off = -d.getTimezoneOffset();
  const a = Math.abs(off);
  const zone = `UTC${off < 0 ? "-" : "+"}${two(Math.floor(a / 60))}:${two(a % 60)}`;
  return `${d.getFullYear()}-${two(d.getMonth() + 1)}-${two(d.getDate())} ` +
    `${two(d.getHours())}:${two(d.getMinutes())}:${two(d.getSeconds())} ${zone}`;
}

function ptzText(ptz) {
  return `pan ${ptz.pan.toFixed(2)}°, tilt ${ptz.tilt.toFixed(2)}°, zoom ${ptz.zoom}`;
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

export function markPixel(u, v, cameraId) {
  // a crosshair where a map point falls in the picture; not on another camera's picture
  if (cameraId !== undefined && view.shown?.id !== cameraId) return false;
  const ctx = document.getElementById("cam-canvas").getContext("2d");
  ctx.setLineDash([]);
  ctx.strokeStyle = colour("picked");
  ctx.lineWidth = 3;
  ctx.beginPath();
  ctx.moveTo(u - 20, v); ctx.lineTo(u + 20, v); ctx.moveTo(u, v - 20); ctx.lineTo(u, v + 20);
  ctx.stroke();
  return true;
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

async function fetchPicture(id, signal) {
  // everything a complete picture needs: the frame, its JPEG, overlay and detections
  const f = await api(`/cameras/${id}/frames/latest`, { signal });
  const since = new Date(new Date(f.captured_at).getTime() - 60000).toISOString();
  const [pic, ov, near] = await Promise.all([
    decoded(f.url, signal),
    api(`/cameras/${id}/overlay?${new URLSearchParams(f.ptz)}`, { signal }),
    api(`/detections?${new URLSearchParams({ camera_id: id, since, limit: 200 })}`, { signal }),
  ]);
  // the frame's own detections; for a frame posted without any, those within 5 s of it
  const own = near.items.filter((d) => d.frame_id === f.frame_id);
  const dets = own.length ? own
    : near.items.filter((d) => Math.abs(new Date(d.captured_at) - new Date(f.captured_at)) < 5000);
  return { f, pic, ov, dets };
}

function drawOverlay(ctx, ov) {
  for (const item of ov.items) {
    ctx.strokeStyle = overlayColour(item.kind);
    ctx.lineWidth = 3;
    for (const line of item.polylines) {
      for (let i = 0; i + 1 < line.points.length; i++) {
        ctx.setLineDash(line.visible[i] && line.visible[i + 1] ? [] : [8, 6]);
        ctx.beginPath();
        ctx.moveTo(...line.points[i]);
        ctx.lineTo(...line.points[i + 1]);
        ctx.stroke();
      }
    }
  }
  drawHorizon(ctx, ov);
}

function drawPicture(state, id, { f, pic, ov, dets }) {
  // the new frame and everything on it, in one synchronous go
  const canvas = document.getElementById("cam-canvas");
  pic.id = "cam-img";
  pic.alt = "latest frame";
  document.getElementById("cam-img").replaceWith(pic);
  canvas.width = f.width; // also clears it
  canvas.height = f.height;
  const ctx = canvas.getContext("2d");
  drawOverlay(ctx, ov);
  drawDetections(ctx, dets);
  canvas.dataset.cameraId = String(id);
  canvas.dataset.frameId = f.frame_id;
  canvas.dataset.boxes = JSON.stringify(dets.map((d) => ({ id: d.id, camera_id: d.camera_id, bbox: d.bbox })));
  const name = state.cameras.get(id)?.name ?? String(id);
  const cap = caption();
  cap.dataset.capturedAt = f.captured_at;
  cap.replaceChildren(el("span", { class: "cam-caption-name" }, name),
    el("time", { datetime: f.captured_at }, localTime(f.captured_at)), el("span", {}, ptzText(f.ptz)));
  cap.hidden = false;
  document.getElementById("cam-view").classList.remove("cam-switching");
  document.getElementById("cam-info").replaceChildren(el("span", {}, `${name}: ${ptzText(f.ptz)}`));
  view.shown = { id, frame: f };
  state.shownFrame = f;
  state.shownCamera = id;
}

function blank(state) {
  // no picture of the selected camera: show none rather than another camera's
  const canvas = document.getElementById("cam-canvas");
  document.getElementById("cam-img").removeAttribute("src");
  canvas.width = 0;
  for (const k of ["cameraId", "frameId", "boxes"]) delete canvas.dataset[k];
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
  try {
    const picture = await fetchPicture(id, ctrl.signal);
    if (gen !== view.gen) return; // superseded while the last answer was on its way
    drawPicture(state, id, picture);
  } catch (e) {
    if (gen !== view.gen || ctrl.signal.aborted) return; // superseded: not this view's error
    if (switching) blank(state);
    document.getElementById("cam-info").textContent = `no frame: ${e.message}`;
  } finally {
    if (gen === view.gen) {
      const again = view.again;
      Object.assign(view, { ctrl: null, loading: null, again: false });
      if (again) load(state, id);
      else delete box.dataset.loading;
    }
  }
}

// the camera chosen to be shown (a switch, or the tab opened): supersedes any load in flight
export function showCamera(state, id) {
  clickable(state);
  return load(state, id);
}

// a new frame of the shown camera: one load at a time, so a frame every 200 ms cannot
// starve the picture; a frame arriving during a load asks for one more load after it
export function refreshCamera(state, id) {
  if (view.loading === id) {
    view.again = true;
    return Promise.resolve();
  }
  return showCamera(state, id);
}

function clickable(state) {
  // a click on the picture is located with the camera and PTZ of the picture on screen
  const canvas = document.getElementById("cam-canvas");
  if (canvas.onclick) return;
  canvas.onclick = async (ev) => {
    const shown = view.shown;
    if (!shown) return;
    const { id, frame: f } = shown;
    // the clicked pixel, in frame pixels (the canvas is shown scaled)
    const r = canvas.getBoundingClientRect();
    const u = ((ev.clientX - r.left) / r.width) * f.width - 0.5;
    const v = ((ev.clientY - r.top) / r.height) * f.height - 0.5;
    if (!document.getElementById("admin-tab").hidden) pickPixel(state, id, f.ptz, u, v);
    const res = (await api(`/cameras/${id}/locate`, { method: "POST", body: { ptz: f.ptz, points: [[u, v]] } })).results[0];
    if (view.shown?.id !== id) return; // another camera is shown now: this answer is not about it
    const out = document.getElementById("cam-pick");
    if (res.status !== "located") {
      out.textContent = `pixel (${u.toFixed(0)}, ${v.toFixed(0)}): ${res.status}`;
      return;
    }
    markPoint(res.latitude, res.longitude, res.uncertainty);
    out.textContent = `pixel (${u.toFixed(0)}, ${v.toFixed(0)}) → ${res.latitude.toFixed(5)}, ${res.longitude.toFixed(5)}, ` +
      `${Math.round(res.range_m)} m away, ±${Math.round(res.uncertainty?.semi_major_m ?? 0)} m (marked on the map)`;
  };
}
