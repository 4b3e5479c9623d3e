// The page: photo in, region marked, options set, Extract, progress from the events stream, results and a preview.
import { ApiError, MateApi, TERMINAL } from "./api.js";
import { MaterialPreview } from "./preview.js";
import { RegionEditor } from "./region.js";

const $ = (id) => document.getElementById(id);
const KEY_STORAGE = "mate.apiKey";
const MAP_NAMES = ["albedo", "normal", "roughness", "height", "ao", "rectified"];
const OPTIONAL_MAPS = new Set(["ao"]); // a result made before the service computed AO has none
const STAGE_WORDS = {
  rectifying: "Rectifying the region",
  encoding: "Encoding",
  sampling: "Sampling",
  decoding: "Decoding the maps",
  packaging: "Packaging the zip",
};
const POLL_MS = 500;

// Where each API field's errors are shown: the element that gets aria-invalid, and its error paragraph.
const FIELD_SLOTS = {
  image: ["photo", "photo-error"],
  mask: ["photo-canvas", "region-error"],
  quad: ["photo-canvas", "region-error"],
  box: ["photo-canvas", "region-error"],
  region: ["photo-canvas", "region-error"],
  engine: ["opt-engine", "opt-engine-error"],
  size: ["opt-size", "opt-size-error"],
  steps: ["opt-steps", "opt-steps-error"],
  seed: ["opt-seed", "opt-seed-error"],
  tileable: ["opt-tileable", "opt-tileable-error"],
  fill_highlights: ["opt-highlights", "opt-highlights-error"],
  normal_convention: ["opt-normal", "opt-normal-error"],
  rectify: ["opt-rectify", "opt-rectify-error"],
  fov: ["opt-fov", "opt-fov-error"],
  authorization: ["api-key", "api-key-error"],
  api_key: ["api-key", "api-key-error"],
};
const GENERAL_SLOT = ["extract", "extract-error"];

const state = {
  file: null, // the chosen photo (a File)
  job: null, // the latest job JSON
  watch: null, // AbortController of the job being watched
  canceling: false, // Cancel was pressed for the current job
  urls: [], // object URLs to revoke when the next job starts
  normalConvention: "opengl",
  contract: null, // GET /v1/options, once it answered
  limits: null, // GET /v1/limits, once it answered
};

const api = new MateApi(() => $("api-key").value, logCall);
const region = new RegionEditor($("photo-canvas"), $("drop-zone"), () => {
  $("region-summary").textContent = region.summary();
  clearError("region");
});
const preview = new MaterialPreview($("preview-canvas"), (text) => {
  $("light-value").textContent = text;
});

setUp();

function setUp() {
  const key = $("api-key");
  key.value = localStorage.getItem(KEY_STORAGE) || "";
  key.addEventListener("input", () => {
    localStorage.setItem(KEY_STORAGE, key.value);
    clearError("authorization");
  });

  $("photo").addEventListener("change", (e) => choosePhoto(e.target.files[0] || null));
  const zone = $("drop-zone");
  zone.addEventListener("dragover", (e) => {
    e.preventDefault();
    zone.classList.add("dragging");
  });
  zone.addEventListener("dragleave", () => zone.classList.remove("dragging"));
  zone.addEventListener("drop", (e) => {
    e.preventDefault();
    zone.classList.remove("dragging");
    const file = e.dataTransfer.files[0];
    if (!file) return;
    // Mirror the dropped file into the input, so the field shows it and the form reads the same way.
    const transfer = new DataTransfer();
    transfer.items.add(file);
    $("photo").files = transfer.files;
    choosePhoto(file);
  });

  for (const radio of document.querySelectorAll('input[name="tool"]')) {
    radio.addEventListener("change", () => {
      region.setTool(radio.value);
      $("brush-options").hidden = radio.value !== "brush";
    });
  }
  $("brush-size").addEventListener("input", (e) => {
    region.brushSize = Number(e.target.value);
    $("brush-size-value").textContent = `${e.target.value} px`;
    region.draw();
  });
  $("brush-erase").addEventListener("change", (e) => {
    region.erase = e.target.checked;
    region.draw();
  });
  $("clear-region").addEventListener("click", () => region.clear());

  for (const [name, [inputId]] of Object.entries(FIELD_SLOTS)) {
    if (inputId.startsWith("opt-")) $(inputId).addEventListener("input", () => clearError(name));
  }
  $("extract-form").addEventListener("submit", (e) => {
    e.preventDefault();
    extract();
  });
  $("cancel").addEventListener("click", cancel);
  $("preview-tile").addEventListener("change", (e) => preview.setTiling(e.target.checked ? 2 : 1));
  $("reset-light").addEventListener("click", () => preview.resetLight());
  if (!preview.supported) $("preview-fallback").hidden = false;
  $("region-summary").textContent = region.summary();
  key.addEventListener("change", loadContract); // a key typed now may open GET /v1/options
  loadContract();
}

// --- the options contract ----------------------------------------------------------------------------------------

/** Ranges, defaults and choices from GET /v1/options (the rules `mate extract` follows too), so the form never
 * carries its own copy. Until it answers (no key yet, an older gateway), the form keeps its HTML defaults and the
 * service still judges every value. */
async function loadContract() {
  let contract;
  try {
    contract = (await api.options()).options;
  } catch {
    return;
  }
  const number = (id, rule) => {
    const input = $(id);
    if (rule.minimum != null) input.min = rule.minimum;
    if (rule.maximum != null) input.max = rule.maximum;
    if (rule.multiple_of != null) input.step = rule.multiple_of;
  };
  number("opt-size", contract.size);
  number("opt-steps", contract.steps);
  number("opt-seed", contract.seed);
  const fov = contract.fov;
  if (fov) {
    $("opt-fov-help").textContent =
      `The lens's horizontal angle in degrees, between ${fov.exclusive_minimum} and ${fov.exclusive_maximum}. ` +
      `Empty: ${fov.description}.`;
  }
  const size = contract.size;
  $("opt-size-help").textContent =
    `Edge of the square maps, a multiple of ${size.multiple_of} from ${size.minimum} to ${size.maximum}.`;
  const engine = $("opt-engine");
  const known = new Set([...engine.options].map((o) => o.value));
  for (const choice of contract.engine.choices) {
    if (!known.has(choice)) engine.add(new Option(choice, choice));
  }
  state.contract = contract;
}

// --- the photo ---------------------------------------------------------------------------------------------------

async function choosePhoto(file) {
  state.file = file;
  clearAllErrors();
  showPhotoNote("");
  $("drop-zone").classList.toggle("has-photo", Boolean(file));
  if (!file) {
    region.removePhoto();
    $("drop-hint").hidden = false;
    return;
  }
  const image = new Image();
  const url = URL.createObjectURL(file);
  image.src = url;
  try {
    await image.decode();
    let fitted = null;
    try {
      fitted = await fitToPixelLimit(file, image);
    } catch {
      // Too large for this browser's canvas: send it as it is, and the service says what it thinks of it.
    }
    if (state.file !== file) return; // another photo was chosen meanwhile
    if (fitted) {
      // The region is marked on the photo that is sent, so its pixel coordinates are the service's.
      state.file = fitted.file;
      showPhotoNote(fitted.note);
    }
    region.setPhoto(fitted ? fitted.image : image);
    $("drop-hint").hidden = true;
  } catch {
    // The service is the judge of what it takes (it sniffs the bytes); we only could not draw it here.
    region.removePhoto();
    $("drop-hint").hidden = false;
    $("drop-hint").textContent = "This browser cannot show that file; the service will check it when you Extract.";
  } finally {
    URL.revokeObjectURL(url);
  }
}

function showPhotoNote(text) {
  $("photo-note").textContent = text;
  $("photo-note").hidden = !text;
}

/** The service's upload limits; null when it cannot say (no key yet, an older gateway): then it judges the upload. */
async function uploadLimits() {
  if (!state.limits) {
    try {
      state.limits = await api.limits();
    } catch {
      return null;
    }
  }
  return state.limits;
}

/**
 * A photo over the service's megapixel limit, downsized in the browser to fit it (a canvas resize), rather than
 * refused after its upload: {file, image, note}; null when it fits or the limit is unknown.
 */
async function fitToPixelLimit(file, image) {
  const limits = await uploadLimits();
  const [w, h] = [image.naturalWidth, image.naturalHeight];
  if (!limits || w * h <= limits.max_pixels) return null;
  const scale = Math.sqrt(limits.max_pixels / (w * h));
  const [width, height] = [Math.max(1, Math.floor(w * scale)), Math.max(1, Math.floor(h * scale))];
  const canvas = document.createElement("canvas");
  canvas.width = width;
  canvas.height = height;
  const context = canvas.getContext("2d");
  context.imageSmoothingQuality = "high";
  context.drawImage(image, 0, 0, width, height); // drawn upright: the EXIF orientation is applied, then dropped
  const keep = file.type === "image/png" || file.type === "image/webp";
  let blob = await canvasBlob(canvas, keep ? file.type : "image/jpeg", 0.92);
  // A lossless photo near the pixel limit can still pass the byte limit; a JPEG of it will not.
  if (blob.size > limits.max_upload_bytes * 0.9) blob = await canvasBlob(canvas, "image/jpeg", 0.9);
  const extension = { "image/png": ".png", "image/webp": ".webp" }[blob.type] || ".jpg";
  const name = (file.name || "photo").replace(/\.[^.]*$/, "") + extension;
  const resized = new File([blob], name, { type: blob.type });
  const shown = new Image();
  const url = URL.createObjectURL(resized);
  shown.src = url;
  try {
    await shown.decode();
  } finally {
    URL.revokeObjectURL(url);
  }
  const mp = (pixels) => (pixels / 1e6).toFixed(1);
  const note =
    `The photo is ${w} × ${h} (${mp(w * h)} MP), over the service's ${mp(limits.max_pixels)} MP limit: ` +
    `it was downsized to ${width} × ${height} in this browser and that is what will be sent.`;
  return { file: resized, image: shown, note };
}

function canvasBlob(canvas, type, quality) {
  return new Promise((resolve, reject) => {
    const done = (blob) => (blob ? resolve(blob) : reject(new Error("The photo could not be downsized.")));
    canvas.toBlob(done, type, quality);
  });
}

// --- extraction --------------------------------------------------------------------------------------------------

function readOptions() {
  const options = {
    size: numberOrRaw($("opt-size").value),
    steps: numberOrRaw($("opt-steps").value),
    seed: numberOrRaw($("opt-seed").value),
    tileable: $("opt-tileable").checked,
    fill_highlights: $("opt-highlights").checked,
    normal_convention: $("opt-normal").value,
  };
  if ($("opt-engine").value !== "diffusion") options.engine = $("opt-engine").value;
  if ($("opt-rectify").value !== "auto") options.rectify = $("opt-rectify").value;
  const fov = numberOrRaw($("opt-fov").value); // empty: "auto", the service's default
  if (fov !== undefined) options.fov = fov;
  return options;
}

/** Numbers go as numbers; anything else goes as typed, so the service names the problem (e.g. "steps: ..."). */
function numberOrRaw(text) {
  const trimmed = text.trim();
  if (trimmed === "") return undefined;
  const n = Number(trimmed);
  return Number.isFinite(n) ? n : trimmed;
}

async function buildForm() {
  const form = new FormData();
  form.append("image", state.file, state.file.name || "photo");
  const r = region.region();
  if (r.kind === "quad") {
    if (!r.quad) {
      const message =
        `Click all four corners of the quad (${r.count} of 4 so far), or Clear region to use the whole photo.`;
      throw new ApiError(0, { errors: [{ field: "quad", message }] });
    }
    form.append("quad", r.quad);
  } else if (r.kind === "box") {
    form.append("box", r.box);
  } else if (r.kind === "mask") {
    form.append("mask", await region.maskBlob(), "mask.png");
  }
  form.append("options", JSON.stringify(readOptions()));
  return form;
}

async function extract() {
  clearAllErrors();
  if (!state.file) {
    showError("image", "Choose a photo first (or drop one on the canvas).");
    $("photo").focus();
    return;
  }
  let form;
  try {
    form = await buildForm();
  } catch (err) {
    showProblem(err);
    return;
  }
  stopWatching();
  resetResults();
  state.job = null;
  state.canceling = false;
  setBusy(true);
  setProgress(0, "Uploading…");
  const options = JSON.parse(form.get("options"));
  state.normalConvention = options.normal_convention;
  try {
    const job = await api.submit(form);
    showJob(job);
    await watch(job.id);
  } catch (err) {
    if (err.name === "AbortError") return;
    setBusy(false);
    setProgress(0, state.job ? "Stopped: see the message above." : "Not started: see the message above.");
    showProblem(err);
  }
}

/** Follow a job to its end: the events stream first, polling when the stream is unavailable or drops. */
async function watch(id) {
  const controller = new AbortController();
  state.watch = controller;
  const { signal } = controller;
  try {
    for await (const message of api.events(id, signal)) {
      const job = jobFromEvent(message);
      if (job) showJob(job);
      if (TERMINAL.has(state.job?.status)) break;
    }
  } catch (err) {
    if (signal.aborted) return;
    if (!isGone(err)) {
      // No stream (a proxy that buffers, an older gateway): fall through to polling.
    } else if (state.canceling) {
      showJob({ ...state.job, status: "canceled" });
    } else {
      throw err;
    }
  }
  while (!signal.aborted) {
    let job;
    try {
      job = await api.job(id, signal);
    } catch (err) {
      // A canceled job's record may be gone already (DELETE removes its artefacts).
      if (!(state.canceling && isGone(err))) throw err;
      job = { ...state.job, status: "canceled" };
    }
    showJob(job);
    if (TERMINAL.has(job.status)) break;
    await sleep(POLL_MS, signal);
  }
  if (signal.aborted) return;
  await finish(state.job, signal);
}

function isGone(err) {
  return err instanceof ApiError && (err.status === 404 || err.status === 410);
}

/** An event's data -> the job as far as it tells: a whole job, or a progress record of the current one. */
function jobFromEvent({ event, data }) {
  if (!data || typeof data !== "object") return null;
  if (data.status || data.id) return { ...state.job, ...data };
  if (data.stage !== undefined || data.fraction !== undefined) {
    return { ...state.job, status: TERMINAL.has(event) ? event : "running", progress: data };
  }
  if (TERMINAL.has(event)) return { ...state.job, status: event };
  return null;
}

async function finish(job, signal) {
  setBusy(false);
  if (job.status === "succeeded") {
    setProgress(1, "Done: the material is below.");
    await showResults(job.id, signal);
  } else if (job.status === "canceled") {
    setProgress(0, "Canceled.");
  } else {
    const message = errorText(job.error) || "The extraction failed.";
    setProgress(0, "Failed.");
    const field = typeof job.error === "object" && job.error ? job.error.field : null;
    showError(fieldName(field), message); // e.g. a quad the worker found degenerate: shown by the region tools
  }
}

async function cancel() {
  const job = state.job;
  if (!job) return;
  $("cancel").disabled = true;
  state.canceling = true;
  setProgress(Number($("progress").value), "Canceling…");
  try {
    await api.cancel(job.id);
    // The watcher sees the job end as canceled; if it already ended, show what the service says now.
    if (!state.watch || state.watch.signal.aborted) showJob(await api.job(job.id));
  } catch (err) {
    showProblem(err);
    $("cancel").disabled = false;
  }
}

function stopWatching() {
  state.watch?.abort();
  state.watch = null;
}

// --- showing the job ---------------------------------------------------------------------------------------------

function showJob(job) {
  state.job = job;
  $("job-id").textContent = job.id || "–";
  $("job-status").textContent = job.status || "–";
  $("job-status").dataset.status = job.status || "";
  if (job.status === "queued") setProgress(0, "Queued: waiting for a worker…");
  if (job.status === "running") {
    const p = job.progress || {};
    const words = STAGE_WORDS[p.stage] || p.stage || "Working";
    const steps = p.total ? `: step ${p.step} of ${p.total}` : "";
    const fraction = Number.isFinite(p.fraction) ? p.fraction : 0;
    setProgress(fraction, `${words}${steps} (${Math.round(fraction * 100)}%)`);
  }
}

function setProgress(fraction, text) {
  $("progress").value = Math.min(Math.max(fraction, 0), 1);
  $("progress-text").textContent = text;
}

function setBusy(busy) {
  $("extract").disabled = busy;
  $("cancel").disabled = !busy;
}

function resetResults() {
  $("results").hidden = true;
  for (const url of state.urls) URL.revokeObjectURL(url);
  state.urls = [];
  for (const name of MAP_NAMES) $(`map-${name}`).removeAttribute("src");
  $("download").removeAttribute("href");
}

/** Fetch the maps and the zip (with the API key, which <img src> could not send) and show them. */
async function showResults(id, signal) {
  const images = {};
  await Promise.all(
    MAP_NAMES.map(async (name) => {
      let blob;
      try {
        blob = await api.file(id, `maps/${name}.png`, signal);
      } catch (err) {
        if (OPTIONAL_MAPS.has(name) && isGone(err)) return;
        throw err;
      }
      const img = $(`map-${name}`);
      img.src = objectUrl(blob);
      await img.decode();
      images[name] = img;
    }),
  );
  const zip = await api.file(id, "result", signal);
  const link = $("download");
  link.href = objectUrl(zip);
  link.download = `mate-${id}.zip`;
  showRectifyNote(state.job?.result?.material);
  $("results").hidden = false;
  $("map-ao").closest("figure").hidden = !images.ao;
  const { albedo, normal, roughness, height, ao } = images;
  const convention = state.job?.options?.normal_convention || state.normalConvention;
  const material = state.job?.result?.material || {};
  const view = { normalStrength: material.normal_strength, heightScale: material.height_scale };
  preview.setMaps({ albedo, normal, roughness, height, ...(ao ? { ao } : {}) }, convention, view);
  $("results").scrollIntoView({ behavior: "smooth", block: "start" });
}

/** The coarse rectification's method and why: the default path may leave the region as it is, never silently. */
function showRectifyNote(material) {
  const rectify = material?.engine?.rectify;
  const note = $("rectify-note");
  note.hidden = !rectify;
  if (!rectify) return;
  const methods = {
    plane: "rectified by the plane estimated from the photo",
    none: "not rectified",
    depth: "rectified by depth",
    quad: "rectified by the four corners",
  };
  // a fallback that may have left an oblique surface as it is says what to do (engine.rectify.plane.advice)
  const advice = rectify.plane?.advice ? `: ${rectify.plane.advice}` : "";
  const reason = rectify.reason ? ` (${rectify.reason})${advice}` : "";
  // the engine's note when the region does not fill the tile (material.json: engine.tile_note)
  const tile = material.engine.tile_note ? ` Tile: ${material.engine.tile_note}.` : "";
  // filled specular highlights, or an overexposed photo (material.json: engine.highlights.note)
  const highlights = material.engine.highlights?.note ? ` Highlights: ${material.engine.highlights.note}.` : "";
  const others = otherNotes(material.engine, rectify.reason);
  note.textContent = `Rectification: ${methods[rectify.method] || rectify.method}${reason}.${tile}${highlights}${others}`;
}

/** The engine's notes (material.json: engine.notes, as the CLI prints them) that the line above does not already
 * say: the region's (a box GrabCut could not cut, a cut-out read by its alpha) and the depth's. */
function otherNotes(engine, rectifyReason) {
  const said = [engine.tile_note, engine.highlights?.note].filter(Boolean);
  const others = (engine.notes || []).filter(
    (n) => !said.includes(n) && !(rectifyReason && n.includes(rectifyReason)),
  );
  return others.map((n) => ` ${n.charAt(0).toUpperCase()}${n.slice(1)}.`).join("");
}

function objectUrl(blob) {
  const url = URL.createObjectURL(blob);
  state.urls.push(url);
  return url;
}

// --- errors next to their fields ---------------------------------------------------------------------------------

/** A problem+json (or a network failure) -> words next to each field at fault; the rest next to Extract. */
function showProblem(err) {
  if (!(err instanceof ApiError)) {
    showError("general", String(err.message || err));
    return;
  }
  const problem = err.problem || {};
  const errors = Array.isArray(problem.errors) ? problem.errors : [];
  if (errors.length) {
    for (const e of errors) showError(fieldName(e.field ?? e.loc), e.message || e.msg || problem.detail);
    return;
  }
  const text = [problem.title, problem.detail].filter(Boolean).join(": ");
  if (err.status === 413 || err.status === 415) showError("image", text);
  else if (err.status === 401 || err.status === 403) showError("authorization", text);
  else if (err.status === 429) {
    const wait = err.retryAfter ? ` Try again in ${err.retryAfter} s.` : "";
    showError("general", `${text}.${wait}`);
  } else showError("general", text);
}

/** "options.steps", ["body", "options", "steps"], "steps" -> "steps"; unknown names go to the general slot. */
function fieldName(field) {
  const parts = (Array.isArray(field) ? field.map(String) : String(field || "").split(/[.\/]/)).filter(
    (p) => p && p !== "body" && p !== "options",
  );
  const known = parts.reverse().find((p) => p in FIELD_SLOTS);
  return known || "general";
}

function slotOf(field) {
  return FIELD_SLOTS[field] || GENERAL_SLOT;
}

function showError(field, message) {
  const [inputId, errorId] = slotOf(field);
  const box = $(errorId);
  box.textContent = box.hidden || !box.textContent ? message : `${box.textContent} ${message}`;
  box.hidden = false;
  if (inputId !== "extract") $(inputId).setAttribute("aria-invalid", "true");
  if (errorId === "api-key-error") $("api-key").closest("details").open = true;
}

function clearError(field) {
  const [inputId, errorId] = slotOf(field);
  $(errorId).hidden = true;
  $(errorId).textContent = "";
  $(inputId).removeAttribute("aria-invalid");
}

function clearAllErrors() {
  for (const field of [...Object.keys(FIELD_SLOTS), "general"]) clearError(field);
}

function errorText(error) {
  if (!error) return "";
  if (typeof error === "string") return error;
  return [error.title, error.detail || error.message].filter(Boolean).join(": ");
}

// --- the call log: what a developer would write ------------------------------------------------------------------

function logCall({ method, path, status }) {
  const log = $("api-log");
  const item = document.createElement("li");
  item.textContent = `${method} ${path} → ${status}`;
  log.append(item);
  while (log.children.length > 60) log.firstElementChild.remove();
}

function sleep(ms, signal) {
  return new Promise((resolve) => {
    const timer = setTimeout(resolve, ms);
    signal?.addEventListener("abort", () => {
      clearTimeout(timer);
      resolve();
    });
  });
}
