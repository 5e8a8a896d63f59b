// Undo of a disposition: for the server's window (GET /auth/ui-config resolve_undo_s) after
// Confirm / False positive in this page, an "Undo (N s)" button puts the alarm (or the
// incident: `what` = "incidents") back as it was.
import { api } from "./api.js";
import { el } from "./dom.js";
import { t } from "./i18n.js";

const deadlines = new Map(); // "alarms:7" / "incidents:3" → time (performance.now() ms) the offer ends
let windowS; // a promise of the window in seconds

export function undoWindow() {
  windowS ??= api("/auth/ui-config").then((c) => c.resolve_undo_s ?? 10, () => 10);
  return windowS;
}

// after a resolution made here: offer its undo (counted from the answer: never past the server's end)
export async function offerUndo(id, what = "alarms") {
  const s = await undoWindow();
  deadlines.set(`${what}:${id}`, performance.now() + s * 1000);
}

// the undo button of a resolved alarm while its offer lasts, else null; `onUndone(alarm)`
// gets the alarm as the server put it back
export function undoButton(id, onUndone, what = "alarms") {
  const key = `${what}:${id}`;
  const until = deadlines.get(key);
  const left = () => Math.ceil((until - performance.now()) / 1000);
  if (!until || left() <= 0) {
    deadlines.delete(key);
    return null;
  }
  const b = el("button", { class: "undo", type: "button", [what === "alarms" ? "data-alarm" : "data-incident"]: id }, t("undo.button", { n: left() }));
  let shown = false;
  const tick = setInterval(() => {
    if (b.isConnected) shown = true;
    else if (shown) { clearInterval(tick); return; } // the row was redrawn: its own button counts
    const n = left();
    if (n <= 0) {
      clearInterval(tick);
      deadlines.delete(key);
      b.remove();
    } else b.textContent = t("undo.button", { n });
  }, 250);
  b.addEventListener("click", async () => {
    b.disabled = true;
    clearInterval(tick);
    deadlines.delete(key);
    try {
      onUndone(await api(`/${what}/${id}/undo-resolve`, { method: "POST", body: {} }));
    } catch (e) {
      b.replaceWith(el("span", { class: "error" }, ` ${t("common.error_prefix")} ${e.message}`));
    }
  });
  return b;
}
