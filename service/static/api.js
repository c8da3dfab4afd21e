// The service's HTTP API and event stream, as the dashboard uses them.
//
// The bearer token lives in sessionStorage (gone when the tab closes). A URL fragment
// "#token=..." is taken once into sessionStorage and removed from the address bar, so a
// demo can print a link that signs in (a fragment never reaches the server's logs).

const TOKEN_KEY = "paradeguard.token";

export function takeTokenFromFragment() {
  const match = /(?:^#|&)token=([^&]+)/.exec(window.location.hash);
  if (match) {
    setToken(decodeURIComponent(match[1]));
    history.replaceState(null, "", window.location.pathname + window.location.search);
  }
}

export function getToken() {
  return sessionStorage.getItem(TOKEN_KEY) || "";
}

export function setToken(token) {
  if (token) sessionStorage.setItem(TOKEN_KEY, token);
  else sessionStorage.removeItem(TOKEN_KEY);
}

/** An answer of the service that is not 2xx; `reason` is the ErrorBody's first reason. */
export class ApiError extends Error {
  constructor(status, error, reason) {
    super(`${status} ${error}: ${reason}`);
    this.status = status;
    this.error = error;
    this.reason = reason;
  }
}

export async function request(method, path, body) {
  const headers = { Accept: "application/json" };
  const token = getToken();
  if (token) headers.Authorization = `Bearer ${token}`;
  if (body !== undefined) headers["Content-Type"] = "application/json";
  let response;
  try {
    response = await fetch(path, {
      method,
      headers,
      body: body === undefined ? undefined : JSON.stringify(body),
      cache: "no-store",
    });
  } catch (err) {
    throw new ApiError(0, "unreachable", `the service did not answer (${err.message})`);
  }
  const text = await response.text();
  let data = null;
  try {
    data = text ? JSON.parse(text) : null;
  } catch {
    data = null;
  }
  if (!response.ok) {
    const error = (data && data.error) || "http_error";
    const detail = data && Array.isArray(data.detail) && data.detail[0];
    const reason = (detail && detail.reason) || response.statusText || "request failed";
    throw new ApiError(response.status, error, reason);
  }
  return data;
}

export const api = {
  config: () => request("GET", "/v1/dashboard/config"),
  missions: (offset = 0) => request("GET", `/v1/missions?limit=1000&offset=${offset}`),
  scene: (id) => request("GET", `/v1/missions/${id}/scene`),
  latestPlan: (id) => request("GET", `/v1/missions/${id}/plans/latest`),
  reliefs: (id) => request("GET", `/v1/missions/${id}/reliefs`),
  fleet: () => request("GET", "/v1/fleet"),
  commands: (id, params) => request("GET", `/v1/missions/${id}/commands?${new URLSearchParams(params)}`),
  dispatch: (id) => request("POST", `/v1/missions/${id}/dispatch`),
  command: (vehicle, command) =>
    request("POST", `/v1/fleet/${encodeURIComponent(vehicle)}/commands`, { command }),
};

/**
 * The `/v1/events` WebSocket, reconnecting with exponential backoff (0.5 s doubling to 8 s,
 * with jitter). The token goes as the first message, not in the URL (which proxies log).
 *
 * Callbacks: onOpen(hello), onEvent(event), onDown(info), onAuthError(reason).
 */
export class EventStream {
  constructor(handlers) {
    this.handlers = handlers;
    this.ws = null;
    this.attempt = 0;
    this.timer = null;
    this.stopped = false;
    this.up = false;
  }

  start() {
    this.stopped = false;
    this.connect();
  }

  stop() {
    this.stopped = true;
    clearTimeout(this.timer);
    if (this.ws) this.ws.close();
  }

  /** Reconnect now (a new token, or the operator pressed "retry"). */
  restart() {
    clearTimeout(this.timer);
    this.attempt = 0;
    if (this.ws) {
      const old = this.ws;
      this.ws = null;
      old.onclose = null;
      old.close();
    }
    this.connect();
  }

  connect() {
    if (this.stopped) return;
    const scheme = window.location.protocol === "https:" ? "wss" : "ws";
    const ws = new WebSocket(`${scheme}://${window.location.host}/v1/events`);
    this.ws = ws;
    let authFailed = false;
    let retryAfterMs = 0; // the service said when to try again (4429: too many failures)
    ws.onopen = () => ws.send(JSON.stringify({ token: getToken() }));
    ws.onmessage = (message) => {
      let data;
      try {
        data = JSON.parse(message.data);
      } catch {
        return;
      }
      if (data.type === "hello") {
        this.attempt = 0;
        this.up = true;
        this.handlers.onOpen(data);
      } else if (data.type === "error") {
        authFailed = data.error === "unauthorized" || data.error === "forbidden";
        if (authFailed) this.handlers.onAuthError(data.reason || data.error);
        if (data.retry_after_s) retryAfterMs = 1000 * Number(data.retry_after_s);
      } else {
        this.handlers.onEvent(data);
      }
    };
    ws.onclose = () => {
      if (this.ws !== ws) return;
      this.ws = null;
      const wasUp = this.up;
      this.up = false;
      if (this.stopped || authFailed) return;
      const backoff = Math.min(8000, 500 * 2 ** this.attempt) * (0.8 + 0.4 * Math.random());
      const delay = Math.max(backoff, retryAfterMs);
      this.attempt += 1;
      this.handlers.onDown({ wasUp, attempt: this.attempt, delayMs: delay });
      this.timer = setTimeout(() => this.connect(), delay);
    };
  }
}
