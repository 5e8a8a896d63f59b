// The alarm list: filters, live updates over /events, acknowledge and resolve.
import { api } from "./api.js";
import { el, when } from "./dom.js";

const rows = new Map();
let state;

function row(a, fresh) {
  const mine = a.mine_id ? state.mines?.get(a.mine_id)?.name ?? `#${a.mine_id}` : "";
  const cam = state.cameras?.get(a.camera_id)?.name ?? `#${a.camera_id}`;
  const actions = el("td", {});
  if (a.status === "open") {
    actions.append(el("button", { class: "ack", onclick: () => act(a.id, "acknowledge") }, "Acknowledge"));
  }
  if (a.status !== "resolved") {
    actions.append(el("button", { class: "resolve", onclick: () => act(a.id, "resolve", "confirmed") }, "Confirm"));
    actions.append(el("button", { class: "false", onclick: () => act(a.id, "resolve", "false_positive") }, "False positive"));
  }
  const out = a.max_distance_outside_m == null ? "" : `${Math.round(a.max_distance_outside_m)} m`;
  return el("tr", { "data-alarm": a.id, class: fresh ? "new" : "" },
    el("td", {}, el("a", { class: "open-detail", onclick: () => state.openDetail(a.id) }, a.id)), el("td", {}, a.kind), el("td", { class: `st-${a.status}` }, a.status),
    el("td", {}, mine), el("td", {}, cam), el("td", {}, when(a.opened_at)),
    el("td", {}, when(a.last_seen_at)), el("td", {}, out), actions);
}

async function act(id, what, disposition) {
  const note = document.querySelector(`tr[data-alarm="${id}"] .note`)?.value ?? "";
  const body = what === "resolve" ? { disposition, note } : { note };
  const a = await api(`/alarms/${id}/${what}`, { method: "POST", body });
  upsert(a, false);
}

function matches(a) {
  const st = document.getElementById("f-status").value;
  const kind = document.getElementById("f-kind").value;
  return (!st || a.status === st) && (!kind || a.kind === kind);
}

export function upsert(a, fresh) {
  const tbody = document.querySelector("#alarm-table tbody");
  const old = rows.get(a.id);
  const merged = { ...(old?.data ?? {}), ...a };
  const tr = row(merged, fresh);
  tr.hidden = !matches(merged);
  if (old) old.tr.replaceWith(tr);
  else tbody.prepend(tr);
  rows.set(a.id, { tr, data: merged });
}

export async function loadAlarms(s) {
  state = s;
  const tbody = document.querySelector("#alarm-table tbody");
  tbody.replaceChildren();
  rows.clear();
  const list = await api("/alarms?limit=200");
  for (const a of list.items.reverse()) upsert(a, false);
  for (const id of ["f-status", "f-kind"]) {
    document.getElementById(id).onchange = () => {
      for (const { tr, data } of rows.values()) tr.hidden = !matches(data);
    };
  }
}

export function beep() {
  if (!document.getElementById("f-sound").checked) return;
  const ctx = new AudioContext();
  const o = ctx.createOscillator();
  o.connect(ctx.destination);
  o.frequency.value = 880;
  o.start();
  o.stop(ctx.currentTime + 0.25);
}
