// Phone and tablet layout (static/css/phone.css): on a narrow screen the map's side panel is
// a drawer over the map, opened and closed by a button, and a table marked `cards` shows
// each row as a card whose cells are labelled from their column's header (`data-label`,
// set by labelCells, or filled in for any row added to such a table). The header's height
// is kept in --head-h so that the map fills the rest of the screen.
import { t } from "./i18n.js";
import { getMap } from "./map.js";

export const NARROW = "(max-width: 1000px)";

// label each cell of a row with its column's header (a header's data-card-label wins)
export function labelCells(tr, table = tr.closest("table")) {
  const heads = [...(table?.tHead?.rows[0]?.cells ?? [])];
  let col = 0;
  for (const td of tr.cells) {
    const th = heads[col];
    if (th && !td.hasAttribute("data-label")) td.dataset.label = (th.dataset.cardLabel ?? th.textContent).trim();
    col += td.colSpan || 1;
  }
}

// rows added to any `table.cards` (other lists reuse the card layout by the class alone)
function watchCards() {
  const label = (node) => {
    if (!(node instanceof Element)) return;
    if (node.matches("table.cards tbody tr")) labelCells(node);
    else for (const tr of node.querySelectorAll("table.cards tbody tr")) labelCells(tr);
  };
  for (const tr of document.querySelectorAll("table.cards tbody tr")) labelCells(tr);
  new MutationObserver((changes) => {
    for (const c of changes) for (const n of c.addedNodes) label(n);
  }).observe(document.body, { childList: true, subtree: true });
}

function drawer() {
  const tab = document.getElementById("tab-map");
  const button = document.getElementById("side-toggle");
  const side = document.getElementById("side");
  if (!tab || !button || !side) return;
  const set = (open) => {
    tab.classList.toggle("drawer-open", open);
    button.setAttribute("aria-expanded", String(open));
    button.textContent = t(open ? "phone.drawer_close" : "phone.drawer_open");
  };
  button.onclick = () => set(!tab.classList.contains("drawer-open"));
  // a choice in the drawer (zoom to a mine, open a camera) shows the map again
  side.addEventListener("click", (e) => {
    if (matchMedia(NARROW).matches && e.target.closest("li")) set(false);
  });
  document.addEventListener("keydown", (e) => {
    if (e.key === "Escape" && tab.classList.contains("drawer-open")) { set(false); button.focus(); }
  });
  matchMedia(NARROW).addEventListener("change", () => set(false));
  set(false);
}

function headerHeight() {
  const header = document.querySelector("body > header");
  if (!header) return;
  const put = () => document.documentElement.style.setProperty("--head-h", `${header.offsetHeight}px`);
  put();
  new ResizeObserver(put).observe(header);
  // Leaflet measures its box only on window resizes: tell it when the box itself changes
  // (not when the map's tab is hidden: a map of no size would drop its markers)
  const box = document.getElementById("map");
  if (box) {
    new ResizeObserver(() => {
      if (box.offsetWidth > 0 && box.offsetHeight > 0) getMap()?.invalidateSize();
    }).observe(box);
  }
}

export function initPhone() {
  drawer();
  watchCards();
  headerHeight();
}
