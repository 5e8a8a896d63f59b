// The header's right side: who is signed in, the language switch (中文 / English, remembered
// in this browser), sign-out; and the sign-in form's refusal in the chosen language.
import { api } from "./api.js";
import { el } from "./dom.js";
import { LANGUAGES, has, language, setLanguage, t, zoneLabel } from "./i18n.js";
import { mailButton } from "./mailprefs.js";

// a language's name in that language (the switch's label)
function switcher() {
  const box = el("div", { class: "lang-switch", role: "group", "aria-label": t("header.language") });
  for (const l of LANGUAGES) {
    const on = l === language();
    box.append(el("button", {
      type: "button", lang: l, "data-lang": l, class: on ? "active" : "", "aria-pressed": String(on),
      onclick: () => { if (!on) setLanguage(l); },
    }, t(`lang.${l}`)));
  }
  return box;
}

// fill #who: name and role, the zone times are shown in (as a title), the switch, sign-out
export function showWho(me) {
  const role = me.role ?? me.kind;
  const roleText = has(`role.${role}`) ? t(`role.${role}`) : role;
  document.getElementById("who").replaceChildren(
    el("span", { class: "who-name", title: t("header.zone_title", { zone: zoneLabel() }) },
      t("header.who", { name: me.name, role: roleText })),
    mailButton(me),
    switcher(),
    el("button", { id: "signout", type: "button", onclick: async () => { await api("/auth/logout", { method: "POST" }); location.reload(); } },
      t("header.sign_out")));
}

// the switch alone, on the sign-in page (before anyone is signed in)
export function showLanguageSwitch() {
  document.getElementById("who").replaceChildren(switcher());
}

// why a sign-in was refused, in the chosen language (other refusals keep the server's words)
export function signInError(e) {
  if (e.status === 401) return t("signin.wrong");
  if (e.status === 429) return t("signin.too_many");
  return `${t("common.error_prefix")} ${e.message}`;
}
