// The camera view: the latest frame with the licence boundary drawn on a canvas.
import { api } from "./api.js";
import { el } from "./dom.js";
import { markPoint } from "./map.js";
import { pickPixel } from "./admin.js";

const COLORS = { licensed_area: "#54d18a", restricted_zone: "#c77dff" };

export async function showCamera(state, id) {
  const info = document.getElementById("cam-info");
  const img = document.getElementById("cam-img");
  const canvas = document.getElementById("cam-canvas");
  let f;
  try {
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
    ctx.strokeStyle = COLORS[item.kind] ?? "#fff";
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
  info.replaceChildren(el("span", {}, `${state.cameras.get(id)?.name ?? id}: pan ${f.ptz.pan}, tilt ${f.ptz.tilt}, zoom ${f.ptz.zoom}`));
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
