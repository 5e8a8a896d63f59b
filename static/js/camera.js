// The camera view: the latest frame with the licence boundaries, restricted zones, the
// horizon and skyline, and the detection boxes drawn on a canvas.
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

export function markPixel(u, v) {
  // a crosshair where a map point falls in the picture
  const ctx = document.getElementById("cam-canvas").getContext("2d");
  ctx.setLineDash([]);
  ctx.strokeStyle = colour("picked");
  ctx.lineWidth = 3;
  ctx.beginPath();
  ctx.moveTo(u - 20, v); ctx.lineTo(u + 20, v); ctx.moveTo(u, v - 20); ctx.lineTo(u, v + 20);
  ctx.stroke();
}

export async function showCamera(state, id) {
  const info = document.getElementById("cam-info");
  const img = document.getElementById("cam-img");
  const canvas = document.getElementById("cam-canvas");
  let f;
  try {
    if (!state.cameras.get(id)?.last_activity_at) throw new Error("this camera has sent nothing yet");
    f = await api(`/cameras/${id}/frames/latest`);
  } catch (e) {
    info.textContent = `no frame: ${e.message}`;
    return;
  }
  await new Promise((ok) => { img.onload = ok; img.src = f.url; });
  canvas.width = f.width;
  canvas.height = f.height;
  const ctx = canvas.getContext("2d");
  ctx.clearRect(0, 0, f.width, f.height);
  const ov = await api(`/cameras/${id}/overlay?${new URLSearchParams(f.ptz)}`);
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
  const since = new Date(new Date(f.captured_at).getTime() - 60000).toISOString();
  const near = (await api(`/detections?${new URLSearchParams({ camera_id: id, since, limit: 200 })}`)).items;
  // the frame's own detections; for a frame posted without any, those within 5 s of it
  const own = near.filter((d) => d.frame_id === f.frame_id);
  const dets = own.length ? own : near.filter((d) => Math.abs(new Date(d.captured_at) - new Date(f.captured_at)) < 5000);
  drawDetections(ctx, dets);
  state.shownFrame = f;
  state.shownCamera = id;
  info.replaceChildren(el("span", {}, `${state.cameras.get(id)?.name ?? id}: pan ${f.ptz.pan.toFixed(2)}°, tilt ${f.ptz.tilt.toFixed(2)}°, zoom ${f.ptz.zoom}`));
  canvas.onclick = async (ev) => {
    // the clicked pixel, in frame pixels (the canvas is shown scaled)
    const r = canvas.getBoundingClientRect();
    const u = ((ev.clientX - r.left) / r.width) * f.width - 0.5;
    const v = ((ev.clientY - r.top) / r.height) * f.height - 0.5;
    if (!document.getElementById("admin-tab").hidden) pickPixel(state, id, f.ptz, u, v);
    const res = (await api(`/cameras/${id}/locate`, { method: "POST", body: { ptz: f.ptz, points: [[u, v]] } })).results[0];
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
