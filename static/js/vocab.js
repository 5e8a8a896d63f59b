// The rules' vocabulary as the server declares it (GET /api/v1/vocabulary, from
// app/rules/kinds.py): relations, alarm kinds and statuses, dispositions, end reasons and
// event types. Values are the wire values (keys everywhere); labels are for people: the
// catalogue's `code.<value>` in the chosen language, else the server's (English) label.
import { api } from "./api.js";
import { has, t } from "./i18n.js";

let vocab = {};
const labels = new Map();

// load it once at sign-in; without it, lists are empty and values stand for their labels
export async function loadVocabulary() {
  try {
    vocab = await api("/vocabulary");
  } catch (e) {
    vocab = {};
    console.warn(`vocabulary not loaded (${e.message}): showing the catalogue's labels`);
  }
  labels.clear();
  for (const group of Object.values(vocab)) {
    for (const term of Array.isArray(group) ? group : []) if (term?.value) labels.set(term.value, term.label);
  }
}

// the terms of one group ("relations", "alarm_kinds", …), as [{ value, label }] (labels in
// the chosen language)
export function terms(group) {
  return (vocab[group] ?? []).map((term) => {
    const value = typeof term === "string" ? term : term.value;
    return { value, label: label(value) };
  });
}

// the label of a wire value: the catalogue's, else the server's, else the value itself
export function label(value) {
  if (value == null || value === "") return "";
  return has(`code.${value}`) ? t(`code.${value}`) : labels.get(value) ?? String(value);
}

// a label as a button's text: its first letter upper case
export function capitalised(value) {
  const s = label(value);
  return s.charAt(0).toUpperCase() + s.slice(1);
}

// a detector class ("excavator", …) in the chosen language (the class itself when unknown)
export function className(cls) {
  return has(`class.${cls}`) ? t(`class.${cls}`) : String(cls ?? "");
}
