// The live connection and its signs. `connect(url, handlers)` wraps an EventSource with
// retries of its own (exponential backoff with jitter, 1 s → 30 s) and, on each failure, a
// probe of GET /api/v1/health that tells an unreachable server (banner, "offline") from a
// problem of the stream alone ("reconnecting"). The header shows the state (text and
// colour, announced through aria-live); after a reconnection the caller resynchronises.
import { t } from "./i18n.js";

const MIN_MS = 1000;
const MAX_MS = 30000;
const PROBE_TIMEOUT_MS = 5000;
const WATCH_MS = 20000; // while live the server is probed this often (a silently dead link)
export const STATES = ["connecting", "live", "reconnecting", "offline"];

// the wait before retry number `attempt` (0, 1, …): doubling from 1 s, at most 30 s, less a
// random part of up to 30 % so that many pages do not retry together
export function backoff(attempt, random = Math.random) {
  const cap = Math.min(MAX_MS, MIN_MS * 2 ** Math.min(attempt, 10));
  return Math.round(cap * (1 - 0.3 * random()));
}

// "up" when the server answers GET /health, "down" when it cannot be reached
export async function probe() {
  const stop = new AbortController();
  const timer = setTimeout(() => stop.abort(), PROBE_TIMEOUT_MS);
  try {
    const r = await fetch("/api/v1/health", { cache: "no-store", credentials: "same-origin", signal: stop.signal });
    return r.ok ? "up" : "down";
  } catch {
    return "down";
  } finally {
    clearTimeout(timer);
  }
}

// whether the session behind the page still holds (a stream refused for it ends in a reload)
async function signedIn() {
  try {
    const r = await fetch("/api/v1/auth/me", { cache: "no-store", credentials: "same-origin" });
    return r.status !== 401;
  } catch {
    return true; // unknown: keep trying
  }
}

function parse(data) {
  try {
    return JSON.parse(data);
  } catch {
    return data;
  }
}

// the header indicator and the banner
function show(state, retryAt, onRetry) {
  const box = document.getElementById("conn");
  if (box) {
    box.dataset.state = state;
    const text = box.querySelector(".conn-text");
    const words = t(`health.state_${state}`);
    if (text && text.textContent !== words) text.textContent = words;
    box.title = retryAt && state !== "live" ? t("health.retry_in", { n: secondsTo(retryAt) }) : words;
  }
  document.body.classList.toggle("offline", state === "offline");
  const banner = document.getElementById("conn-banner");
  if (!banner) return;
  banner.hidden = state !== "offline";
  if (banner.hidden) return;
  const msg = banner.querySelector(".conn-banner-text");
  msg.textContent = retryAt ? t("health.banner", { n: secondsTo(retryAt) }) : t("health.banner_trying");
  const now = banner.querySelector("button.retry-now");
  now.textContent = t("health.retry_now");
  now.onclick = onRetry;
}

function secondsTo(at) {
  return Math.max(0, Math.ceil((at - Date.now()) / 1000));
}

// `handlers`: { eventType: (data, event) => … }. Options: onResync() after a reconnection
// (events may have been missed), onState(state), onSignedOut() when the stream fails because
// the session ended. Returns { close(), retryNow(), state() }.
export function connect(url, handlers, { onResync, onState, onSignedOut } = {}) {
  let es = null;
  let state = "connecting";
  let attempt = 0;
  let lost = false; // a connection failed since the last open: resync on the next
  let retryAt = 0;
  let timer = null;
  let tick = null;
  let watch = null;
  let stopped = false;
  let failing = false;

  const set = (s) => {
    const changed = s !== state;
    state = s;
    show(state, retryAt, retryNow);
    if (changed) onState?.(state);
  };
  const clear = () => {
    clearTimeout(timer);
    clearInterval(tick);
    clearInterval(watch);
    timer = tick = watch = null;
  };

  function open() {
    clear();
    if (stopped) return;
    retryAt = 0;
    set(lost ? (state === "offline" ? "offline" : "reconnecting") : "connecting");
    es = new EventSource(url);
    for (const [type, fn] of Object.entries(handlers)) {
      es.addEventListener(type, (e) => fn(parse(e.data), e));
    }
    es.onopen = () => {
      attempt = 0;
      const again = lost;
      lost = false;
      set("live");
      watch = setInterval(check, WATCH_MS);
      if (again) onResync?.();
    };
    es.onerror = () => { failed(); };
  }

  // the stream broke (or the server stopped answering): close it, find out why, retry later
  async function failed() {
    if (stopped || failing) return;
    failing = true;
    clear();
    es?.close();
    es = null;
    lost = true;
    try {
      const up = (await probe()) === "up";
      if (stopped) return;
      if (up && !(await signedIn())) {
        stopped = true;
        onSignedOut?.();
        return;
      }
      const delay = backoff(attempt++);
      retryAt = Date.now() + delay;
      set(up ? "reconnecting" : "offline");
      timer = setTimeout(open, delay);
      tick = setInterval(() => show(state, retryAt, retryNow), 1000);
    } finally {
      failing = false;
    }
  }

  // while live: a server that no longer answers counts as a broken stream
  async function check() {
    if (state === "live" && (await probe()) === "down" && state === "live") failed();
  }

  function retryNow() {
    if (stopped || es) return;
    clear();
    retryAt = 0;
    show(state, 0, retryNow);
    open();
  }

  // a request elsewhere in the page could not reach the server: look now, not at the next probe
  const onOffline = () => { if (state === "live") check(); };
  document.addEventListener("pw:offline", onOffline);
  window.addEventListener("offline", onOffline);
  window.addEventListener("online", retryNow);

  open();
  return {
    close() {
      stopped = true;
      clear();
      es?.close();
      es = null;
      document.removeEventListener("pw:offline", onOffline);
      window.removeEventListener("offline", onOffline);
      window.removeEventListener("online", retryNow);
    },
    retryNow,
    state: () => state,
  };
}
