// The signed-in user's e-mail notification settings: a header button opening a small dialog
// (address, off / each new incident / digest, the digest's period). Built with text nodes and
// .value only, so nothing a user typed can become markup.
import { api } from "./api.js";
import { el } from "./dom.js";
import { t } from "./i18n.js";

const MODES = ["off", "immediate", "digest"];

function field(label, input) {
  return el("label", { class: "mail-field" }, label, " ", input);
}

async function open() {
  const p = await api("/me/notifications");
  const email = el("input", { type: "email", id: "mail-email", maxlength: "254", size: "30", autocomplete: "email" });
  email.value = p.email ?? "";
  const mode = el("select", { id: "mail-mode" }, ...MODES.map((m) => el("option", { value: m }, t(`mail.mode_${m}`))));
  mode.value = p.notify_mode;
  const minutes = el("input", { type: "number", id: "mail-minutes", min: "5", max: "1440", step: "1" });
  minutes.value = String(p.digest_minutes);
  const status = el("p", { id: "mail-status", role: "status" });
  const dialog = el("dialog", { id: "mail-dialog" });
  const save = async (e) => {
    e.preventDefault();
    try {
      await api("/me/notifications", {
        method: "PUT",
        body: { email: email.value.trim() || null, notify_mode: mode.value, digest_minutes: Number(minutes.value) },
      });
      status.textContent = t("mail.saved");
    } catch (err) {
      status.textContent = `${t("common.error_prefix")} ${err.message}`;
    }
  };
  dialog.append(el("form", { onsubmit: save },
    el("h3", {}, t("mail.title")),
    p.mail_configured ? "" : el("p", { class: "muted" }, t("mail.off_server")),
    field(t("mail.email"), email), field(t("mail.mode"), mode), field(t("mail.digest_minutes"), minutes),
    el("button", { type: "submit", id: "mail-save" }, t("mail.save")), " ",
    el("button", { type: "button", onclick: () => dialog.close() }, t("mail.close")),
    status));
  dialog.addEventListener("close", () => dialog.remove());
  document.body.append(dialog);
  dialog.showModal();
}

// the settings could not be loaded: say so beside the button (as admin.js does in its cards)
function showOpenError(button, err) {
  document.getElementById("mail-error")?.remove();
  button.after(el("span", { id: "mail-error", class: "error", role: "alert" }, ` ${t("common.error_prefix")} ${err.message}`));
}

// the header's button (people only: an API key has no mailbox)
export function mailButton(me) {
  if (me.kind !== "user") return "";
  // on a phone only the envelope shows (static/css/mail.css); aria-label names it
  const button = el("button", { id: "mail-prefs", type: "button", title: t("mail.button"), "aria-label": t("mail.button") },
    el("span", { class: "mail-icon", "aria-hidden": "true" }, "✉"), " ",
    el("span", { class: "mail-label" }, t("mail.button")));
  button.addEventListener("click", () => {
    document.getElementById("mail-error")?.remove();
    open().catch((err) => showOpenError(button, err));
  });
  return button;
}
