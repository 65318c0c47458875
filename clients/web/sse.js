// sse.js: read a text/event-stream over fetch(). The browser's EventSource cannot send an
// Authorization header (the service's bearer token), so the stream is parsed here, with the
// same rules as the Python client: lines end in CRLF, LF or CR; a blank line dispatches;
// "field: value"; data lines joined by "\n"; ":" lines are comments.

/**
 * Stream events of ``url`` to ``onEvent({event, data, id})`` until the server closes the
 * stream or ``signal`` aborts. Resolves when the stream ends; rejects on HTTP errors with
 * an Error carrying ``status`` and the parsed ``body``.
 */
export async function streamEvents(url, { headers = {}, signal, onEvent }) {
  const response = await fetch(url, {
    headers: { Accept: "text/event-stream", "Cache-Control": "no-cache", ...headers },
    signal,
  });
  if (!response.ok) {
    let body = null;
    try { body = await response.json(); } catch { /* not JSON */ }
    const err = new Error(body?.error?.message || `HTTP ${response.status}`);
    err.status = response.status;
    err.body = body;
    throw err;
  }
  const reader = response.body.pipeThrough(new TextDecoderStream()).getReader();
  let buffer = "";
  let event = "";
  let data = [];
  let lastId = null;

  const line = (text) => {
    if (text === "") {
      if (data.length) onEvent({ event: event || "message", data: data.join("\n"), id: lastId });
      event = "";
      data = [];
      return;
    }
    if (text.startsWith(":")) return;
    const colon = text.indexOf(":");
    const name = colon < 0 ? text : text.slice(0, colon);
    let value = colon < 0 ? "" : text.slice(colon + 1);
    if (value.startsWith(" ")) value = value.slice(1);
    if (name === "event") event = value;
    else if (name === "data") data.push(value);
    else if (name === "id" && !value.includes("\0")) lastId = value;
  };

  while (true) {
    const { value, done } = await reader.read();
    if (done) break;
    buffer += value;
    // Split on CRLF, CR or LF; keep a trailing CR, its LF may be in the next chunk.
    let start = 0;
    for (let i = 0; i < buffer.length; i++) {
      const c = buffer[i];
      if (c === "\n" || c === "\r") {
        if (c === "\r" && i + 1 === buffer.length) break;
        line(buffer.slice(start, i));
        if (c === "\r" && buffer[i + 1] === "\n") i++;
        start = i + 1;
      }
    }
    buffer = buffer.slice(start);
  }
}
