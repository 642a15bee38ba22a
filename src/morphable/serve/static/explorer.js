// Model explorer: sliders in sigma units over the first components, emotion directions,
// the face's Mahalanobis distance, random faces and PLY/OBJ export. The model (mean and
// basis, float32) is fetched once; every slider step morphs the face here and draws it
// with WebGL2 (gl.js), without asking the server.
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
const state = {
  info: null, model: null, mean: null, shape: [], colour: [], emotions: {}, renders: 0, dirty: {},
  opening: 0,
};

function body() {
  return {
    path: list.value, shape: state.shape, colour: state.colour, emotions: state.emotions,
  };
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

function update() {
  const m = state.model;
  if (!m) { // the basis is on its way: the mean is drawn, the figures wait
    if (state.mean) face.dataset.renders = String(state.renders);
    return;
  }
  if (state.dirty.shape) {
    view.setPositions(morph(m.arrays.shape_mean, m.arrays.shape_basis, m.meta.shape_components,
      effective("shape"), m.positions));
  }
  if (state.dirty.colour && m.arrays.colour_mean) {
    view.setColours(morph(m.arrays.colour_mean, m.arrays.colour_basis, m.meta.colour_components,
      effective("colour"), m.colours));
  }
  state.dirty = {};
  const alpha = effective("shape");
  const stats = { shape: mahalanobis(alpha) };
  if (m.arrays.colour_mean) {
    const beta = effective("colour");
    stats.colour = mahalanobis(beta);
    stats.joint = mahalanobis(alpha.concat(beta));
  }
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
  for (const name of state.info.emotions) {
    const input = document.getElementById(`emotion-${name}`);
    input.value = state.emotions[name];
    input.parentElement.querySelector("output").textContent = Number(state.emotions[name]).toFixed(2);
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
    const partial = meta.shape_components < meta.shape_total || meta.colour_components < meta.colour_total
      ? ` (drawn with the first ${meta.shape_components} + ${meta.colour_components})` : "";
    const describe = (bytes) => {
      document.getElementById("model-info").textContent =
        `${info.n_points} vertices, ${info.shape_components} shape and ${info.colour_components} ` +
        `texture components${partial}, ${info.n_samples} training faces; ` +
        (bytes ? `${(bytes / 1048576).toFixed(1)} MB loaded once` : "loading the basis …");
    };
    describe(0);
    requests.basis.then((b) => {
      if (ticket !== state.opening) return;
      Object.assign(model.arrays, b.arrays);
      state.model = model; // sliders morph from now on
      describe(model.bytes + b.bytes);
      request();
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
    fail(error);
  }
}

async function randomFace() {
  if (!state.info) return;
  try {
    const answer = await api("/api/model/sample", { path: list.value, seed: Math.floor(Math.random() * 2 ** 31) });
    state.shape = answer.shape;
    state.colour = answer.colour || [];
    syncSliders();
    request();
  } catch (error) {
    fail(error);
  }
}

async function exportFace(format) {
  if (!state.info) return;
  try {
    const response = await api("/api/model/export", { ...request(), format });
    const name = (response.headers.get("Content-Disposition") || "").match(/filename="([^"]+)"/);
    download(await response.blob(), name ? name[1] : `face.${format}`);
    say(`exported ${name ? name[1] : format}`, "ok");
  } catch (error) {
    fail(error);
  }
}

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
window.explorer = { state, view };
start();
