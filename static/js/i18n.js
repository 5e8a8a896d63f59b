// The language catalogues (static/i18n/<lang>.json: one per language, every string the
// dashboard shows) and time in the site's zone. `t(key, vars)` looks a key up in the chosen
// language, then in English; `{name}` placeholders are filled from `vars`.
export const LANGUAGES = ["zh-CN", "en"];
const STORE = "pitwatch.lang";

let lang = "en";
let chosen = {};
let english = {};

async function catalogue(l) {
  const r = await fetch(`/static/i18n/${l}.json`, { credentials: "same-origin" });
  if (!r.ok) throw new Error(`catalogue ${l}: ${r.status}`);
  return r.json();
}

function saved() {
  try { return localStorage.getItem(STORE); } catch { return null; } // storage may be off
}

// the language to show: the one chosen in this browser, else the browser's own
export function pickLanguage() {
  const s = saved();
  if (LANGUAGES.includes(s)) return s;
  for (const l of navigator.languages ?? [navigator.language]) {
    if (String(l).toLowerCase().startsWith("zh")) return "zh-CN";
    if (String(l).toLowerCase().startsWith("en")) return "en";
  }
  return "en";
}

// load the catalogues (call once, before anything is drawn) and translate the page
export async function initI18n(l = pickLanguage()) {
  lang = LANGUAGES.includes(l) ? l : "en";
  english = await catalogue("en");
  chosen = lang === "en" ? english : await catalogue(lang).catch(() => english);
  document.documentElement.lang = lang;
  translate(document);
}

export function language() { return lang; }

// remember a language for this browser and show the page in it
export function setLanguage(l) {
  if (!LANGUAGES.includes(l)) return;
  try { localStorage.setItem(STORE, l); } catch { /* not remembered, still shown */ }
  location.reload();
}

// the text of a key in the chosen language
export function t(key, vars = {}) {
  const s = chosen[key] ?? english[key] ?? key;
  return s.replace(/\{(\w+)\}/g, (m, k) => (k in vars ? String(vars[k]) : m));
}

// whether the catalogue has the key (for codes the server may add later)
export function has(key) { return key in chosen || key in english; }

const ATTRS = [["data-i18n-placeholder", "i18nPlaceholder", "placeholder"],
  ["data-i18n-title", "i18nTitle", "title"], ["data-i18n-aria-label", "i18nAriaLabel", "aria-label"]];

// fill elements marked data-i18n (text), data-i18n-placeholder, -title, -aria-label (the
// root itself included)
export function translate(root) {
  const all = (sel) => [...(root.matches?.(sel) ? [root] : []), ...root.querySelectorAll(sel)];
  for (const e of all("[data-i18n]")) e.textContent = t(e.dataset.i18n);
  for (const [sel, prop, name] of ATTRS) {
    for (const e of all(`[${sel}]`)) e.setAttribute(name, t(e.dataset[prop]));
  }
}

// ---- time: shown in the site's zone (GET /auth/ui-config time_zone), else the browser's ----

let siteZone = null;
const formats = new Map(); // zone -> Intl.DateTimeFormat

function known(tz) {
  try {
    new Intl.DateTimeFormat("en-US", { timeZone: tz });
    return true;
  } catch {
    return false;
  }
}

// the site's IANA zone (null or unknown to this browser: the browser's own)
export function setTimeZone(tz) {
  siteZone = tz && known(tz) ? tz : null;
  if (tz && !siteZone) console.warn(`time zone ${tz} unknown to this browser: showing its own`);
}

// the zone times are shown in: the site's, else the browser's
export function timeZone() {
  return siteZone ?? Intl.DateTimeFormat().resolvedOptions().timeZone;
}

function fields(date, tz = timeZone()) {
  let f = formats.get(tz);
  if (!f) {
    f = new Intl.DateTimeFormat("en-US", {
      timeZone: tz, year: "numeric", month: "2-digit", day: "2-digit", hour: "2-digit",
      minute: "2-digit", second: "2-digit", hourCycle: "h23", timeZoneName: "longOffset",
    });
    formats.set(tz, f);
  }
  const p = {};
  for (const { type, value } of f.formatToParts(date)) p[type] = value;
  return p;
}

// "GMT+08:00" / "GMT-05:00" / "GMT" (zero) as "+08:00"
function offsetOf(name) {
  const m = /([+\-\u2212])(\d{1,2})(?::?(\d{2}))?/.exec(name ?? "");
  if (!m) return "+00:00";
  return `${m[1] === "+" ? "+" : "-"}${m[2].padStart(2, "0")}:${m[3] ?? "00"}`;
}

function toDate(iso) {
  const d = iso instanceof Date ? iso : new Date(iso);
  return Number.isNaN(d.getTime()) ? null : d;
}

// a time in the shown zone. style "full": "2026-12-16 15:42:09 +08:00" (the default);
// "short": "12-16 15:42" (lists; give the full one as its title); "time": "15:42:09";
// "date": "2026-12-16". A value that is not a time is returned as it is.
export function formatTime(iso, style = "full") {
  if (iso == null || iso === "") return "";
  const d = toDate(iso);
  if (!d) return String(iso);
  const p = fields(d);
  const date = `${p.year}-${p.month}-${p.day}`;
  const time = `${p.hour}:${p.minute}:${p.second}`;
  if (style === "short") return `${p.month}-${p.day} ${p.hour}:${p.minute}`;
  if (style === "time") return time;
  if (style === "date") return date;
  return `${date} ${time} ${offsetOf(p.timeZoneName)}`;
}

// the shown zone and its offset now, e.g. "Asia/Shanghai (UTC+08:00)", for titles
export function zoneLabel(at = new Date()) {
  return `${timeZone()} (UTC${offsetOf(fields(toDate(at) ?? new Date()).timeZoneName)})`;
}

// "YYYY-MM-DDTHH:mm" of a time in the shown zone (the value of an <input type=datetime-local>)
export function toZonedInput(iso) {
  const d = toDate(iso);
  if (!d) return "";
  const p = fields(d);
  return `${p.year}-${p.month}-${p.day}T${p.hour}:${p.minute}`;
}

// a wall time "YYYY-MM-DDTHH:mm[:ss]" read in the shown zone, as an ISO UTC string ("" if
// not a time): what an <input type=datetime-local> means when times are shown in that zone
export function fromZonedInput(local) {
  const m = /^(\d{4})-(\d{2})-(\d{2})T(\d{2}):(\d{2})(?::(\d{2}))?/.exec(local ?? "");
  if (!m) return "";
  const wall = Date.UTC(+m[1], +m[2] - 1, +m[3], +m[4], +m[5], +(m[6] ?? 0));
  const offsetMs = (at) => {
    const p = fields(new Date(at));
    return Date.UTC(+p.year, +p.month - 1, +p.day, +p.hour, +p.minute, +p.second) - Math.floor(at / 1000) * 1000;
  };
  let at = wall - offsetMs(wall);
  at = wall - offsetMs(at); // again at the found instant (a change of offset in between)
  return new Date(at).toISOString();
}
