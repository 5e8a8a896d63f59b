// The incident list: what a supervisor handles once (alarm episodes of one machine or mine
// grouped by the server). Filters, live updates (incident.* events), acknowledge / resolve
// one or many with a note, undo a resolution made here, and each incident's episodes.
import { api } from "./api.js";
import { el, replaceRow, when } from "./dom.js";
import { t } from "./i18n.js";
import { offerUndo, undoButton } from "./undo.js";
import { capitalised, label, terms } from "./vocab.js";

const rows = new Map(); // incident id → { tr, data }
let state;
let next = null;
let generation = 0;
const PAGE = 200;

function v(id) { return document.getElementById(id).value; }

function filters() {
  const f = { status: v("i-status"), level: v("i-level"), ongoing: v("i-ongoing") };
  if (document.getElementById("i-action").checked) f.needs_action = "true";
  return f;
}

function matches(i) {
  const f = filters();
  return (!f.status || i.status === f.status) && (!f.level || i.level === f.level)
    && (!f.ongoing || String(i.ongoing) === f.ongoing) && (!f.needs_action || i.needs_action);
}

function duration(s) {
  const m = Math.floor((s ?? 0) / 60);
  return m >= 60 ? t("incidents.hours_minutes", { h: Math.floor(m / 60), m: m % 60 }) : t("incidents.minutes", { m });
}

function cell(key, ...children) {
  return el("td", { "data-label": t(`incidents.col_${key}`), class: `c-${key}` }, ...children);
}

function row(i) {
  const zone = i.zone_id ? state.zones?.get(i.zone_id)?.name ?? `#${i.zone_id}` : null;
  const mine = i.mine_id ? state.mines?.get(i.mine_id)?.name ?? `#${i.mine_id}` : zone ?? t("incidents.no_mine");
  const cams = (i.camera_ids ?? []).map((c) => state.cameras?.get(c)?.name ?? `#${c}`).join(", ");
  const out = i.max_distance_outside_m == null ? "" : t("incidents.metres", { m: Math.round(i.max_distance_outside_m) });
  const pick = el("input", { type: "checkbox", class: "pick", "aria-label": t("incidents.select", { id: i.id }) });
  pick.checked = selected.has(i.id);
  pick.disabled = i.status === "resolved";
  pick.onchange = () => { if (pick.checked) selected.add(i.id); else selected.delete(i.id); showBulk(); };
  const tr = el("tr", { "data-incident": i.id, "data-level": i.level, "data-status": i.status, class: i.needs_action ? "needs-action" : "" },
    cell("pick", pick),
    cell("id", el("button", { type: "button", class: "link open-incident", onclick: () => toggleEpisodes(i.id) }, `#${i.id}`)),
    cell("level", el("span", { class: `level level-${i.level}` }, label(i.level))),
    cell("kind", el("span", { "data-kind": i.kind }, label(i.kind))),
    cell("mine", mine), cell("cameras", cams),
    cell("first", when(i.opened_at)), cell("last", when(i.last_seen_at)),
    cell("state", el("span", { class: i.ongoing ? "ongoing" : "ended" }, t(i.ongoing ? "incidents.ongoing" : "incidents.ended"))),
    cell("outside", out), cell("time", duration(i.time_outside_s)), cell("episodes", i.episode_count),
    cell("status", el("span", { class: `st-${i.status}`, "data-status": i.status }, label(i.status))),
    actions(i));
  return tr;
}

function actions(i) {
  const td = el("td", { class: "actions", "data-label": t("incidents.col_actions") });
  if (i.status === "resolved" && i.disposition) {
    td.append(el("span", { class: "disposition", "data-disposition": i.disposition }, capitalised(i.disposition)));
  }
  if (i.status !== "open" && i.note) td.append(el("span", { class: "alarm-note", title: i.note }, i.note));
  const undo = i.status === "resolved" ? undoButton(i.id, (x) => upsert(x), "incidents") : null;
  if (undo) td.append(undo);
  if (i.status === "resolved") return td;
  td.append(el("input", { class: "note", placeholder: t("incidents.note"), maxlength: 2000, "aria-label": t("incidents.note_for", { id: i.id }) }));
  if (i.status === "open") td.append(el("button", { class: "ack", onclick: () => act(i.id, "acknowledge") }, t("incidents.acknowledge")));
  for (const d of terms("dispositions")) {
    td.append(el("button", { class: "resolve", "data-disposition": d.value, onclick: () => act(i.id, "resolve", d.value) }, capitalised(d.value)));
  }
  return td;
}

async function act(id, what, disposition) {
  const note = document.querySelector(`tr[data-incident="${id}"] .note`)?.value ?? "";
  try {
    const i = await api(`/incidents/${id}/${what}`, { method: "POST", body: what === "resolve" ? { disposition, note } : { note } });
    if (what === "resolve") await offerUndo(id, "incidents");
    selected.delete(id);
    upsert(i);
  } catch (e) {
    document.querySelector(`tr[data-incident="${id}"] .actions`)?.append(el("span", { class: "error" }, ` ${t("common.error_prefix")} ${e.message}`));
  }
}

// the episodes of an incident, in a row under it; a second click folds them
async function toggleEpisodes(id, refresh = null) {
  const open = document.querySelector(`tr.episodes[data-of="${id}"]`);
  if (open && !refresh) { open.remove(); return; }
  const d = await api(`/incidents/${id}`);
  const items = d.alarms.map((a) => el("li", {},
    el("button", { type: "button", class: "link", "data-alarm": a.id, onclick: () => state.openDetail(a.id) }, t("incidents.alarm_n", { id: a.id })),
    ` ${label(a.kind)} · ${when(a.opened_at)} – ${a.ended_at ? when(a.ended_at) : t("incidents.ongoing")}`,
    a.max_distance_outside_m == null ? "" : ` · ${t("incidents.metres", { m: Math.round(a.max_distance_outside_m) })}`,
    ` · ${state.cameras?.get(a.camera_id)?.name ?? `#${a.camera_id}`}`));
  if (refresh) { // an open list brought up to date in place (it was not closed meanwhile)
    if (refresh.isConnected) refresh.querySelector("ol").replaceChildren(...items);
    return;
  }
  const tr = rows.get(id)?.tr;
  tr?.after(el("tr", { class: "episodes", "data-of": id }, el("td", { colspan: 14 }, el("ol", {}, ...items))));
}

const selected = new Set();

function showBulk() {
  for (const id of [...selected]) if (!rows.has(id) || rows.get(id).data.status === "resolved") selected.delete(id);
  document.getElementById("bulk-count").textContent = t("incidents.selected", { n: selected.size });
  for (const b of document.querySelectorAll("#bulk-bar button.bulk")) b.disabled = selected.size === 0;
}

async function bulk(action, disposition) {
  const note = document.getElementById("bulk-note").value;
  const out = document.getElementById("bulk-result");
  try {
    // only what is selected and still shown (a live update may have filtered a row out)
    const ids = [...selected].filter((id) => rows.get(id) && !rows.get(id).tr.hidden);
    const r = await api("/incidents/bulk", { method: "POST", body: { ids, action, disposition, note } });
    for (const i of r.items) {
      if (action === "resolve") await offerUndo(i.id, "incidents");
      selected.delete(i.id);
      upsert(i);
    }
    out.textContent = t("incidents.bulk_done", { n: r.items.length })
      + (r.errors.length ? ` ${t("incidents.bulk_failed", { n: r.errors.length, ids: r.errors.map((e) => `#${e.id}`).join(", ") })}` : "");
    out.className = r.errors.length ? "error" : "muted";
    document.getElementById("bulk-note").value = "";
  } catch (e) {
    out.textContent = `${t("common.error_prefix")} ${e.message}`;
    out.className = "error";
  }
  showBulk();
}

function count() {
  const n = [...rows.values()].filter(({ data }) => data.needs_action).length;
  const badge = document.getElementById("incident-count");
  badge.textContent = n;
  badge.hidden = n === 0;
  const shown = [...rows.values()].filter(({ tr }) => !tr.hidden).length;
  document.getElementById("incident-shown").textContent = t("incidents.shown", { n: shown }) + (next ? ` ${t("incidents.more")}` : "");
}

// an incident as the server gives it: its row drawn again (or added on top)
export function upsert(i) {
  const old = rows.get(i.id);
  const data = { ...(old?.data ?? {}), ...i };
  const tr = row(data);
  tr.hidden = !matches(data);
  if (old) {
    // an open list of its episodes stays open under the new row (a live update must not
    // close what the supervisor is reading); it is fetched again only when episodes came
    const episodes = document.querySelector(`tr.episodes[data-of="${i.id}"]`);
    replaceRow(old.tr, tr);
    if (episodes) {
      tr.after(episodes);
      if (old.data.episode_count !== data.episode_count) toggleEpisodes(i.id, episodes).catch(() => {});
    }
  } else document.querySelector("#incident-table tbody").prepend(tr);
  rows.set(i.id, { tr, data });
  showBulk();
  count();
}

async function page() {
  const gen = generation;
  const q = Object.fromEntries(Object.entries(filters()).filter(([, x]) => x));
  if (next) q.cursor = next;
  const list = await api(`/incidents?${new URLSearchParams({ ...q, limit: PAGE })}`);
  if (gen !== generation) return;
  const tbody = document.querySelector("#incident-table tbody");
  for (const i of list.items) {
    if (rows.has(i.id)) continue;
    const tr = row(i);
    tbody.append(tr);
    rows.set(i.id, { tr, data: i });
  }
  next = list.next_cursor;
  document.getElementById("incident-more").hidden = !next;
  count();
}

export async function reloadIncidents() {
  generation++;
  document.querySelector("#incident-table tbody").replaceChildren();
  rows.clear();
  next = null;
  await page();
  showBulk();
}

// show one incident: its row (loaded if not in the list yet), marked and unfolded
export async function openIncident(id) {
  if (!rows.has(id)) upsert((await api(`/incidents/${id}`)).incident);
  const tr = rows.get(id).tr;
  tr.hidden = false;
  tr.classList.add("new");
  tr.scrollIntoView({ block: "center" });
  if (!document.querySelector(`tr.episodes[data-of="${id}"]`)) await toggleEpisodes(id);
}

function choices(id, pairs) {
  const s = document.getElementById(id);
  s.replaceChildren(el("option", { value: "" }, t("incidents.any")), ...pairs.map(([value, text]) => el("option", { value }, text)));
}

export async function loadIncidents(s) {
  state = s;
  choices("i-status", terms("alarm_statuses").map((x) => [x.value, label(x.value)]));
  choices("i-level", terms("incident_levels").map((x) => [x.value, label(x.value)]));
  choices("i-ongoing", [["true", t("incidents.ongoing")], ["false", t("incidents.ended")]]);
  for (const id of ["i-status", "i-level", "i-ongoing", "i-action"]) document.getElementById(id).onchange = reloadIncidents;
  document.getElementById("incident-more").onclick = page;
  document.getElementById("bulk-all").onclick = () => {
    for (const [id, { data, tr }] of rows) if (!tr.hidden && data.status !== "resolved") selected.add(id);
    for (const [, { tr }] of rows) { const p = tr.querySelector(".pick"); if (p && !p.disabled && !tr.hidden) p.checked = true; }
    showBulk();
  };
  document.getElementById("bulk-ack").onclick = () => bulk("acknowledge");
  const bar = document.getElementById("bulk-resolve");
  bar.replaceChildren(...terms("dispositions").map((d) => el("button", { type: "button", class: "bulk resolve", "data-disposition": d.value,
    onclick: () => bulk("resolve", d.value) }, t("incidents.bulk_resolve", { d: label(d.value) }))));
  document.addEventListener("pw:event", (e) => {
    const { type, data } = e.detail ?? {};
    if (type?.startsWith("incident.")) upsert(data);
  });
  await reloadIncidents();
}
