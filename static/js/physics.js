// The physics verdict of a detection (issue 21, app/rules/physics.py) as the dashboard
// shows it: an implausible detection (a bird, rain on the lens, a box too large for its
// class) is stored but raises no alarm, and is drawn greyed with its verdict and the
// measured values. The words are the catalogue's (`plausibility.<verdict>` short, for a
// box's label; `code.<verdict>` long); the numbers are the server's `physics`.
import { el } from "./dom.js";
import { has, language, t } from "./i18n.js";
import { className, label } from "./vocab.js";

// whether a detection was judged and found implausible (null: not judged, e.g. unlocated)
export function implausible(d) {
  return d?.plausibility != null && d.plausibility !== "plausible";
}

// the verdict's short label ("过大"), else its vocabulary label, else the wire value
export function verdictLabel(p) {
  return has(`plausibility.${p}`) ? t(`plausibility.${p}`) : label(p);
}

const num = (x) => (Math.round(x * 10) / 10).toFixed(1);

// what was measured that speaks to the verdict, in the chosen language ("" when nothing
// was): the size for too_large / too_small, the speed for too_fast
export function measuredText(d) {
  const p = d.physics ?? {};
  const s = p.size_sigma_m ?? 0;
  if ((d.plausibility === "too_large" || d.plausibility === "too_small") && p.width_m != null) {
    return t("plausibility.size", { w: num(p.width_m), h: num(p.height_m ?? 0), s: num(s) });
  }
  if (d.plausibility === "too_fast" && p.speed_mps != null) {
    return t("plausibility.speed", { v: num(p.speed_mps), s: num(p.speed_sigma_mps ?? 0) });
  }
  if (d.plausibility === "airborne") return t("plausibility.sky");
  return "";
}

// the whole explanation: verdict, measured values, and the server's reason (its limit)
export function reasonText(d) {
  const parts = [verdictLabel(d.plausibility), measuredText(d)].filter(Boolean);
  // the server's sentence (with the class's limits) is English: shown to English readers;
  // others read the verdict and the measured values in their language
  const why = language().startsWith("en") ? d.physics?.reason : null;
  return why ? `${parts.join(" ")} (${why})` : parts.join(" ");
}

// the list under the camera picture (#cam-implausible, made once after #cam-info) of the
// detections drawn greyed, each with its reason (text nodes only: the server's reason and
// class are never markup); hidden when there are none
export function showImplausible(dets) {
  let box = document.getElementById("cam-implausible");
  if (!box) {
    box = el("div", { id: "cam-implausible", class: "cam-implausible", hidden: true });
    document.getElementById("cam-info").after(box);
  }
  const bad = dets.filter(implausible);
  box.hidden = !bad.length;
  if (!bad.length) { box.replaceChildren(); return; }
  box.replaceChildren(el("p", { class: "implausible-title" }, t("plausibility.list_title", { n: bad.length })),
    el("ul", {}, ...bad.map((d) => el("li", { "data-detection": d.id, "data-plausibility": d.plausibility },
      el("span", { class: "implausible-cls" }, `${className(d.class)} #${d.id}`), ` ${reasonText(d)}`))));
}

// over a greyed box the picture's tooltip (its title) says why it is implausible; `shown()`
// gives the frame on screen and its detections
export function implausibleTooltip(canvas, shown) {
  canvas.addEventListener("mousemove", (ev) => {
    const { frame: f, dets } = shown();
    if (!f || !canvas.width) return;
    const r = canvas.getBoundingClientRect();
    const u = ((ev.clientX - r.left) / r.width) * f.width;
    const v = ((ev.clientY - r.top) / r.height) * f.height;
    const pad = 6 * Math.min(8, Math.max(1, (0.7 * f.width) / r.width)); // the line's scale
    const d = (dets ?? []).find((x) => implausible(x) && u >= x.bbox[0] - pad && u <= x.bbox[2] + pad
      && v >= x.bbox[1] - pad && v <= x.bbox[3] + pad);
    // the tooltip also keeps the server's own sentence (the class's limits), in English
    const why = d?.physics?.reason && !language().startsWith("en") ? ` — ${d.physics.reason}` : "";
    const text = d ? `${className(d.class)} #${d.id}: ${reasonText(d)}${why}` : "";
    if (canvas.title !== text) canvas.title = text;
  });
}
