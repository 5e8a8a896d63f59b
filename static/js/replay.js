// Track replay of an alarm episode: a slider and a play button step through its detections
// in time order (GET /alarms/{id}/replay); each step draws its frame (when still stored)
// with the machine's box on a canvas, zoomed on the machine or the whole picture. Frames
// other than evidence are deleted after a while: a step without one says so and draws the
// box alone.
import { api } from "./api.js";
import { el, when } from "./dom.js";
import { t } from "./i18n.js";
import { colour, relationColour } from "./palette.js";
import { label } from "./vocab.js";

const STEP_MS = 600; // one step per this while playing
const ZOOM_CONTEXT = 4; // the zoomed view spans the boxes of the episode this many times
const ZOOM_MIN_PX = 160;
const CANVAS_W = 960; // the canvas's own pixels (CSS scales it to the page)

let run = 0; // the replay shown now; loads for an older one are dropped
let timer = null;
const pictures = new Map(); // frame url -> Promise<HTMLImageElement | null>

function picture(url) {
  if (!pictures.has(url)) {
    pictures.set(url, new Promise((resolve) => {
      const img = new Image();
      img.onload = () => resolve(img);
      img.onerror = () => resolve(null);
      img.src = url;
    }));
    if (pictures.size > 200) pictures.delete(pictures.keys().next().value);
  }
  return pictures.get(url);
}

export function stopReplay() {
  run++;
  if (timer) clearInterval(timer);
  timer = null;
}

// the part of the frame the zoomed view shows: all the episode's boxes with margin, in the
// frame's aspect ratio, inside the frame
function zoomView(steps, fw, fh) {
  const xs = steps.flatMap((s) => [s.bbox[0], s.bbox[2]]);
  const ys = steps.flatMap((s) => [s.bbox[1], s.bbox[3]]);
  const [x1, x2, y1, y2] = [Math.min(...xs), Math.max(...xs), Math.min(...ys), Math.max(...ys)];
  const aspect = fw / fh;
  let w = Math.max((x2 - x1) * ZOOM_CONTEXT, (y2 - y1) * ZOOM_CONTEXT * aspect, ZOOM_MIN_PX);
  w = Math.min(w, fw);
  const h = Math.min(w / aspect, fh);
  const x = Math.min(Math.max((x1 + x2) / 2 - w / 2, 0), fw - w);
  const y = Math.min(Math.max((y1 + y2) / 2 - h / 2, 0), fh - h);
  return { x, y, w, h };
}

// build the replay into `root` for alarm `id`; `onStep(step)` hears of every step shown
export async function showReplay(root, id, { onStep = () => {} } = {}) {
  const mine = ++run;
  root.replaceChildren(el("h3", {}, t("detail.replay_title")), el("p", { class: "muted" }, t("detail.replay_loading")));
  let r;
  try {
    r = await api(`/alarms/${id}/replay`);
  } catch (e) {
    if (mine === run) root.replaceChildren(el("h3", {}, t("detail.replay_title")), el("p", { class: "error" }, e.message));
    return;
  }
  if (mine !== run) return;
  const steps = r.steps;
  if (!steps.length) {
    root.replaceChildren(el("h3", {}, t("detail.replay_title")), el("p", { class: "muted" }, t("detail.replay_empty")));
    return;
  }
  const sized = steps.find((s) => s.frame);
  const fw = sized?.frame.width ?? Math.max(...steps.map((s) => s.bbox[2])) * 1.1;
  const fh = sized?.frame.height ?? Math.max(...steps.map((s) => s.bbox[3])) * 1.1;
  const canvas = el("canvas", { id: "replay-canvas", width: CANVAS_W, height: Math.round((CANVAS_W * fh) / fw), "aria-label": t("detail.replay_canvas") });
  const slider = el("input", { id: "replay-slider", type: "range", min: 0, max: steps.length - 1, step: 1, value: 0, "aria-label": t("detail.replay_slider") });
  const play = el("button", { id: "replay-play", type: "button", class: "replay-play" });
  const zoom = el("input", { id: "replay-zoom", type: "checkbox" });
  zoom.checked = true;
  const info = el("p", { id: "replay-info", class: "replay-info", "aria-live": "polite" });
  const missing = el("p", { id: "replay-missing", class: "replay-missing", hidden: "" });
  const summary = el("p", { class: "muted", id: "replay-summary" }, t("detail.replay_summary",
    { n: steps.length, kept: r.frames_kept, missing: r.frames_missing }),
  r.frames_missing ? ` ${t("detail.replay_pruned_note", { h: Math.round(r.frame_ttl_s / 3600) })}` : "",
  r.truncated ? ` ${t("detail.replay_truncated")}` : "");
  root.replaceChildren(
    el("h3", {}, t("detail.replay_title")), summary,
    el("div", { class: "replay-stage" }, canvas, missing),
    el("div", { class: "replay-controls" }, play, slider,
      el("label", { class: "inline" }, zoom, t("detail.replay_zoom"))),
    info,
  );
  const g = canvas.getContext("2d");
  let shown = -1;
  let drawing = 0;

  const setPlaying = (on) => {
    if (timer) clearInterval(timer);
    timer = null;
    play.textContent = on ? "\u275a\u275a" : "\u25b6";
    play.setAttribute("aria-label", t(on ? "detail.replay_pause" : "detail.replay_play"));
    play.dataset.playing = on ? "1" : "0";
    if (!on) return;
    if (Number(slider.value) >= steps.length - 1) slider.value = 0;
    draw(Number(slider.value));
    timer = setInterval(() => {
      if (mine !== run || !canvas.isConnected) { clearInterval(timer); timer = null; return; }
      const k = Number(slider.value) + 1;
      if (k >= steps.length) { setPlaying(false); return; }
      slider.value = k;
      draw(k);
    }, STEP_MS);
  };

  async function draw(k) {
    const token = ++drawing;
    const s = steps[k];
    const img = s.frame ? await picture(s.frame.url) : null;
    if (token !== drawing || mine !== run) return; // a later step was asked for meanwhile
    const v = zoom.checked ? zoomView(steps, fw, fh) : { x: 0, y: 0, w: fw, h: fh };
    canvas.height = Math.round((CANVAS_W * v.h) / v.w);
    const sc = CANVAS_W / v.w;
    g.imageSmoothingEnabled = true;
    g.imageSmoothingQuality = "high";
    g.fillStyle = colour("panel");
    g.fillRect(0, 0, canvas.width, canvas.height);
    if (img) g.drawImage(img, v.x, v.y, v.w, v.h, 0, 0, canvas.width, canvas.height);
    const px = ([x, y]) => [(x - v.x) * sc, (y - v.y) * sc];
    const k1 = canvas.width / (canvas.clientWidth || canvas.width); // one screen pixel
    // the path of the machine's ground point (bottom centre) so far
    g.strokeStyle = colour("track");
    g.lineWidth = 2 * k1;
    g.beginPath();
    steps.slice(0, k + 1).forEach((p, i) => {
      const [x, y] = px([(p.bbox[0] + p.bbox[2]) / 2, p.bbox[3]]);
      if (i) g.lineTo(x, y); else g.moveTo(x, y);
    });
    g.stroke();
    const [x1, y1] = px([s.bbox[0], s.bbox[1]]);
    const [x2, y2] = px([s.bbox[2], s.bbox[3]]);
    g.strokeStyle = relationColour(s.relation);
    g.lineWidth = 2.5 * k1;
    g.strokeRect(x1, y1, x2 - x1, y2 - y1);
    const dist = s.boundary_distance_m == null ? "" : ` ${s.boundary_distance_m > 0 ? "+" : ""}${s.boundary_distance_m.toFixed(0)} m`;
    const text = `${s.class} ${label(s.relation)}${dist}`;
    const fs = Math.round(14 * k1); // 14 screen pixels, whatever the canvas is shown at
    g.font = `600 ${fs}px system-ui, sans-serif`;
    const tw = g.measureText(text).width;
    const tx = Math.max(2, Math.min(x1, canvas.width - tw - 8));
    const ty = y1 > fs * 1.8 ? y1 - fs * 0.4 : y2 + fs * 1.3;
    g.fillStyle = colour("label-bg");
    g.fillRect(tx - 3, ty - fs * 1.1, tw + 6, fs * 1.45);
    g.fillStyle = relationColour(s.relation);
    g.fillText(text, tx, ty);
    canvas.dataset.step = k;
    canvas.dataset.frame = s.frame?.frame_id ?? "";
    missing.hidden = Boolean(img);
    missing.textContent = img ? "" : t(s.frame ? "detail.replay_frame_unreadable" : "detail.replay_no_frame",
      { h: Math.round(r.frame_ttl_s / 3600) });
    info.textContent = t("detail.replay_step", {
      k: k + 1, n: steps.length, at: when(s.captured_at), relation: label(s.relation), distance: dist.trim() || "\u2014",
    }) + (s.frame?.source === "nearest" ? ` ${t("detail.replay_nearest", { at: when(s.frame.captured_at) })}` : "");
    if (shown !== k) onStep(s);
    shown = k;
  }

  slider.addEventListener("input", () => { setPlaying(false); draw(Number(slider.value)); });
  play.addEventListener("click", () => setPlaying(play.dataset.playing !== "1"));
  zoom.addEventListener("change", () => draw(Number(slider.value)));
  setPlaying(false);
  await draw(0);
}
