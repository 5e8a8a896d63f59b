// Administration of the site: mines and restricted zones (drawn and edited on the map),
// cameras (position, DEM, watched mines) and their calibration versions.
import { api } from "./api.js";
import { el, when } from "./dom.js";
import { editPolygon } from "./editor.js";
import { has, t } from "./i18n.js";
import { refreshMap } from "./map.js";

let state;
let pickPosition = null; // set while "Pick on map" waits for a click

function problem(form, e) {
  form.querySelector(".error")?.remove();
  form.append(el("p", { class: "error", role: "alert" }, `${t("common.error_prefix")} ${e.message}`));
}

async function onMap(title, geometry) {
  // switch to the map, edit there, come back to the admin tab
  state.show("map");
  try {
    return await editPolygon(title, geometry);
  } finally {
    state.show("admin");
  }
}

// the map and the site lists again (after an edit here or a mine import)
export async function reload() {
  await refreshMap(state);
  await lists();
}

// how an object's CRS was tied to WGS84, and how accurately (DESIGN.md §3)
export function datumLabel(tr) {
  if (!tr) return t("sites.no_datum");
  const acc = tr.accuracy_m == null ? t("sites.no_accuracy") : `±${tr.accuracy_m} m`;
  return `${tr.description} (${acc})`;
}

const method = (m) => (has(`sites.method.${m}`) ? t(`sites.method.${m}`) : m);

function listItem(label, actions) {
  return el("li", {}, label, " ", ...actions.map(([text, fn]) => el("button", { type: "button", onclick: fn }, text)));
}

async function lists() {
  const form = (id) => document.getElementById(id);
  document.getElementById("admin-mine-list").replaceChildren(...[...state.mines.values()].map((m) => listItem(
    `${m.name} (${m.licence_no}) ${m.valid_from ?? ""}–${m.valid_to ?? ""} · ${m.crs}: ${datumLabel(m.datum_transformation)}`, [
      [t("sites.edit_area"), async () => {
        try {
          const g = await onMap(t("sites.mine_area", { name: m.name }), m.licensed_area);
          if (g) { await api(`/mines/${m.id}`, { method: "PUT", body: { licensed_area: g, crs: "EPSG:4326" } }); await reload(); }
        } catch (e) { problem(form("mine-form"), e); }
      }],
      [t("sites.delete"), async () => {
        if (!confirm(t("sites.delete_mine", { name: m.name }))) return;
        try { await api(`/mines/${m.id}`, { method: "DELETE" }); await reload(); } catch (e) { problem(form("mine-form"), e); }
      }],
    ])));
  document.getElementById("admin-zone-list").replaceChildren(...[...state.zones.values()].map((z) => listItem(
    `${z.name} · ${z.crs}: ${datumLabel(z.datum_transformation)}`, [
    [t("sites.edit_area"), async () => {
      try {
        const g = await onMap(t("sites.zone_area", { name: z.name }), z.area);
        if (g) { await api(`/restricted-zones/${z.id}`, { method: "PUT", body: { area: g, crs: "EPSG:4326" } }); await reload(); }
      } catch (e) { problem(form("zone-form"), e); }
    }],
    [t("sites.delete"), async () => {
      if (!confirm(t("sites.delete_zone", { name: z.name }))) return;
      try { await api(`/restricted-zones/${z.id}`, { method: "DELETE" }); await reload(); } catch (e) { problem(form("zone-form"), e); }
    }],
  ])));
  document.getElementById("admin-camera-list").replaceChildren(...[...state.cameras.values()].map((c) => listItem(
    `${c.name} (${c.latitude.toFixed(5)}, ${c.longitude.toFixed(5)})`, [
      [t("sites.edit"), () => fillCamera(c)],
      [t("sites.delete"), async () => {
        if (!confirm(t("sites.delete_camera", { name: c.name }))) return;
        try { await api(`/cameras/${c.id}`, { method: "DELETE" }); await reload(); } catch (e) { problem(form("camera-form"), e); }
      }],
    ])));
  const mines = document.getElementById("camera-mines");
  const chosen = new Set([...mines.selectedOptions].map((o) => o.value));
  mines.replaceChildren(...[...state.mines.values()].map((m) => el("option", { value: m.id }, m.name)));
  for (const o of mines.options) o.selected = chosen.has(o.value);
  const cal = document.getElementById("cal-camera");
  const was = cal.value;
  cal.replaceChildren(...[...state.cameras.values()].map((c) => el("option", { value: c.id }, c.name)));
  if (was) cal.value = was;
  await versions();
}

function fillCamera(c) {
  const f = document.getElementById("camera-form");
  for (const k of ["id", "name", "latitude", "longitude", "image_width", "image_height", "max_range_m"]) f.elements[k].value = c?.[k] ?? "";
  f.elements.mast_height_m.value = c ? c.mast_height_m ?? Math.max(0, c.effective_height_m - c.ground_height_m).toFixed(1) : 30;
  if (!c) { f.elements.image_width.value = 1920; f.elements.image_height.value = 1080; f.elements.max_range_m.value = 20000; }
  if (c) f.elements.dem_id.value = c.dem_id;
  const ids = new Set((c?.mine_ids ?? []).map(String));
  for (const o of f.elements.mine_ids.options) o.selected = ids.has(o.value);
  document.getElementById("camera-form-mode").textContent = c ? t("admin.mode_editing", { name: c.name }) : t("admin.mode_new");
}

function template(c) {
  const w = c?.image_width ?? 1920;
  const h = c?.image_height ?? 1080;
  return JSON.stringify({
    intrinsics: { model: "linear_zoom", fx1: w, fy1: w, cx: (w - 1) / 2, cy: (h - 1) / 2, dist: [0, 0, 0, 0, 0] },
    mount: { azimuth_offset_deg: 0, pan_sign: 1, tilt_offset_deg: 0, tilt_sign: 1, roll_deg: 0 },
    refraction_k: 0.13, pixel_sigma_px: 1.0, calibration_sigma_deg: 0.05,
  }, null, 2);
}

async function versions() {
  const id = document.getElementById("cal-camera").value;
  const out = document.getElementById("cal-versions");
  if (!id) { out.replaceChildren(); return; }
  const items = (await api(`/cameras/${id}/calibrations`)).items;
  out.replaceChildren(...items.map((v) => el("li", { "data-version": v.version },
    `${t("sites.version", { version: v.version, method: method(v.method), who: v.created_by, at: when(v.created_at) })} `,
    v.is_active ? el("strong", {}, t("sites.active")) : el("button", { type: "button", onclick: async () => {
      await api(`/cameras/${id}/calibrations/${v.version}/activate`, { method: "POST" }); versions();
    } }, t("sites.activate")),
    v.method === "manual" ? "" : el("a", { href: `/api/v1/cameras/${id}/calibrations/${v.version}/report.png`, target: "_blank", title: t("sites.report_title") }, ` ${t("sites.report")}`))));
  const body = document.getElementById("cal-body");
  if (!body.dataset.touched) body.value = items.length ? JSON.stringify(
    { intrinsics: items[0].intrinsics, mount: items[0].mount, refraction_k: items[0].refraction_k,
      pixel_sigma_px: items[0].pixel_sigma_px, calibration_sigma_deg: items[0].calibration_sigma_deg }, null, 2)
    : template(state.cameras.get(Number(id)));
}

// a map click while "Pick on map" waits: fill the camera position; true if it was taken
export function takeMapClick(lat, lon) {
  if (!pickPosition) return false;
  pickPosition(lat, lon);
  pickPosition = null;
  return true;
}

export async function initSites(s) {
  state = s;
  const dems = (await api("/dems")).items;
  document.getElementById("camera-dem").replaceChildren(...dems.map((d) => el(
    "option", { value: d.id, title: datumLabel(d.datum_transformation) },
    `${d.name} (${d.crs}; ${datumLabel(d.datum_transformation)})`)));
  document.getElementById("mine-form").onsubmit = async (ev) => {
    ev.preventDefault();
    const f = new FormData(ev.target);
    try {
      const g = await onMap(t("sites.mine_area", { name: f.get("name") }), null);
      if (!g) return;
      await api("/mines", { method: "POST", body: {
        name: f.get("name"), licence_no: f.get("licence_no"), valid_from: f.get("valid_from"),
        valid_to: f.get("valid_to"), licensed_area: g } });
      ev.target.reset();
      await reload();
    } catch (e) { problem(ev.target, e); }
  };
  document.getElementById("zone-form").onsubmit = async (ev) => {
    ev.preventDefault();
    const f = new FormData(ev.target);
    try {
      const g = await onMap(t("sites.zone_area", { name: f.get("name") }), null);
      if (!g) return;
      await api("/restricted-zones", { method: "POST", body: { name: f.get("name"), description: f.get("description") ?? "", area: g } });
      ev.target.reset();
      await reload();
    } catch (e) { problem(ev.target, e); }
  };
  const cf = document.getElementById("camera-form");
  document.getElementById("camera-pick").onclick = () => {
    state.show("map");
    pickPosition = (lat, lon) => {
      cf.elements.latitude.value = lat.toFixed(6);
      cf.elements.longitude.value = lon.toFixed(6);
      state.show("admin");
    };
  };
  document.getElementById("camera-new").onclick = () => fillCamera(null);
  cf.onsubmit = async (ev) => {
    ev.preventDefault();
    const e = cf.elements;
    const body = {
      name: e.name.value, latitude: Number(e.latitude.value), longitude: Number(e.longitude.value),
      mast_height_m: Number(e.mast_height_m.value), image_width: Number(e.image_width.value),
      image_height: Number(e.image_height.value), dem_id: Number(e.dem_id.value),
      mine_ids: [...e.mine_ids.selectedOptions].map((o) => Number(o.value)),
      max_range_m: Number(e.max_range_m.value || 20000),
    };
    try {
      if (e.id.value) await api(`/cameras/${e.id.value}`, { method: "PUT", body: { ...body, height_m: null } });
      else await api("/cameras", { method: "POST", body });
      fillCamera(null);
      await reload();
    } catch (err) { problem(cf, err); }
  };
  const calBody = document.getElementById("cal-body");
  calBody.oninput = () => { calBody.dataset.touched = "1"; };
  document.getElementById("cal-camera").onchange = () => { delete calBody.dataset.touched; versions(); };
  document.getElementById("cal-file").onchange = async (ev) => {
    const file = ev.target.files[0];
    if (!file) return;
    if (file.size > 1_000_000) { problem(document.getElementById("cal-form"), new Error(t("sites.file_too_big"))); return; }
    calBody.value = await file.text();
    calBody.dataset.touched = "1";
  };
  document.getElementById("cal-form").onsubmit = async (ev) => {
    ev.preventDefault();
    let body;
    try { body = JSON.parse(calBody.value); } catch (e) { problem(ev.target, new Error(t("sites.bad_json", { reason: e.message }))); return; }
    try {
      const v = await api(`/cameras/${document.getElementById("cal-camera").value}/calibrations`, { method: "POST", body });
      ev.target.querySelector(".error")?.remove();
      delete calBody.dataset.touched;
      ev.target.append(el("p", { class: "ok" }, t("sites.version_active", { version: v.version })));
      await reload();
    } catch (e) { problem(ev.target, e); }
  };
  await lists();
}
