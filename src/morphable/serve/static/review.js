// Landmark review: the texture with its landmarks and the mesh in 3D (WebGL2), drag to
// correct on either, save as .pts (+ .manual, .mesh.csv). The two views show the same
// points: a texture point is drawn on the surface through the texture coordinates, and a
// point moved on the surface goes back to the texture pixel under it (uvmap.js).
import { api, say, fail, checked, element, readArrays, loadImage } from "/static/common.js";
import { MeshView } from "/static/gl.js";
import { UvMap } from "/static/uvmap.js";

const canvas = document.getElementById("texture");
const box = document.getElementById("texture-box");
const ctx = canvas.getContext("2d");
const surface = document.getElementById("scan-view");
const view = new MeshView(surface);
const PICK_RADIUS = 10; // display pixels

const state = {
  scans: [], index: -1, scan: null, image: null, points: null, saved: null,
  undo: [], selected: -1, scale: 1, drag: null, renders: 0, opening: 0, loaded: -1,
  uvmap: null, mapped: null, drag3d: null,
};

function dirty() {
  return state.points !== null && JSON.stringify(state.points) !== JSON.stringify(state.saved);
}

function updateButtons() {
  document.getElementById("undo").disabled = state.undo.length === 0;
  document.getElementById("save").disabled = state.points === null || !dirty();
  document.getElementById("status").textContent = state.scan
    ? `${state.scan.pts}${state.scan.manual ? " · corrected by hand" : ""}${dirty() ? " · unsaved" : ""}`
    : "";
}

function colourOf(i) {
  const rgb = state.scan.colours[state.scan.groups[i]] || [250, 250, 250];
  return `rgb(${rgb.join(",")})`;
}

// Contours drawn through the iBUG points (index ranges, closed or not).
const CONTOURS = [[0, 17, false], [17, 22, false], [22, 27, false], [27, 31, false],
  [31, 36, false], [36, 42, true], [42, 48, true], [48, 60, true], [60, 68, true]];

function fitScale() {
  const choice = document.getElementById("zoom").value;
  if (choice !== "fit") return Number(choice);
  const width = box.clientWidth - 2;
  const height = Math.max(200, window.innerHeight - box.getBoundingClientRect().top - 60);
  return Math.min(width / state.scan.width, height / state.scan.height);
}

/** Display position (canvas pixels) of texture pixel (x, y): pixel centres at integers. */
function toDisplay([x, y]) {
  return [(x + 0.5) * state.scale, (y + 0.5) * state.scale];
}

/** The current points on the surface (l*3 Float32, NaN off it) and the 3D view's landmarks. */
function update3d() {
  if (!state.uvmap || !state.points) { view.setLandmarks(null); return; }
  const n = state.points.length;
  const mapped = new Float32Array(3 * n).fill(NaN);
  const colours = new Float32Array(3 * n);
  let off = 0;
  state.points.forEach(([x, y], i) => {
    const p = state.uvmap.toMesh(x, y);
    if (p) mapped.set(p, 3 * i); else off += 1;
    colours.set(state.scan.colours[state.scan.groups[i]] || [250, 250, 250], 3 * i);
  });
  state.mapped = mapped;
  view.setLandmarks(mapped, colours, state.selected);
  document.getElementById("scan-view-info").textContent = off ? `${off} point(s) off the surface` : "";
}

function draw() {
  if (!state.scan || !state.image) return;
  update3d();
  state.scale = fitScale();
  const w = Math.round(state.scan.width * state.scale);
  const h = Math.round(state.scan.height * state.scale);
  if (canvas.width !== w || canvas.height !== h) {
    canvas.width = w;
    canvas.height = h;
  }
  canvas.dataset.scale = String(state.scale);
  ctx.imageSmoothingEnabled = state.scale < 1;
  ctx.drawImage(state.image, 0, 0, state.scan.width * state.scale, state.scan.height * state.scale);
  if (!state.points) return;
  const pts = state.points;
  if (pts.length === 68 || pts.length === 112) {
    ctx.lineWidth = 1;
    for (const [a, b, closed] of CONTOURS) {
      ctx.strokeStyle = colourOf(a);
      ctx.globalAlpha = 0.55;
      ctx.beginPath();
      for (let i = a; i < b; i++) {
        const [x, y] = toDisplay(pts[i]);
        if (i === a) ctx.moveTo(x, y); else ctx.lineTo(x, y);
      }
      if (closed) ctx.closePath();
      ctx.stroke();
    }
    ctx.globalAlpha = 1;
  }
  pts.forEach((p, i) => {
    const [x, y] = toDisplay(p);
    const extra = state.scan.groups[i].endsWith("_extra");
    const r = i === state.selected ? 5 : 3.2;
    ctx.beginPath();
    ctx.arc(x, y, r, 0, 2 * Math.PI);
    if (extra) {
      ctx.lineWidth = 1.6;
      ctx.strokeStyle = colourOf(i);
      ctx.stroke();
    } else {
      ctx.fillStyle = colourOf(i);
      ctx.fill();
      ctx.lineWidth = 0.8;
      ctx.strokeStyle = "rgba(0,0,0,0.8)";
      ctx.stroke();
    }
    if (i === state.selected) {
      ctx.lineWidth = 1.5;
      ctx.strokeStyle = "#fff";
      ctx.beginPath();
      ctx.arc(x, y, r + 3, 0, 2 * Math.PI);
      ctx.stroke();
    }
  });
  showPoint();
}

function showPoint() {
  const info = document.getElementById("point-info");
  const i = state.selected;
  if (i < 0 || !state.points) {
    info.textContent = state.points ? `${state.points.length} points; click or drag a point` : "";
    return;
  }
  const [x, y] = state.points[i];
  info.textContent = `point ${i} · ${state.scan.names[i]} · ${state.scan.groups[i]} · ` +
    `x ${x.toFixed(2)}, y ${y.toFixed(2)} texture px`;
}

function options3d() {
  view.options = { textured: true, wireframe: checked("scan-wire"), landmarks: checked("scan-landmarks") };
  view.requestDraw();
}

// -- the 3D view: grab a drawn point (or Shift+click to place the selected one) and move
// it along the surface; anything else turns, pans or zooms the view
function nearestOnSurface(event) {
  if (!state.mapped) return -1;
  const near = [];
  for (let i = 0; i < state.points.length; i++) {
    const p = state.mapped.subarray(3 * i, 3 * i + 3);
    if (!Number.isFinite(p[0])) continue;
    const [x, y] = view.project(p);
    const d = Math.hypot(x - event.clientX, y - event.clientY);
    if (d < PICK_RADIUS) near.push([d, i]);
  }
  near.sort((a, b) => a[0] - b[0]);
  const found = near.find(([, i]) => view.visible(state.mapped.subarray(3 * i, 3 * i + 3)));
  return found ? found[1] : -1; // the nearest that the surface does not hide
}

function moveOnSurface(event) {
  const hit = view.pick(event.clientX, event.clientY);
  if (!hit) return false;
  const i = state.drag3d.index;
  state.points[i] = state.uvmap.toPixel(hit.triangle, hit.weights);
  state.drag3d.moved = true;
  draw();
  return true;
}

view.onPointerDown = (event) => {
  if (!state.points || !state.uvmap) return false;
  let index = -1;
  if (event.shiftKey && state.selected >= 0) index = state.selected;
  else index = nearestOnSurface(event);
  if (index < 0) return false;
  state.selected = index;
  state.drag3d = { index, from: state.points[index].slice(), moved: false };
  if (event.shiftKey) moveOnSurface(event); // place it where the pointer is
  draw();
  return true;
};
view.onDrag = (event) => { if (state.drag3d) moveOnSurface(event); };
view.onDragEnd = () => {
  const drag = state.drag3d;
  state.drag3d = null;
  if (!drag || !drag.moved) return;
  state.undo.push({ index: drag.index, from: drag.from });
  state.renders += 1;
  surface.dataset.moves = String(state.renders);
  updateButtons();
};

async function openScan(index) {
  if (index < 0 || index >= state.scans.length) return;
  if (dirty() && !window.confirm("Discard the unsaved changes to this scan?")) return;
  const id = state.scans[index].id;
  say(`loading ${id} …`, "info");
  state.index = index;
  const ticket = ++state.opening; // a later openScan wins over a slower earlier one
  markCurrent();
  try {
    const query = `id=${encodeURIComponent(id)}`;
    const scan = await api(`/api/scan?${query}`);
    const [image, mesh] = await Promise.all([
      loadImage(`/api/scan/texture?${query}`), readArrays(`/api/scan/mesh?${query}`)]);
    if (ticket !== state.opening) return;
    const { arrays, meta } = mesh;
    const uv = arrays.uv || null, cornerUv = arrays.corner_uv || null;
    view.setMesh({ positions: arrays.positions, triangles: arrays.triangles, uv, cornerUv,
      colours: arrays.colours || null, texture: image, centre: meta.centre, radius: meta.radius });
    const uvmap = uv || cornerUv ? new UvMap({ positions: arrays.positions, triangles: arrays.triangles,
      uv, cornerUv, width: scan.width, height: scan.height }) : null;
    Object.assign(state, {
      scan, image, points: scan.points ? scan.points.map((p) => p.slice()) : null,
      saved: scan.points ? scan.points.map((p) => p.slice()) : null,
      undo: [], selected: -1, uvmap, mapped: null,
    });
    surface.dataset.scan = id;
    canvas.dataset.scan = id;
    const reasons = state.scans[index].reasons;
    if (scan.problem) say(scan.problem, "error");
    else if (reasons.length) say(`${id}: ${reasons.join("; ")}`, "info");
    else say("", "info");
    draw();
    updateButtons();
  } catch (error) {
    if (ticket !== state.opening) return;
    Object.assign(state, { scan: null, image: null, points: null, saved: null, undo: [], uvmap: null, mapped: null });
    canvas.width = 0;
    canvas.height = 0;
    view.mesh = null;
    view.setLandmarks(null);
    surface.dataset.scan = "";
    updateButtons();
    fail(error);
  } finally {
    if (ticket === state.opening) state.loaded = index; // the scan now shown (or its error)
  }
}

function markCurrent() {
  document.querySelectorAll("#scan-list li").forEach((li, i) => {
    li.classList.toggle("current", i === state.index);
    if (i === state.index) li.scrollIntoView({ block: "nearest" });
  });
}

function listScans() {
  const list = document.getElementById("scan-list");
  list.replaceChildren(...state.scans.map((scan, i) => {
    const li = element("li", { onclick: () => openScan(i), "data-id": scan.id });
    li.append(element("span", { class: "badge", text: scan.manual ? "✔ by hand" : (scan.has_pts ? "" : "no .pts") }));
    li.append(element("span", { text: scan.id }));
    for (const reason of scan.reasons) li.append(element("span", { class: "reason", text: reason }));
    return li;
  }));
  markCurrent();
}

function move(i, to, record = true) {
  if (record) state.undo.push({ index: i, from: state.points[i].slice() });
  state.points[i] = to;
  draw();
  updateButtons();
}

function undo() {
  const step = state.undo.pop();
  if (!step) return;
  state.points[step.index] = step.from;
  state.selected = step.index;
  draw();
  updateButtons();
}

async function save() {
  if (!state.scan || !state.points) return;
  try {
    const answer = await api("/api/scan/save", { id: state.scan.id, points: state.points });
    state.saved = state.points.map((p) => p.slice());
    state.scan.manual = true;
    state.scans[state.index].manual = true;
    state.scans[state.index].has_pts = true;
    listScans();
    updateButtons();
    say(`saved ${answer.written.join(", ")}${answer.note ? ` (${answer.note})` : ""}`, "ok");
    document.getElementById("status").dataset.saved = String(Number(document.getElementById("status").dataset.saved || 0) + 1);
  } catch (error) {
    fail(error);
  }
}

// -- pointer: pick the nearest point, drag it by the pointer's displacement / scale
canvas.addEventListener("pointerdown", (event) => {
  if (!state.points) return;
  const rect = canvas.getBoundingClientRect();
  const mx = event.clientX - rect.left;
  const my = event.clientY - rect.top;
  let best = -1;
  let bestDistance = PICK_RADIUS;
  state.points.forEach((p, i) => {
    const [x, y] = toDisplay(p);
    const d = Math.hypot(x - mx, y - my);
    if (d < bestDistance) { best = i; bestDistance = d; }
  });
  if (best < 0) return;
  state.selected = best;
  state.drag = { index: best, x: event.clientX, y: event.clientY, from: state.points[best].slice(), moved: false };
  canvas.setPointerCapture(event.pointerId);
  draw();
  event.preventDefault();
});
canvas.addEventListener("pointermove", (event) => {
  const drag = state.drag;
  if (!drag) return;
  const dx = (event.clientX - drag.x) / state.scale;
  const dy = (event.clientY - drag.y) / state.scale;
  const x = Math.max(-0.5, Math.min(state.scan.width - 0.5, drag.from[0] + dx));
  const y = Math.max(-0.5, Math.min(state.scan.height - 0.5, drag.from[1] + dy));
  drag.moved = drag.moved || dx !== 0 || dy !== 0;
  state.points[drag.index] = [x, y];
  draw();
});
function endDrag() {
  const drag = state.drag;
  state.drag = null;
  if (!drag || !drag.moved) return;
  state.undo.push({ index: drag.index, from: drag.from });
  updateButtons();
}
canvas.addEventListener("pointerup", endDrag);
canvas.addEventListener("pointercancel", endDrag);

// -- keys
document.addEventListener("keydown", (event) => {
  if (event.target.closest && event.target.closest("input, select, textarea")) return;
  const ctrl = event.ctrlKey || event.metaKey;
  const n = state.points ? state.points.length : 0;
  if ((ctrl && event.key === "z") || (!ctrl && event.key === "u")) { undo(); event.preventDefault(); return; }
  if (event.key === "s") { save(); event.preventDefault(); return; }
  if (ctrl) return;
  if (event.key === "]" || event.key === "PageDown") { openScan(state.index + 1); event.preventDefault(); return; }
  if (event.key === "[" || event.key === "PageUp") { openScan(state.index - 1); event.preventDefault(); return; }
  if (!n) return;
  if (event.key === "n" || (event.key === "Tab" && !event.shiftKey)) {
    state.selected = (state.selected + 1) % n; draw(); event.preventDefault(); return;
  }
  if (event.key === "p" || (event.key === "Tab" && event.shiftKey)) {
    state.selected = (state.selected - 1 + n) % n; draw(); event.preventDefault(); return;
  }
  const steps = { ArrowLeft: [-1, 0], ArrowRight: [1, 0], ArrowUp: [0, -1], ArrowDown: [0, 1] };
  if (event.key in steps && state.selected >= 0) {
    const k = event.shiftKey ? 10 : 1;
    const [x, y] = state.points[state.selected];
    const [dx, dy] = steps[event.key];
    move(state.selected, [
      Math.max(-0.5, Math.min(state.scan.width - 0.5, x + k * dx)),
      Math.max(-0.5, Math.min(state.scan.height - 0.5, y + k * dy)),
    ]);
    event.preventDefault();
  }
});

document.getElementById("prev-scan").onclick = () => openScan(state.index - 1);
document.getElementById("next-scan").onclick = () => openScan(state.index + 1);
document.getElementById("undo").onclick = undo;
document.getElementById("save").onclick = save;
document.getElementById("zoom").onchange = draw;
document.getElementById("scan-wire").onchange = options3d;
document.getElementById("scan-landmarks").onchange = options3d;
options3d();
window.addEventListener("resize", draw);
window.addEventListener("beforeunload", (event) => { if (dirty()) event.preventDefault(); });

async function start() {
  try {
    const answer = await api("/api/scans");
    state.scans = answer.scans;
    document.getElementById("qa-source").textContent = `(${answer.scans.length}; ${answer.qa_source})`;
    listScans();
    if (!state.scans.length) { say("no scans in this folder", "error"); return; }
    const wanted = new URLSearchParams(location.search).get("scan");
    const first = Math.max(0, state.scans.findIndex((s) => s.id === wanted));
    await openScan(first);
  } catch (error) {
    fail(error);
  }
}

// for tests and debugging: where point i is drawn, in page coordinates
window.review = {
  state,
  view,
  /** Where point i is drawn in the 3D view, page coordinates (null off the surface). */
  surfacePosition(i) {
    const p = state.mapped && state.mapped.subarray(3 * i, 3 * i + 3);
    return p && Number.isFinite(p[0]) ? view.project(p).slice(0, 2) : null;
  },
  pagePosition(i) {
    const rect = canvas.getBoundingClientRect();
    const [x, y] = toDisplay(state.points[i]);
    return [rect.left + x, rect.top + y];
  },
};
start();
