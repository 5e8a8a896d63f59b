// Excavated volumes per mine (issue 19): a "Volumes" button on a mine's entry in the side
// panel asks GET /mines/{id}/volumes (the newest survey patch over the layer before it) and
// shows the cut outside the licence, below its floor and inside it; a checkbox lays the
// difference map (red cut, blue fill) on the map as an image overlay at its WGS84 bounds.
// Text nodes only: a DEM name or an error message is never markup.
import * as L from "/static/vendor/leaflet/leaflet-src.esm.js";
import { api } from "./api.js";
import { el, when } from "./dom.js";
import { t } from "./i18n.js";

const overlays = new Map(); // mine id -> the difference map's image overlay on the map

const m3 = (v) => t("vol.m3", { n: Math.round(v) });

function layerText(layer) {
  return `${layer.name} (#${layer.dem_id}${layer.surveyed_at ? `, ${when(layer.surveyed_at)}` : ""})`;
}

// the answer as a few lines and the overlay checkbox
function render(box, v, map) {
  const rows = [
    [t("vol.outside"), m3(v.outside.cut_m3)],
    [t("vol.below_floor"), v.below_floor ? m3(v.below_floor.cut_m3) : t("vol.no_floor")],
    [t("vol.inside"), `${m3(v.inside.cut_m3)} · ${t("vol.fill", { v: m3(v.inside.fill_m3 + v.outside.fill_m3) })}`],
  ];
  const toggle = el("input", { type: "checkbox", "data-volumes-overlay": v.mine_id, style: "width:auto;display:inline" });
  toggle.checked = overlays.has(v.mine_id);
  toggle.addEventListener("change", () => {
    overlays.get(v.mine_id)?.remove();
    overlays.delete(v.mine_id);
    if (toggle.checked) {
      const [w, s, e, n] = v.png_bounds_wgs84;
      const overlay = L.imageOverlay(v.png, [[s, w], [n, e]], { opacity: 0.85, interactive: false, className: "volumes-image" }).addTo(map);
      overlay.getElement().style.imageRendering = "pixelated"; // a cell is a cell, not a blur
      overlays.set(v.mine_id, overlay);
    }
  });
  box.replaceChildren(
    el("div", { class: "vol-layers" }, t("vol.between", { before: layerText(v.before), after: layerText(v.after) })),
    ...rows.map(([k, val]) => el("div", {}, el("span", {}, `${k}: `), el("strong", {}, val))),
    el("label", {}, toggle, ` ${t("vol.show_map", { n: v.png_scale_m })}`),
  );
}

// the button and its box, to append to a mine's list entry
export function volumesButton(mine, map) {
  const box = el("div", { class: "vol-box", "data-volumes": mine.id, hidden: "" });
  const button = el("button", { type: "button", class: "small vol-button", "data-volumes-button": mine.id }, t("vol.button"));
  button.addEventListener("click", async (ev) => {
    ev.stopPropagation(); // the entry itself zooms to the mine
    if (!box.hidden) { box.hidden = true; return; }
    box.hidden = false;
    box.replaceChildren(el("span", {}, t("vol.loading")));
    try {
      render(box, await api(`/mines/${mine.id}/volumes`), map);
    } catch (e) {
      box.replaceChildren(el("span", { class: "warn" }, e.status === 404 ? t("vol.none") : e.message));
    }
  });
  box.addEventListener("click", (ev) => ev.stopPropagation());
  return [" ", button, box];
}
