// Mesh viewer: any mesh under the served folder, sent once as typed arrays and drawn
// with WebGL2 (gl.js): turning, panning and zooming cost no traffic.
import { say, fail, checked, element, readArrays, loadImage } from "/static/common.js";
import { MeshView } from "/static/gl.js";

const list = document.getElementById("mesh-list");
const canvas = document.getElementById("mesh-view");
const view = new MeshView(canvas);
let opening = 0;

function options() {
  view.options = { textured: checked("textured"), wireframe: checked("wireframe"), landmarks: checked("landmarks") };
  view.requestDraw();
}

async function openMesh() {
  const path = list.value;
  if (!path) return;
  const ticket = ++opening;
  say(`loading ${path} …`, "info");
  canvas.dataset.loaded = "";
  try {
    const query = `path=${encodeURIComponent(path)}`;
    const { arrays, meta } = await readArrays(`/api/mesh/data?${query}`);
    const texture = meta.textured ? await loadImage(`/api/mesh/texture?${query}`) : null;
    if (ticket !== opening) return;
    view.setMesh({
      positions: arrays.positions, triangles: arrays.triangles, uv: arrays.uv || null,
      cornerUv: arrays.corner_uv || null, colours: arrays.colours || null, texture,
      centre: meta.centre, radius: meta.radius,
    });
    view.setLandmarks(arrays.landmarks || null, arrays.landmark_colours || null);
    options();
    const surface = meta.textured ? "textured" : meta.colours ? "vertex colours" : "no colour";
    const n = arrays.landmarks ? arrays.landmarks.length / 3 : 0;
    const marks = n ? `${n} landmarks (${meta.landmarks_source})` : "no landmarks";
    document.getElementById("mesh-info").textContent =
      `${meta.n_points} vertices, ${meta.n_triangles} triangles, ${surface}, ${marks}`;
    canvas.dataset.loaded = path;
    say("", "info");
  } catch (error) {
    if (ticket !== opening) return;
    view.mesh = null; // not the previous mesh under this one's name
    view.requestDraw();
    document.getElementById("mesh-info").textContent = "";
    fail(error);
  }
}

for (const id of ["textured", "wireframe", "landmarks"]) document.getElementById(id).onchange = options;
document.getElementById("home-view").onclick = () => view.reset();
list.onchange = () => {
  history.replaceState(null, "", `?path=${encodeURIComponent(list.value)}`);
  openMesh();
};

async function start() {
  try {
    const answer = await (await fetch("/api/meshes")).json();
    const groups = {};
    for (const mesh of answer.meshes) (groups[mesh.kind] ||= []).push(mesh.path);
    list.replaceChildren(...Object.entries(groups).map(([kind, paths]) =>
      element("optgroup", { label: kind }, ...paths.map((p) => element("option", { value: p, text: p })))));
    if (!answer.meshes.length) { say("no mesh files in this folder", "error"); return; }
    const wanted = new URLSearchParams(location.search).get("path");
    list.value = wanted || answer.meshes[0].path;
    if (wanted && list.value !== wanted) {
      // not in the list (perhaps no such file): ask anyway, the server says what is wrong
      list.append(element("option", { value: wanted, text: wanted }));
      list.value = wanted;
    }
    await openMesh();
  } catch (error) {
    fail(error);
  }
}
window.viewer = { view };
start();
