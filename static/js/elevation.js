// A licence's elevation limits (issue 19) in words: "开采标高 +320 米 至 +180 米
// （1985国家高程基准）", per block when the blocks of a MultiPolygon have their own. Texts
// only (callers put them in text nodes: a datum name is never markup). The note on the
// 1985 National Height Datum goes in a title, in the chosen language.
import { t } from "./i18n.js";

// "+320 m" (the sign always shown, as licences print it)
export function elevationValue(v) {
  if (v == null) return t("elev.open");
  const n = Math.round(v * 10) / 10 + 0; // + 0: no "-0"
  return t("elev.m", { n: `${n > 0 ? "+" : ""}${n}` });
}

function rangeOf(lo, hi) {
  return { top: elevationValue(hi), floor: elevationValue(lo) };
}

// whether a mine has any limit, whole or per block
export function hasElevation(m) {
  return m?.min_elevation_m != null || m?.max_elevation_m != null
    || (m?.part_elevations ?? []).some((p) => p && (p.min_elevation_m != null || p.max_elevation_m != null));
}

// the limits of a mine as one line of text, "" when it has none
export function elevationText(m) {
  if (!hasElevation(m)) return "";
  const parts = m.part_elevations ?? [];
  let text;
  if (parts.some((p) => p)) {
    // each block's range in force: its own bound, else the mine's
    text = parts.map((p, i) => t("elev.part", {
      n: i + 1,
      ...rangeOf(p?.min_elevation_m ?? m.min_elevation_m, p?.max_elevation_m ?? m.max_elevation_m),
    })).join("; ");
  } else {
    text = t("elev.range", rangeOf(m.min_elevation_m, m.max_elevation_m));
  }
  return m.vertical_datum ? `${text} ${t("elev.datum", { datum: m.vertical_datum })}` : text;
}

// the datum note for a title attribute ("" when the server gives none)
export function elevationNote(m) {
  return m?.vertical_datum_note ? t("elev.note_1985") : "";
}
