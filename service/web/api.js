// The MatE HTTP API v1 (docs/DESIGN.md section 3) as the page uses it: every call is a plain fetch, so this file doubles as
// an integration example. Auth is an optional `Authorization: Bearer <key>` header; errors are RFC 9457 problem+json.

export const TERMINAL = new Set(["succeeded", "failed", "canceled"]);

/** A refused call: `status` is the HTTP status, `problem` the problem+json body (or one made from the status). */
export class ApiError extends Error {
  constructor(status, problem, retryAfter = null) {
    super(problem.detail || problem.title || `HTTP ${status}`);
    this.status = status;
    this.problem = problem;
    this.retryAfter = retryAfter;
  }
}

export class MateApi {
  /**
   * @param {() => string} getKey returns the API key ("" for none)
   * @param {(entry: {method: string, path: string, status: number|string}) => void} onCall told of every call
   */
  constructor(getKey, onCall = () => {}, base = "") {
    this.getKey = getKey;
    this.onCall = onCall;
    this.base = base;
  }

  headers(extra = {}) {
    const key = this.getKey().trim();
    return key ? { ...extra, Authorization: `Bearer ${key}` } : { ...extra };
  }

  async request(method, path, { body, headers, signal, expect = "json" } = {}) {
    let response;
    try {
      response = await fetch(this.base + path, { method, body, headers: this.headers(headers), signal });
    } catch (err) {
      if (err.name === "AbortError") throw err;
      this.onCall({ method, path, status: "network error" });
      throw new ApiError(0, { title: "The service cannot be reached", detail: "Check that `mate serve` is running." });
    }
    this.onCall({ method, path, status: response.status });
    if (!response.ok) throw await problemOf(response);
    if (expect === "json") return response.status === 204 ? null : response.json();
    if (expect === "blob") return response.blob();
    return response;
  }

  /** POST /v1/extractions (multipart) -> the job, 202. */
  submit(form, signal) {
    return this.request("POST", "/v1/extractions", { body: form, signal });
  }

  /** GET /v1/limits -> {max_pixels, max_upload_bytes}: the largest upload the service takes. */
  limits(signal) {
    return this.request("GET", "/v1/limits", { signal });
  }

  /** GET /v1/options -> {options: {name: {type, default, minimum, maximum, multiple_of, choices}}}: the contract. */
  options(signal) {
    return this.request("GET", "/v1/options", { signal });
  }

  /** GET /v1/extractions/{id} -> the job. */
  job(id, signal) {
    return this.request("GET", `/v1/extractions/${encodeURIComponent(id)}`, { signal });
  }

  /** DELETE /v1/extractions/{id}: cancels a queued or running job (idempotent). */
  cancel(id) {
    return this.request("DELETE", `/v1/extractions/${encodeURIComponent(id)}`, { expect: "response" });
  }

  /** GET a file of a finished job: "result" (the zip) or "maps/albedo.png" and its siblings. */
  file(id, name, signal) {
    return this.request("GET", `/v1/extractions/${encodeURIComponent(id)}/${name}`, { signal, expect: "blob" });
  }

  /**
   * GET /v1/extractions/{id}/events, read as Server-Sent Events through fetch streaming (EventSource cannot send
   * the Authorization header). Yields {event, data} with `data` parsed as JSON where it is JSON.
   */
  async *events(id, signal) {
    const path = `/v1/extractions/${encodeURIComponent(id)}/events`;
    const response = await this.request("GET", path, {
      signal,
      expect: "response",
      headers: { Accept: "text/event-stream" },
    });
    const reader = response.body.pipeThrough(new TextDecoderStream()).getReader();
    let buffer = "";
    for (;;) {
      const { value, done } = await reader.read();
      if (done) break;
      buffer += value.replace(/\r\n?/g, "\n");
      let end;
      while ((end = buffer.indexOf("\n\n")) >= 0) {
        const block = buffer.slice(0, end);
        buffer = buffer.slice(end + 2);
        const message = parseEventBlock(block);
        if (message) yield message;
      }
    }
  }
}

/** One SSE block ("event: x\ndata: {...}") -> {event, data}; comments and keep-alives give null. */
export function parseEventBlock(block) {
  let event = "message";
  const data = [];
  for (const line of block.split("\n")) {
    if (!line || line.startsWith(":")) continue;
    const colon = line.indexOf(":");
    const name = colon < 0 ? line : line.slice(0, colon);
    const value = colon < 0 ? "" : line.slice(colon + 1).replace(/^ /, "");
    if (name === "event") event = value;
    else if (name === "data") data.push(value);
  }
  if (!data.length) return null;
  const text = data.join("\n");
  try {
    return { event, data: JSON.parse(text) };
  } catch {
    return { event, data: text };
  }
}

async function problemOf(response) {
  let problem = { title: response.statusText || `HTTP ${response.status}`, status: response.status };
  try {
    const body = await response.json();
    if (body && typeof body === "object") problem = { ...problem, ...body };
  } catch {
    // Not JSON (a proxy's HTML page, say): keep the status line.
  }
  return new ApiError(response.status, problem, response.headers.get("Retry-After"));
}
