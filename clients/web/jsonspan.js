// jsonspan.js: parse JSON text and remember where each value sits, so that an error the
// server reports for a path ("objects[3].radius") can be shown at that place in the editor.
//
// parseWithSpans(text) -> {value, spans}: spans maps a path ("" for the root, "image.width",
// "objects[0]") to {start, end, keyStart} character offsets (keyStart: where the key of an
// object member begins, or the value's start for array items and the root). A syntax error
// throws JSONSyntaxError with the offset, line and column where the parser stopped.

export class JSONSyntaxError extends Error {
  constructor(message, offset, text) {
    const { line, column } = lineColumn(text, offset);
    super(`${message} at line ${line}, column ${column}`);
    this.name = "JSONSyntaxError";
    this.offset = offset;
    this.line = line;
    this.column = column;
  }
}

/** 1-based line and column of a character offset. */
export function lineColumn(text, offset) {
  let line = 1;
  let last = -1;
  for (let i = 0; i < offset && i < text.length; i++) {
    if (text.charCodeAt(i) === 10) {
      line++;
      last = i;
    }
  }
  return { line, column: offset - last };
}

/** Join a parent path and a key or index the way the server writes paths. */
export function childPath(parent, key) {
  if (typeof key === "number") return `${parent}[${key}]`;
  return parent ? `${parent}.${key}` : key;
}

/** "objects[2].material.diffuse" -> ["objects", 2, "material", "diffuse"]. */
export function splitPath(path) {
  const parts = [];
  const re = /\[(\d+)\]|\.?([^.[\]]+)/g;
  let m;
  while ((m = re.exec(path)) !== null) {
    parts.push(m[1] !== undefined ? Number(m[1]) : m[2]);
  }
  return parts;
}

/**
 * The span of ``path`` or, when that key is missing from the text (a required field left
 * out), of its nearest ancestor that is present; ``exact`` says which.
 */
export function locate(spans, path) {
  const parts = splitPath(path || "");
  for (let n = parts.length; n >= 0; n--) {
    let p = "";
    for (const part of parts.slice(0, n)) p = childPath(p, part);
    if (spans.has(p)) return { path: p, span: spans.get(p), exact: n === parts.length };
  }
  return null;
}

export function parseWithSpans(text) {
  const spans = new Map();
  let i = 0;

  const fail = (message, at = i) => {
    throw new JSONSyntaxError(message, at, text);
  };
  const ws = () => {
    while (i < text.length) {
      const c = text[i];
      if (c === " " || c === "\t" || c === "\n" || c === "\r") i++;
      else break;
    }
  };
  const expect = (ch) => {
    if (text[i] !== ch) fail(`expected '${ch}'${text[i] ? ` but found '${text[i]}'` : " but the text ended"}`);
    i++;
  };

  function string() {
    const start = i;
    expect('"');
    let out = "";
    while (true) {
      if (i >= text.length) fail("unterminated string", start);
      const c = text[i++];
      if (c === '"') return out;
      if (c === "\\") {
        const e = text[i++];
        const simple = { '"': '"', "\\": "\\", "/": "/", b: "\b", f: "\f", n: "\n", r: "\r", t: "\t" };
        if (e in simple) out += simple[e];
        else if (e === "u") {
          const hex = text.slice(i, i + 4);
          if (!/^[0-9a-fA-F]{4}$/.test(hex)) fail("bad \\u escape", i - 2);
          out += String.fromCharCode(parseInt(hex, 16));
          i += 4;
        } else fail("bad escape", i - 2);
      } else if (c < " ") {
        fail("control character in string", i - 1);
      } else out += c;
    }
  }

  function number() {
    const m = /^-?(0|[1-9]\d*)(\.\d+)?([eE][+-]?\d+)?/.exec(text.slice(i));
    if (!m) fail(`unexpected '${text[i]}'`);
    i += m[0].length;
    return Number(m[0]);
  }

  function value(path, keyStart) {
    ws();
    const start = i;
    let v;
    const c = text[i];
    if (c === "{") v = object(path);
    else if (c === "[") v = array(path);
    else if (c === '"') v = string();
    else if (c === "-" || (c >= "0" && c <= "9")) v = number();
    else if (text.startsWith("true", i)) { i += 4; v = true; }
    else if (text.startsWith("false", i)) { i += 5; v = false; }
    else if (text.startsWith("null", i)) { i += 4; v = null; }
    else if (i >= text.length) fail("unexpected end of text");
    else fail(`unexpected '${c}'`);
    spans.set(path, { start, end: i, keyStart: keyStart ?? start });
    return v;
  }

  function object(path) {
    expect("{");
    const out = {};
    ws();
    if (text[i] === "}") { i++; return out; }
    while (true) {
      ws();
      const keyStart = i;
      if (text[i] !== '"') fail("expected a key in double quotes");
      const key = string();
      ws();
      expect(":");
      out[key] = value(childPath(path, key), keyStart);
      ws();
      if (text[i] === ",") { i++; continue; }
      if (text[i] === "}") { i++; return out; }
      fail("expected ',' or '}'");
    }
  }

  function array(path) {
    expect("[");
    const out = [];
    ws();
    if (text[i] === "]") { i++; return out; }
    while (true) {
      out.push(value(childPath(path, out.length)));
      ws();
      if (text[i] === ",") { i++; continue; }
      if (text[i] === "]") { i++; return out; }
      fail("expected ',' or ']'");
    }
  }

  const v = value("");
  ws();
  if (i < text.length) fail("unexpected text after the end of the JSON value");
  return { value: v, spans };
}
