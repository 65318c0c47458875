// app.js: the Tessera page. Talks only to the server that served it (relative URLs under
// v1/, see docs/api-contract.md):
//
// * Render view: load a shipped example or edit a scene (JSON in a textarea, line gutter);
//   Render submits it as a job, follows the job's SSE stream, draws each finished tile as
//   it lands (the partial image, fetched at most one at a time) and shows the final image
//   with a download link. A quality target (image.quality: a metric and a slider) and/or a
//   time budget (image.budget_ms: a slider) make the render progressive: its pass events
//   update the status, and the result's X-Passes, X-Samples-Used and X-Stop-Reason (with
//   the estimate) are shown under the image. The server's field errors are placed at their JSON path in the
//   editor (gutter marker + message list; clicking selects the field, or puts the caret in
//   its parent when the field is missing). A Render the server rejects, or that cannot be
//   sent, clears the previous result (image, canvas, progress, stats, job line). Without
//   the event stream the page polls the job and still draws its partial images.
// * Render passes: a scene whose image.passes asks for more than colour is rendered as a
//   job that keeps them (its format if a float one, else exr32, the download then in the
//   format picked); the finished result gets a Pass select that shows each pass as the
//   server's ?pass=NAME PNG (normalised, drawn with its codes unconverted).
// * Sequences: a scene with an animation block shows Frames (and Chunk); filled, Render
//   submits one sequence job ({scene, frames, chunk}); its frame events fill a frame
//   slider and list, and each finished frame's image (/frames/{n}/image) can be shown.
// * Jobs view: submit a batch, a table of jobs polled once a second with state, progress,
//   cancel and open (a float file's passes in a Pass select; a sequence job's frames in a
//   frame slider and list).

import { JSONSyntaxError, lineColumn, locate, parseWithSpans } from "./jsonspan.js";
import { streamEvents } from "./sse.js";

const $ = (sel) => document.querySelector(sel);
const TOKEN_KEY = "tessera.token";
const SCENE_KEY = "tessera.scene";
const EXT = { png: "png", jpeg: "jpg", tiff: "tif", exr: "exr", hdr: "hdr" };
const TERMINAL = new Set(["done", "failed", "canceled"]);
const REQUEST_FIELDS = new Set(["frames", "chunk"]); // error paths of the job request, not the scene

// --------------------------------------------------------------------------- HTTP

class ApiError extends Error {
  constructor(status, body) {
    const err = body?.error ?? {};
    super(err.message || `HTTP ${status}`);
    this.status = status;
    this.code = err.code || "";
    this.errors = Array.isArray(err.errors) ? err.errors : [];
  }
}

function authHeaders() {
  const token = $("#token").value.trim();
  return token ? { Authorization: `Bearer ${token}` } : {};
}

/** fetch() a v1 path; JSON in and out; ApiError for 4xx/5xx (the contract's error body). */
async function api(path, { method = "GET", body, raw = false, signal } = {}) {
  const headers = { ...authHeaders() };
  if (body !== undefined) headers["Content-Type"] = "application/json";
  if (!raw) headers.Accept = "application/json";
  const response = await fetch(path, {
    method,
    headers,
    body: body === undefined ? undefined : JSON.stringify(body),
    signal,
  });
  if (!response.ok) {
    let parsed = null;
    try { parsed = await response.json(); } catch { /* not JSON */ }
    throw new ApiError(response.status, parsed);
  }
  return raw ? response : response.json();
}

async function imageResponse(jobId, { format = "png", partial = false } = {}) {
  const q = new URLSearchParams({ format });
  if (partial) q.set("partial", "1");
  return api(`v1/jobs/${encodeURIComponent(jobId)}/image?${q}`, { raw: true });
}

async function imageBlob(jobId, options = {}) {
  return (await imageResponse(jobId, options)).blob();
}

/** One render pass of a finished job (image.passes), as the contract's normalised PNG. */
async function passBlob(jobId, name) {
  const q = new URLSearchParams({ pass: name, format: "png" });
  return (await api(`v1/jobs/${encodeURIComponent(jobId)}/image?${q}`, { raw: true })).blob();
}

/** One frame's image of a sequence job. */
async function frameBlob(jobId, frame, format = "png") {
  const q = new URLSearchParams({ format });
  const path = `v1/jobs/${encodeURIComponent(jobId)}/frames/${encodeURIComponent(frame)}/image?${q}`;
  return (await api(path, { raw: true })).blob();
}

/** The passes a scene asks for besides colour: ["color", ...] or [] (colour only). */
export function scenePasses(scene) {
  const asked = scene?.image?.passes;
  if (!Array.isArray(asked)) return [];
  const names = asked.filter((n) => typeof n === "string" && n !== "color");
  return names.length ? ["color", ...new Set(names)] : [];
}

/**
 * The passes an image file holds, from the ImageDescription JSON every float file carries
 * ({"render_passes": [...]}, docs/scene-format.md): [] when it names none. Read from the
 * file's first and last MiB (EXR writes it in its header, TIFF where its writer puts tags).
 */
export async function filePasses(blob) {
  const MiB = 1 << 20;
  const parts = blob.size <= 2 * MiB ? [blob] : [blob.slice(0, MiB), blob.slice(blob.size - MiB)];
  for (const part of parts) {
    const text = new TextDecoder("latin1").decode(await part.arrayBuffer());
    const m = /"render_passes":\s*(\[[^\]]*\])/.exec(text);
    if (!m) continue;
    try {
      const names = JSON.parse(m[1]);
      if (Array.isArray(names)) return scenePasses({ image: { passes: names } });
    } catch { /* not JSON after all */ }
  }
  return [];
}

/** The frames the animation keys (lowest to highest key), as a frames value: "1-48". */
export function keyedFrames(scene) {
  const tracks = scene?.animation?.tracks;
  const frames = (Array.isArray(tracks) ? tracks : [])
    .flatMap((t) => (Array.isArray(t?.keys) ? t.keys : []))
    .map((k) => k?.frame)
    .filter((f) => Number.isInteger(f));
  if (!frames.length) return "";
  const lo = Math.min(...frames), hi = Math.max(...frames);
  return lo === hi ? String(lo) : `${lo}-${hi}`;
}

/**
 * A pass switcher: ``select`` lists the passes of the shown result; colour is ``img``
 * (the result image itself), any other pass is fetched once (``fetchPass(name)``, a PNG)
 * and drawn on ``canvas`` over the image, its codes as the file has them (the pass PNGs
 * are linear data, drawn without colour conversion). ``box`` (a data-pass attribute, for
 * tests) says which pass is on screen once it is drawn.
 */
function passSwitcher({ label, select, canvas, box, onError }) {
  const sw = {
    token: 0,
    cache: new Map(),
    fetchPass: null,

    /** Show the switcher for ``names`` (none, or colour only: hidden) of one result. */
    show(names, fetchPass) {
      this.reset();
      if (names.length < 2) return;
      this.fetchPass = fetchPass;
      select.replaceChildren(...names.map((name) => {
        const opt = document.createElement("option");
        opt.value = opt.textContent = name;
        return opt;
      }));
      select.value = "color";
      box.dataset.pass = "color";
      label.hidden = false;
    },

    reset() {
      this.token++;
      this.cache.clear();
      this.fetchPass = null;
      label.hidden = true;
      select.replaceChildren();
      canvas.hidden = true;
      delete box.dataset.pass;
    },

    async pick(name) {
      const token = ++this.token;
      delete box.dataset.pass;
      if (name === "color") {
        canvas.hidden = true;
        box.dataset.pass = name;
        return;
      }
      try {
        if (!this.cache.has(name)) this.cache.set(name, await this.fetchPass(name));
        const bitmap = await createImageBitmap(this.cache.get(name), {
          colorSpaceConversion: "none",
          premultiplyAlpha: "none",
        });
        if (token !== this.token) return;
        canvas.width = bitmap.width;
        canvas.height = bitmap.height;
        const ctx = canvas.getContext("2d");
        ctx.clearRect(0, 0, canvas.width, canvas.height);
        ctx.drawImage(bitmap, 0, 0);
        canvas.hidden = false;
        box.dataset.pass = name;
      } catch (e) {
        if (token === this.token) onError(`Could not fetch the ${name} pass: ${e.message}`);
      }
    },
  };
  select.addEventListener("change", () => sw.pick(select.value));
  return sw;
}

/**
 * A frame viewer of a sequence job: a slider over the job's frame list and a button per
 * frame (coloured by its state). ``showFrame(frame)`` is called for a finished frame the
 * user picks; while the job runs, the newest finished frame is shown until the user picks
 * one (``follow``).
 */
function frameViewer({ root, slider, output, list, showFrame }) {
  const fv = {
    frames: [],
    states: new Map(),
    current: null,
    follow: true,

    start(frames) {
      this.frames = frames.slice();
      this.states = new Map(frames.map((f) => [f, "queued"]));
      this.current = null;
      this.follow = true;
      slider.min = "0";
      slider.max = String(Math.max(0, frames.length - 1));
      slider.value = "0";
      output.textContent = "";
      list.replaceChildren(...frames.map((f) => {
        const li = document.createElement("li");
        const b = document.createElement("button");
        b.type = "button";
        b.textContent = String(f);
        b.dataset.frame = String(f);
        b.className = "queued";
        b.title = `frame ${f}: queued`;
        li.append(b);
        return li;
      }));
      root.hidden = false;
    },

    hide() {
      this.frames = [];
      root.hidden = true;
      list.replaceChildren();
    },

    setState(frame, state) {
      if (!this.states.has(frame)) return;
      this.states.set(frame, state);
      const b = list.querySelector(`button[data-frame="${frame}"]`);
      if (b) { b.className = state; b.title = `frame ${frame}: ${state}`; }
      if (frame === this.current) this.label();
    },

    /** States from GET /v1/jobs/{id} (frames.states). */
    setStates(states) {
      for (const s of states || []) this.setState(s.frame, s.status);
    },

    /** A frame finished (a frame event): shown unless the user picked one. */
    done(frame) {
      this.setState(frame, "done");
      if (this.follow) this.go(frame, false);
    },

    label() {
      const f = this.current;
      const st = this.states.get(f);
      output.textContent = f === null ? "" : `${f}${st === "done" ? "" : ` (${st})`}`;
    },

    go(frame, byUser = true) {
      if (!this.states.has(frame)) return;
      if (byUser) this.follow = false;
      this.current = frame;
      slider.value = String(this.frames.indexOf(frame));
      for (const b of list.querySelectorAll("button")) {
        b.setAttribute("aria-current", String(b.dataset.frame === String(frame)));
      }
      this.label();
      if (this.states.get(frame) === "done") showFrame(frame);
    },
  };
  slider.addEventListener("input", () => fv.go(fv.frames[Number(slider.value)]));
  list.addEventListener("click", (e) => {
    const b = e.target.closest("button[data-frame]");
    if (b) fv.go(Number(b.dataset.frame));
  });
  return fv;
}

/** JSON with 2-space indents, but arrays of plain values (vectors, colours) on one line. */
export function prettyJSON(value, indent = "") {
  const inner = indent + "  ";
  if (Array.isArray(value)) {
    if (!value.length) return "[]";
    if (value.every((v) => v === null || typeof v !== "object")) {
      return `[${value.map((v) => JSON.stringify(v)).join(", ")}]`;
    }
    return `[\n${value.map((v) => inner + prettyJSON(v, inner)).join(",\n")}\n${indent}]`;
  }
  if (value && typeof value === "object") {
    const keys = Object.keys(value);
    if (!keys.length) return "{}";
    const body = keys.map((k) => `${inner}${JSON.stringify(k)}: ${prettyJSON(value[k], inner)}`);
    return `{\n${body.join(",\n")}\n${indent}}`;
  }
  return JSON.stringify(value);
}

// --------------------------------------------------------------------------- header

function setupTabs() {
  for (const tab of document.querySelectorAll("nav [role=tab]")) {
    tab.addEventListener("click", () => showView(tab.dataset.view));
  }
  const fromHash = location.hash === "#jobs" ? "jobs-view" : "render-view";
  showView(fromHash);
}

function showView(id) {
  for (const tab of document.querySelectorAll("nav [role=tab]")) {
    const on = tab.dataset.view === id;
    tab.setAttribute("aria-selected", String(on));
    document.getElementById(tab.dataset.view).hidden = !on;
  }
  history.replaceState(null, "", id === "jobs-view" ? "#jobs" : "#render");
  if (id === "jobs-view") jobs.start();
  else jobs.stop();
}

async function checkServer() {
  const pill = $("#server-status");
  try {
    const r = await fetch("readyz");
    pill.textContent = r.ok ? "ready" : "starting…";
    pill.className = `pill ${r.ok ? "ready" : ""}`;
    if (!r.ok) setTimeout(checkServer, 2000);
    else loadDevices();
  } catch {
    pill.textContent = "unreachable";
    pill.className = "pill down";
    setTimeout(checkServer, 3000);
  }
}

async function loadDevices() {
  try {
    const { devices } = await api("v1/devices");
    $("#devices").textContent = "Devices: " + devices
      .map((d) => `${d.name} (${d.type}${d.healthy ? "" : ", unhealthy"})`).join(" · ");
  } catch { /* the footer stays empty */ }
}

// --------------------------------------------------------------------------- editor

const editor = {
  textarea: null,
  gutter: null,
  spans: null, // Map path -> span, from the last successful parse
  errorLines: new Map(), // line -> [messages]

  init() {
    this.textarea = $("#scene-editor");
    this.gutter = $("#gutter");
    this.textarea.addEventListener("input", () => {
      localStorage.setItem(SCENE_KEY, this.textarea.value);
      this.clearErrors();
      this.check();
    });
    this.textarea.addEventListener("scroll", () => {
      this.gutter.scrollTop = this.textarea.scrollTop;
      this.renderMarks();
    });
    this.textarea.addEventListener("keydown", (e) => {
      if (e.key === "Tab") { // indent instead of leaving the field
        e.preventDefault();
        document.execCommand("insertText", false, "  ");
      }
    });
    this.gutter.addEventListener("click", (e) => {
      const line = Number(e.target.dataset?.line);
      if (line) this.selectLine(line);
    });
    $("#format-json").addEventListener("click", () => {
      try {
        this.set(prettyJSON(JSON.parse(this.textarea.value)));
      } catch { this.check(); }
    });
    this.set(localStorage.getItem(SCENE_KEY) || "");
  },

  set(text) {
    this.textarea.value = text;
    localStorage.setItem(SCENE_KEY, text);
    this.clearErrors();
    this.check();
  },

  /** Parse the text; show a syntax error at its place. Returns the value or undefined. */
  check() {
    const text = this.textarea.value;
    const status = $("#syntax-status");
    if (!text.trim()) {
      status.textContent = "";
      this.renderGutter();
      return undefined;
    }
    try {
      const { value, spans } = parseWithSpans(text);
      this.spans = spans;
      status.textContent = "JSON ok";
      status.className = "hint";
      this.renderGutter();
      updatePlaceholders(value);
      return value;
    } catch (e) {
      if (!(e instanceof JSONSyntaxError)) throw e;
      status.textContent = `syntax error, line ${e.line}`;
      status.className = "hint bad";
      this.errorLines = new Map([[e.line, [e.message]]]);
      this.renderGutter();
      showErrorList($("#scene-errors"), [{ path: "", message: `malformed JSON: ${e.message}`, line: e.line, offset: e.offset }]);
      return undefined;
    }
  },

  renderGutter() {
    const lines = this.textarea.value.split("\n").length;
    const frag = document.createDocumentFragment();
    for (let n = 1; n <= Math.max(lines, 1); n++) {
      const div = document.createElement("div");
      div.textContent = n;
      div.dataset.line = n;
      const msgs = this.errorLines.get(n);
      if (msgs) {
        div.className = "error";
        div.title = msgs.join("\n");
      }
      frag.appendChild(div);
    }
    this.gutter.replaceChildren(frag);
    this.gutter.scrollTop = this.textarea.scrollTop;
    $("#editor").classList.toggle("has-errors", this.errorLines.size > 0);
    this.renderMarks();
  },

  /** The error messages at the end of their lines, over the textarea. */
  renderMarks() {
    const marks = $("#marks");
    const style = getComputedStyle(this.textarea);
    const lineH = parseFloat(style.lineHeight) || 18;
    const top = parseFloat(style.paddingTop) || 0;
    marks.style.left = `${this.gutter.offsetWidth}px`;
    const height = this.textarea.clientHeight;
    const items = [];
    for (const [line, msgs] of this.errorLines) {
      const y = top + (line - 1) * lineH - this.textarea.scrollTop;
      if (y < -lineH || y > height) continue;
      const div = document.createElement("div");
      div.className = "mark";
      div.dataset.line = line;
      div.style.top = `${y}px`;
      div.textContent = msgs.join(" · ");
      div.title = msgs.join("\n");
      items.push(div);
    }
    marks.replaceChildren(...items);
  },

  clearErrors() {
    this.errorLines = new Map();
    $("#scene-errors").replaceChildren();
    for (const el of document.querySelectorAll(".field-msg")) el.textContent = "";
    for (const el of document.querySelectorAll(".settings .invalid")) el.classList.remove("invalid");
    this.renderGutter();
  },

  /** Place the server's field errors (paths relative to the scene) in the editor. */
  showErrors(errors) {
    const text = this.textarea.value;
    const placed = errors.map((err) => {
      // a request field beside the scene (frames, chunk): next to its input, not in the text
      const hit = this.spans && !REQUEST_FIELDS.has(err.path) ? locate(this.spans, err.path) : null;
      if (!hit) return { ...err };
      const { line } = lineColumn(text, hit.span.keyStart);
      if (!this.errorLines.has(line)) this.errorLines.set(line, []);
      this.errorLines.get(line).push(`${err.path || "scene"}: ${err.message}`);
      const [offset, end] = errorRange(text, hit);
      return { ...err, line, offset, end, exact: hit.exact, at: hit.path };
    });
    this.renderGutter();
    showErrorList($("#scene-errors"), placed);
    for (const err of errors) { // errors about the output settings: also next to their input
      const msg = document.querySelector(`.field-msg[data-for="${CSS.escape(err.path)}"]`);
      if (msg) {
        msg.textContent = err.message;
        msg.previousElementSibling?.classList.add("invalid");
      }
    }
    if (placed[0]?.offset !== undefined) this.select(placed[0].offset, placed[0].end);
  },

  select(start, end = start) {
    this.textarea.focus();
    this.textarea.setSelectionRange(start, end);
    const line = lineColumn(this.textarea.value, start).line;
    const lineH = parseFloat(getComputedStyle(this.textarea).lineHeight) || 18;
    this.textarea.scrollTop = Math.max(0, (line - 4) * lineH);
  },

  selectLine(line) {
    const lines = this.textarea.value.split("\n");
    let start = 0;
    for (let i = 0; i < line - 1; i++) start += lines[i].length + 1;
    this.select(start, start + (lines[line - 1] || "").length);
  },
};

/**
 * What the editor selects for a field error placed at ``hit`` (from locate()): the member in
 * error, key to value. A field missing from the text (a required key) or an error about the
 * whole scene has no text of its own: the caret goes just inside its nearest present parent
 * (after its "{" or "["), where the key would be typed; the whole text is never selected.
 */
export function errorRange(text, hit) {
  const { span, exact, path } = hit;
  if (exact && path) return [span.keyStart, span.end];
  const opens = text[span.start] === "{" || text[span.start] === "[";
  const at = opens ? span.start + 1 : span.start;
  return [at, at];
}

/** Fill an error list: each item names the field path, the rule and the editor line. */
function showErrorList(ul, errors) {
  ul.replaceChildren(...errors.map((err) => {
    const li = document.createElement("li");
    li.className = "field-error";
    li.dataset.path = err.path ?? "";
    const code = document.createElement("code");
    code.textContent = err.path || "(scene)";
    li.append(code, document.createTextNode(err.message));
    if (err.line) {
      const where = document.createElement("span");
      where.className = "where";
      where.textContent = err.exact === false ? `line ${err.line} (in ${err.at || "the scene"})` : `line ${err.line}`;
      li.append(where);
      li.dataset.line = err.line;
      if (err.offset !== undefined) li.addEventListener("click", () => editor.select(err.offset, err.end));
    }
    return li;
  }));
}

/** Split the server's paths: "scene.objects[0]" / "scenes[2].x" -> scene-relative paths. */
function sceneRelative(errors, index = 0) {
  return errors.map((e) => {
    let path = e.path || "";
    const single = /^scene(\.|$)/.exec(path);
    const batch = /^scenes\[(\d+)\](\.|$)/.exec(path);
    if (single) path = path.slice(single[0].length);
    else if (batch && Number(batch[1]) === index) path = path.slice(batch[0].length);
    return { ...e, path };
  });
}

// --------------------------------------------------------------------------- examples

async function loadExamples() {
  const select = $("#example-select");
  try {
    const { examples } = await api("v1/examples");
    select.replaceChildren(select.options[0]);
    for (const name of examples) {
      const opt = document.createElement("option");
      opt.value = opt.textContent = name;
      select.appendChild(opt);
    }
    fillBatchExamples(examples);
    if (!editor.textarea.value.trim() && examples.length) {
      const first = examples.includes("spec") ? "spec" : examples[0];
      select.value = first;
      await loadExample(first);
    }
  } catch (e) {
    $("#render-status").textContent = `Could not list examples: ${e.message}`;
  }
}

async function loadExample(name) {
  try {
    const scene = await api(`v1/examples/${encodeURIComponent(name)}`);
    editor.set(prettyJSON(scene));
    $("#render-status").textContent = `Loaded example “${name}”.`;
  } catch (e) {
    $("#render-status").textContent = `Could not load ${name}: ${e.message}`;
  }
}

function updatePlaceholders(scene) {
  const img = (scene && typeof scene === "object" && scene.image) || {};
  $("#opt-width").placeholder = img.width ?? 640;
  $("#opt-height").placeholder = img.height ?? 480;
  $("#opt-samples").options[0].textContent = `scene (${img.samples ?? 1})`;
  // an animation block: the frames field (a sequence job); passes: kept in a float format
  const animated = !!(scene && typeof scene === "object" && scene.animation && typeof scene.animation === "object");
  $("#sequence-settings").hidden = !animated;
  $("#opt-frames").placeholder = (animated && keyedFrames(scene)) || "e.g. 1-48";
  updatePassesNote(scene);
}

const FLOAT_FORMATS = new Set(["exr", "exr32", "tiff"]); // they keep every pass in the file

function updatePassesNote(scene) {
  const passes = scenePasses(scene);
  $("#passes-note").hidden = !passes.length || FLOAT_FORMATS.has($("#opt-format").value);
}

/** The frames (and chunk) to submit: set when the scene is animated and Frames is filled. */
function sequenceRequest() {
  if ($("#sequence-settings").hidden) return null;
  const frames = $("#opt-frames").value.trim();
  if (!frames) return null;
  const out = { frames };
  const chunk = $("#opt-chunk").value.trim();
  if (chunk !== "") out.chunk = Number(chunk);
  return out;
}

// The sliders run 0..100. Quality: flip and rmse log-spaced from 0.001 to 0.1 (the largest
// error accepted), psnr 20..60 dB (the smallest accepted). Budget: log-spaced 10 ms..5 s.
export function qualityTarget(metric, v) {
  if (metric === "psnr") return Math.round((20 + 0.4 * v) * 10) / 10;
  return Number((10 ** (-3 + (2 * v) / 100)).toPrecision(2));
}

export function budgetMs(v) {
  return Number((10 * 500 ** (v / 100)).toPrecision(2));
}

function updateProgressiveControls() {
  const metric = $("#opt-quality-metric").value;
  const q = $("#opt-quality");
  q.disabled = !metric;
  $("#opt-quality-value").textContent = metric
    ? `${metric === "psnr" ? "≥" : "≤"} ${qualityTarget(metric, Number(q.value))}${metric === "psnr" ? " dB" : ""}`
    : "–";
  const on = $("#opt-budget-on").checked;
  const b = $("#opt-budget");
  b.disabled = !on;
  const ms = budgetMs(Number(b.value));
  $("#opt-budget-value").textContent = on ? (ms >= 1000 ? `${ms / 1000} s` : `${ms} ms`) : "–";
}

function setupSettings() {
  for (const id of ["#opt-quality-metric", "#opt-quality", "#opt-budget-on", "#opt-budget"]) {
    $(id).addEventListener("input", updateProgressiveControls);
    $(id).addEventListener("change", updateProgressiveControls);
  }
  updateProgressiveControls();
  const samples = $("#opt-samples");
  for (let n = 1; n <= 16; n++) {
    const opt = document.createElement("option");
    opt.value = String(n * n);
    opt.textContent = `${n * n} (${n}×${n})`;
    samples.appendChild(opt);
  }
  $("#opt-format").addEventListener("change", () => {
    let scene;
    try { scene = JSON.parse(editor.textarea.value); } catch { /* the editor says why */ }
    updatePassesNote(scene);
  });
  for (const id of ["#opt-width", "#opt-height", "#opt-samples", "#opt-frames", "#opt-chunk"]) {
    $(id).addEventListener("input", () => {
      $(id).classList.remove("invalid");
      const msg = $(id).nextElementSibling;
      if (msg?.classList.contains("field-msg")) msg.textContent = "";
    });
  }
}

/** The editor's scene with the output settings applied (undefined when it does not parse). */
function sceneFromEditor() {
  const scene = editor.check();
  if (scene === undefined) {
    if (!editor.textarea.value.trim()) {
      showErrorList($("#scene-errors"), [{ path: "", message: "the editor is empty: pick an example or paste a scene" }]);
    }
    return undefined;
  }
  if (scene === null || typeof scene !== "object" || Array.isArray(scene)) return scene; // the server says why
  const image = { ...(typeof scene.image === "object" && scene.image ? scene.image : {}) };
  const w = $("#opt-width").value, h = $("#opt-height").value, s = $("#opt-samples").value;
  if (w !== "") image.width = Number(w);
  if (h !== "") image.height = Number(h);
  if (s !== "") image.samples = Number(s);
  const metric = $("#opt-quality-metric").value;
  if (metric) image.quality = { metric, target: qualityTarget(metric, Number($("#opt-quality").value)) };
  if ($("#opt-budget-on").checked) image.budget_ms = budgetMs(Number($("#opt-budget").value));
  return Object.keys(image).length || scene.image !== undefined ? { ...scene, image } : scene;
}

// --------------------------------------------------------------------------- render

const render = {
  job: null,
  abort: null,
  started: 0,
  partialBusy: false,
  partialWanted: false,
  downloadURL: null,
  passes: [], // the passes the followed job's scene asks for (["color", ...] or [])
  downloadFormat: null, // the format picked for the download (the job's may be exr32)
  switcher: null, // passSwitcher of the result
  frames: null, // frameViewer of a sequence job
  frameImages: new Map(), // frame -> PNG blob of the followed sequence job

  init() {
    $("#render-btn").addEventListener("click", () => this.start());
    $("#cancel-btn").addEventListener("click", () => this.cancel());
    this.switcher = passSwitcher({
      label: $("#pass-switcher"),
      select: $("#pass-select"),
      canvas: $("#pass-canvas"),
      box: $("#viewport"),
      onError: (msg) => this.status(msg),
    });
    this.frames = frameViewer({
      root: $("#frame-viewer"),
      slider: $("#frame-slider"),
      output: $("#frame-label"),
      list: $("#frame-list"),
      showFrame: (f) => this.showFrame(f),
    });
  },

  status(text) { $("#render-status").textContent = text; },

  async start() {
    editor.clearErrors();
    const scene = sceneFromEditor();
    if (scene === undefined) return;
    const picked = $("#opt-format").value;
    const sequence = sequenceRequest();
    // passes are kept by the float formats only: the job is exr32, the download as picked
    const passes = sequence ? [] : scenePasses(scene);
    const format = passes.length && !FLOAT_FORMATS.has(picked) ? "exr32" : picked;
    this.abort?.abort();
    $("#render-btn").disabled = true;
    this.status("Submitting…");
    let job;
    try {
      const body = { scene, format, ...(sequence || {}) };
      ({ jobs: [job] } = await api("v1/jobs", { method: "POST", body }));
    } catch (e) {
      $("#render-btn").disabled = false;
      this.clearResult(); // no earlier render's image or progress beside the error
      if (e instanceof ApiError && e.errors.length) {
        editor.showErrors(sceneRelative(e.errors));
        const n = e.errors.length;
        this.status(`The server rejected the scene (${e.code || e.status}): ${n} error${n === 1 ? "" : "s"}, marked in the editor.`);
      } else {
        showErrorList($("#scene-errors"), [{ path: "", message: e.message }]);
        this.status(`Submit failed: ${e.message}`);
      }
      return;
    }
    this.passes = passes;
    this.downloadFormat = picked;
    this.follow(job);
  },

  /** Forget the shown render: no job followed, no image, canvas, progress, stats or job
   * line (the page as it loads), for a Render that was rejected or could not be sent. */
  clearResult() {
    this.job = null;
    this.partialWanted = false;
    $("#cancel-btn").disabled = true;
    $("#render-progress").value = 0;
    this.hideResult();
    $("#render-job").textContent = "";
    for (const c of [$("#live-canvas"), $("#tile-overlay"), $("#pass-canvas")]) { // a new size clears it
      c.width = 640;
      c.height = 480;
    }
    const vp = $("#viewport");
    for (const key of ["job", "finished", "tiles", "partials", "passes", "frame", "framesDone"]) delete vp.dataset[key];
  },

  /** Hide the last result's image, download link, progressive result and stats. */
  hideResult() {
    const img = $("#result-image");
    img.hidden = true;
    if (img.src) {
      URL.revokeObjectURL(img.src);
      img.removeAttribute("src");
    }
    const a = $("#download");
    a.hidden = true;
    if (this.downloadURL) {
      URL.revokeObjectURL(this.downloadURL);
      this.downloadURL = null;
      a.removeAttribute("href");
    }
    $("#render-stats").replaceChildren();
    $("#progressive-result").hidden = true;
    this.switcher.reset();
    this.frames.hide();
    this.frameImages.clear();
    delete $("#viewport").dataset.frame;
  },

  /** Show a job's progress live, then its image. */
  async follow(job) {
    this.job = job;
    this.ended = false;
    this.started = performance.now();
    this.abort = new AbortController();
    const { signal } = this.abort;
    $("#render-btn").disabled = false;
    $("#cancel-btn").disabled = false;
    this.hideResult();
    $("#render-job").textContent = `job ${job.id}`;
    const vp = $("#viewport");
    delete vp.dataset.finished;
    vp.dataset.job = job.id;
    vp.dataset.tiles = "0";
    vp.dataset.partials = "0";
    vp.dataset.passes = "0";
    this.resetCanvas(job.width || 640, job.height || 480);
    if (job.frames) { // a sequence job: a frame viewer instead of tiles
      vp.dataset.framesDone = "0";
      this.frames.start(job.frames.list);
    }
    this.progress(job);
    let final = null;
    try {
      await streamEvents(`v1/jobs/${encodeURIComponent(job.id)}/events`, {
        headers: authHeaders(),
        signal,
        onEvent: (ev) => {
          if (this.job?.id !== job.id) return;
          let data;
          try { data = JSON.parse(ev.data); } catch { return; }
          if (ev.event === "status") this.progress(data);
          else if (ev.event === "tile") this.tile(data);
          else if (ev.event === "pass") this.pass(data);
          else if (ev.event === "frame") this.frame(data);
          else if (ev.event === "done") final = data;
        },
      });
    } catch (e) {
      if (signal.aborted) return;
      this.status(`Lost the event stream (${e.message}); polling.`);
    }
    if (this.job?.id !== job.id) return;
    while (!final || !TERMINAL.has(final.status)) { // stream ended early: ask until finished
      await new Promise((r) => setTimeout(r, 500));
      if (this.job?.id !== job.id) return;
      try { final = await api(`v1/jobs/${encodeURIComponent(job.id)}`); } catch { /* retry */ }
      if (!final) continue;
      this.progress(final);
      if (final.frames) { // no frame events to say so: the frames done so far
        for (const st of final.frames.states || []) if (st.status === "done") this.frame({ frame: st.frame });
        this.frames.setStates(final.frames.states);
      } else if (final.status === "running") { // no tile events to say so: the tiles done so far
        this.partialWanted = true;
        this.pullPartial();
      }
    }
    await this.finish(final);
  },

  resetCanvas(w, h) {
    for (const c of [$("#live-canvas"), $("#tile-overlay")]) {
      c.width = w;
      c.height = h;
      c.getContext("2d").clearRect(0, 0, w, h);
    }
    const ctx = $("#live-canvas").getContext("2d");
    ctx.fillStyle = "#20242c";
    ctx.fillRect(0, 0, w, h);
  },

  progress(job) {
    const p = job.progress || {};
    const seq = p.frames_total !== undefined;
    const done = (seq ? p.frames_done : p.tiles_done) || 0;
    const total = (seq ? p.frames_total : p.tiles_total) || 0;
    $("#render-progress").value = total ? done / total : 0;
    const secs = ((performance.now() - this.started) / 1000).toFixed(1);
    const tiles = total ? ` · ${done}/${total} ${seq ? "frames" : "tiles"}` : "";
    this.status(`${job.status}${tiles} · ${secs} s`);
  },

  /** A sequence job finished a frame: progress, and that frame shown (unless one was picked). */
  frame(f) {
    if (!this.job?.frames || this.frames.states.get(f.frame) === "done") return;
    const vp = $("#viewport");
    vp.dataset.framesDone = String(Number(vp.dataset.framesDone || 0) + 1);
    if (f.frames_total) {
      $("#render-progress").value = f.frames_done / f.frames_total;
      const secs = ((performance.now() - this.started) / 1000).toFixed(1);
      this.status(`running · ${f.frames_done}/${f.frames_total} frames · ${secs} s`);
    }
    this.frames.done(f.frame);
  },

  /** Show a finished frame of the followed sequence job (its PNG; fetched once). */
  async showFrame(frame) {
    const job = this.job;
    if (!job?.frames) return;
    const current = () => this.job?.id === job.id && this.frames.current === frame;
    delete $("#viewport").dataset.frame;
    try {
      if (!this.frameImages.has(frame)) this.frameImages.set(frame, await frameBlob(job.id, frame, "png"));
      if (!current()) return;
      const img = $("#result-image");
      if (img.src) URL.revokeObjectURL(img.src);
      img.src = URL.createObjectURL(this.frameImages.get(frame));
      await img.decode();
      if (!current()) return;
      img.hidden = false;
      $("#live-canvas").getContext("2d").drawImage(img, 0, 0);
      $("#viewport").dataset.frame = String(frame); // for tests: this frame is on screen
      if (this.ended) await this.prepareFrameDownload(job, frame);
    } catch (e) {
      if (current()) this.status(`Could not fetch frame ${frame}: ${e.message}`);
    }
  },

  async prepareFrameDownload(job, frame) {
    const fmt = this.downloadFormat || job.format || "png";
    const blob = fmt === "png" ? this.frameImages.get(frame) : await frameBlob(job.id, frame, fmt);
    if (this.job?.id !== job.id || this.frames.current !== frame) return;
    if (this.downloadURL) URL.revokeObjectURL(this.downloadURL);
    this.downloadURL = URL.createObjectURL(blob);
    const a = $("#download");
    a.href = this.downloadURL;
    a.download = `${job.name || job.id}_${String(frame).padStart(4, "0")}.${EXT[fmt] || fmt}`;
    a.textContent = `Download frame ${frame} ${fmt.toUpperCase()} (${(blob.size / 1024).toFixed(0)} KiB)`;
    a.hidden = false;
  },

  tile(t) {
    const vp = $("#viewport");
    vp.dataset.tiles = String(Number(vp.dataset.tiles || 0) + 1); // tiles drawn (tests read it)
    $("#render-progress").value = t.tiles_total ? t.tiles_done / t.tiles_total : 0;
    const secs = (performance.now() - this.started) / 1000;
    const eta = t.tiles_done ? (secs / t.tiles_done) * (t.tiles_total - t.tiles_done) : 0;
    this.status(`running · ${t.tiles_done}/${t.tiles_total} tiles · ${secs.toFixed(1)} s · ETA ${eta.toFixed(1)} s`);
    const overlay = $("#tile-overlay").getContext("2d");
    overlay.strokeStyle = "rgba(255, 196, 0, .9)";
    overlay.lineWidth = 1;
    overlay.strokeRect(t.x + 0.5, t.y + 0.5, t.w - 1, t.h - 1);
    this.partialWanted = true;
    this.pullPartial();
  },

  /** A progressive job finished a pass: say so, and show that pass's image. */
  pass(p) {
    $("#viewport").dataset.passes = String(p.passes);
    const secs = ((performance.now() - this.started) / 1000).toFixed(1);
    const est = p.estimate === null ? "no estimate yet" : `${p.metric} ≈ ${Number(p.estimate).toPrecision(3)}`;
    const goal = p.target === null || p.target === undefined ? "" : ` (target ${p.target})`;
    this.status(`running · pass ${p.passes} · ${Number(p.samples_mean).toFixed(2)} samples/pixel · ${est}${goal} · ${secs} s`);
    this.partialWanted = true;
    this.pullPartial();
  },

  /** The progressive headers of the final image (none for a plain render). */
  showProgressive(headers) {
    const box = $("#progressive-result");
    const stop = headers.get("X-Stop-Reason");
    if (!stop) { box.hidden = true; return; }
    $("#res-passes").textContent = headers.get("X-Passes") ?? "?";
    $("#res-samples").textContent = `${Number(headers.get("X-Samples-Used") ?? 0).toFixed(2)} per pixel`;
    let why = stop;
    if (headers.get("X-First-Pass-Over-Budget") === "1") why += " (the first pass alone was over the budget)";
    $("#res-stop").textContent = why;
    const metric = headers.get("X-Quality-Metric") || "";
    const est = headers.get("X-Quality-Estimate");
    const target = headers.get("X-Quality-Target");
    $("#res-estimate").textContent = `${metric} ${est ?? "none"}${target ? ` (target ${target})` : ""}`;
    box.hidden = false;
  },

  /** Fetch the partial image, one request at a time; tiles landing meanwhile coalesce. */
  async pullPartial() {
    if (this.partialBusy || !this.partialWanted || !this.job) return;
    this.partialBusy = true;
    this.partialWanted = false;
    const id = this.job.id;
    try {
      const blob = await imageBlob(id, { partial: true });
      const bitmap = await createImageBitmap(blob);
      if (this.job?.id === id) {
        $("#live-canvas").getContext("2d").drawImage(bitmap, 0, 0);
        const vp = $("#viewport");
        vp.dataset.partials = String(Number(vp.dataset.partials || 0) + 1);
        const overlay = $("#tile-overlay");
        overlay.getContext("2d").clearRect(0, 0, overlay.width, overlay.height);
      }
    } catch { /* a partial image is best effort */ }
    this.partialBusy = false;
    if (this.partialWanted) this.pullPartial();
  },

  async finish(job) {
    $("#cancel-btn").disabled = true;
    if (job.frames) return this.finishSequence(job);
    this.progress(job);
    if (job.status !== "done") {
      const why = job.error ? `: ${job.error}` : "";
      this.status(`Job ${job.status}${why}`);
      return;
    }
    const current = () => this.job?.id === job.id; // not replaced by a later Render meanwhile
    try {
      const response = await imageResponse(job.id, { format: "png" });
      const png = await response.blob();
      if (!current()) return;
      this.showProgressive(response.headers);
      const img = $("#result-image");
      if (img.src) URL.revokeObjectURL(img.src);
      img.src = URL.createObjectURL(png);
      await img.decode();
      if (!current()) return;
      img.hidden = false;
      $("#live-canvas").getContext("2d").drawImage(img, 0, 0);
      const overlay = $("#tile-overlay");
      overlay.getContext("2d").clearRect(0, 0, overlay.width, overlay.height);
      await this.prepareDownload(job);
      if (!current()) return;
      this.switcher.show(this.passes, (name) => passBlob(job.id, name));
    } catch (e) {
      if (current()) this.status(`Could not fetch the image: ${e.message}`);
      return;
    }
    if (!current()) return;
    this.showStats(job);
    const secs = ((performance.now() - this.started) / 1000).toFixed(1);
    this.status(`done · ${job.width}×${job.height} · ${secs} s`);
    $("#viewport").dataset.finished = job.id; // for tests: this job's result is shown
  },

  /** A sequence job ended: every frame's state, its stats; the frames done stay viewable. */
  async finishSequence(job) {
    const current = () => this.job?.id === job.id;
    let full = job;
    try { full = await api(`v1/jobs/${encodeURIComponent(job.id)}`); } catch { /* the done event's */ }
    if (!current()) return;
    this.ended = true;
    const states = full.frames?.states || [];
    for (const st of states) if (st.status === "done") this.frame({ frame: st.frame }); // no event seen
    this.frames.setStates(states);
    this.progress(full);
    const shown = this.frames.current;
    if (shown !== null && this.frames.states.get(shown) === "done" && $("#viewport").dataset.frame === String(shown)) {
      try { await this.prepareFrameDownload(full, shown); } catch { /* the frame stays shown */ }
      if (!current()) return;
    }
    if (full.status !== "done") {
      const why = full.error ? `: ${full.error}` : "";
      this.status(`Job ${full.status}${why}`);
      return;
    }
    this.showStats(full);
    const secs = ((performance.now() - this.started) / 1000).toFixed(1);
    this.status(`done · ${full.frames.count} frames (${full.frames.spec}) · ${full.width}×${full.height} · ${secs} s`);
    $("#viewport").dataset.finished = job.id; // for tests: this job's frames are all shown
  },

  async prepareDownload(job) {
    const fmt = this.downloadFormat || job.format || "png";
    const blob = await imageBlob(job.id, { format: fmt });
    if (this.job?.id !== job.id) return;
    if (this.downloadURL) URL.revokeObjectURL(this.downloadURL);
    this.downloadURL = URL.createObjectURL(blob);
    const a = $("#download");
    a.href = this.downloadURL;
    a.download = `${job.name || job.id}.${EXT[fmt] || fmt}`;
    a.textContent = `Download ${fmt.toUpperCase()} (${(blob.size / 1024).toFixed(0)} KiB)`;
    a.hidden = false;
  },

  showStats(job) {
    const s = job.stats;
    if (!s) return;
    const rows = job.frames ? [
      ["frames", `${s.frames ?? job.frames.count} (${job.frames.spec}, ${job.frames.chunk} per task)`],
      ["render", `${(s.render_seconds ?? 0).toFixed(3)} s (${(s.total_seconds ?? 0).toFixed(3)} s with compiles)`],
      ["rays", `${s.rays ?? "?"}`],
    ] : [
      ["render", `${(s.render_seconds ?? 0).toFixed(3)} s`],
      ["rays", `${s.rays ?? "?"} (${((s.rays_per_second ?? 0) / 1e6).toFixed(2)} M/s)`],
      ["tiles", `${s.tiles ?? "?"}`],
      ["devices", (s.devices || []).join(", ")],
      ["compile", `${(s.compile_seconds ?? 0).toFixed(3)} s (${s.compile_cache ?? "?"})`],
      ["features", (s.features || []).join(", ")],
      ...(this.passes.length ? [["passes", this.passes.join(", ")]] : []),
    ];
    $("#render-stats").replaceChildren(...rows.flatMap(([k, v]) => {
      const dt = document.createElement("dt"); dt.textContent = k;
      const dd = document.createElement("dd"); dd.textContent = v;
      return [dt, dd];
    }));
  },

  async cancel() {
    if (!this.job) return;
    $("#cancel-btn").disabled = true;
    try {
      const job = await api(`v1/jobs/${encodeURIComponent(this.job.id)}`, { method: "DELETE" });
      this.progress(job);
    } catch (e) {
      this.status(`Cancel failed: ${e.message}`);
    }
  },
};

// --------------------------------------------------------------------------- jobs

function fillBatchExamples(names) {
  const box = $("#batch-examples");
  box.replaceChildren(...names.map((name) => {
    const label = document.createElement("label");
    const input = document.createElement("input");
    input.type = "checkbox";
    input.value = name;
    input.name = "batch-example";
    label.append(input, document.createTextNode(` ${name}`));
    return label;
  }));
}

const jobs = {
  timer: null,
  rows: new Map(),

  opened: null, // the job shown in the viewer
  frameImages: new Map(), // frame -> PNG blob of the opened sequence job
  switcher: null,
  frames: null,

  init() {
    this.switcher = passSwitcher({
      label: $("#job-pass-switcher"),
      select: $("#job-pass-select"),
      canvas: $("#job-pass-canvas"),
      box: $("#job-image"),
      onError: (msg) => { $("#job-viewer-info").textContent = msg; },
    });
    this.frames = frameViewer({
      root: $("#job-frame-viewer"),
      slider: $("#job-frame-slider"),
      output: $("#job-frame-label"),
      list: $("#job-frame-list"),
      showFrame: (f) => this.showFrame(f),
    });
    $("#batch-form").addEventListener("submit", (e) => { e.preventDefault(); this.submitBatch(); });
    $("#jobs-filter").addEventListener("change", () => this.refresh());
    $("#jobs-table tbody").addEventListener("click", (e) => this.onAction(e));
  },

  start() {
    if (this.timer) return;
    this.refresh();
    this.timer = setInterval(() => this.refresh(), 1000);
  },

  stop() {
    clearInterval(this.timer);
    this.timer = null;
  },

  async submitBatch() {
    const status = $("#batch-status");
    const errorsList = $("#batch-errors");
    errorsList.replaceChildren();
    const names = [...document.querySelectorAll("input[name=batch-example]:checked")].map((i) => i.value);
    const copies = Math.max(1, Number($("#batch-copies").value) || 1);
    const scenes = [];
    const sources = [];
    try {
      for (const name of names) {
        const scene = await api(`v1/examples/${encodeURIComponent(name)}`);
        for (let i = 0; i < copies; i++) { scenes.push(scene); sources.push(name); }
      }
    } catch (e) {
      status.textContent = `Could not load the examples: ${e.message}`;
      return;
    }
    if ($("#batch-editor").checked) {
      const scene = sceneFromEditor();
      if (scene === undefined) { status.textContent = "The editor's scene is not valid JSON."; return; }
      for (let i = 0; i < copies; i++) { scenes.push(scene); sources.push("editor"); }
    }
    if (!scenes.length) { status.textContent = "Pick at least one scene."; return; }
    const body = { scenes, priority: Number($("#batch-priority").value) || 0, format: $("#batch-format").value };
    const name = $("#batch-name").value.trim();
    if (name) body.name = name;
    $("#batch-submit").disabled = true;
    status.textContent = `Submitting ${scenes.length} scene(s)…`;
    try {
      const { ids } = await api("v1/jobs", { method: "POST", body });
      status.textContent = `Queued ${ids.length} job(s).`;
      this.refresh();
    } catch (e) {
      status.textContent = `Rejected: ${e.message}`;
      showErrorList(errorsList, e.errors?.length ? e.errors.map((err) => {
        const m = /^scenes\[(\d+)\]/.exec(err.path || "");
        return m ? { ...err, message: `${err.message} (${sources[Number(m[1])]})` } : err;
      }) : [{ path: "", message: e.message }]);
    } finally {
      $("#batch-submit").disabled = false;
    }
  },

  async refresh() {
    const q = new URLSearchParams({ limit: "50" });
    const filter = $("#jobs-filter").value;
    if (filter) q.set("status", filter);
    let page;
    try { page = await api(`v1/jobs?${q}`); } catch (e) {
      $("#jobs-total").textContent = `Could not list jobs: ${e.message}`;
      return;
    }
    $("#jobs-total").textContent = `${page.total} job(s)`;
    $("#jobs-empty").hidden = page.jobs.length > 0;
    const tbody = $("#jobs-table tbody");
    const seen = new Set();
    page.jobs.forEach((job, i) => {
      seen.add(job.id);
      let tr = this.rows.get(job.id);
      if (!tr) { tr = this.row(job.id); this.rows.set(job.id, tr); }
      this.update(tr, job);
      if (tbody.children[i] !== tr) tbody.insertBefore(tr, tbody.children[i] || null);
    });
    for (const [id, tr] of this.rows) {
      if (!seen.has(id)) { tr.remove(); this.rows.delete(id); }
    }
  },

  row(id) {
    const tr = document.createElement("tr");
    tr.dataset.jobId = id;
    tr.innerHTML = `<td class="id"></td><td class="name"></td><td><span class="status"></span></td>
      <td><progress max="1" value="0"></progress> <span class="tiles hint"></span></td>
      <td class="priority"></td><td class="size"></td><td class="created"></td>
      <td class="acts"><button type="button" class="cancel-btn">Cancel</button>
      <button type="button" class="open-btn">Open</button></td>`;
    tr.querySelector(".id").textContent = id;
    return tr;
  },

  update(tr, job) {
    tr.dataset.status = job.status;
    tr.querySelector(".name").textContent = job.name ?? "";
    const st = tr.querySelector(".status");
    st.textContent = job.status;
    st.className = `status ${job.status}`;
    st.title = job.error || "";
    const p = job.progress || {};
    tr.querySelector("progress").value = p.tiles_total ? p.tiles_done / p.tiles_total : job.status === "done" ? 1 : 0;
    const unit = p.frames_total !== undefined ? " frames" : "";
    tr.querySelector(".tiles").textContent = p.tiles_total ? `${p.tiles_done}/${p.tiles_total}${unit}` : "";
    tr.querySelector(".priority").textContent = job.priority;
    tr.querySelector(".size").textContent = job.width ? `${job.width}×${job.height}` : "";
    tr.querySelector(".created").textContent = job.created_at ? new Date(job.created_at).toLocaleTimeString() : "";
    tr.querySelector(".cancel-btn").hidden = TERMINAL.has(job.status);
    const framesDone = job.frames && (job.progress?.frames_done || 0) > 0 && TERMINAL.has(job.status);
    tr.querySelector(".open-btn").hidden = job.status !== "done" && !framesDone;
    tr.job = job;
  },

  async onAction(e) {
    const button = e.target.closest("button");
    const tr = e.target.closest("tr");
    if (!button || !tr) return;
    const id = tr.dataset.jobId;
    if (button.classList.contains("cancel-btn")) {
      button.disabled = true;
      try {
        this.update(tr, await api(`v1/jobs/${encodeURIComponent(id)}`, { method: "DELETE" }));
      } catch (err) {
        tr.querySelector(".status").title = err.message;
      }
      button.disabled = false;
    } else if (button.classList.contains("open-btn")) {
      await this.open(tr.job);
    }
  },

  async open(job) {
    const viewer = $("#job-viewer");
    this.opened = job;
    this.switcher.reset();
    this.frames.hide();
    delete $("#job-image").dataset.frame;
    if (job.frames) return this.openSequence(job);
    try {
      const png = await imageBlob(job.id, { format: "png" });
      const img = $("#job-preview");
      if (img.src) URL.revokeObjectURL(img.src);
      img.src = URL.createObjectURL(png);
      const fmt = job.format || "png";
      const file = fmt === "png" ? png : await imageBlob(job.id, { format: fmt });
      if (this.opened !== job) return;
      const a = $("#job-download");
      if (a.href) URL.revokeObjectURL(a.href);
      a.href = URL.createObjectURL(file);
      a.download = `${job.name || job.id}.${EXT[fmt] || fmt}`;
      a.textContent = `Download ${fmt.toUpperCase()}`;
      a.hidden = false;
      // a float file holds its passes (image.passes): a switcher between them
      const passes = FLOAT_FORMATS.has(fmt) ? await filePasses(file) : [];
      if (this.opened !== job) return;
      this.switcher.show(passes, (name) => passBlob(job.id, name));
      $("#job-viewer-title").textContent = `Result of ${job.id}`;
      const s = job.stats;
      $("#job-viewer-info").textContent = s
        ? `${job.width}×${job.height} · ${(s.render_seconds ?? 0).toFixed(2)} s · ${((s.rays_per_second ?? 0) / 1e6).toFixed(2)} Mrays/s`
        : `${job.width}×${job.height}`;
      viewer.hidden = false;
      viewer.scrollIntoView({ block: "nearest" });
    } catch (err) {
      $("#job-viewer-info").textContent = `Could not open ${job.id}: ${err.message}`;
      viewer.hidden = false;
    }
  },

  /** A sequence job: its frames' states and a frame viewer (GET /image is 404 for it). */
  async openSequence(job) {
    const viewer = $("#job-viewer");
    $("#job-viewer-title").textContent = `Frames of ${job.id}`;
    $("#job-download").hidden = true;
    try {
      const full = await api(`v1/jobs/${encodeURIComponent(job.id)}`);
      if (this.opened !== job) return;
      this.frameImages = new Map();
      this.frames.start(full.frames.list);
      this.frames.setStates(full.frames.states);
      const s = full.stats;
      const p = full.progress || {};
      $("#job-viewer-info").textContent = `${full.width}×${full.height} · ${p.frames_done}/${p.frames_total} frames (${full.frames.spec}) · ${full.status}`
        + (s ? ` · ${(s.render_seconds ?? 0).toFixed(2)} s` : "");
      viewer.hidden = false;
      const first = (full.frames.states || []).find((st) => st.status === "done");
      if (first) this.frames.go(first.frame, false);
      viewer.scrollIntoView({ block: "nearest" });
    } catch (err) {
      $("#job-viewer-info").textContent = `Could not open ${job.id}: ${err.message}`;
      viewer.hidden = false;
    }
  },

  /** Show a finished frame of the opened sequence job, with its download. */
  async showFrame(frame) {
    const job = this.opened;
    if (!job?.frames) return;
    const current = () => this.opened === job && this.frames.current === frame;
    const box = $("#job-image");
    delete box.dataset.frame;
    try {
      if (!this.frameImages.has(frame)) this.frameImages.set(frame, await frameBlob(job.id, frame, "png"));
      if (!current()) return;
      const png = this.frameImages.get(frame);
      const img = $("#job-preview");
      if (img.src) URL.revokeObjectURL(img.src);
      img.src = URL.createObjectURL(png);
      await img.decode();
      if (!current()) return;
      box.dataset.frame = String(frame); // for tests: this frame is on screen
      const fmt = job.format || "png";
      const file = fmt === "png" ? png : await frameBlob(job.id, frame, fmt);
      if (!current()) return;
      const a = $("#job-download");
      if (a.href) URL.revokeObjectURL(a.href);
      a.href = URL.createObjectURL(file);
      a.download = `${job.name || job.id}_${String(frame).padStart(4, "0")}.${EXT[fmt] || fmt}`;
      a.textContent = `Download frame ${frame} ${fmt.toUpperCase()}`;
      a.hidden = false;
    } catch (err) {
      if (current()) $("#job-viewer-info").textContent = `Could not fetch frame ${frame}: ${err.message}`;
    }
  },
};

// --------------------------------------------------------------------------- start

function init() {
  const token = $("#token");
  token.value = localStorage.getItem(TOKEN_KEY) || "";
  token.addEventListener("change", () => {
    localStorage.setItem(TOKEN_KEY, token.value.trim());
    loadDevices();
    if ($("#example-select").options.length <= 1) loadExamples();
  });
  const select = $("#example-select");
  select.addEventListener("change", () => select.value && loadExample(select.value));
  editor.init();
  setupSettings();
  render.init();
  jobs.init();
  setupTabs();
  checkServer();
  loadExamples();
  document.body.dataset.ready = "1"; // for tests: the handlers are in place
}

init();
