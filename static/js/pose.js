// The camera's health and pose panel, beside the single camera view: its health (green,
// amber, red and why), the latest pose error measured from its picture (pan, tilt, roll in
// degrees, metres at its detection range, method, inliers, sigma), a chart of the error
// over the checks with the drift threshold, the reference views of its calibration, and the
// actions: check now (operate), capture a reference view and accept the correction (admin),
// each refusal shown in the panel. It follows camera.checked events and reloads every 60 s.
import { api } from "./api.js";
import { el, timeEl, when } from "./dom.js";
import { t } from "./i18n.js";
import { label } from "./vocab.js";
import { healthOf, healthSummary, onHealth, reasonsText, refreshHealth, stateText, STATES } from "./camhealth.js";
import { chart } from "./posechart.js";

const EVERY_MS = 60000;
const panel = { id: null, gen: 0, data: null, refs: [], active: null, busy: false, timer: null };

const box = () => document.getElementById("pose-panel");
const isAdmin = () => !document.getElementById("admin-tab").hidden;
const canOperate = () => document.body.classList.contains("can-operate");
const visible = () => !box().hidden && !document.getElementById("tab-camera").hidden
  && !document.getElementById("cam-single").hidden;

// degrees as shown: signed, three decimals ("+0.300°", "−0.200°")
export function degText(x, signed = true) {
  if (x == null) return t("pose.none");
  const s = Math.abs(x).toFixed(3);
  if (!signed) return `${s}°`;
  return `${x < 0 && Number(s) !== 0 ? "\u2212" : "+"}${s}°`;
}

function sigmaText(x) {
  if (x == null) return t("pose.none");
  return x < 0.001 ? t("pose.sigma_small") : `±${x.toFixed(3)}°`;
}

function fact(key, ...value) {
  return el("div", { class: "fact", "data-fact": key }, el("dt", {}, t(`pose.fact_${key}`)), el("dd", {}, ...value));
}

// the header: the camera's health colour and its reasons
function healthHead(id) {
  const h = healthOf(id);
  const s = STATES.includes(h?.state) ? h.state : null;
  const badge = el("span", { class: `cam-state${s ? ` cam-state-${s}` : ""}`, id: "pose-state", title: healthSummary(h) },
    s ? stateText(s) : t("camhealth.state_unknown"));
  const why = el("p", { class: "pose-reasons", id: "pose-reasons" }, h && s !== "green" ? reasonsText(h) : "");
  return el("div", { class: "pose-head" }, el("h3", { id: "pose-title" }, t("pose.title")), badge, why);
}

function repaintHead() {
  const head = box()?.querySelector(".pose-head");
  if (head && panel.id != null) head.replaceWith(healthHead(panel.id));
}

// the pose's state: the camera's own (drifted until corrected), and not known while the
// calibration in force (a correction just accepted) has no measurement yet
function poseState(d) {
  if (d.drifted) return "drifted";
  if (d.latest && !current(d.latest)) return "unknown";
  return d.state === "drifted" ? "unknown" : d.state;
}

// the latest measurement (or why there is none) and the picture's state
function facts(d) {
  const h = healthOf(panel.id);
  const c = d.latest;
  const newest = d.history[0] ?? null;
  const st = poseState(d);
  const rows = [fact("pose", el("strong", { class: `pose-st pose-st-${st}` }, t(`pose.state.${st}`)), " ",
    el("small", { class: "muted" }, t("pose.threshold", { n: d.threshold_deg.toFixed(2), k: d.checks_to_drift })))];
  if (c) {
    rows.push(
      fact("pan", degText(c.pan_error_deg)), fact("tilt", degText(c.tilt_error_deg)), fact("roll", degText(c.roll_error_deg)),
      fact("error", degText(c.error_deg, false), c.error_m == null ? "" : ` \u2248 ${t("pose.metres", { n: c.error_m.toFixed(1) })}`),
      fact("method", t(`pose.method.${c.pose_method ?? "none"}`),
        c.inliers == null ? "" : ` \u00b7 ${t("pose.inliers", { n: c.inliers })}`, ` \u00b7 ${t("pose.sigma", { s: sigmaText(c.sigma_deg) })}`),
      fact("measured", timeEl(c.captured_at), " ", el("small", { class: "muted" }, t("pose.version", { v: c.calibration_version ?? "?" }),
        current(c) ? "" : ` ${t("pose.version_old", { v: panel.active ?? "?" })}`)),
    );
  } else {
    rows.push(fact("error", el("span", { class: "muted" }, t("pose.not_measured"))));
  }
  if (newest && !newest.pose_ok && newest.pose_reason && newest !== c) {
    rows.push(fact("last_try", timeEl(newest.captured_at), " ", el("span", { class: "muted" }, newest.pose_reason)));
  }
  if (newest) {
    const verdict = t(`pose.verdict.${newest.verdict}`);
    rows.push(fact("picture", el("span", { class: `pose-verdict pose-verdict-${newest.verdict === "ok" ? "ok" : "bad"}` }, verdict), " ",
      el("small", { class: "muted" }, t("pose.picture_numbers", {
        sharp: Math.round(newest.sharpness), bright: Math.round(newest.brightness), contrast: Math.round(newest.contrast) }))));
  }
  if (h) {
    rows.push(fact("frames", h.last_frame_at ? timeEl(h.last_frame_at, "short") : t("pose.none"), " ",
      el("small", { class: "muted" }, t("pose.fpm", { n: h.frames_per_minute.toFixed(1) }))));
  }
  rows.push(fact("references", el("span", { id: "pose-ref-count" }, String(d.reference_views))));
  return el("dl", { class: "facts pose-facts", id: "pose-facts" }, ...rows);
}

// the reference views of the active calibration, newest first
function references(refs) {
  const list = el("ul", { class: "pose-refs", id: "pose-refs" });
  for (const r of refs) {
    const del = isAdmin() ? el("button", { type: "button", class: "pose-ref-delete", "data-ref": r.id,
      "aria-label": t("pose.ref_delete_label", { id: r.id }), onclick: () => deleteRef(r) }, t("pose.ref_delete")) : "";
    list.append(el("li", { "data-ref": r.id },
      el("a", { href: r.url, target: "_blank", rel: "noopener" }, el("img", { src: r.url, alt: t("pose.ref_alt", { id: r.id }), loading: "lazy" })),
      el("span", {}, el("strong", {}, `#${r.id}`), " ", t(`pose.ref_source.${r.source === "auto" ? "auto" : "manual"}`), el("br"),
        timeEl(r.captured_at, "short"), el("br"), el("small", { class: "muted" }, t("pose.ref_ptz", { pan: r.pan.toFixed(2), tilt: r.tilt.toFixed(2) }))),
      del));
  }
  return list;
}

// whether a check measured the calibration version in force (only such a one can be accepted)
function current(c) {
  return panel.active == null || c?.calibration_version === panel.active;
}

function actions(d) {
  const out = [];
  if (canOperate()) out.push(el("button", { type: "button", id: "pose-check", onclick: checkNow }, t("pose.check_now")));
  if (isAdmin()) {
    out.push(el("button", { type: "button", id: "pose-ref", onclick: captureRef }, t("pose.capture_ref")));
    const c = d.latest;
    const ok = Boolean(c?.pose_ok) && current(c);
    out.push(el("button", { type: "button", id: "pose-accept", onclick: accept, disabled: ok ? null : "",
      title: ok ? t("pose.accept_title") : t("pose.accept_nothing") }, t("pose.accept")));
  }
  return el("div", { class: "pose-actions" }, ...out);
}

function draw() {
  const d = panel.data;
  const b = box();
  const msg = b.querySelector("#pose-msg") ?? el("p", { id: "pose-msg", class: "pose-msg", role: "status" });
  const err = b.querySelector("#pose-error") ?? el("p", { id: "pose-error", class: "error", role: "alert" });
  b.dataset.camera = String(panel.id);
  b.dataset.state = poseState(d);
  b.replaceChildren(healthHead(panel.id), facts(d),
    el("figure", { class: "pose-chart" }, chart(d.history, d.threshold_deg),
      el("figcaption", { class: "muted" }, t("pose.chart_caption", { n: d.history.length }))),
    actions(d), msg, err,
    el("h4", {}, t("pose.refs_title")), panel.refs.length ? references(panel.refs) : el("p", { class: "muted" }, t("pose.refs_none")));
  b.hidden = false;
}

async function load() {
  const id = panel.id;
  const gen = ++panel.gen;
  const b = box();
  b.dataset.loading = "1";
  try {
    const [d, refs, cals] = await Promise.all([api(`/cameras/${id}/pose-health?limit=200`),
      api(`/cameras/${id}/reference-views`), api(`/cameras/${id}/calibrations`)]);
    if (gen !== panel.gen) return;
    panel.data = d;
    panel.refs = refs;
    panel.active = (cals.items ?? []).find((x) => x.is_active)?.version ?? null;
    draw();
  } catch (e) {
    if (gen !== panel.gen) return;
    b.replaceChildren(healthHead(id), el("p", { class: "error", role: "alert", id: "pose-error" }, t("pose.load_failed", { error: e.message })));
    b.hidden = false;
  } finally {
    if (gen === panel.gen) delete b.dataset.loading;
  }
}

// show the panel of camera `id` (again only when asked: live events keep it current)
export function showPose(id, { force = false } = {}) {
  if (!box() || id == null) return Promise.resolve();
  if (!force && panel.id === id && panel.data) return Promise.resolve();
  if (panel.id !== id) {
    for (const p of box().querySelectorAll("#pose-msg, #pose-error")) p.textContent = ""; // another camera's
    panel.data = null;
  }
  panel.id = id;
  if (!panel.timer) start();
  return load();
}

function say(text, error = false) {
  const msg = box()?.querySelector("#pose-msg");
  const err = box()?.querySelector("#pose-error");
  if (msg) msg.textContent = error ? "" : text;
  if (err) err.textContent = error ? text : "";
  else if (error) console.warn(text); // the panel shows its own load error instead
}

// run an action with the panel's buttons disabled; its outcome in the panel
async function act(fn) {
  if (panel.busy) return;
  panel.busy = true;
  const id = panel.id;
  for (const btn of box().querySelectorAll("button")) btn.disabled = true;
  say(t("pose.working"));
  let text = null;
  let failed = null;
  try {
    text = await fn(id);
  } catch (e) {
    failed = t("pose.action_failed", { error: e.message });
  } finally {
    panel.busy = false;
  }
  if (panel.id !== id) return;
  await load();
  refreshHealth();
  if (failed) say(failed, true);
  else if (text) say(text);
}

function checkNow() {
  return act(async (id) => {
    const r = await api(`/cameras/${id}/pose-health/check`, { method: "POST" });
    const c = r.check;
    const what = c.pose_ok
      ? t("pose.checked", { n: degText(c.error_deg, false), method: t(`pose.method.${c.pose_method ?? "none"}`) })
      : t("pose.checked_none", { reason: c.pose_reason || t(`pose.verdict.${c.verdict}`) });
    const events = r.events.map((x) => label(x)).join(", ");
    return events ? `${what} ${t("pose.events", { events })}` : what;
  });
}

function captureRef() {
  if (!window.confirm(t("pose.confirm_ref"))) return Promise.resolve();
  return act(async (id) => {
    const r = await api(`/cameras/${id}/reference-views`, { method: "POST", body: {} });
    return t("pose.ref_captured", { id: r.id, at: when(r.captured_at) });
  });
}

function accept() {
  const c = panel.data?.latest;
  if (!c) return Promise.resolve();
  const ask = t("pose.confirm_accept", { pan: degText(c.pan_error_deg), tilt: degText(c.tilt_error_deg), roll: degText(c.roll_error_deg) });
  if (!window.confirm(ask)) return Promise.resolve();
  return act(async (id) => {
    const cal = await api(`/cameras/${id}/pose-health/accept`, { method: "POST", body: { check_id: c.id } });
    return t("pose.accepted", { v: cal.version });
  });
}

function deleteRef(r) {
  if (!window.confirm(t("pose.confirm_ref_delete", { id: r.id }))) return Promise.resolve();
  return act(async (id) => {
    await api(`/cameras/${id}/reference-views/${r.id}`, { method: "DELETE" });
    return t("pose.ref_deleted", { id: r.id });
  });
}

let soon = null;
function start() {
  panel.timer = setInterval(() => { if (visible() && !panel.busy) load(); }, EVERY_MS);
  onHealth(repaintHead);
  document.addEventListener("pw:event", (e) => {
    const { type, data } = e.detail ?? {};
    if (type !== "camera.checked" || data?.camera_id !== panel.id || panel.busy || soon) return;
    soon = setTimeout(() => { soon = null; if (!panel.busy) load(); }, 500);
  });
}
