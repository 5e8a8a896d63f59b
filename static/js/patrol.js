// A camera's patrol under its picture: the presets the detector side cycles through (name,
// pan, tilt, zoom in the calibration's degrees, dwell), whether it runs, and how long a
// "look there" move holds the camera before it returns. Users who may operate edit it:
// "add current view" takes the PTZ of the camera's newest frame; "save" stores it (PUT
// /cameras/{id}/patrol) and the detector side takes it with its next poll. Others see it.
import { api } from "./api.js";
import { el } from "./dom.js";
import { t } from "./i18n.js";

const panel = { id: null, gen: 0, patrol: null }; // id: the camera whose patrol is shown

function canOperate() { return document.body.classList.contains("can-operate"); }

function num(v, digits) { return Number(v).toFixed(digits); }

function input(name, value, attrs = {}) {
  return el("input", { name, value, type: "number", step: "any", "aria-label": t(`patrol.${name}`), ...attrs });
}

function row(p, i, editable) {
  if (!editable) {
    return el("tr", { "data-preset": i },
      el("td", {}, p.name), el("td", {}, num(p.pan, 2)), el("td", {}, num(p.tilt, 2)),
      el("td", {}, num(p.zoom, 1)), el("td", {}, t("patrol.seconds", { n: Math.round(p.dwell_s) })), el("td"));
  }
  return el("tr", { "data-preset": i },
    el("td", {}, el("input", { name: "name", value: p.name, maxlength: 80, "aria-label": t("patrol.name") })),
    el("td", {}, input("pan", num(p.pan, 3))),
    el("td", {}, input("tilt", num(p.tilt, 3), { min: -90, max: 90 })),
    el("td", {}, input("zoom", num(p.zoom, 2), { min: 0.01 })),
    el("td", {}, input("dwell_s", Math.round(p.dwell_s), { min: 5, max: 86400, step: 1 })),
    el("td", {}, el("button", { type: "button", class: "patrol-remove", "aria-label": t("patrol.remove"),
      onclick: () => { keepEdits(); panel.patrol.presets.splice(i, 1); draw(); } }, "×")));
}

function read() {
  // the presets as edited
  const box = document.getElementById("patrol-panel");
  const presets = [...box.querySelectorAll("tbody tr")].map((tr) => ({
    name: tr.querySelector("[name=name]").value,
    pan: Number(tr.querySelector("[name=pan]").value),
    tilt: Number(tr.querySelector("[name=tilt]").value),
    zoom: Number(tr.querySelector("[name=zoom]").value),
    dwell_s: Number(tr.querySelector("[name=dwell_s]").value),
  }));
  return {
    presets,
    enabled: box.querySelector("[name=enabled]").checked,
    resume_after_s: Number(box.querySelector("[name=resume_after_s]").value),
  };
}

// what was typed, kept before the table is drawn again
function keepEdits() {
  if (document.querySelector("#patrol-panel [name=enabled]")) panel.patrol = { ...panel.patrol, ...read() };
}

function say(text, state) {
  const p = document.getElementById("patrol-status");
  p.textContent = text;
  if (state) p.dataset.state = state; else delete p.dataset.state;
}

async function save() {
  try {
    panel.patrol = await api(`/cameras/${panel.id}/patrol`, { method: "PUT", body: read() });
    draw();
    say(t("patrol.saved"), "saved");
  } catch (e) {
    say(t("patrol.failed", { error: e.message }), "failed");
  }
}

async function addCurrent() {
  try {
    const id = panel.id;
    const f = await api(`/cameras/${id}/frames/latest`);
    if (id !== panel.id) return; // another camera is shown now
    keepEdits();
    panel.patrol.presets.push({ name: t("patrol.new_name", { n: panel.patrol.presets.length + 1 }),
      pan: f.ptz.pan, tilt: f.ptz.tilt, zoom: f.ptz.zoom, dwell_s: 60 });
    draw();
  } catch (e) {
    say(t("patrol.failed", { error: e.message }), "failed");
  }
}

function draw() {
  const box = document.getElementById("patrol-panel");
  const p = panel.patrol;
  const editable = canOperate();
  const head = el("tr", {}, ...["name", "pan", "tilt", "zoom", "dwell_s", ""].map((k) => el("th", {}, k ? t(`patrol.${k}`) : "")));
  const body = el("tbody", {}, ...p.presets.map((x, i) => row(x, i, editable)));
  const enabled = el("input", { type: "checkbox", name: "enabled" });
  enabled.checked = p.enabled;
  enabled.disabled = !editable;
  const resume = input("resume_after_s", Math.round(p.resume_after_s), { min: 0, max: 86400, step: 1 });
  resume.disabled = !editable;
  box.replaceChildren(
    el("h3", {}, t("patrol.title")),
    el("div", { class: "patrol-opts" },
      el("label", {}, enabled, ` ${t("patrol.enabled")}`),
      el("label", {}, `${t("patrol.resume_after_s")} `, resume)),
    p.presets.length ? el("table", { class: "patrol-table" }, el("thead", {}, head), body)
      : el("p", { class: "muted" }, t("patrol.none")),
    editable ? el("div", { class: "patrol-actions" },
      el("button", { type: "button", id: "patrol-add", onclick: addCurrent }, t("patrol.add_current")),
      el("button", { type: "button", id: "patrol-save", onclick: save }, t("patrol.save"))) : "",
    el("p", { id: "patrol-status", role: "status" }));
  box.dataset.camera = panel.id;
  box.hidden = false;
}

// the patrol panel of camera `id` (loaded when the camera view switches to it)
export async function showPatrol(id) {
  if (panel.id === id && panel.patrol) return;
  const gen = ++panel.gen;
  // the previous camera's table goes at once: nothing is saved to the wrong camera
  Object.assign(panel, { id: null, patrol: null });
  document.getElementById("patrol-panel").hidden = true;
  try {
    const p = await api(`/cameras/${id}/patrol`);
    if (gen !== panel.gen) return;
    Object.assign(panel, { id, patrol: p });
    draw();
  } catch {
    if (gen === panel.gen) document.getElementById("patrol-panel").hidden = true;
  }
}
