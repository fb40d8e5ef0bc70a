"""The interactive viewer in a real browser: headless Chromium driven by Playwright.

Loads the page from the file system (no server, no network) and checks: no console errors;
moving the θi slider redraws the curve; the curve read back from the page equals brdffit's
own evaluation within the interpolation error the page states, and equals the library's
reference interpolation (tables.interpolate) to round-off; switching the model and the
channel changes what is plotted; the residual map reports the value under the pointer;
dragging the light redraws the spheres. Skipped, saying why, when Playwright or a Chromium
executable is missing (.ci/run installs Debian's ``chromium``).
"""

import io
import os
import pathlib
import shutil

import numpy as np
import pytest

from brdffit._io import read_measurement
from brdffit._render import evaluator
from brdffit._report import param_rows
from brdffit._result import ComparisonResult, FitResult
from brdffit._viewer import page, tables

from .helpers import TIGHT

ROOT = pathlib.Path(__file__).resolve().parents[1]
SYNTHETIC = ROOT / "data" / "synthetic" / "red-plastic-hemispherical.csv"
GOLDEN = ROOT / "tests" / "golden"
MODELS = ("cook-torrance", "phong")  # a two-model comparison, as `compare` writes
CHROMIUM_NAMES = ("chromium", "chromium-browser", "google-chrome")
THETA_I = 41.5  # off the probes' θi grid (0.25°, 0.75°, …) and off the start value
MIN_POINTS = 50


def chromium_executable() -> str | None:
    """$BRDFFIT_CHROMIUM, else the first Chromium on PATH."""
    named = os.environ.get("BRDFFIT_CHROMIUM")
    if named:
        return named
    return next((p for p in map(shutil.which, CHROMIUM_NAMES) if p), None)


sync_api = pytest.importorskip(
    "playwright.sync_api",
    reason="Playwright for Python is not installed (pip install -e '.[test]'); "
           "the browser test of the viewer is skipped")
if chromium_executable() is None:
    pytest.skip("no Chromium executable on PATH (Debian: apt-get install chromium, as "
                ".ci/run does; or set BRDFFIT_CHROMIUM); the browser test of the viewer is "
                "skipped", allow_module_level=True)


@pytest.fixture(scope="module")
def fits():
    return [FitResult.from_json((GOLDEN / f"{SYNTHETIC.name}.{n}.json").read_text("utf-8"))
            for n in MODELS]


@pytest.fixture(scope="module")
def page_path(tmp_path_factory, fits):
    root = tmp_path_factory.mktemp("viewer_page")
    m = read_measurement(SYNTHETIC)
    html = page.write_viewer(m, fits[0], ComparisonResult(fits), root, param_rows)
    index = root / "index.html"
    index.write_text(f"<!doctype html><html><head><meta charset='utf-8'><title>viewer"
                     f"</title></head><body>{html}</body></html>", encoding="utf-8")
    return index


@pytest.fixture(scope="module")
def browser_page(page_path):
    messages = []
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=chromium_executable(),
                                    args=["--no-sandbox", "--disable-gpu"])
        try:
            pg = browser.new_page(viewport={"width": 1280, "height": 1700})
            pg.on("console", lambda msg: messages.append((msg.type, msg.text)))
            pg.on("pageerror", lambda e: messages.append(("pageerror", str(e))))
            pg.on("request", lambda r: messages.append(("request", r.url))
                  if not r.url.startswith("file://") else None)
            pg.goto(page_path.as_uri())
            pg.wait_for_function("window.brdfViewer !== undefined")
            yield pg, messages
        finally:
            browser.close()


def pixels(pg, selector) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(pg.locator(selector).screenshot())), dtype=int)


def stated_error(pg) -> float:
    return float(pg.locator("[data-error-inner]").get_attribute("data-error-inner"))


def check_curve(pg, fit) -> int:
    """The page's curve against brdffit (stated error) and the reference interpolation."""
    c = pg.evaluate("window.brdfViewer.curve()")
    j = ["r", "g", "b"].index(c["channel"])
    wi, wo = tables.curve_directions(c["theta_i"], c["phi"], c["theta_o"])
    evaluate, _ = evaluator(fit.model)
    exact = np.broadcast_to(evaluate(wi, wo), (wi.shape[0], 3))[:, j]
    got = np.asarray(c["values"], dtype=float)
    inner = np.abs(np.asarray(c["theta_o"])) <= tables.GRAZING_DEG
    assert inner.sum() >= MIN_POINTS
    floor = tables.ERROR_FLOOR * exact.max()
    err = tables.relative_error(got, exact, floor)[inner]
    assert np.all(np.isfinite(got[inner]))
    assert err.max() <= stated_error(pg), (c["model"], err.max())
    # and the page's interpolation is tables.interpolate, value for value
    table = tables.model_table(evaluate, 3, type(fit.model).RECIPROCAL)
    want = tables.interpolate(table, wi, wo)[:, j]
    np.testing.assert_allclose(got, want, rtol=TIGHT, atol=TIGHT * exact.max())
    return int(inner.sum())


def test_loads_without_errors_or_network(browser_page):
    pg, messages = browser_page
    bad = [m for m in messages if m[0] in ("error", "pageerror", "request")]
    assert not bad, bad
    assert pg.locator("#bv-model option").count() == len(MODELS)
    assert "cook-torrance" in pg.locator("#bv-params").inner_text() or \
        "kd" in pg.locator("#bv-params").inner_text()


def test_theta_slider_moves_the_curve_and_values_match_brdffit(browser_page, fits, tmp_path):
    pg, messages = browser_page
    before = pixels(pg, "#bv-inplane")
    start = pg.evaluate("window.brdfViewer.curve()")
    pg.locator("#bv-theta").fill(str(THETA_I))
    after = pixels(pg, "#bv-inplane")
    c = pg.evaluate("window.brdfViewer.curve()")
    assert c["theta_i"] == THETA_I and start["theta_i"] != THETA_I
    assert np.mean(np.any(before != after, axis=-1)) > 0.001  # pixels differ
    assert not np.allclose(start["values"], c["values"])
    n = check_curve(pg, fits[0])
    shot = tmp_path / "viewer.png"
    pg.locator("#brdf-viewer").screenshot(path=str(shot))
    assert shot.stat().st_size > 10_000
    print(f"\nviewer screenshot: {shot}; {n} curve points within the stated error "
          f"{stated_error(pg)}")
    assert not [m for m in messages if m[0] in ("error", "pageerror")]


def test_every_model_and_channel_is_switchable(browser_page, fits):
    pg, _ = browser_page
    pg.locator("#bv-theta").fill("25")
    first = pg.evaluate("window.brdfViewer.curve()")
    pg.locator("#bv-model").select_option("1")
    second = pg.evaluate("window.brdfViewer.curve()")
    assert second["model"] == MODELS[1] and not np.allclose(first["values"], second["values"])
    check_curve(pg, fits[1])
    pg.locator("#bv-channel").select_option("2")
    assert pg.evaluate("window.brdfViewer.curve()")["channel"] == "b"
    check_curve(pg, fits[1])
    log = pixels(pg, "#bv-inplane")
    pg.locator("#bv-log").uncheck()
    assert np.any(log != pixels(pg, "#bv-inplane"))
    pg.locator("#bv-model").select_option("0")
    pg.locator("#bv-channel").select_option("0")


def test_residual_value_under_the_pointer_and_draggable_light(browser_page):
    pg, _ = browser_page
    box = pg.locator("#bv-residual").bounding_box()
    pg.mouse.move(box["x"] + 0.35 * box["width"], box["y"] + 0.45 * box["height"])
    text = pg.locator("#bv-res-value").inner_text()
    assert text.startswith("θh 30–33°, θd 48–51°:"), text
    assert "mean residual" in text or "no data" in text
    before = pixels(pg, "#bv-sphere-model")
    box = pg.locator("#bv-sphere-model").bounding_box()
    pg.mouse.move(box["x"] + 0.7 * box["width"], box["y"] + 0.3 * box["height"])
    pg.mouse.down()
    pg.mouse.move(box["x"] + 0.8 * box["width"], box["y"] + 0.6 * box["height"])
    pg.mouse.up()
    assert np.mean(np.any(before != pixels(pg, "#bv-sphere-model"), axis=-1)) > 0.05
    assert "Light direction" in pg.locator("#bv-light").inner_text()
