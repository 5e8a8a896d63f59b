// Administration: users, API keys, webhooks (secrets shown once), mine import, and the
// reference-point tool (pixel in the picture + point on the map, repeated, then a fit).
import { api } from "./api.js";
import { el, when } from "./dom.js";
import { has, t } from "./i18n.js";
import { initImport } from "./importpreview.js";
import { label, terms } from "./vocab.js";

const role = (r) => (has(`role.${r}`) ? t(`role.${r}`) : r);
const msgStatus = (s) => (s && has(`admin.msg.${s}`) ? t(`admin.msg.${s}`) : s ?? "");

const pairs = [];
let pending = null; // a picked pixel waiting for its map point

async function refreshLists() {
  const users = (await api("/users")).items;
  document.getElementById("user-list").replaceChildren(...users.map((u) => el("li", {}, t("admin.user_item", { name: u.username, role: role(u.role) }))));
  const keys = (await api("/api-keys")).items;
  document.getElementById("key-list").replaceChildren(...keys.map((k) => el("li", {},
    `${k.name} ${k.prefix}… [${k.scopes.join(",")}]${k.revoked_at ? ` ${t("admin.revoked")}` : ""} `,
    k.revoked_at ? "" : el("button", { type: "button", onclick: (ev) => perform(ev.target.closest("form"), () => api(`/api-keys/${k.id}`, { method: "DELETE" })) }, t("admin.revoke")))));
  const hooks = (await api("/webhooks")).items;
  document.getElementById("hook-list").replaceChildren(...hooks.map((h) => el("li", { "data-hook": h.id },
    `${h.url} [${h.event_types.join(",")}] ${h.enabled ? "" : t("admin.hook_disabled", { reason: h.disabled_reason ?? "" })} `,
    el("button", { type: "button", onclick: (ev) => perform(ev.target.closest("form"), () => deliveries(h.id)) }, t("admin.deliveries")),
    el("button", { type: "button", onclick: (ev) => perform(ev.target.closest("form"), () => api(`/webhooks/${h.id}/test`, { method: "POST" })) }, t("admin.test")))));
}

async function deliveries(id) {
  const items = (await api(`/webhooks/${id}/deliveries`)).items;
  const msgs = new Map((await api(`/webhooks/${id}/messages`)).items.map((m) => [m.id, m]));
  document.getElementById("hook-deliveries").replaceChildren(...items.map((a) => {
    const m = msgs.get(a.message_id);
    const resend = m && m.status !== "pending"
      ? el("button", { type: "button", onclick: () => perform(document.getElementById("hook-form"), async () => { await api(`/webhooks/${id}/messages/${m.id}/resend`, { method: "POST" }); await deliveries(id); }) }, t("admin.resend"))
      : "";
    return el("li", {}, `${when(a.at)} ${m?.event_type ? label(m.event_type) : ""} → ${a.status_code ?? a.error} (${Math.round(a.duration_ms)} ms) ${msgStatus(m?.status)} `, resend);
  }));
}

// The cards of this module. A card shows the refusal of its last failed action until
// the next success of any action here (each success reloads every card's list, so an
// older message would describe a state that is gone). The import card keeps its own
// (importpreview.js: each beside the field it names).
const CARDS = ["user-form", "key-form", "hook-form"];

function clearErrors() {
  for (const id of CARDS) document.getElementById(id)?.querySelector(".error")?.remove();
}

function showError(card, message) {
  card.querySelector(".error")?.remove();
  card.append(el("p", { class: "error", role: "alert" }, `${t("common.error_prefix")} ${message}`));
}

// run an action of a card (a submit or a button): on success every card's stale error
// goes and the lists are reloaded; on failure the card says why
async function perform(card, action) {
  try {
    await action();
    clearErrors(); // before the lists change: what they show next is never beside a stale refusal
    await refreshLists();
  } catch (e) {
    showError(card, e.message);
  }
}

function form(id, handler) {
  document.getElementById(id).onsubmit = async (ev) => {
    ev.preventDefault();
    const card = ev.currentTarget;
    card.querySelector(".error")?.remove(); // a refusal is gone once the form is sent again
    await perform(card, () => handler(new FormData(card), card));
  };
}

export function pickPixel(state, cameraId, ptz, u, v) {
  pending = { cameraId, ptz, u, v };
  document.getElementById("rp-camera").textContent = t("admin.rp_camera", { name: state.cameras.get(cameraId)?.name ?? cameraId });
  document.getElementById("rp-result").textContent = t("admin.rp_picked", { u: u.toFixed(0), v: v.toFixed(0) });
}

export function pickMap(lat, lon) {
  if (!pending) return false;
  pairs.push({ ...pending, latitude: lat, longitude: lon });
  pending = null;
  document.getElementById("rp-list").replaceChildren(...pairs.map((p) => el("li", {},
    `(${p.u.toFixed(0)}, ${p.v.toFixed(0)}) ↔ ${p.latitude.toFixed(5)}, ${p.longitude.toFixed(5)}`)));
  return true;
}

export function initAdmin() {
  const types = document.querySelector("#hook-form input[name=types]");
  types.title = t("admin.types_title", { types: terms("webhook_events").map((e) => e.value).join(", ") });
  form("user-form", async (f) => api("/users", { method: "POST", body: { username: f.get("username"), role: f.get("role"), password: f.get("password") } }));
  form("key-form", async (f) => {
    const k = await api("/api-keys", { method: "POST", body: { name: f.get("name"), scopes: f.get("scopes").split(",").map((s) => s.trim()) } });
    document.getElementById("key-secret").textContent = t("admin.key_secret", { key: k.key });
  });
  form("hook-form", async (f) => {
    const h = await api("/webhooks", { method: "POST", body: { url: f.get("url"), event_types: f.get("types").split(",").map((s) => s.trim()) } });
    document.getElementById("hook-secret").textContent = t("admin.hook_secret", { secret: h.secret });
  });
  initImport(document.getElementById("import-form"));
  document.getElementById("rp-clear").onclick = () => { pairs.length = 0; document.getElementById("rp-list").replaceChildren(); };
  document.getElementById("rp-fit").onclick = async () => {
    const out = document.getElementById("rp-result");
    if (!pairs.length) { out.textContent = t("admin.rp_none"); return; }
    const cam = pairs[0].cameraId;
    const points = pairs.map((p) => ({ ...p.ptz, u: p.u, v: p.v, latitude: p.latitude, longitude: p.longitude }));
    try {
      const r = await api(`/cameras/${cam}/calibrations/reference-points`, { method: "POST", body: { points, fit: ["azimuth_offset", "tilt_offset", "roll"] } });
      const res = r.fit.points.map((p) => `${p.index}: ${p.residual_px.norm.toFixed(1)} px${p.outlier ? ` ${t("admin.rp_outlier")}` : ""}`).join("; ");
      out.textContent = t("admin.rp_fitted", { version: r.calibration.version, rms: r.fit.rms_px.toFixed(2), points: res });
    } catch (e) {
      out.textContent = t("admin.refused", { reason: e.message });
    }
  };
  return refreshLists();
}
