// The rules' vocabulary as the server declares it (GET /api/v1/vocabulary, from
// app/rules/kinds.py): relations, alarm kinds and statuses, dispositions, end reasons and
// event types. Values are the wire values (keys everywhere); labels are for people.
import { api } from "./api.js";

let vocab = {};
const labels = new Map();

// load it once at sign-in; without it, lists are empty and values stand for their labels
export async function loadVocabulary() {
  try {
    vocab = await api("/vocabulary");
  } catch (e) {
    vocab = {};
    console.warn(`vocabulary not loaded (${e.message}): showing wire values`);
  }
  labels.clear();
  for (const group of Object.values(vocab)) {
    for (const t of Array.isArray(group) ? group : []) if (t?.value) labels.set(t.value, t.label);
  }
}

// the terms of one group ("relations", "alarm_kinds", …), as [{ value, label }]
export function terms(group) {
  return (vocab[group] ?? []).map((t) => (typeof t === "string" ? { value: t, label: t } : t));
}

// the label of a wire value (the value itself when the vocabulary has none)
export function label(value) {
  return labels.get(value) ?? String(value ?? "");
}

// a label as a button's text: its first letter upper case
export function capitalised(value) {
  const s = label(value);
  return s.charAt(0).toUpperCase() + s.slice(1);
}
