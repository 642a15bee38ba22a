// Mesh viewer: any mesh under the served folder, rendered by the server's rasteriser.
import { api, say, fail, Latest, Orbit, checked, element } from "/static/common.js";

const list = document.getElementById("mesh-list");
const view = document.getElementById("mesh-view");
let renders = 0;

const render = new Latest(async () => {
  if (!list.value) return;
  let answer;
  try {
    answer = await api("/api/mesh/render", {
      path: list.value, ...orbit.camera, size: 640,
      textured: checked("textured"), wireframe: checked("wireframe"), landmarks: checked("landmarks"),
    });
  } catch (error) {
    view.removeAttribute("src"); // not the previous mesh's picture under this one's name
    document.getElementById("mesh-info").textContent = "";
    throw error;
  }
  view.src = answer.image;
  view.dataset.renders = String(++renders);
  const surface = answer.textured ? "textured" : answer.colours ? "vertex colours" : "no colour";
  const marks = answer.landmarks ? `${answer.landmarks} landmarks (${answer.landmarks_source})` : "no landmarks";
  document.getElementById("mesh-info").textContent =
    `${answer.n_points} vertices, ${answer.n_triangles} triangles, ${surface}, ${marks}`;
  say("", "info");
});
const orbit = new Orbit(view, () => render.request());

for (const id of ["textured", "wireframe", "landmarks"]) {
  document.getElementById(id).onchange = () => render.request();
}
document.getElementById("home-view").onclick = () => orbit.reset();
list.onchange = () => {
  history.replaceState(null, "", `?path=${encodeURIComponent(list.value)}`);
  say(`loading ${list.value} …`, "info");
  render.request();
};

async function start() {
  try {
    const answer = await api("/api/meshes");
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
    render.request();
  } catch (error) {
    fail(error);
  }
}
start();
