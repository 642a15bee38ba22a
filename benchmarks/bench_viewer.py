"""Benchmark: the serve pages' WebGL2 views against the server-rendered PNG views they replace.

One run, one headless Chromium (Debian's ``chromium`` through Playwright, as
``tests/serve/test_serve_browser.py`` launches it; it draws WebGL in software,
SwiftShader), one ``morphable serve`` server on 127.0.0.1, two paths side by side:

webgl
    Today's pages: the mesh (or the model's mean and float32 basis) is fetched once as
    typed arrays, then every orbit step turns the camera (``MeshView.orbit``, what a drag
    calls) and every slider step fires the slider's own ``input`` handler (the explorer
    morphs the face in the page); the frame is drawn in the next animation frame.
server
    The former pages' path, still served: every step POSTs ``/api/mesh/render`` (orbit)
    or ``/api/model/face`` (slider) and shows the PNG answer in an ``<img>``, as the
    old pages did (one request at a time).

Both run as a loop in the same page, one step after the other, each step ending when
its frame is on screen: for WebGL after the draw and a 1-pixel ``readPixels`` (which
waits for SwiftShader to finish the frame) and the next animation frame; for the server
path when the PNG has decoded and the next animation frame has come. Frame time is the
loop's time over its frame counter; bytes per step are the request and answer bodies of
every request the page made during the loop (Playwright's ``request.sizes()``).

Scenes: a synthetic textured scan of about 50k vertices (the scanner at 704 x 880
pixels, step 2) orbited in the mesh viewer at 640 x 640, and a 25k-vertex model with 20
shape and 20 colour components (built from 41 smooth random faces on a grid) whose first
shape slider is dragged in the explorer at 520 x 520.

First paint: from the page's navigation start to the moment the renderer had finished
the page's first frame with the mesh (a fence after the mesh's first draw call, polled
every 2 ms: :data:`FIRST_DRAW_FENCE`; the time the page made those draw calls is printed
beside it). The viewer draws the geometry first and the texture when it has decoded (the
time to the textured frame, as the page saw it, is printed too), the explorer the mean
face first and the basis when it is here.
Cold: the first visit to a server that has just started, a
``python -m morphable serve`` process of its own (so nothing the request path imports,
compiles or reads is there before) that has answered one request (``/api/info``, which
reads no mesh or model), and the browser's first visit to that page. Warm: the median
of 3 more visits to the same server (its caches hold the file's answers). Beside it,
the server path's first frame, cold, on another fresh server process (one render
request and its decode, the page's own load not counted). Each of the four cold
figures has its own server process.

Targets (issue 20): 0 bytes per step after the first load (server path: about 250 KB);
frame time no slower than the server path; first paint at most 1.5 s.

Run: ``.venv/bin/python benchmarks/bench_viewer.py [--steps 40] [--data DIR]``
(``--data`` keeps the generated scan and model between runs.)
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
import urllib.request
from contextlib import contextmanager
from pathlib import Path

import numpy as np

SCAN_ID = "scans/F001/Neutral/000"
MODEL = "models/model.h5"
ORBIT_STEP = 3.0  # degrees of yaw per orbit step
SLIDER_STEP = 0.1  # sigma per slider step
FIRST_PAINT_TARGET_MS = 1500.0
ARGS = ["--no-sandbox", "--disable-dev-shm-usage", "--disable-gpu"]  # as the browser tests


def make_scan(root: Path) -> Path:
    """A ~50k-vertex textured synthetic scan (BU-4DFE layout) under ``root/scans``."""
    from morphable.synth import synthesise_dataset
    from morphable.synth.scanner import ScannerConfig

    path = root / f"{SCAN_ID}.obj"
    if not path.is_file():
        scanner = ScannerConfig(width=704, height=880, focal=1430.0)
        synthesise_dataset(root / "scans", subjects=1, emotions=("neutral",), seed=1,
                           workers=1, scanner=scanner)  # fmt: skip
    return path


def make_model(root: Path, *, side: int = 158, n_faces: int = 41, k: int = 20) -> Path:
    """A model of ``side**2`` vertices (a face-sized bumpy grid), ``k`` + ``k`` components."""
    from morphable.model.h5 import write_model_h5
    from morphable.model.model import build_model

    path = root / MODEL
    if path.is_file():
        return path
    rng = np.random.default_rng(20)
    u, v = np.meshgrid(np.linspace(-1, 1, side), np.linspace(-1, 1, side), indexing="xy")
    z = 40 * np.exp(-(u**2 + v**2) * 1.5) + 25 * np.exp(-(u**2 * 30 + (v + 0.1) ** 2 * 6))
    mean = np.stack([75 * u, 95 * -v, z], axis=-1).reshape(-1, 3)
    idx = np.arange(side * side).reshape(side, side)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, :-1], idx[1:, 1:]
    triangles = np.concatenate([np.stack([a, c, b], -1).reshape(-1, 3),
                                np.stack([b, c, d], -1).reshape(-1, 3)])  # fmt: skip
    uv = np.stack([u.ravel(), v.ravel()], axis=1)
    modes = [np.cos(np.pi * (i * uv[:, 0] + j * uv[:, 1]) / 2) for i in range(4) for j in range(4)]
    basis = np.stack(modes, axis=1)  # (N, 16) smooth fields
    shapes, colours = [], []
    for _ in range(n_faces):
        w = rng.normal(size=(basis.shape[1], 3)) * np.array([4.0, 4.0, 6.0])
        shapes.append(mean + basis @ w / np.sqrt(basis.shape[1]))
        tint = np.array([0.75, 0.55, 0.45]) + basis @ rng.normal(size=(basis.shape[1], 3)) * 0.02
        colours.append(np.clip(tint, 0, 1))
    model = build_model(np.stack(shapes), np.stack(colours), triangles, tangent=False,
                        n_components=k)  # fmt: skip
    write_model_h5(path, model, build_time="2026-01-01T00:00:00+00:00")
    return path


# In-page loops: each resolves to {ms, frames} after `steps` steps.
WEBGL_ORBIT = """async ([steps, step]) => {
  const view = viewer.view, gl = view.gl, pixel = new Uint8Array(4);
  const frame = () => new Promise((r) => requestAnimationFrame(r));
  await frame();
  const start = performance.now(), first = view.frames;
  for (let i = 0; i < steps; i++) {
    view.orbit(step, 0, view.camera.target);
    view.draw();
    gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, pixel);  // the frame is done
    await frame();
  }
  return { ms: performance.now() - start, frames: view.frames - first };
}"""
WEBGL_SLIDER = """async ([steps, step]) => {
  const view = explorer.view, gl = view.gl, pixel = new Uint8Array(4);
  const input = document.getElementById("shape-0");
  const frame = () => new Promise((r) => requestAnimationFrame(r));
  await frame();
  const start = performance.now(), first = view.frames;
  for (let i = 0; i < steps; i++) {
    input.value = String(-3 + ((i * step) % 6));
    input.dispatchEvent(new Event("input"));  // the slider's own handler: morph next frame
    await frame();  // morphed and drawn in this animation frame
    gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, pixel);
  }
  return { ms: performance.now() - start, frames: view.frames - first };
}"""
SERVER_LOOP = """async ([steps, route, body, key, step, size]) => {
  const img = document.createElement("img");
  img.width = size; img.height = size;
  document.body.append(img);
  const frame = () => new Promise((r) => requestAnimationFrame(r));
  const start = performance.now();
  let frames = 0;
  for (let i = 0; i < steps; i++) {
    const request = { ...body, size };
    if (key === "yaw") request.yaw = (i + 1) * step;
    else request.shape = [-3 + ((i * step) % 6)];
    const answer = await (await fetch(route, { method: "POST",
      headers: { "Content-Type": "application/json" }, body: JSON.stringify(request) })).json();
    img.src = answer.image;
    await img.decode();
    await frame();
    frames += 1;
  }
  img.remove();
  return { ms: performance.now() - start, frames };
}"""


class Bytes:
    """Request and answer body bytes of the page's requests while ``active``."""

    def __init__(self, page):
        self.active = False
        self.requests = 0
        self.bytes = 0
        page.on("requestfinished", self._finished)

    def _finished(self, request) -> None:
        if not self.active:
            return
        sizes = request.sizes()
        self.requests += 1
        self.bytes += sizes["requestBodySize"] + sizes["responseBodySize"]

    def measure(self, run):
        self.active, self.requests, self.bytes = True, 0, 0
        result = run()
        time.sleep(0.3)  # let the last requestfinished events arrive
        self.active = False
        return result, self.bytes, self.requests


@contextmanager
def fresh_server(root: Path):
    """A ``morphable serve root --port 0`` process that has answered ``/api/info``: its URL.

    Started from this interpreter with this environment (``PYTHONPATH`` included), so it
    runs the ``morphable`` that this script imports; stopped on leaving.
    """
    process = subprocess.Popen(
        [sys.executable, "-m", "morphable", "serve", str(root), "--port", "0"],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
    )  # fmt: skip
    try:
        line = process.stdout.readline()  # "serving ROOT at http://127.0.0.1:PORT/ ..."
        url = next((w.rstrip("/") for w in line.split() if w.startswith("http://")), None)
        if url is None:
            raise SystemExit(f"morphable serve did not start: {line!r}")
        with urllib.request.urlopen(f"{url}/api/info", timeout=60) as answer:
            answer.read()
        yield url
    finally:
        process.terminate()
        process.wait(timeout=30)


#: Run in every page before its own scripts: the page's first draw call of 1000 or more
#: vertices (the mesh's surface; a tiny draw of anything else would not count) is
#: followed by a fence, polled every 2 ms, so that ``window.__firstDrawDone`` is the time
#: the renderer had finished that frame, not only when the page had asked for it.
FIRST_DRAW_FENCE = """(() => {
  const proto = WebGL2RenderingContext.prototype;
  for (const name of ["drawElements", "drawArrays"]) {
    const original = proto[name];
    proto[name] = function (...args) {
      const result = original.apply(this, args);
      const count = name === "drawElements" ? args[1] : args[2];
      if (window.__firstDrawAsked === undefined && count >= 1000) {
        window.__firstDrawAsked = performance.now();
        const gl = this, sync = gl.fenceSync(gl.SYNC_GPU_COMMANDS_COMPLETE, 0);
        gl.flush();
        const poll = () => gl.getSyncParameter(sync, gl.SYNC_STATUS) === gl.SIGNALED
          ? (window.__firstDrawDone = performance.now()) : setTimeout(poll, 2);
        setTimeout(poll, 0);
      }
      return result;
    };
  }
})()"""


def first_paint(page, url: str, ready: str, view: str) -> tuple[float, float]:
    """ms from navigation start to the first frame with the mesh: (drawn, asked for).

    Drawn: the renderer had finished the frame (:data:`FIRST_DRAW_FENCE`). Asked for: the
    page's ``view.firstMeshFrame``, when its draw calls were made.
    """
    page.goto(url)
    page.wait_for_function(ready, timeout=120_000)
    page.wait_for_function(f"() => {view}.view.firstMeshFrame !== undefined", timeout=120_000)
    page.wait_for_function("() => window.__firstDrawDone !== undefined", timeout=120_000)
    asked = float(page.evaluate(f"{view}.view.firstMeshFrame"))
    return float(page.evaluate("window.__firstDrawDone")), asked


def median(pairs: list[tuple[float, float]]) -> tuple[float, float]:
    """The median of each member of (drawn, asked for) pairs."""
    return statistics.median(p[0] for p in pairs), statistics.median(p[1] for p in pairs)


TEXTURED = """() => new Promise((resolve) => {
  const wait = () => viewer.view.hasTexture ? resolve(performance.now()) : setTimeout(wait, 5);
  wait();
})"""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=40, help="orbit / slider steps per path")
    parser.add_argument("--data", type=Path, help="folder for the scan and model (kept)")
    args = parser.parse_args()

    from playwright.sync_api import sync_playwright

    from morphable.io import read_mesh

    executable = shutil.which("chromium") or shutil.which("chromium-browser")
    if executable is None:
        raise SystemExit("chromium is not installed (apt-get install chromium)")
    root = args.data or Path(tempfile.mkdtemp(prefix="bench-viewer-"))
    root.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    scan = make_scan(root)
    make_model(root)
    mesh = read_mesh(scan)
    print(f"data in {root} ({time.perf_counter() - t0:.0f} s): scan {mesh.n_points} vertices, "
          f"{mesh.n_triangles} triangles, texture {mesh.texture.shape[1]}x"
          f"{mesh.texture.shape[0]}; model {MODEL}")  # fmt: skip

    rows = {}
    with sync_playwright() as playwright, fresh_server(root) as url, \
            fresh_server(root) as explorer_url, fresh_server(root) as render_url, \
            fresh_server(root) as face_url:  # fmt: skip
        browser = playwright.chromium.launch(executable_path=executable, headless=True,
                                             args=ARGS)  # fmt: skip
        page = browser.new_page(viewport={"width": 1400, "height": 900})
        page.set_default_timeout(300_000)
        page.add_init_script(FIRST_DRAW_FENCE)
        bytes_ = Bytes(page)
        renderer = page.evaluate("""() => { const gl = document.createElement('canvas')
            .getContext('webgl2'); const d = gl.getExtension('WEBGL_debug_renderer_info');
            return d ? gl.getParameter(d.UNMASKED_RENDERER_WEBGL) : '?'; }""")
        print(f"chromium {browser.version}, WebGL2 renderer: {renderer}")

        page.goto(f"{render_url}/")  # the old path's first frames, on fresh servers
        body = {"path": f"{SCAN_ID}.obj", "textured": True, "landmarks": True}
        sv_cold = page.evaluate(SERVER_LOOP, [1, "/api/mesh/render", body, "yaw", 0, 640])
        page.goto(f"{face_url}/")
        body = {"path": MODEL, "textured": True}
        sv_cold_model = page.evaluate(SERVER_LOOP, [1, "/api/model/face", body, "shape", 0,
                                                    520])  # fmt: skip

        viewer = f"{url}/viewer?path={SCAN_ID}.obj"
        ready = "() => document.querySelector('#mesh-view').dataset.loaded"
        cold = first_paint(page, viewer, ready, "viewer")
        warm, textured = [], []
        for _ in range(3):
            warm.append(first_paint(page, viewer, ready, "viewer"))
            textured.append(float(page.evaluate(TEXTURED)))
        rows["first paint, viewer (50k scan)"] = (cold, median(warm), sv_cold["ms"])
        textured_ms = statistics.median(textured)
        (gl_orbit, gl_bytes, gl_requests) = bytes_.measure(
            lambda: page.evaluate(WEBGL_ORBIT, [args.steps, ORBIT_STEP]))
        body = {"path": f"{SCAN_ID}.obj", "textured": True, "landmarks": True}
        page.evaluate(SERVER_LOOP, [2, "/api/mesh/render", body, "yaw", ORBIT_STEP, 640])
        (sv_orbit, sv_bytes, sv_requests) = bytes_.measure(lambda: page.evaluate(
            SERVER_LOOP, [args.steps, "/api/mesh/render", body, "yaw", ORBIT_STEP, 640]))
        rows["orbit"] = (gl_orbit, gl_bytes, gl_requests, sv_orbit, sv_bytes, sv_requests)

        url = explorer_url
        explorer = f"{url}/explorer?path={MODEL}"
        ready = "() => window.explorer && explorer.state.renders >= 1"
        cold = first_paint(page, explorer, ready, "explorer")
        warm = [first_paint(page, explorer, ready, "explorer") for _ in range(3)]
        rows["first paint, explorer (25k, 20+20)"] = (cold, median(warm),
                                                      sv_cold_model["ms"])  # fmt: skip
        info = page.evaluate("explorer.state.model.meta")
        (gl_slider, gl_bytes, gl_requests) = bytes_.measure(
            lambda: page.evaluate(WEBGL_SLIDER, [args.steps, SLIDER_STEP]))
        body = {"path": MODEL, "textured": True}
        page.evaluate(SERVER_LOOP, [2, "/api/model/face", body, "shape", SLIDER_STEP, 520])
        (sv_slider, sv_bytes, sv_requests) = bytes_.measure(lambda: page.evaluate(
            SERVER_LOOP, [args.steps, "/api/model/face", body, "shape", SLIDER_STEP, 520]))
        rows["slider"] = (gl_slider, gl_bytes, gl_requests, sv_slider, sv_bytes, sv_requests)
        browser.close()

    print(f"model: {info['n_points']} vertices, {info['shape_components']} shape + "
          f"{info['colour_components']} colour components sent")
    load = ", ".join(f"{v:.1f}" for v in os.getloadavg())
    print(f"\n{args.steps} steps per path; frame = one step on screen; load average {load} "
          f"on {os.cpu_count()} cores")  # fmt: skip
    print(f"{'':34}{'webgl':>12}{'server':>12}{'server/webgl':>14}")
    verdicts = []
    for name, label in (("orbit", f"orbit 50k scan, {ORBIT_STEP:g} deg/step"),
                        ("slider", "explorer slider, 25k 20+20")):  # fmt: skip
        gl, gl_b, gl_n, sv, sv_b, sv_n = rows[name]
        gl_ms, sv_ms = gl["ms"] / gl["frames"], sv["ms"] / sv["frames"]
        print(label)
        print(f"{'  frame time, ms':34}{gl_ms:12.1f}{sv_ms:12.1f}{sv_ms / gl_ms:14.2f}")
        print(f"{'  frames per second':34}{1000 / gl_ms:12.1f}{1000 / sv_ms:12.1f}")
        print(f"{'  bytes per step':34}{gl_b / args.steps:12.0f}{sv_b / args.steps:12.0f}")
        print(f"{'  requests per step':34}{gl_n / args.steps:12.2f}{sv_n / args.steps:12.2f}")
        verdicts.append((f"{name}: 0 bytes per step", gl_b == 0))
        verdicts.append((f"{name}: frame time no slower than the server path", gl_ms <= sv_ms))
    paints = [(k, v) for k, v in rows.items() if k.startswith("first")]
    for name, (cold_pair, warm_pair, sv_cold_ms) in paints:
        (cold, cold_asked), (warm, warm_asked) = cold_pair, warm_pair
        print(f"{name}: webgl cold {cold:.0f} ms, warm {warm:.0f} ms (median of 3), frame "
              f"drawn (its draw calls made at {cold_asked:.0f} / {warm_asked:.0f} ms); "
              f"server path's first frame cold {sv_cold_ms:.0f} ms")  # fmt: skip
        verdicts.append((f"{name} <= {FIRST_PAINT_TARGET_MS:.0f} ms (warm server)",
                         warm <= FIRST_PAINT_TARGET_MS))  # fmt: skip
        verdicts.append((f"{name} <= {FIRST_PAINT_TARGET_MS:.0f} ms (cold server)",
                         cold <= FIRST_PAINT_TARGET_MS))  # fmt: skip
    print(f"viewer, textured frame (warm): {textured_ms:.0f} ms from navigation start")
    print()
    for text, ok in verdicts:
        print(f"{'met   ' if ok else 'MISSED'} {text}")


if __name__ == "__main__":
    main()
