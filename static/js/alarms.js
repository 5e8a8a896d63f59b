// The alarm list: server-side filters (status, kind, mine, camera, time), paging, live
// updates over /events, acknowledge and resolve with a note, and undo a resolution made here.
import { api } from "./api.js";
import { el, when, replaceRow } from "./dom.js";
import { t } from "./i18n.js";
import { showAlarm } from "./map.js";
import { labelCells } from "./phone.js";
import { offerUndo, undoButton, undoWindow } from "./undo.js";
import { capitalised, label, terms } from "./vocab.js";

const rows = new Map();
let state;
let next = null; // cursor of the next older page
// rows per page; `?alarm_page=N` in the address changes it (small pages for slow links)
const PAGE = Math.min(500, Math.max(1, Number(new URLSearchParams(location.search).get("alarm_page")) || 200));

function row(a, fresh) {
  const mine = a.mine_id ? state.mines?.get(a.mine_id)?.name ?? `#${a.mine_id}` : "";
  const cam = state.cameras?.get(a.camera_id)?.name ?? `#${a.camera_id}`;
  const actions = el("td", { class: "actions" }, ...outcome(a));
  const undo = a.status === "resolved" ? undoButton(a.id, undone) : null;
  if (undo) actions.append(undo);
  if (a.status !== "resolved") {
    actions.append(el("input", { class: "note", placeholder: t("alarms.note"), maxlength: 2000, "aria-label": t("alarms.note_for", { id: a.id }) }));
  }
  if (a.status === "open") {
    actions.append(el("button", { class: "ack", onclick: () => act(a.id, "acknowledge") }, t("alarms.acknowledge")));
  }
  if (a.status !== "resolved") {
    // one button per disposition the server knows (confirmed, false positive, …)
    for (const d of terms("dispositions")) {
      actions.append(el("button", { class: "resolve", "data-disposition": d.value, onclick: () => act(a.id, "resolve", d.value) },
        capitalised(d.value)));
    }
  }
  const out = a.max_distance_outside_m == null ? "" : t("alarms.metres", { n: Math.round(a.max_distance_outside_m) });
  const tr = el("tr", { "data-alarm": a.id, class: fresh ? "new" : "" },
    el("td", {}, el("a", { class: "open-detail", onclick: () => state.openDetail(a.id) }, a.id)), el("td", { "data-kind": a.kind }, label(a.kind)),
    el("td", { class: `st-${a.status}`, "data-status": a.status }, label(a.status)),
    el("td", {}, mine), el("td", {}, cam), el("td", {}, when(a.opened_at)),
    el("td", {}, when(a.last_seen_at)), el("td", {}, out), actions);
  labelCells(tr, document.getElementById("alarm-table")); // a card's cells say what they are
  return tr;
}

// what was decided: a resolved alarm's disposition, and the note of a handled one
function outcome(a) {
  const parts = [];
  if (a.status === "resolved" && a.disposition) {
    parts.push(el("span", { class: "disposition", "data-disposition": a.disposition }, capitalised(a.disposition)));
  }
  if (a.status !== "open" && a.note) parts.push(el("span", { class: "alarm-note", title: a.note }, a.note));
  return parts;
}

async function act(id, what, disposition) {
  const note = document.querySelector(`tr[data-alarm="${id}"] .note`)?.value ?? "";
  document.querySelector(`tr[data-alarm="${id}"] .actions .error`)?.remove(); // the last try's
  const body = what === "resolve" ? { disposition, note } : { note };
  try {
    const a = await api(`/alarms/${id}/${what}`, { method: "POST", body });
    if (what === "resolve") await offerUndo(id);
    upsert(a, false);
    showAlarm(a);
  } catch (e) {
    // the whole reason, on lines of its own (a refusal while the server is away says so)
    document.querySelector(`tr[data-alarm="${id}"] .actions`)?.append(
      el("p", { class: `error${e.offline ? " offline" : ""}`, role: "alert" }, e.message));
  }
}

// an alarm put back by its undo
export function undone(a) {
  upsert(a, false);
  showAlarm(a);
}

function filters() {
  const v = (id) => document.getElementById(id).value;
  const iso = (id) => (v(id) ? new Date(v(id)).toISOString() : "");
  return { status: v("f-status"), kind: v("f-kind"), mine_id: v("f-mine"), camera_id: v("f-camera"), since: iso("f-since"), until: iso("f-until") };
}

function matches(a) {
  // the same test the server applies, for alarms that arrive live
  const f = filters();
  return (!f.status || a.status === f.status) && (!f.kind || a.kind === f.kind)
    && (!f.mine_id || a.mine_id === Number(f.mine_id)) && (!f.camera_id || a.camera_id === Number(f.camera_id))
    && (!f.since || new Date(a.opened_at) >= new Date(f.since)) && (!f.until || new Date(a.opened_at) < new Date(f.until));
}

function showCount() {
  const n = [...rows.values()].filter(({ tr }) => !tr.hidden).length;
  document.getElementById("alarm-count").textContent = t(next ? "alarms.count_more" : "alarms.count", { n });
}

export function upsert(a, fresh) {
  const tbody = document.querySelector("#alarm-table tbody");
  const old = rows.get(a.id);
  const merged = { ...(old?.data ?? {}), ...a };
  const tr = row(merged, fresh);
  tr.hidden = !matches(merged);
  if (old) replaceRow(old.tr, tr);
  else tbody.prepend(tr);
  rows.set(a.id, { tr, data: merged });
  showCount();
}

let generation = 0; // bumped by each reload: answers to an older filter are dropped

async function page() {
  const gen = generation;
  const q = Object.fromEntries(Object.entries(filters()).filter(([, x]) => x));
  if (next) q.cursor = next;
  const list = await api(`/alarms?${new URLSearchParams({ ...q, limit: PAGE })}`);
  if (gen !== generation) return;
  const tbody = document.querySelector("#alarm-table tbody");
  for (const a of list.items) {
    if (rows.has(a.id)) continue;
    const tr = row(a, false);
    tbody.append(tr); // pages come newest first, older ones below
    rows.set(a.id, { tr, data: a });
  }
  next = list.next_cursor;
  document.getElementById("alarm-more").hidden = !next;
  showCount();
}

async function reload() {
  generation++;
  document.querySelector("#alarm-table tbody").replaceChildren();
  rows.clear();
  next = null;
  await page();
}

// a filter's choices: "any", then [value, text] pairs; the chosen one is kept if still there
function choices(id, pairs) {
  const select = document.getElementById(id);
  const was = select.value;
  select.replaceChildren(el("option", { value: "" }, t("alarms.any")), ...pairs.map(([value, text]) => el("option", { value }, text)));
  if (pairs.some(([value]) => String(value) === was)) select.value = was;
}

export async function loadAlarms(s) {
  state = s;
  undoWindow(); // fetched now, so that an undo is offered as soon as a resolution answers
  choices("f-status", terms("alarm_statuses").map((x) => [x.value, x.label]));
  choices("f-kind", terms("alarm_kinds").map((x) => [x.value, x.label]));
  choices("f-mine", [...s.mines.values()].map((m) => [m.id, m.name]));
  choices("f-camera", [...s.cameras.values()].map((c) => [c.id, c.name]));
  for (const id of ["f-status", "f-kind", "f-mine", "f-camera", "f-since", "f-until"]) {
    document.getElementById(id).onchange = reload;
  }
  document.getElementById("alarm-more").onclick = page;
  await reload();
}
