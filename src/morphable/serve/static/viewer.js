// Mesh viewer: any mesh under the served folder, sent once as typed arrays and drawn
// with WebGL2 (gl.js): turning, panning and zooming cost no traffic.
import { say, fail, checked, element, readArrays, loadImage, takeEarly } from "/static/common.js";
import { MeshView } from "/static/gl.js";

const list = document.getElementById("mesh-list");
const canvas = document.getElementById("mesh-view");
const wanted = new URLSearchParams(location.search).get("path");

/** The requests of one mesh, geometry and texture at once (both in flight together). */
function fetchMesh(path) {
  const query = `path=${encodeURIComponent(path)}`;
  const made = takeEarly(path); // by early.js, before this module loaded
  const texture = (made ? made.texture : loadImage(`/api/mesh/texture?${query}`)).catch(() => null);
  const data = readArrays(`/api/mesh/data?${query}`, made && made.data);
  data.catch(() => {}); // reported by openMesh
  return { path, texture, data };
}
// the page's mesh is asked for before the WebGL context and its shaders are made
let early = wanted ? fetchMesh(wanted) : null;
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
    // the mesh is drawn as soon as its geometry is here, the texture when it has decoded
    const { texture, data } = early && early.path === path ? early : fetchMesh(path);
    early = null;
    const { arrays, meta } = await data;
    if (ticket !== opening) return;
    view.setMesh({
      positions: arrays.positions, triangles: arrays.triangles, uv: arrays.uv || null,
      cornerUv: arrays.corner_uv || null, colours: arrays.colours || null,
      centre: meta.centre, radius: meta.radius,
    });
    if (meta.textured) {
      texture.then((image) => {
        if (ticket !== opening || !image) return;
        view.setTexture(image);
        canvas.dataset.textured = path;
      });
    }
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
    if (wanted) { // draw it while the list is being made
      list.replaceChildren(element("option", { value: wanted, text: wanted }));
      list.value = wanted;
      openMesh();
    }
    const answer = await (await fetch("/api/meshes")).json();
    const groups = {};
    for (const mesh of answer.meshes) (groups[mesh.kind] ||= []).push(mesh.path);
    list.replaceChildren(...Object.entries(groups).map(([kind, paths]) =>
      element("optgroup", { label: kind }, ...paths.map((p) => element("option", { value: p, text: p })))));
    if (!answer.meshes.length && !wanted) { say("no mesh files in this folder", "error"); return; }
    if (wanted) {
      list.value = wanted;
      if (list.value !== wanted) {
        // not in the list (perhaps no such file): keep it, the server says what is wrong
        list.append(element("option", { value: wanted, text: wanted }));
        list.value = wanted;
      }
      return;
    }
    list.value = answer.meshes[0].path;
    await openMesh();
  } catch (error) {
    fail(error);
  }
}
window.viewer = { view };
start();
