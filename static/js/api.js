// Fetch wrapper: same-origin session cookie, CSRF header on writes, errors with the detail.
// A server that cannot be reached gives an Error with `offline = true` and a message in the
// page's language; a write is then refused, not queued (a disposition carried out later,
// after the situation changed, would be worse than none), and the page is told ("pw:offline")
// so that the connection state follows at once.
import { t } from "./i18n.js";

function csrf() {
  const m = document.cookie.match(/(?:^|; )pitwatch_csrf=([^;]+)/);
  return m ? decodeURIComponent(m[1]) : "";
}

// a 422's detail list as "field: message; …"
export function describe(detail) {
  if (typeof detail === "string") return detail;
  if (Array.isArray(detail)) {
    return detail.map((d) => `${(d.loc ?? []).filter((x) => x !== "body").join(".")}: ${d.msg}`).join("; ");
  }
  return JSON.stringify(detail);
}

export async function api(path, { method = "GET", body, signal } = {}) {
  const headers = {};
  if (body !== undefined) headers["Content-Type"] = "application/json";
  if (method !== "GET") headers["X-CSRF-Token"] = csrf();
  let r;
  try {
    r = await fetch(`/api/v1${path}`, {
      method, headers, credentials: "same-origin", signal,
      body: body === undefined ? undefined : JSON.stringify(body),
    });
  } catch (e) {
    if (signal?.aborted || e?.name === "AbortError") throw e; // the caller cancelled it
    throw unreachable(method, path, e);
  }
  // a proxy in front that cannot reach the server answers for it
  if ([502, 504].includes(r.status) || (r.status === 503 && !(r.headers.get("content-type") ?? "").includes("json"))) {
    throw unreachable(method, path, new Error(`HTTP ${r.status}`));
  }
  if (!r.ok) {
    let detail = r.statusText;
    try {
      const j = await r.json();
      detail = describe(j.detail);
    } catch { /* not JSON */ }
    const err = new Error(detail);
    err.status = r.status;
    throw err;
  }
  return r.status === 204 ? null : r.json();
}

function unreachable(method, path, cause) {
  const err = new Error(t(method === "GET" ? "api.offline_read" : "api.offline_write"), { cause });
  err.offline = true;
  document.dispatchEvent(new CustomEvent("pw:offline", { detail: { method, path } }));
  return err;
}
