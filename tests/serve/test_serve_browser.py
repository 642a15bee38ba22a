"""End-to-end tests of the ``morphable serve`` pages in headless Chromium (Playwright).

They drive the system's ``chromium`` (Debian's package) through the ``playwright``
package, without a browser download. Without either they skip, unless
``MORPHABLE_REQUIRE_BROWSER=1`` (as ``.ci/run`` sets), where they fail. Screenshots are
kept in ``test-output/`` at the repository root. The 3D views are WebGL2 (Chromium draws
them in software, SwiftShader); their pixels are read back from the page
(``MeshView.snapshot``), and what the page asks the server for is counted.
"""

from __future__ import annotations

import base64
import re

import numpy as np
import pytest
from serve_helpers import SCREENSHOTS, call, require_browser

from morphable.io.landmarks import read_landmarks
from morphable.landmarks.run import is_manual, read_mesh_landmarks

SCAN = "scans/F001/Happy/000"
#: A 112-point set's nose tip (iBUG 30).
POINT = 30
#: The drag, in page (CSS) pixels.
DRAG = (37, -22)
TIMEOUT_MS = 60_000


@pytest.fixture(scope="module")
def browser():
    executable = require_browser()
    from playwright.sync_api import sync_playwright

    with sync_playwright() as playwright:
        chromium = playwright.chromium.launch(
            executable_path=executable,
            headless=True,
            args=["--no-sandbox", "--disable-dev-shm-usage", "--disable-gpu"],
        )
        yield chromium
        chromium.close()


@pytest.fixture
def page(browser):
    context = browser.new_context(viewport={"width": 1400, "height": 900}, device_scale_factor=1)
    page = context.new_page()
    page.set_default_timeout(TIMEOUT_MS)
    errors = []
    page.on("pageerror", lambda error: errors.append(str(error)))
    yield page
    context.close()
    assert not errors, errors


def shot(page, name: str) -> None:
    SCREENSHOTS.mkdir(exist_ok=True)
    page.screenshot(path=str(SCREENSHOTS / f"serve-{name}.png"))


def pixels(page, view: str) -> np.ndarray:
    """(h, w, 3) float RGB drawn by a page's WebGL view (``window.<view>.view``), top row first."""
    shot_ = page.evaluate(f"{view}.view.snapshot()")
    rgba = np.frombuffer(base64.b64decode(shot_["data"]), np.uint8)
    return rgba.reshape(shot_["height"], shot_["width"], 4)[::-1, :, :3].astype(float)


def wait_frames(page, selector: str, at_least: int) -> None:
    page.wait_for_function(
        "([s, n]) => Number(document.querySelector(s).dataset.frames || 0) >= n",
        arg=[selector, at_least],
    )


def frames(page, selector: str) -> int:
    return int(page.get_attribute(selector, "data-frames") or 0)


class Traffic:
    """Requests a page sends, and the bytes of their answers, from a chosen moment on."""

    def __init__(self, page):
        self.requests: list[str] = []
        page.on("request", lambda request: self.requests.append(request.url))

    def reset(self) -> None:
        self.requests.clear()


def open_review(page, url: str) -> None:
    page.goto(f"{url}/review?scan={SCAN}")
    page.wait_for_function(
        "(id) => window.review && review.state.mapped && review.state.scan.id === id", arg=SCAN
    )  # the scan shown, loaded, its points on the surface
    wait_frames(page, "#scan-view", 1)


def in_view(page, at) -> tuple[float, float]:
    """Page position ``at`` relative to the 3D view's corner (the page layout may shift)."""
    box = page.locator("#scan-view").bounding_box()
    return at[0] - box["x"], at[1] - box["y"]


def drop_error_px(page, root, point: int, at: tuple[float, float]) -> float:
    """Distance (px) from ``at`` (:func:`in_view`) to where the saved point lies on the surface.

    The saved texture pixel is mapped onto the scan by the server's own mapping
    (``texture_to_mesh``, as ``morphable landmark`` does) and projected with the page's
    camera: a pick on the surface must land the landmark under the pointer.
    """
    from morphable.serve.folder import ServedFolder, texture_to_mesh

    folder = ServedFolder(root)
    scan = folder.find_dataset()[SCAN]
    saved = read_landmarks(root / f"{SCAN}.pts").points
    on_mesh = texture_to_mesh(folder.load_scan_mesh(scan), saved)[point]
    assert np.isfinite(on_mesh).all()
    x, y, _ = page.evaluate("(p) => review.view.project(p)", on_mesh.tolist())
    x, y = in_view(page, (x, y))
    return float(np.hypot(x - at[0], y - at[1]))


def test_review_drag_nudge_undo_and_save(page, served_copy, server_for):
    url = server_for(served_copy)
    pts = served_copy / f"{SCAN}.pts"
    before = read_landmarks(pts).points
    open_review(page, url)
    scale = float(page.get_attribute("#texture", "data-scale"))
    assert scale > 0.5
    shot(page, "review-before")

    x, y = page.evaluate(f"review.pagePosition({POINT})")
    page.mouse.move(x, y)
    page.mouse.down()
    for k in range(1, 6):
        page.mouse.move(x + DRAG[0] * k / 5, y + DRAG[1] * k / 5)
    page.mouse.up()
    assert page.evaluate("review.state.selected") == POINT
    # keys: nudge the selected point 10 px right (Shift+arrow), 1 px down, undo the last
    page.keyboard.press("Shift+ArrowRight")
    page.keyboard.press("ArrowDown")
    page.keyboard.press("u")
    page.click("#save")
    page.wait_for_selector("#message.ok")
    assert "saved" in page.inner_text("#message")
    shot(page, "review-after-save")

    after = read_landmarks(pts).points
    expected = before.copy()
    expected[POINT] += np.array(DRAG) / scale + [10.0, 0.0]
    np.testing.assert_allclose(after[POINT], expected[POINT], atol=1e-6)
    others = np.arange(len(before)) != POINT
    np.testing.assert_allclose(after[others], before[others], atol=1e-9)
    assert is_manual(pts)
    assert "by hand" in page.inner_text(f"#scan-list li[data-id='{SCAN}']")


def test_review_3d_shows_the_server_s_mapping_of_the_texture_points(
    page, served_copy, server_for
):
    from morphable.geometry import Landmarks
    from morphable.io.landmarks import write_landmarks
    from morphable.landmarks.texture_to_mesh import STATUS_OFF_SURFACE, texture_to_mesh
    from morphable.serve.folder import ServedFolder

    folder = ServedFolder(served_copy)
    mesh = folder.load_scan_mesh(folder.find_dataset()[SCAN])
    # the page maps as the server does for correspondence: a point just off the textured
    # surface snaps onto it (3 px and 1.5 mm), one farther off is off it. Point 0 goes
    # half a pixel beyond a corner on the texture layout's right edge (a grazing rim:
    # 1-2 mm per pixel), point 1 40 px beyond.
    pts = served_copy / f"{SCAN}.pts"
    points = read_landmarks(pts).points.copy()
    h, w = mesh.texture.shape[:2]
    corner = mesh.corner_uv.reshape(-1, 2)
    corner_px = np.column_stack([corner[:, 0] * w - 0.5, (1 - corner[:, 1]) * h - 0.5])
    for edge_px in corner_px[np.argsort(-corner_px[:, 0])[:200:10]]:
        points[0] = edge_px + [0.5, 0.0]
        points[1] = edge_px + [40.0, 0.0]
        mapped = texture_to_mesh(mesh, Landmarks(points, "image"))
        if mapped.status[0] == "snapped" and mapped.status[1] == STATUS_OFF_SURFACE:
            break
    else:
        pytest.fail("no corner of the layout's right edge has a snapping point beside it")
    write_landmarks(pts, Landmarks(points, "image"))
    url = server_for(served_copy)
    open_review(page, url)
    expected = np.array(mapped.landmarks.points, dtype=np.float64)
    expected[[s == STATUS_OFF_SURFACE for s in mapped.status]] = np.nan
    got = np.array(page.evaluate("Array.from(review.state.mapped)"), float).reshape(-1, 3)
    np.testing.assert_array_equal(np.isnan(got[:, 0]), np.isnan(expected[:, 0]))
    on = ~np.isnan(expected[:, 0])
    np.testing.assert_allclose(got[on], expected[on], atol=1e-3)  # float32 mesh, mm
    off = int((~on).sum())
    assert (f"{off} point(s) off the surface" in page.inner_text("#scan-view-info")) == bool(off)


def test_review_pick_on_the_surface_moves_the_right_landmark_on_disk(
    page, served_copy, server_for
):
    url = server_for(served_copy)
    pts = served_copy / f"{SCAN}.pts"
    before = read_landmarks(pts).points
    open_review(page, url)
    traffic = Traffic(page)
    x, y = page.evaluate(f"review.surfacePosition({POINT})")
    texture_before = page.evaluate(f"review.pagePosition({POINT})")
    drop = (x + 14, y - 9)
    page.mouse.move(x, y)
    page.mouse.down()
    for k in range(1, 6):
        page.mouse.move(x + (drop[0] - x) * k / 5, y + (drop[1] - y) * k / 5)
    page.mouse.up()
    assert page.evaluate("review.state.selected") == POINT
    assert traffic.requests == [], "moving a point on the surface asked the server"
    # the texture view follows: its point moved, and the 3D point is under the pointer
    assert page.evaluate(f"review.pagePosition({POINT})") != texture_before
    np.testing.assert_allclose(page.evaluate(f"review.surfacePosition({POINT})"), drop, atol=0.5)
    drop = in_view(page, drop)
    shot(page, "review-3d-drag")

    # place another point: select the chin on the texture, Shift+click it onto the surface
    chin = 8
    cx, cy = page.evaluate(f"review.pagePosition({chin})")
    page.mouse.click(cx, cy)
    assert page.evaluate("review.state.selected") == chin
    sx, sy = page.evaluate(f"review.surfacePosition({chin})")
    place = (sx + 6, sy - 11)  # up onto the face (below the chin the scan has a gap)
    page.keyboard.down("Shift")
    page.mouse.click(*place)
    page.keyboard.up("Shift")
    place = in_view(page, place)
    page.click("#save")
    page.wait_for_selector("#message.ok")

    after = read_landmarks(pts).points
    assert drop_error_px(page, served_copy, POINT, drop) < 1.0
    assert drop_error_px(page, served_copy, chin, place) < 1.0
    moved = np.flatnonzero(np.abs(after - before).max(axis=1) > 1e-9)
    assert moved.tolist() == sorted([chin, POINT])
    np.testing.assert_allclose(after, page.evaluate("review.state.points"), atol=1e-9)
    assert is_manual(pts)
    mesh_csv = read_mesh_landmarks(served_copy / f"{SCAN}.mesh.csv").points
    mapped = np.array(page.evaluate("Array.from(review.state.mapped)"), float).reshape(-1, 3)
    np.testing.assert_allclose(mesh_csv[POINT], mapped[POINT], atol=1e-3)


def test_review_steps_between_points_and_scans_with_keys(page, served, server_for):
    url = server_for(served)
    page.goto(f"{url}/review?scan={SCAN}")
    page.wait_for_function("(id) => window.review && review.state.scan?.id === id", arg=SCAN)
    page.keyboard.press("n")
    page.keyboard.press("n")
    page.keyboard.press("p")
    assert page.evaluate("review.state.selected") == 0
    assert "point 0" in page.inner_text("#point-info")
    here = page.evaluate("review.state.index")
    away, back, there = ("[", "]", here - 1) if here > 0 else ("]", "[", 1)
    page.keyboard.press(away)
    page.wait_for_function("(i) => review.state.loaded === i", arg=there)
    assert page.evaluate("review.state.scan?.id") != SCAN
    page.keyboard.press(back)
    page.wait_for_function("(i) => review.state.loaded === i", arg=here)
    assert page.evaluate("review.state.scan.id") == SCAN
    assert page.evaluate("review.state.selected") == -1  # a new scan starts unselected


def test_review_shows_a_message_for_a_bad_scan(page, served, server_for):
    url = server_for(served)
    page.goto(f"{url}/review?scan=bad/broken")
    page.wait_for_selector("#message.error")
    assert "bad/broken.obj" in page.inner_text("#message")
    shot(page, "review-bad-scan")


def stats_numbers(text: str) -> list[float]:
    """Distances and probabilities in the explorer's stats line, in order."""
    return [float(v) for v in re.findall(r"(?:distance|probability) ([-+0-9.e]+)", text)]


def test_explorer_slider_changes_the_face_without_traffic(page, served, server_for):
    url = server_for(served)
    traffic = Traffic(page)
    page.goto(f"{url}/explorer?path=build/model.h5")
    wait_frames(page, "#face", 1)
    page.wait_for_function("() => explorer.state.renders >= 1")
    loaded = sorted(u.split("part=")[-1] for u in traffic.requests if "/api/model/data" in u)
    assert loaded == ["basis", "mean"], traffic.requests  # the mean and the basis, once
    mean = pixels(page, "explorer")
    assert "distance 0.00" in page.inner_text("#stats")
    assert page.is_visible("#emotion-happy")  # the model has labels and per-emotion models
    shot(page, "explorer-mean")

    traffic.reset()
    start = frames(page, "#face")
    page.focus("#shape-0")
    for _ in range(5):
        page.keyboard.press("ArrowRight")  # slider steps, each drawn
    page.keyboard.press("End")  # the slider's maximum: +3 sigma
    page.wait_for_function("() => document.querySelector('#stats').textContent.includes('3.00')")
    wait_frames(page, "#face", start + 2)
    changed = pixels(page, "explorer")
    assert page.input_value("#shape-0") == "3"
    difference = np.abs(changed - mean).mean(axis=2)
    assert (difference > 10).mean() > 0.01, "the face did not change"
    shot(page, "explorer-shape-pc1-plus3sd")

    page.focus("#emotion-happy")
    page.keyboard.press("End")
    page.wait_for_function("() => explorer.state.emotions.happy === 2")
    page.wait_for_function("() => !Object.keys(explorer.state.dirty).length")
    assert traffic.requests == [], "slider steps asked the server"
    # the page's Mahalanobis figures are the server's for the same coefficients
    state = page.evaluate("({shape: explorer.state.shape, colour: explorer.state.colour, "
                          "emotions: explorer.state.emotions})")
    status, answer, _ = call(url, "/api/model/face", {"path": "build/model.h5", **state})
    assert status == 200
    server = [answer["mahalanobis"][k][f] for k in ("shape", "colour", "joint")
              for f in ("distance", "probability")]  # fmt: skip
    np.testing.assert_allclose(stats_numbers(page.inner_text("#stats")), server, rtol=2e-3,
                               atol=6e-5)  # fmt: skip

    page.click("#reset")
    page.wait_for_function(
        "() => document.querySelector('#stats').textContent.startsWith('shape: Mahalanobis "
        "distance 0.00')"
    )
    assert page.input_value("#shape-0") == "0"
    page.wait_for_function("() => !Object.keys(explorer.state.dirty).length")
    np.testing.assert_allclose(pixels(page, "explorer"), mean, atol=2)


def test_explorer_hides_emotions_without_labels(page, served, server_for):
    url = server_for(served)
    page.goto(f"{url}/explorer?path=plain.h5")
    wait_frames(page, "#face", 1)
    assert not page.is_visible("#emotion-box")
    assert "no emotion labels" in page.inner_text("#emotion-note")


def test_viewer_draws_a_mesh_turns_without_traffic_and_reports_a_bad_one(
    page, served, server_for
):
    url = server_for(served)
    traffic = Traffic(page)
    page.goto(f"{url}/viewer?path={SCAN}.obj")
    page.wait_for_function("(p) => document.querySelector('#mesh-view').dataset.loaded === p",
                           arg=f"{SCAN}.obj")  # fmt: skip
    assert "112 landmarks" in page.inner_text("#mesh-info")
    assert any("/api/mesh/data" in u for u in traffic.requests)
    assert not any("render" in u for u in traffic.requests)  # geometry, not pictures
    plain = pixels(page, "viewer")
    page.check("#wireframe")
    wire = pixels(page, "viewer")
    assert np.abs(wire - plain).mean() > 1.0
    shot(page, "viewer-wireframe")

    traffic.reset()
    box = page.locator("#mesh-view").bounding_box()
    cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    start = frames(page, "#mesh-view")
    page.mouse.move(cx, cy)
    page.mouse.down()
    for k in range(1, 11):  # orbit steps
        page.mouse.move(cx + 12 * k, cy + 3 * k)
    page.mouse.up()
    page.mouse.wheel(0, -240)  # zoom in about the pointer
    page.mouse.move(cx, cy)
    page.mouse.down(button="right")
    page.mouse.move(cx + 40, cy + 20)  # pan
    page.mouse.up(button="right")
    wait_frames(page, "#mesh-view", start + 3)
    camera = page.evaluate("viewer.view.camera")
    assert camera["yaw"] < -30 and camera["zoom"] > 1.2
    assert traffic.requests == [], "turning, zooming or panning asked the server"
    turned = pixels(page, "viewer")
    assert np.abs(turned - wire).mean() > 1.0
    shot(page, "viewer-turned")

    # from behind, the open scan is still drawn (two-sided), not only its landmarks
    page.evaluate("viewer.view.setCamera({yaw: 180, pitch: 0, zoom: 1, "
                  "target: viewer.view.home.target})")  # fmt: skip
    behind = pixels(page, "viewer")
    background = np.array([38, 40, 46], float)
    assert (np.abs(behind - background).max(axis=2) > 12).mean() > 0.1
    shot(page, "viewer-from-behind")

    page.goto(f"{url}/viewer?path=bad/broken.obj")
    page.wait_for_selector("#message.error")
    assert "bad/broken.obj" in page.inner_text("#message")
    shot(page, "viewer-bad-file")


def test_zoom_keeps_the_point_under_the_pointer(page, served, server_for):
    url = server_for(served)
    page.goto(f"{url}/viewer?path={SCAN}.obj")
    page.wait_for_function("() => document.querySelector('#mesh-view').dataset.loaded")
    # an eye corner (iBUG 36): off the view's centre, on the surface
    at = page.evaluate(
        "() => viewer.view.project(viewer.view.landmarkData.points.subarray(108, 111)).slice(0, 2)"
    )
    at = [round(v) for v in at]  # mouse events carry whole pixels
    hit = page.evaluate("([x, y]) => viewer.view.pick(x, y)", list(at))
    assert hit is not None
    page.mouse.move(*at)
    page.mouse.wheel(0, -300)
    page.wait_for_function("() => viewer.view.camera.zoom > 1.5")
    x, y, _ = page.evaluate("(p) => viewer.view.project(p)", hit["point"])
    assert np.hypot(x - at[0], y - at[1]) < 0.5


def page_positions(page, view: str = "explorer.view") -> np.ndarray:
    """(N, 3) positions the page's WebGL view draws (its Float32 array)."""
    return np.array(page.evaluate(f"Array.from({view}.mesh.positions)")).reshape(-1, 3)


def settled(page) -> None:
    page.wait_for_function("() => !Object.keys(explorer.state.dirty).length")


def test_explorer_expression_sliders_and_transfer_morph_in_the_page(page, served, server_for):
    from morphable.model.coefficients import read_coefficients_csv
    from morphable.model.h5 import read_model_h5

    model = read_model_h5(served / "expr" / "model.h5")
    table = read_coefficients_csv(served / "expr" / "coefficients.csv")
    neutral = model.expression.project(np.zeros(3 * model.n_points))
    url = server_for(served)
    traffic = Traffic(page)
    page.goto(f"{url}/explorer?path=expr/model.h5")
    page.wait_for_function("() => explorer.state.model && explorer.state.draws >= 1")
    settled(page)
    assert page.is_visible("#expression-0") and page.is_visible("#blendshape-sad")
    assert not page.is_visible("#emotion-box")  # the blendshapes are the emotions
    # the face at reset is the neutral mean identity
    np.testing.assert_allclose(page_positions(page), model.shape.mean.reshape(-1, 3), atol=2e-3)
    mean = pixels(page, "explorer")
    traffic.reset()

    page.focus("#blendshape-happy")
    page.keyboard.press("End")
    page.wait_for_function("() => explorer.state.blendshapes.happy === 1")
    settled(page)
    happy = pixels(page, "explorer")
    assert (np.abs(happy - mean).mean(axis=2) > 10).mean() > 0.005, "the smile did not show"
    expected = model.instance(expression=neutral, blendshape_weights={"happy": 1.0})
    np.testing.assert_allclose(page_positions(page), expected.points, atol=2e-3)
    shot(page, "explorer-blendshape-happy")

    page.focus("#expression-0")
    page.keyboard.press("End")  # +3 sigma from neutral along the first expression component
    page.wait_for_function("() => explorer.state.expression[0] === 3")
    settled(page)
    gamma = neutral.copy()
    gamma[0] += 3.0
    expected = model.instance(expression=gamma, blendshape_weights={"happy": 1.0})
    np.testing.assert_allclose(page_positions(page), expected.points, atol=2e-3)
    # the page's Mahalanobis figures are the server's for the same face
    status, answer, _ = call(url, "/api/model/face", page.evaluate("explorer.body()"))
    assert status == 200, answer
    server = [answer["mahalanobis"][k][f] for k in ("shape", "colour", "expression", "joint")
              for f in ("distance", "probability")]  # fmt: skip
    np.testing.assert_allclose(stats_numbers(page.inner_text("#stats")), server, rtol=2e-3,
                               atol=6e-5)  # fmt: skip
    traffic.reset()

    # transfer: subject S1's neutral identity with subject S2's happy expression
    a = table.ids.index("S1/neutral")
    b = table.ids.index("S2/happy")
    page.select_option("#face-a", f"scan:{a}")
    page.select_option("#face-b", f"scan:{b}")
    page.wait_for_function("() => explorer.state.faces.B.label.startsWith('S2/happy')")
    page.click("#transfer")
    page.wait_for_function("() => explorer.state.transferred")
    settled(page)
    transferred = model.instance(table.identity[a], expression=table.expression[b])
    np.testing.assert_allclose(page_positions(page), transferred.points, atol=2e-3)
    # unlike A itself and B itself, which the two small views draw
    face_a = model.instance(table.identity[a], expression=table.expression[a])
    face_b = model.instance(table.identity[b], expression=table.expression[b])
    np.testing.assert_allclose(page_positions(page, "explorer.previews.A"), face_a.points,
                               atol=2e-3)  # fmt: skip
    np.testing.assert_allclose(page_positions(page, "explorer.previews.B"), face_b.points,
                               atol=2e-3)  # fmt: skip
    for other in (face_a, face_b):
        assert np.abs(transferred.points - other.points).max() > 1.0  # mm: a different face
    assert traffic.requests == [], "the transfer asked the server"
    assert page.input_value("#blendshape-happy") == "0"
    shot(page, "explorer-transfer")


def test_explorer_hides_expression_for_a_model_without_one(page, served, server_for):
    url = server_for(served)
    page.goto(f"{url}/explorer?path=build/model.h5")
    page.wait_for_function("() => explorer.state.model")
    assert not page.is_visible("#expression-box") and not page.is_visible("#transfer-box")
    assert page.is_visible("#emotion-happy")


def test_explorer_draws_the_mean_face_before_the_figures_and_the_basis(page, served, server_for):
    """First paint: the mean face (``part=mean``) is drawn while the sliders' figures
    (``/api/model``) and the basis are held back; the sliders come with the figures."""
    url = server_for(served)
    traffic = Traffic(page)
    held = {}
    page.route(re.compile(r"/api/model/data\?.*part=basis"), lambda r: held.setdefault("basis", r))
    page.route(re.compile(r"/api/model\?"), lambda r: held.setdefault("info", r))
    page.goto(f"{url}/explorer?path=build/model.h5")
    wait_frames(page, "#face", 1)
    page.wait_for_function("() => explorer.view.firstMeshFrame !== undefined")
    assert sorted(held) == ["basis", "info"]
    assert page.evaluate("explorer.state.info") is None
    assert not page.is_visible("#shape-0")  # no sliders before their figures
    mean = pixels(page, "explorer")
    assert (np.abs(mean - np.array([38, 40, 46], float)).max(axis=2) > 12).mean() > 0.05
    held["info"].continue_()
    page.wait_for_function("() => explorer.state.info !== null")
    assert page.is_visible("#shape-0")
    assert page.evaluate("explorer.state.renders") == 0  # the mean only: no morphed frame
    assert "loading the basis" in page.inner_text("#model-info")
    held["basis"].continue_()
    page.wait_for_function("() => explorer.state.renders >= 1")
    assert "MB loaded once" in page.inner_text("#model-info")
    for part in ("mean", "basis"):  # early.js's requests are the page's: each made once
        assert sum(f"part={part}" in u for u in traffic.requests) == 1, traffic.requests
    assert sum("/api/model?" in u for u in traffic.requests) == 1, traffic.requests
    page.wait_for_function("() => !Object.keys(explorer.state.dirty).length")
    np.testing.assert_allclose(pixels(page, "explorer"), mean, atol=2)  # zero sliders: the mean


def test_viewer_asks_for_its_mesh_once_and_the_next_one_itself(page, served, server_for):
    """The viewer's ?path= mesh comes from early.js's requests (not asked twice); a mesh
    chosen from the list afterwards is asked for by the page."""
    url = server_for(served)
    traffic = Traffic(page)
    page.goto(f"{url}/viewer?path={SCAN}.obj")
    page.wait_for_function("(p) => document.querySelector('#mesh-view').dataset.textured === p",
                           arg=f"{SCAN}.obj")  # fmt: skip
    for route in ("/api/mesh/data", "/api/mesh/texture"):
        assert sum(route in u for u in traffic.requests) == 1, traffic.requests
    other = "scans/F001/Neutral/000.obj"
    traffic.reset()
    page.select_option("#mesh-list", other)
    page.wait_for_function("(p) => document.querySelector('#mesh-view').dataset.textured === p",
                           arg=other)  # fmt: skip
    assert sum("/api/mesh/data" in u for u in traffic.requests) == 1, traffic.requests
    assert "112 landmarks" in page.inner_text("#mesh-info")
