"""End-to-end tests of the ``morphable serve`` pages in headless Chromium (Playwright).

They drive the system's ``chromium`` (Debian's package) through the ``playwright``
package, without a browser download. Without either they skip, unless
``MORPHABLE_REQUIRE_BROWSER=1`` (as ``.ci/run`` sets), where they fail. Screenshots are
kept in ``test-output/`` at the repository root.
"""

from __future__ import annotations

import base64
import io

import numpy as np
import pytest
from PIL import Image
from serve_helpers import SCREENSHOTS, require_browser

from morphable.io.landmarks import read_landmarks
from morphable.landmarks.run import is_manual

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


def image_of(src: str) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(base64.b64decode(src.split(",", 1)[1]))), dtype=float)


def wait_renders(page, selector: str, at_least: int) -> None:
    page.wait_for_function(
        "([s, n]) => Number(document.querySelector(s).dataset.renders || 0) >= n",
        arg=[selector, at_least],
    )


def test_review_drag_nudge_undo_and_save(page, served_copy, server_for):
    url = server_for(served_copy)
    pts = served_copy / f"{SCAN}.pts"
    before = read_landmarks(pts).points
    page.goto(f"{url}/review?scan={SCAN}")
    page.wait_for_function(
        "(id) => window.review && review.state.points && review.state.scan.id === id", arg=SCAN
    )  # the first scan shown, loaded
    wait_renders(page, "#scan-view", 1)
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
    wait_renders(page, "#scan-view", 2)
    shot(page, "review-after-save")

    after = read_landmarks(pts).points
    expected = before.copy()
    expected[POINT] += np.array(DRAG) / scale + [10.0, 0.0]
    np.testing.assert_allclose(after[POINT], expected[POINT], atol=1e-6)
    others = np.arange(len(before)) != POINT
    np.testing.assert_allclose(after[others], before[others], atol=1e-9)
    assert is_manual(pts)
    assert "by hand" in page.inner_text(f"#scan-list li[data-id='{SCAN}']")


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


def test_explorer_slider_changes_the_face(page, served, server_for):
    url = server_for(served)
    page.goto(f"{url}/explorer?path=build/model.h5")
    wait_renders(page, "#face", 1)
    mean = image_of(page.get_attribute("#face", "src"))
    assert "distance 0.00" in page.inner_text("#stats")
    assert page.is_visible("#emotion-happy")  # the model has labels and per-emotion models
    shot(page, "explorer-mean")

    page.focus("#shape-0")
    page.keyboard.press("End")  # the slider's maximum: +3 sigma
    page.wait_for_function("() => document.querySelector('#stats').textContent.includes('3.00')")
    wait_renders(page, "#face", 2)
    changed = image_of(page.get_attribute("#face", "src"))
    assert page.input_value("#shape-0") == "3"
    difference = np.abs(changed - mean).mean(axis=2)
    assert (difference > 10).mean() > 0.01, "the face did not change"
    shot(page, "explorer-shape-pc1-plus3sd")

    page.click("#reset")
    page.wait_for_function(
        "() => document.querySelector('#stats').textContent.startsWith('shape: Mahalanobis "
        "distance 0.00')"
    )
    assert page.input_value("#shape-0") == "0"


def test_explorer_hides_emotions_without_labels(page, served, server_for):
    url = server_for(served)
    page.goto(f"{url}/explorer?path=plain.h5")
    wait_renders(page, "#face", 1)
    assert not page.is_visible("#emotion-box")
    assert "no emotion labels" in page.inner_text("#emotion-note")


def test_viewer_renders_a_mesh_and_reports_a_bad_one(page, served, server_for):
    url = server_for(served)
    page.goto(f"{url}/viewer?path={SCAN}.obj")
    wait_renders(page, "#mesh-view", 1)
    plain = image_of(page.get_attribute("#mesh-view", "src"))
    assert "112 landmarks" in page.inner_text("#mesh-info")
    page.check("#wireframe")
    wait_renders(page, "#mesh-view", 2)
    wire = image_of(page.get_attribute("#mesh-view", "src"))
    assert np.abs(wire - plain).mean() > 1.0
    shot(page, "viewer-wireframe")
    page.goto(f"{url}/viewer?path=bad/broken.obj")
    page.wait_for_selector("#message.error")
    assert "bad/broken.obj" in page.inner_text("#message")
    shot(page, "viewer-bad-file")
