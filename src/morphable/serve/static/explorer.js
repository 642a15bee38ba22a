// Model explorer: sliders in sigma units over the first components, emotion directions,
// the face's Mahalanobis distance, random faces and PLY/OBJ export. The model (mean and
// basis, float32) is fetched once; every slider step morphs the face here and draws it
// with WebGL2 (gl.js), without asking the server. A model with an expression part
// (identity + expression, morphable.model.expression) adds expression sliders (its
// components, sigma units from the neutral face, and its named blendshapes) and
// expression transfer: face A's identity with face B's expression, A and B drawn beside.
import { api, say, fail, checked, element, download, readArrays, takeEarly } from "/static/common.js";
import { MeshView } from "/static/gl.js";
import { mahalanobis } from "/static/stats.js";

const list = document.getElementById("model-list");
const face = document.getElementById("face");
const wanted = new URLSearchParams(location.search).get("path");

/** A model's three requests, all in flight at once: the mean face (small, drawn first),
 * the sliders' figures and the basis (most of the bytes). */
function fetchModel(path) {
  const query = `path=${encodeURIComponent(path)}`;
  const made = takeEarly(path) || {}; // by early.js, before this module loaded
  const requests = {
    path,
    mean: readArrays(`/api/model/data?${query}&part=mean`, made.mean),
    info: api(`/api/model?${query}`, undefined, made.info),
    basis: readArrays(`/api/model/data?${query}&part=basis`, made.basis),
  };
  for (const key of ["mean", "info", "basis"]) requests[key].catch(() => {}); // see openModel
  return requests;
}
// the page's model is asked for before the WebGL context and its shaders are made, and
// before the list of models
let early = wanted ? fetchModel(wanted) : null;
const view = new MeshView(face);
// expression: slider offsets from the neutral face's coefficients (info.expression_neutral)
const state = {
  info: null, model: null, mean: null, shape: [], colour: [], emotions: {}, renders: 0, dirty: {},
  opening: 0, expression: [], blendshapes: {}, faces: { A: null, B: null }, draws: 0,
};
const previews = {};

/** Sigma-unit expression coefficients of the model (its mean included) for slider offsets. */
function expressionCoefficients(offsets = state.expression) {
  const neutral = state.info.expression_neutral || [];
  return neutral.map((c, i) => c + (offsets[i] || 0));
}

/** The current face as a request body (the model's coefficients, as /api/model/face takes them). */
function body() {
  const face = { path: list.value, shape: state.shape, colour: state.colour, emotions: state.emotions };
  if (state.info && state.info.expression_components) {
    face.expression = expressionCoefficients();
    face.blendshapes = state.blendshapes;
  }
  return face;
}

function format(stats) {
  const parts = [];
  for (const [name, s] of Object.entries(stats)) {
    const label = name === "colour" ? "texture" : name;
    parts.push(`${label}: Mahalanobis distance ${s.distance.toFixed(2)} over ${s.k} components, ` +
      `probability ${s.probability < 1e-4 ? s.probability.toExponential(2) : s.probability.toFixed(4)}`);
  }
  return parts.join(" · ");
}

/** Sigma-unit coefficients of a sub-model with the emotion directions added. */
function effective(kind) {
  const c = state[kind].slice();
  for (const [name, w] of Object.entries(state.emotions)) {
    const d = state.info.emotion_directions[name];
    const direction = d && d[kind];
    if (!w || !direction) continue;
    for (let i = 0; i < c.length; i++) c[i] += w * direction[i];
  }
  return c;
}

/** mean + sum_i c_i basis_i over the components sent (Float32Array N * 3). */
function morph(mean, basis, k, c, out) {
  out.set(mean);
  const size = mean.length;
  for (let i = 0; i < Math.min(k, c.length); i++) {
    const w = c[i];
    if (!w) continue;
    const offset = i * size;
    for (let j = 0; j < size; j++) out[j] += w * basis[offset + j];
  }
  return out;
}

/**
 * Positions (Float32Array N * 3, mm) of identity ``shape`` with expression ``expression``
 * (the model's sigma-unit coefficients, its mean included) and blendshape ``weights``:
 * shape_mean + sum c_i shape_basis_i + expression_mean + sum e_j expression_basis_j
 * + sum_b w_b blendshape_b, as MorphableModel.instance computes it.
 */
function facePositions(m, shape, expression, weights, out) {
  const a = m.arrays;
  morph(a.shape_mean, a.shape_basis, m.meta.shape_components, shape, out);
  if (!a.expression_mean || !expression) return out;
  const size = out.length;
  const offset = m.scratch || (m.scratch = new Float32Array(size));
  morph(a.expression_mean, a.expression_basis, m.meta.expression_components, expression, offset);
  for (let j = 0; j < size; j++) out[j] += offset[j];
  (m.meta.blendshapes || []).forEach((name, b) => {
    const w = weights[name];
    if (!w) return;
    const start = b * size;
    for (let j = 0; j < size; j++) out[j] += w * a.blendshapes[start + j];
  });
  return out;
}

function update() {
  const m = state.model;
  if (!m) { // the basis is on its way: the mean is drawn, the figures wait
    if (state.mean) face.dataset.renders = String(state.renders);
    return;
  }
  if (state.dirty.shape) {
    const expression = state.info.expression_components ? expressionCoefficients() : null;
    view.setPositions(facePositions(m, effective("shape"), expression, state.blendshapes,
      m.positions));
  }
  if (state.dirty.colour && m.arrays.colour_mean) {
    view.setColours(morph(m.arrays.colour_mean, m.arrays.colour_basis, m.meta.colour_components,
      effective("colour"), m.colours));
  }
  state.dirty = {};
  // the server's parts and order: shape (identity), colour, expression, then all together
  const parts = [["shape", effective("shape")]];
  if (m.arrays.colour_mean) parts.push(["colour", effective("colour")]);
  if (state.info.expression_components) parts.push(["expression", expressionCoefficients()]);
  const stats = {};
  for (const [name, c] of parts) stats[name] = mahalanobis(c);
  if (parts.length > 1) stats.joint = mahalanobis([].concat(...parts.map(([, c]) => c)));
  document.getElementById("stats").textContent = format(stats);
  face.dataset.renders = String(++state.renders);
}
view.beforeDraw = update;

/** Morph and draw on the next frame (shape, colour or both changed). */
function request(...kinds) {
  for (const kind of kinds.length ? kinds : ["shape", "colour"]) state.dirty[kind] = true;
  view.requestDraw();
}

function options() {
  view.options = { textured: checked("textured"), wireframe: checked("wireframe"), landmarks: checked("landmarks") };
  view.requestDraw();
}

function slider(id, label, min, max, step, value, onInput) {
  const output = element("output", { text: Number(value).toFixed(2) });
  const input = element("input", { type: "range", id, min, max, step, value });
  input.addEventListener("input", () => {
    output.textContent = Number(input.value).toFixed(2);
    onInput(Number(input.value));
  });
  return element("label", { class: "slider" }, element("span", { text: label }), input, output);
}

function syncSliders() {
  for (const [kind, values] of [["shape", state.shape], ["colour", state.colour]]) {
    values.slice(0, state.info.sliders).forEach((v, i) => {
      const input = document.getElementById(`${kind}-${i}`);
      if (!input) return;
      input.value = v;
      input.parentElement.querySelector("output").textContent = Number(v).toFixed(2);
    });
  }
  const show = (input, v) => {
    if (!input) return;
    input.value = v;
    input.parentElement.querySelector("output").textContent = Number(v).toFixed(2);
  };
  for (const name of state.info.emotions) show(document.getElementById(`emotion-${name}`), state.emotions[name]);
  state.expression.slice(0, state.info.sliders).forEach((v, i) => show(document.getElementById(`expression-${i}`), v));
  for (const name of state.info.blendshapes || []) {
    show(document.getElementById(`blendshape-${name}`), state.blendshapes[name]);
  }
}

function buildSliders() {
  const info = state.info;
  const range = info.sigma_range;
  const make = (kind, count, sigmas, unit) => {
    const box = document.getElementById(`${kind}-sliders`);
    const rows = [];
    for (let i = 0; i < Math.min(count, info.sliders); i++) {
      const sigma = sigmas[i];
      const label = `PC ${i + 1}` + (sigma !== undefined ? ` · σ ${sigma.toPrecision(2)}${unit}` : "");
      rows.push(slider(`${kind}-${i}`, label, -range, range, 0.05, 0, (v) => {
        state[kind][i] = v;
        request(kind);
      }));
    }
    box.replaceChildren(...rows);
    if (!rows.length) box.replaceChildren(element("p", { class: "muted", text: "the model has none" }));
  };
  make("shape", info.shape_components, info.shape_sigma_mm, " mm");
  make("colour", info.colour_components, info.colour_sigma, "/255");
  const hasExpression = info.expression_components > 0;
  document.getElementById("expression-box").hidden = !hasExpression;
  document.getElementById("transfer-box").hidden = !hasExpression;
  if (hasExpression) {
    const box = document.getElementById("expression-sliders");
    box.replaceChildren(...info.expression_neutral.slice(0, info.sliders).map((_, i) =>
      slider(`expression-${i}`, `PC ${i + 1} · σ ${info.expression_sigma_mm[i].toPrecision(2)} mm`,
        -range, range, 0.05, 0, (v) => {
          state.expression[i] = v;
          request("shape");
        })));
    const [blo, bhi] = info.blendshape_range;
    const names = info.blendshapes;
    document.getElementById("blendshape-sliders").replaceChildren(...(names.length ? names.map((name) =>
      slider(`blendshape-${name}`, name, blo, bhi, 0.05, 0, (v) => {
        state.blendshapes[name] = v;
        request("shape");
      })) : [element("p", { class: "muted", text: "the model has none" })]));
    buildTransfer();
  }
  const [lo, hi] = info.emotion_range;
  document.getElementById("emotion-sliders").replaceChildren(...info.emotions.map((name) =>
    slider(`emotion-${name}`, name, lo, hi, 0.05, 0, (v) => {
      state.emotions[name] = v;
      request();
    })));
  document.getElementById("emotion-box").hidden = info.emotions.length === 0;
  document.getElementById("emotion-note").textContent = info.emotion_note;
}

function reset() {
  if (!state.info) return;
  state.shape = new Array(state.info.shape_components).fill(0);
  state.colour = new Array(state.info.colour_components).fill(0);
  state.emotions = Object.fromEntries(state.info.emotions.map((e) => [e, 0]));
  state.expression = new Array(state.info.expression_components).fill(0); // the neutral face
  state.blendshapes = Object.fromEntries((state.info.blendshapes || []).map((b) => [b, 0]));
  syncSliders();
  request();
}

async function openModel() {
  history.replaceState(null, "", `?path=${encodeURIComponent(list.value)}`);
  say(`loading ${list.value} …`, "info");
  const ticket = ++state.opening;
  const requests = early && early.path === list.value ? early : fetchModel(list.value);
  early = null;
  state.info = null;
  state.model = null;
  state.mean = null;
  try {
    // the mean face is drawn as soon as it is here; the sliders when their figures are
    const model = await requests.mean;
    if (ticket !== state.opening) return;
    const { arrays, meta } = model;
    model.positions = new Float32Array(arrays.shape_mean.length);
    model.colours = arrays.colour_mean ? new Float32Array(arrays.colour_mean.length) : null;
    view.setMesh({ positions: arrays.shape_mean.slice(), triangles: arrays.triangles,
      colours: arrays.colour_mean ? arrays.colour_mean.slice() : null, centre: meta.centre, radius: meta.radius });
    if (arrays.landmark_indices) view.setLandmarkVertices(arrays.landmark_indices);
    else view.setLandmarks(null);
    state.mean = model;
    const info = await requests.info;
    if (ticket !== state.opening) return;
    state.info = info;
    const cut = meta.shape_components < meta.shape_total || meta.colour_components < meta.colour_total ||
      meta.expression_components < meta.expression_total;
    const partial = cut ? ` (drawn with the first ${meta.shape_components} + ${meta.colour_components}` +
      (meta.expression_total ? ` + ${meta.expression_components} expression)` : ")") : "";
    const describe = (bytes) => {
      const expression = info.expression_components
        ? `, ${info.expression_components} expression components and ${info.blendshapes.length} ` +
          "named blendshapes" : "";
      document.getElementById("model-info").textContent =
        `${info.n_points} vertices, ${info.shape_components} ` +
        `${info.expression_components ? "identity" : "shape"} and ${info.colour_components} ` +
        `texture components${expression}${partial}, ${info.n_samples} training faces; ` +
        (bytes ? `${(bytes / 1048576).toFixed(1)} MB loaded once` : "loading the basis …");
    };
    describe(0);
    requests.basis.then((b) => {
      if (ticket !== state.opening) return;
      Object.assign(model.arrays, b.arrays);
      state.model = model; // sliders morph from now on
      describe(model.bytes + b.bytes);
      request();
      if (state.info.expression_components) drawPreviews();
    }).catch((error) => { if (ticket === state.opening) fail(error); });
    buildSliders();
    reset();
    say("", "info");
  } catch (error) {
    if (ticket !== state.opening) return;
    state.opening += 1;
    state.info = null;
    state.model = null;
    state.mean = null;
    view.mesh = null;
    view.requestDraw();
    document.getElementById("shape-sliders").replaceChildren();
    document.getElementById("colour-sliders").replaceChildren();
    document.getElementById("emotion-box").hidden = true;
    document.getElementById("expression-box").hidden = true;
    document.getElementById("transfer-box").hidden = true;
    fail(error);
  }
}

async function randomFace() {
  if (!state.info) return;
  try {
    const answer = await api("/api/model/sample", { path: list.value, seed: Math.floor(Math.random() * 2 ** 31) });
    state.shape = answer.shape;
    state.colour = answer.colour || [];
    if (answer.expression) {
      const neutral = state.info.expression_neutral;
      state.expression = answer.expression.map((c, i) => c - neutral[i]);
      for (const name of Object.keys(state.blendshapes)) state.blendshapes[name] = 0;
    }
    syncSliders();
    request();
  } catch (error) {
    fail(error);
  }
}

async function exportFace(format) {
  if (!state.info) return;
  try {
    const response = await api("/api/model/export", { ...body(), format });
    const name = (response.headers.get("Content-Disposition") || "").match(/filename="([^"]+)"/);
    download(await response.blob(), name ? name[1] : `face.${format}`);
    say(`exported ${name ? name[1] : format}`, "ok");
  } catch (error) {
    fail(error);
  }
}

// -- expression transfer -----------------------------------------------------------------
// A face is {label, shape, colour, expression} in the model's sigma units (expression with
// its mean included): the mean (neutral), a training scan of coefficients.csv (no colour
// coefficients there: the mean texture) or a random face drawn by /api/model/sample.

function meanFace() {
  return { label: "mean identity, neutral", shape: [], colour: [], expression: state.info.expression_neutral };
}

function scanFace(i) {
  const s = state.info.scans[i];
  return { label: `${s.scan} (${s.subject}, ${s.emotion})`, shape: s.identity, colour: [], expression: s.expression };
}

async function randomSample(which) {
  const answer = await api("/api/model/sample", { path: list.value, seed: Math.floor(Math.random() * 2 ** 31) });
  return { label: `random face ${which}`, shape: answer.shape, colour: answer.colour || [], expression: answer.expression };
}

function buildTransfer() {
  const info = state.info;
  // two training scans to start with: a neutral A and an expressive B of another subject
  const scans = info.scans;
  const a = scans.findIndex((s) => s.emotion === "neutral");
  let b = scans.findIndex((s) => s.emotion !== "neutral" && (a < 0 || s.subject !== scans[a].subject));
  if (b < 0) b = scans.findIndex((s) => s.emotion !== "neutral");
  for (const [which, pick] of [["A", a], ["B", b]]) {
    const select = document.getElementById(`face-${which.toLowerCase()}`);
    select.replaceChildren(element("option", { value: "mean", text: "mean identity, neutral" }),
      element("option", { value: "random", text: "random face" }),
      ...scans.map((s, i) => element("option", { value: `scan:${i}`, text: `${s.scan} (${s.subject}, ${s.emotion})` })));
    select.value = pick >= 0 ? `scan:${pick}` : "mean";
    state.faces[which] = faceOf(select.value);
  }
  document.getElementById("transfer-note").textContent = `${info.scans_note}. ` +
    "A training scan's identity is its identity coefficients without its overall scale " +
    "(a tangent-space identity model), and its texture the mean (coefficients.csv has no " +
    "colour coefficients).";
}

function faceOf(value) {
  if (value.startsWith("scan:")) return scanFace(Number(value.slice(5)));
  return meanFace();
}

async function chooseFace(which) {
  const value = document.getElementById(`face-${which.toLowerCase()}`).value;
  try {
    state.faces[which] = value === "random" ? await randomSample(which) : faceOf(value);
    drawPreviews();
  } catch (error) {
    fail(error);
  }
}

function preview(which) {
  if (!previews[which]) {
    previews[which] = new MeshView(document.getElementById(`face-${which.toLowerCase()}-view`));
  }
  return previews[which];
}

/** Draw faces A and B (each its own identity, expression and colour) beside the main view. */
function drawPreviews() {
  const m = state.model;
  if (!m) return;
  for (const which of ["A", "B"]) {
    const f = state.faces[which];
    if (!f) continue;
    const v = preview(which);
    const positions = facePositions(m, f.shape, f.expression, {}, new Float32Array(m.arrays.shape_mean.length));
    const colours = m.arrays.colour_mean
      ? morph(m.arrays.colour_mean, m.arrays.colour_basis, m.meta.colour_components, f.colour,
        new Float32Array(m.arrays.colour_mean.length)) : null;
    v.options = { ...view.options, landmarks: false };
    v.setMesh({ positions, triangles: m.arrays.triangles, colours, centre: m.meta.centre, radius: m.meta.radius });
    document.getElementById(`face-${which.toLowerCase()}-label`).textContent = `${which}: ${f.label}`;
  }
  state.draws += 1;
}

/** The main face becomes A's identity (and colour) with B's expression. */
function transfer() {
  const { A, B } = state.faces;
  if (!A || !B || !state.info) return;
  const n = state.info.shape_components;
  state.shape = Array.from({ length: n }, (_, i) => A.shape[i] || 0);
  state.colour = Array.from({ length: state.info.colour_components }, (_, i) => A.colour[i] || 0);
  const neutral = state.info.expression_neutral;
  state.expression = neutral.map((c, i) => (B.expression[i] ?? c) - c);
  for (const name of Object.keys(state.emotions)) state.emotions[name] = 0;
  for (const name of Object.keys(state.blendshapes)) state.blendshapes[name] = 0;
  state.transferred = { A: A.label, B: B.label };
  syncSliders();
  request();
  say(`A's identity (${A.label}) with B's expression (${B.label})`, "ok");
}

document.getElementById("face-a").onchange = () => chooseFace("A");
document.getElementById("face-b").onchange = () => chooseFace("B");
document.getElementById("transfer").onclick = transfer;
document.getElementById("swap").onclick = () => {
  [state.faces.A, state.faces.B] = [state.faces.B, state.faces.A];
  const a = document.getElementById("face-a"), b = document.getElementById("face-b");
  [a.value, b.value] = [b.value, a.value];
  drawPreviews();
};
document.getElementById("random").onclick = randomFace;
document.getElementById("reset").onclick = reset;
document.getElementById("export-ply").onclick = () => exportFace("ply");
document.getElementById("export-obj").onclick = () => exportFace("obj");
for (const id of ["textured", "wireframe", "landmarks"]) document.getElementById(id).onchange = options;
list.onchange = openModel;

async function start() {
  try {
    let opened = null;
    if (wanted) { // draw it while the list is being made
      list.replaceChildren(element("option", { value: wanted, text: wanted }));
      list.value = wanted;
      opened = openModel();
    }
    const answer = await api("/api/models");
    const options = answer.models.map((m) => element("option", { value: m.path, text: m.path }));
    if (wanted && !answer.models.some((m) => m.path === wanted)) {
      options.push(element("option", { value: wanted, text: wanted }));
    }
    list.replaceChildren(...options);
    if (wanted) {
      list.value = wanted;
      await opened;
      return;
    }
    if (!answer.models.length) { say("no model files (.h5) in this folder", "error"); return; }
    list.value = answer.models[0].path;
    await openModel();
  } catch (error) {
    fail(error);
  }
}
options();
window.explorer = { state, view, previews, body };
start();
