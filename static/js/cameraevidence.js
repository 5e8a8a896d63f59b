// The alarm page's evidence from every camera that saw the machine (issue 19): one picture
// per camera of the alarm's camera_ids (its frame nearest the opening with its box and the
// licence drawn, GET /alarms/{id}/evidence.jpg?camera_id=N), captioned with the camera's
// name and the frame's time. Shown only for an alarm seen by more than one camera (the big
// evidence frame above is the alarm's own camera).
import { el, when } from "./dom.js";
import { t } from "./i18n.js";
import { templateButton } from "./templatebutton.js";

function box() {
  let section = document.getElementById("detail-cameras");
  if (!section) {
    section = el("section", { id: "detail-cameras", class: "camera-evidence", "aria-live": "polite" });
    document.querySelector("#tab-detail .detail-evidence")?.after(section);
  }
  return section;
}

function figure(alarmId, c, classes) {
  const name = c.camera_name ?? `#${c.camera_id}`;
  const caption = el("figcaption", {}, el("strong", {}, name),
    c.own ? el("span", { class: "muted" }, ` \u00b7 ${t("detail.camera_own")}`) : "",
    c.captured_at ? el("span", { class: "muted" }, ` \u00b7 ${when(c.captured_at)}`) : "");
  const attrs = { "data-camera": c.camera_id, ...(c.own ? { "data-own": "" } : {}) };
  if (!c.url) {
    return el("figure", attrs, el("p", { class: "none muted" }, t("detail.camera_no_frame")), caption);
  }
  const img = el("img", {
    src: c.url, alt: t("detail.camera_evidence_alt", { name, id: alarmId }), loading: "lazy",
    "data-camera": c.camera_id,
  });
  img.addEventListener("error", () => img.parentElement?.replaceWith(el("p", { class: "none muted" }, t("detail.camera_no_frame"))), { once: true });
  // "add to templates" for the detection drawn on it (issue 21; its class, else the server's)
  const add = templateButton(c.detection_id, classes.get(c.detection_id));
  if (add) caption.append(" ", add);
  return el("figure", attrs, el("a", { href: c.url, target: "_blank", rel: "noopener" }, img), caption);
}

// the section for this alarm's detail answer (emptied for a one-camera alarm)
export function showCameraEvidence(d) {
  const section = box();
  const views = d.camera_evidence ?? [];
  if (views.length < 2) {
    section.replaceChildren();
    return;
  }
  const classes = new Map((d.detections ?? []).map((x) => [x.id, x.class]));
  section.replaceChildren(
    el("h3", {}, t("detail.cameras_title", { n: views.length })),
    el("div", { class: "camera-evidence-grid" }, ...views.map((c) => figure(d.alarm.id, c, classes))),
  );
}

// the cameras of the alarm by name, for its facts ("" for a one-camera alarm)
export function cameraList(d) {
  const views = d.camera_evidence ?? [];
  if (views.length < 2) return "";
  return views.map((c) => c.camera_name ?? `#${c.camera_id}`).join(t("sitetrack.sep"));
}
