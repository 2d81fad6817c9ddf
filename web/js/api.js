// Talking to the daemon: same-origin fetch (the HttpOnly cookie authorises it) and WebSockets
// that reconnect by themselves with exponential back-off.

export class HttpError extends Error {
  constructor(status, detail) {
    super(typeof detail === "string" ? detail : `HTTP ${status}`);
    this.status = status;
    this.detail = detail;
  }
  /** The route itself is missing (FastAPI's own 404/405), not a missing resource. */
  get notAvailable() {
    return this.status === 405 || (this.status === 404 && this.detail === "Not Found");
  }
}

/** How long a request may take before the dashboard gives up on it (a hung request must never
 * stop the status polling for good); long operations pass their own. */
export const REQUEST_TIMEOUT_MS = 10000;

const listeners = new Set();
/** Called with (ok: boolean, error?) after every request: the page's "daemon reachable" state. */
export function onReachability(fn) { listeners.add(fn); }
function reachable(ok, err) { for (const fn of listeners) fn(ok, err); }

/**
 * JSON request; resolves to the parsed body, rejects with HttpError (or TypeError offline, or
 * a TimeoutError DOMException after timeoutMs).
 */
export async function api(method, path, body, { timeoutMs = REQUEST_TIMEOUT_MS } = {}) {
  const init = { method, headers: { Accept: "application/json" }, credentials: "same-origin",
    signal: AbortSignal.timeout(timeoutMs) };
  if (body !== undefined) {
    init.headers["Content-Type"] = "application/json";
    init.body = JSON.stringify(body);
  }
  let response;
  try {
    response = await fetch(path, init);
  } catch (err) {
    reachable(false, err);
    throw err;
  }
  reachable(true);
  const type = response.headers.get("content-type") || "";
  const data = type.includes("json") ? await response.json().catch(() => null) : await response.text();
  if (!response.ok) {
    const detail = data && typeof data === "object" && "detail" in data ? data.detail : data;
    throw new HttpError(response.status, detail || response.statusText);
  }
  return data;
}
export const get = (path, options) => api("GET", path, undefined, options);
export const post = (path, body, options) => api("POST", path, body ?? {}, options);

let routes = null;
/**
 * Which routes this build serves, from its OpenAPI document: panels ask here first instead of
 * probing endpoints (a probe's 404 would be logged as a console error on every page load).
 * Resolves to a Set of "METHOD path" strings, or null when the document is unavailable.
 */
export function availableRoutes() {
  routes ??= fetch("/openapi.json", { credentials: "same-origin",
    signal: AbortSignal.timeout(REQUEST_TIMEOUT_MS) })
    .then((r) => (r.ok ? r.json() : null))
    .then((doc) => {
      if (!doc?.paths) return null;
      const out = new Set();
      for (const [path, ops] of Object.entries(doc.paths)) {
        for (const method of Object.keys(ops)) out.add(`${method.toUpperCase()} ${path}`);
      }
      return out;
    })
    .catch(() => { routes = null; return null; });
  return routes;
}

/** True when the build has this route (or when it cannot tell: then the request decides). */
export async function hasRoute(method, path) {
  const set = await availableRoutes();
  return set === null || set.has(`${method} ${path}`);
}

/** A human sentence for an error from api(). */
export function describe(err) {
  if (err instanceof HttpError) {
    if (err.status === 401) return "not authorised: open the dashboard from the URL the daemon printed (…/?token=…)";
    if (err.status === 403) return "wrong access token: open the URL the daemon printed";
    if (Array.isArray(err.detail)) return err.detail.map((d) => `${(d.loc || []).slice(1).join(".") || "request"}: ${d.msg}`).join("; ");
    return `${err.message} (${err.status})`;
  }
  if (err?.name === "TimeoutError") return "the daemon did not answer in time";
  return "daemon unreachable";
}

/** Map FastAPI 422 details to {field: message}; anything without a field goes to "_form". */
export function fieldErrors(err) {
  const out = {};
  if (!(err instanceof HttpError)) return { _form: describe(err) };
  if (!Array.isArray(err.detail)) return { _form: describe(err) };
  for (const d of err.detail) {
    const loc = (d.loc || []).filter((p) => p !== "body");
    const key = loc.length ? String(loc[loc.length - 1]) : "_form";
    const msg = String(d.msg || "invalid").replace(/^Value error, /, "");
    out[key] = out[key] ? `${out[key]}; ${msg}` : msg;
  }
  return out;
}

/**
 * A WebSocket that reconnects: back-off 0.5 s doubling to 10 s (with jitter), reset once a
 * connection has lasted 5 s. onState(state, detail) sees "connecting" | "open" | "closed".
 */
export class LiveSocket {
  constructor(path, { onMessage, onState }) {
    this.path = path;
    this.onMessage = onMessage;
    this.onState = onState || (() => {});
    this.delay = 500;
    this.ws = null;
    this.timer = null;
    this.openedAt = 0;
    this.stopped = false;
  }
  url() {
    const scheme = location.protocol === "https:" ? "wss:" : "ws:";
    return `${scheme}//${location.host}${this.path}`;
  }
  start() { this.stopped = false; this.connect(); return this; }
  stop() { this.stopped = true; clearTimeout(this.timer); if (this.ws) this.ws.close(); }
  connect() {
    this.onState("connecting");
    let ws;
    try { ws = new WebSocket(this.url()); } catch (err) { this.retry(String(err)); return; }
    this.ws = ws;
    ws.onopen = () => { this.openedAt = performance.now(); this.onState("open"); };
    ws.onmessage = (ev) => {
      let msg;
      try { msg = JSON.parse(ev.data); } catch { return; }
      this.onMessage(msg);
    };
    ws.onclose = (ev) => {
      this.ws = null;
      if (this.stopped) return;
      if (this.openedAt && performance.now() - this.openedAt > 5000) this.delay = 500;
      this.openedAt = 0;
      this.retry(ev.reason || `closed (${ev.code})`);
    };
    ws.onerror = () => {};  // onclose follows and says what happened
  }
  /** Give up on a connection that is open but silently dead (a laptop that slept, a NAT that
   *  dropped it: no close ever arrives) and connect again, with the usual back-off. */
  reconnect(reason) {
    const ws = this.ws;
    if (!ws || ws.readyState !== WebSocket.OPEN || this.stopped) return;  // connecting: its own timeout
    ws.onopen = ws.onmessage = ws.onclose = null;
    this.ws = null;
    try { ws.close(4000, "stalled"); } catch { /* already closing */ }
    if (this.openedAt && performance.now() - this.openedAt > 5000) this.delay = 500;
    this.openedAt = 0;
    this.retry(reason);
  }
  retry(reason) {
    const wait = this.delay * (0.8 + 0.4 * Math.random());
    this.retryAt = performance.now() + wait;
    this.onState("closed", { reason, retryInS: wait / 1000, retryAt: this.retryAt });
    this.timer = setTimeout(() => this.connect(), wait);
    this.delay = Math.min(this.delay * 2, 10000);
  }
}
