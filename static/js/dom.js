// DOM building with text nodes only: user-supplied text can never become markup.
import { formatTime, zoneLabel } from "./i18n.js";

export function el(tag, attrs = {}, ...children) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (k === "class") e.className = v;
    else if (k.startsWith("on")) e.addEventListener(k.slice(2), v);
    else if (v !== undefined && v !== null) e.setAttribute(k, v);
  }
  for (const c of children) e.append(c instanceof Node ? c : document.createTextNode(String(c ?? "")));
  return e;
}

// a time as people read it here: ISO style in the site's zone (else the browser's) with the
// offset shown, "2026-12-16 15:42:09 +08:00"; "" for none
export function when(iso) {
  return formatTime(iso, "full");
}

// the short form for crowded lists, "12-16 15:42" (in the same zone; pair it with the full
// form as a title, or use timeEl)
export function whenShort(iso) {
  return formatTime(iso, "short");
}

// a <time> element: the full (or short) form as text, the full form and the zone's name in
// its title, the instant in its datetime attribute
export function timeEl(iso, style = "full") {
  if (!iso) return el("time", {});
  return el("time", { datetime: iso, title: `${when(iso)} · ${zoneLabel(iso)}` }, formatTime(iso, style));
}

// put a redrawn row in place of the old one; a note being typed in it survives (live
// updates arrive while one types), with its focus
export function replaceRow(old, tr) {
  const typing = old.querySelector(".note");
  const keep = tr.querySelector(".note");
  const focused = typing && document.activeElement === typing;
  if (typing && keep) keep.value = typing.value;
  old.replaceWith(tr);
  if (focused && keep) keep.focus();
}

// text for an API that takes HTML (Leaflet's layer switcher labels): markup shown as text
export function htmlText(s) {
  return String(s).replace(/[&<>"']/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" })[c]);
}
