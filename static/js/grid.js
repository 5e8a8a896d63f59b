// The camera grid: every camera's latest picture with its overlay (licence boundaries,
// horizon, boxes and labels, drawn by camera.js's own functions), its name, capture time
// and health; 2×2 up to 4 cameras, 3×3 up to 9, 4 columns beyond, one column on a phone.
// It follows the live stream ("pw:event" on document, dispatched by app.js for every event):
// a new frame or detection of a camera reloads its cell, at most once per THROTTLE_MS.
// Each cell has its own generation token, so a slow answer never draws over a newer one.
// A click on a cell opens that camera alone.
import { el, when } from "./dom.js";
import { t } from "./i18n.js";
import { drawFrame, fetchPicture, getMark, mayHaveFrame, noteFramed, openSingle, scaleFor } from "./camera.js";

const THROTTLE_MS = 1000; // a cell is reloaded at most this often
const HEALTH = [["online", 2 * 60000], ["stale", 10 * 60000]]; // newest frame younger than
const HEALTH_EVERY_MS = 15000; // ages are re-judged this often
const overlays = new Map(); // camera/PTZ -> { at, ov }: overlays change with the PTZ only

const grid = {
  state: null,
  cells: new Map(), // camera id -> cell
  on: false, // the grid is what the camera tab shows
  selected: null,
  marked: null, // camera id whose cell shows the map point
  timer: null,
};

function columns(n) {
  if (n <= 1) return 1;
  if (n <= 4) return 2;
  if (n <= 9) return 3;
  return 4;
}

function healthOf(capturedAt) {
  const at = Date.parse(capturedAt);
  if (Number.isNaN(at)) return "offline";
  const age = Date.now() - at;
  return HEALTH.find(([, limit]) => age < limit)?.[0] ?? "offline";
}

function visible() {
  return grid.on && !document.getElementById("tab-camera").hidden;
}

function cellFor(c) {
  const canvas = el("canvas", { "data-camera-id": c.id });
  const img = el("img", { alt: "" });
  const empty = el("span", { class: "cam-cell-empty", hidden: "" }); // shown when there is no picture
  const time = el("time", {});
  const dot = el("span", { class: "cam-dot", "data-health": "offline", "aria-hidden": "true" });
  const health = el("span", { class: "cam-cell-health" }, t("camera.health_offline"));
  const node = el("figure", {
    class: "cam-cell", "data-camera-id": c.id, tabindex: 0, role: "button",
    "aria-label": t("camera.open_single", { name: c.name }), title: t("camera.open_single", { name: c.name }),
    style: `--aspect: ${c.image_width} / ${c.image_height}`,
  },
  el("div", { class: "cam-cell-pic" }, img, canvas, empty),
  el("figcaption", {}, dot, el("strong", { class: "cam-cell-name" }, c.name), time, health));
  const cell = { id: c.id, node, canvas, img, empty, time, dot, health, gen: 0, ctrl: null,
    loading: false, again: false, last: 0, timer: null, dirty: true, frame: null };
  const open = () => openSingle(grid.state, c.id);
  node.addEventListener("click", open);
  node.addEventListener("keydown", (e) => {
    if (e.key === "Enter" || e.key === " ") { e.preventDefault(); open(); }
  });
  return cell;
}

function judge(cell) {
  const h = cell.frame ? healthOf(cell.frame.captured_at) : "offline";
  cell.dot.dataset.health = h;
  cell.node.dataset.health = h;
  cell.health.textContent = t(`camera.health_${h}`);
}

function draw(cell, picture) {
  // the cell's new picture and everything on it at once (the old one stays until then)
  const { f, pic } = picture;
  pic.alt = t("camera.frame_alt");
  cell.img.replaceWith(pic);
  cell.img = pic;
  drawFrame(cell.canvas, picture, scaleFor(cell.canvas, f.width));
  cell.empty.hidden = true;
  cell.frame = f;
  cell.time.dateTime = f.captured_at;
  cell.time.textContent = when(f.captured_at);
  judge(cell);
}

function emptyCell(cell, text) {
  // no picture of this camera (yet): say so rather than keep a picture that is not its own
  cell.img.removeAttribute("src");
  cell.canvas.width = 0;
  for (const k of ["frameId", "boxes", "mark"]) delete cell.canvas.dataset[k];
  cell.empty.textContent = text;
  cell.empty.hidden = false;
  cell.frame = null;
  cell.time.textContent = "";
  judge(cell);
}

async function loadCell(cell) {
  if (!mayHaveFrame(grid.state.cameras.get(cell.id))) {
    cell.dirty = false;
    emptyCell(cell, t("camera.no_frame_yet"));
    return;
  }
  const gen = ++cell.gen;
  cell.ctrl?.abort();
  const ctrl = new AbortController();
  Object.assign(cell, { ctrl, loading: true, again: false, dirty: false, last: Date.now() });
  cell.node.dataset.loading = "1";
  try {
    const picture = await fetchPicture(cell.id, ctrl.signal, { overlays });
    if (gen !== cell.gen || grid.cells.get(cell.id) !== cell) return; // superseded
    draw(cell, picture);
  } catch (e) {
    if (gen !== cell.gen || ctrl.signal.aborted) return;
    if (e.status === 404) emptyCell(cell, t("camera.no_frame_yet"));
    else if (!cell.frame) emptyCell(cell, t("camera.no_frame", { error: e.message }));
    else cell.health.textContent = t("camera.no_frame", { error: e.message });
  } finally {
    if (gen === cell.gen) {
      Object.assign(cell, { ctrl: null, loading: false });
      delete cell.node.dataset.loading;
      if (cell.again) want(cell);
    }
  }
}

function want(cell) {
  // something new for this cell: load it now, or once its throttle interval has passed
  if (!visible()) { cell.dirty = true; return; }
  if (cell.loading) { cell.again = true; return; }
  const wait = cell.last + THROTTLE_MS - Date.now();
  if (wait > 0) {
    if (!cell.timer) cell.timer = setTimeout(() => { cell.timer = null; want(cell); }, wait);
    return;
  }
  loadCell(cell);
}

function fit() {
  // on a wide screen every row fits the window's height: the grid is narrowed to what the
  // pictures' height allows; on a phone one column that scrolls
  const box = document.getElementById("cam-grid");
  if (!visible() || matchMedia("(max-width: 700px)").matches || !grid.cells.size) {
    box.style.maxWidth = "";
    return;
  }
  const n = grid.cells.size;
  const cols = columns(n);
  const rows = Math.ceil(n / cols);
  const first = grid.cells.values().next().value.node;
  const cap = first.querySelector("figcaption").offsetHeight;
  const gap = parseFloat(getComputedStyle(box).rowGap) || 0;
  const below = document.getElementById("cam-pick").offsetHeight + 24; // its margins, the tab's padding
  const avail = innerHeight - box.getBoundingClientRect().top - below;
  const cam = grid.state.cameras.get(grid.cells.keys().next().value);
  const aspect = (cam?.image_width || 16) / (cam?.image_height || 9);
  const border = first.offsetWidth - first.clientWidth; // both sides
  const picH = (avail - gap * (rows - 1)) / rows - cap - border;
  box.style.maxWidth = `${Math.max(240, cols * (picH * aspect + border) + gap * (cols - 1))}px`;
}

function build(state) {
  // one cell per camera, in the order of the camera list
  const box = document.getElementById("cam-grid");
  for (const cell of grid.cells.values()) { cell.ctrl?.abort(); clearTimeout(cell.timer); }
  grid.cells.clear();
  const cams = [...state.cameras.values()];
  box.style.setProperty("--cols", String(columns(cams.length)));
  box.dataset.count = String(cams.length);
  if (!cams.length) {
    box.replaceChildren(el("p", { class: "muted" }, t("camera.grid_empty")));
    return;
  }
  for (const c of cams) grid.cells.set(c.id, cellFor(c));
  box.replaceChildren(...[...grid.cells.values()].map((c) => c.node));
}

function highlight() {
  for (const cell of grid.cells.values()) {
    cell.node.classList.toggle("cam-cell-selected", cell.id === grid.selected);
    cell.node.classList.toggle("cam-cell-marked", cell.id === grid.marked);
  }
}

// show the grid (the camera tab in grid mode), `selected` the camera chosen in the list
export function showGrid(state, selected) {
  grid.state = state;
  grid.on = true;
  grid.selected = selected;
  const ids = [...state.cameras.keys()].join(",");
  if ([...grid.cells.keys()].join(",") !== ids) build(state);
  highlight();
  fit();
  if (!grid.timer) grid.timer = setInterval(() => grid.cells.forEach(judge), HEALTH_EVERY_MS);
  for (const cell of grid.cells.values()) if (cell.dirty) loadCell(cell);
  return Promise.resolve();
}

// the single view is shown instead: cells stop following the stream (they reload when shown)
export function stopGrid() {
  grid.on = false;
  clearInterval(grid.timer);
  grid.timer = null;
  for (const cell of grid.cells.values()) {
    cell.ctrl?.abort();
    clearTimeout(cell.timer);
    Object.assign(cell, { timer: null, loading: false, again: false, dirty: true, gen: cell.gen + 1 });
    delete cell.node.dataset.loading;
  }
}

// the map point is now marked on camera `id` (null: nowhere): that cell and the one that
// showed it before are drawn again
export function markGrid(id) {
  const before = grid.marked;
  grid.marked = id;
  highlight();
  for (const cid of new Set([before, id])) {
    const cell = grid.cells.get(cid);
    if (!cell) continue;
    if (visible()) loadCell(cell);
    else cell.dirty = true;
  }
  const cell = grid.cells.get(id);
  if (cell && getMark()) cell.node.scrollIntoView?.({ block: "nearest" });
}

document.addEventListener("pw:event", (e) => {
  const { type, data } = e.detail ?? {};
  if (type !== "camera.frame" && type !== "detection.located") return;
  if (type === "camera.frame") noteFramed(data?.camera_id); // (before the cell asks for it)
  const cell = grid.cells.get(data?.camera_id);
  if (cell) want(cell);
  else if (visible() && grid.state?.cameras.has(data?.camera_id)) showGrid(grid.state, grid.selected);
});

addEventListener("resize", () => fit());
