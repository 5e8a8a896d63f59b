// "Add to templates" by an evidence crop (issue 21): the detection's box becomes a grey
// silhouette in the motion detector's template library (POST /api/v1/templates). Only for
// supervisors and admins (the `operate` scope; body.can-operate); the answer, or why not,
// is said beside the button in text nodes.
import { api } from "./api.js";
import { el } from "./dom.js";
import { t } from "./i18n.js";
import { className } from "./vocab.js";

const canOperate = () => document.body.classList.contains("can-operate");

// the button and its status for detection `detectionId` of class `cls`; null for a reader
export function templateButton(detectionId, cls) {
  if (detectionId == null || !canOperate()) return null;
  const status = el("span", { class: "tpl-status", role: "status" });
  const button = el("button", {
    type: "button", class: "tpl-add", title: t("template.title"), "data-detection": detectionId,
  }, t("template.add"));
  button.addEventListener("click", async () => {
    button.disabled = true;
    status.className = "tpl-status";
    status.textContent = t("template.adding");
    delete status.dataset.templateId;
    try {
      const r = await api("/templates", { method: "POST", body: { detection_id: detectionId, ...(cls ? { class: cls } : {}) } });
      status.textContent = t("template.added", { id: r.id, cls: className(r.class), w: r.width, h: r.height });
      status.dataset.templateId = String(r.id);
    } catch (e) {
      status.className = "tpl-status error";
      status.textContent = t("template.failed", { error: e.message });
      button.disabled = false;
    }
  });
  return el("span", { class: "tpl" }, button, " ", status);
}
