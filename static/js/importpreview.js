// Two-step mine import: a dry run previews the licence file (format, encoding, CRS, the
// first mines, which column feeds which field); the clerk adjusts the columns, the encoding
// or the CRS (each change previews again), then imports the same file with those choices.
// Everything from the file is shown through text nodes only.
import { describe } from "./api.js";
import { el } from "./dom.js";
import { t } from "./i18n.js";
import { datumLabel, reload as reloadSites } from "./sites.js";

const URL = "/api/v1/mines/import";
// the mine fields a clerk maps (the server guesses the rest, e.g. the vertical datum)
const TARGETS = ["name", "licence_no", "valid_from", "valid_to", "elevation_range", "min_elevation_m", "max_elevation_m", "part"];
const OPTIONS = ["crs", "xy_order", "towgs84", "site_transformation", "encoding"];

let card = null;
let chosen = new Map(); // field → column (or null: not read) the clerk picked
let shown = null; // the preview on screen
let seq = 0; // only the newest preview request may draw

function csrf() {
  const m = document.cookie.match(/(?:^|; )pitwatch_csrf=([^;]+)/);
  return m ? decodeURIComponent(m[1]) : "";
}

// POST the chosen file with the form's options and `extra`; the JSON answer, or an Error
// carrying the 4xx detail
async function post(extra) {
  const f = new FormData(card);
  const file = f.get("file");
  if (!file || !file.name) {
    const e = new Error(t("admin.pv_no_file"));
    e.detail = [{ loc: ["body", "file"], msg: t("admin.pv_no_file") }];
    throw e;
  }
  const body = new FormData();
  body.append("file", file);
  for (const k of OPTIONS) if (f.get(k)) body.append(k, f.get(k));
  for (const [k, v] of Object.entries(extra)) body.append(k, v);
  let r;
  try {
    r = await fetch(URL, { method: "POST", body, credentials: "same-origin", headers: { "X-CSRF-Token": csrf() } });
  } catch (cause) {
    throw new Error(t("api.offline_write"), { cause });
  }
  let j = null;
  try { j = await r.json(); } catch { /* not JSON */ }
  if (!r.ok) {
    const e = new Error(j ? describe(j.detail) : r.statusText);
    e.detail = j?.detail;
    throw e;
  }
  return j;
}

function clearErrors() {
  for (const e of card.querySelectorAll(".error")) e.remove();
}

// the field an error names: the CRS / encoding input, a mapping's select, else none
function fieldOf(loc) {
  const path = (loc ?? []).filter((x) => x !== "body");
  const [name, sub] = path;
  const select = (f) => card.querySelector(`select[data-field="${CSS.escape(String(f))}"]`);
  if (name === "mapping" && sub) return select(sub);
  if (name === "file" && path.length > 1 && select(path.at(-1))) return select(path.at(-1)); // a row's value of a mapped field
  if (["crs", "encoding", "towgs84", "site_transformation", "xy_order"].includes(name)) return card.querySelector(`[name="${name}"]`);
  return null;
}

// each refusal beside the field it names; the rest at the foot of the card
function showError(err) {
  clearErrors();
  const items = Array.isArray(err.detail) ? err.detail : [];
  const rest = [];
  for (const d of items) {
    const at = fieldOf(d.loc);
    if (at) (at.closest("label") ?? at).after(el("small", { class: "error field-error", role: "alert", "data-loc": (d.loc ?? []).join(".") }, d.msg));
    else rest.push(d);
  }
  if (rest.length || !items.length) {
    const msg = items.length ? describe(rest) : err.message;
    document.getElementById("import-result").before(el("p", { class: "error", role: "alert", "data-loc": rest.map((d) => (d.loc ?? []).join(".")).join(" ") }, `${t("common.error_prefix")} ${msg}`));
  }
}

// the mapping to send: what the clerk picked (the server guesses the rest)
function mappingOf(all) {
  const out = {};
  if (all) for (const s of card.querySelectorAll("select[data-field]")) out[s.dataset.field] = s.value || null;
  for (const [k, v] of chosen) out[k] = v;
  return Object.keys(out).length ? { mapping: JSON.stringify(out) } : {};
}

export async function preview() {
  const mine = ++seq;
  const out = document.getElementById("import-preview-out");
  document.getElementById("import-result").textContent = t("admin.pv_running");
  try {
    const p = await post({ dry_run: "true", ...mappingOf(false) });
    if (mine !== seq) return;
    clearErrors();
    shown = p;
    out.classList.remove("stale");
    out.replaceChildren(...render(p));
    out.hidden = false;
    card.classList.add("import-wide");
    document.getElementById("import-result").textContent = t("admin.pv_nothing_stored");
  } catch (e) {
    if (mine !== seq) return;
    document.getElementById("import-result").textContent = "";
    out.classList.add("stale"); // what is on screen is not what these choices give
    showError(e);
  }
}

function fact(key, value) {
  return [el("dt", {}, t(key)), el("dd", { "data-fact": key.replace("admin.pv_", "") }, value ?? "—")];
}

const num = (v, d = 0) => (v === null || v === undefined ? "" : Number(v).toFixed(d));

function render(p) {
  const facts = el("dl", { class: "import-facts" },
    ...fact("admin.pv_format", p.format), ...fact("admin.pv_encoding", p.encoding), ...fact("admin.pv_crs", p.crs),
    ...fact("admin.pv_features", t("admin.pv_count", { features: p.feature_count, mines: p.mine_count }) +
      (p.skipped_features ? `; ${t("admin.pv_skipped", { skipped: p.skipped_features })}` : "")));
  if (p.layers?.length) facts.append(...fact("admin.pv_layers", p.layers.join(", ")));
  const parts = [facts];
  const fields = TARGETS.filter((f) => f in (p.mapping ?? {}));
  if (p.columns?.length && fields.length) parts.push(mappingTable(p, fields));
  parts.push(featureTable(p));
  return parts;
}

function mappingTable(p, fields) {
  const guessed = new Set(p.guessed ?? []);
  const rows = fields.map((f) => {
    const sel = el("select", { "data-field": f, "aria-label": t(`admin.field.${f}`), onchange: (ev) => { chosen.set(f, ev.target.value || null); preview(); } },
      el("option", { value: "" }, t("admin.pv_none")), ...p.columns.map((c) => el("option", { value: c }, c)));
    sel.value = p.mapping[f] ?? "";
    const mark = guessed.has(f) ? el("span", { class: "guessed", title: t("admin.pv_guessed_title") }, t("admin.pv_guessed")) : "";
    return el("tr", { "data-field": f }, el("th", { scope: "row" }, t(`admin.field.${f}`)), el("td", {}, sel), el("td", {}, mark));
  });
  return el("table", { class: "import-mapping" },
    el("caption", {}, t("admin.pv_mapping")),
    el("thead", {}, el("tr", {}, el("th", {}, t("admin.pv_field")), el("th", {}, t("admin.pv_column")), el("th", {}, ""))),
    el("tbody", {}, ...rows));
}

function featureTable(p) {
  const heads = ["name", "licence", "valid", "elev", "area", "bbox", "parts", "action"];
  const rows = (p.features ?? []).map((m) => el("tr", {},
    el("td", {}, m.name), el("td", {}, m.licence_no),
    el("td", {}, `${m.valid_from ?? ""} – ${m.valid_to ?? ""}`),
    el("td", { class: "num" }, m.min_elevation_m === null && m.max_elevation_m === null ? "" : `${num(m.min_elevation_m, 1)} – ${num(m.max_elevation_m, 1)}`),
    el("td", { class: "num" }, num(m.area_m2 / 1e6, 4)),
    el("td", { class: "num" }, m.bbox.map((v) => num(v, 5)).join(", ")),
    el("td", { class: "num" }, m.parts),
    el("td", {}, t(`admin.pv_action.${m.action}`))));
  return el("div", { class: "import-scroll" }, el("table", { class: "import-features" },
    el("caption", {}, t("admin.pv_first", { n: rows.length, total: p.mine_count })),
    el("thead", {}, el("tr", {}, ...heads.map((h) => el("th", {}, t(`admin.pv_col.${h}`))))),
    el("tbody", {}, ...rows)));
}

function reset() {
  seq++;
  chosen = new Map();
  shown = null;
  const out = document.getElementById("import-preview-out");
  out.replaceChildren();
  out.hidden = true;
  card.classList.remove("import-wide");
}

// a preview asked for by a changed option waits a moment: clicking 导入 right after an edit
// (the edit's change event fires as the field loses focus to the button) imports without
// also previewing, so the two never race for the database
let pending = null;
function previewSoon() {
  clearTimeout(pending);
  pending = setTimeout(() => { pending = null; preview(); }, 300);
}

async function importFile() {
  const r = document.getElementById("import-result");
  clearTimeout(pending);
  pending = null;
  ++seq; // a preview still on its way is no longer what is on screen
  try {
    const j = await post(shown ? mappingOf(true) : mappingOf(false));
    clearErrors();
    reset();
    const how = j.items[0]?.datum_transformation;
    r.textContent = t("admin.imported", { created: j.created.length, updated: j.updated.length }) + (how ? ` · ${datumLabel(how)}` : "");
    await reloadSites(); // the imported mines on the map and in the mine list
  } catch (e) {
    r.textContent = "";
    showError(e);
  }
}

export function initImport(form) {
  card = form;
  form.onsubmit = (ev) => { ev.preventDefault(); importFile(); };
  document.getElementById("import-preview").onclick = () => preview();
  form.querySelector("input[name=file]").addEventListener("change", () => { reset(); clearErrors(); document.getElementById("import-result").textContent = ""; });
  // a changed reading option previews again once a preview (or its refusal) is on screen
  for (const name of ["encoding", "crs", "xy_order", "towgs84", "site_transformation"]) {
    form.querySelector(`[name=${name}]`)?.addEventListener("change", () => { if (shown || form.querySelector(".error")) previewSoon(); });
  }
}
