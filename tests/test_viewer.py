"""The interactive viewer's data: brdffit's tables, their interpolation and its stated error,
the page's files, ``brdffit view``'s errors and its local server (no browser here: see
tests/test_viewer_browser.py)."""

import json
import pathlib
import threading
import urllib.request

import numpy as np
import pytest
from typer.testing import CliRunner

import brdffit
from brdffit._cli import app
from brdffit._io import read_measurement
from brdffit._models import make_model
from brdffit._render import evaluator
from brdffit._report import param_rows
from brdffit._result import FitResult
from brdffit._viewer import data, page, serve, tables

from .helpers import EXACT, random_hemisphere_pairs

ROOT = pathlib.Path(__file__).resolve().parents[1]
SYNTHETIC = ROOT / "data" / "synthetic" / "red-plastic-hemispherical.csv"
GOLDEN = ROOT / "tests" / "golden" / "red-plastic-hemispherical.csv.cook-torrance.json"
FLOAT32 = 2e-7  # relative: tables travel as float32


@pytest.fixture(scope="module")
def lambert_table():
    model = make_model("lambert", kd=[0.2, 0.5, 0.8])
    evaluate, c = evaluator(model)
    return tables.model_table(evaluate, c, True, bins=(16, 12, 6)), evaluate


def test_interpolation_reproduces_the_table_at_cell_centres(lambert_table):
    table, _ = lambert_table
    th, td, pd = tables.cell_centres(table.bins, table.phi_d_period_deg)
    wi, wo = tables.from_half_diff_np(th, td, pd)
    above = (wi[:, 2] > 0) & (wo[:, 2] > 0)
    f = tables.interpolate(table, wi[above], wo[above])
    want = table.values.reshape(-1, 3)[above]
    np.testing.assert_allclose(f, want, rtol=EXACT)


def test_interpolation_of_a_constant_brdf_is_exact(lambert_table):
    table, evaluate = lambert_table
    wi, wo = (np.asarray(a) for a in random_hemisphere_pairs(500, seed=3))
    np.testing.assert_allclose(tables.interpolate(table, wi, wo), evaluate(wi, wo),
                               rtol=FLOAT32)


def test_stated_error_bounds_the_error_off_the_probes():
    """The stated maximum holds at θi values the probes did not use."""
    model = make_model("cook-torrance", kd=0.3, ks=0.4, m=0.25, eta=1.5)
    evaluate, c = evaluator(model)
    table = tables.model_table(evaluate, c, True)
    stated = tables.interpolation_error(table, evaluate)
    assert 0.0 < stated["max_inner"] <= stated["max"]
    for theta_i in (7.3, 33.3, 61.1):
        wi, wo = tables.curve_directions(theta_i, 20.0)
        exact = evaluate(wi, wo)
        inner = np.abs(tables.CURVE_THETA_O_DEG) <= stated["inner_deg"]
        floor = stated["floor"] * exact.max(axis=0)
        err = tables.relative_error(tables.interpolate(table, wi, wo), exact, floor)[inner]
        assert err.max() <= stated["max_inner"]
        assert err.max() > 0.0  # an interpolation, not a copy of the model


def test_non_reciprocal_models_get_a_full_turn_of_phi_d():
    model = make_model("phong", kd=0.2, ks=0.5, n=10.0)
    evaluate, c = evaluator(model)
    table = tables.model_table(evaluate, c, False, bins=(8, 8, 8))
    assert table.phi_d_period_deg == 360.0


def test_ceil_2_never_rounds_down():
    for x in (0.0123, 0.01, 1.7136, 3.3e-7, 0.99999):
        assert x <= tables.ceil_2(x) <= x * 1.1 + 1e-300


def test_subsampling_and_channel_choice_are_stated():
    rng = np.random.default_rng(0)
    n = data.MAX_SAMPLES + 5000
    wi, wo = (np.asarray(a) for a in random_hemisphere_pairs(n, seed=1))
    names = [f"{400 + 10 * k}nm" for k in range(12)]
    m = brdffit.Measurement(wi=wi, wo=wo, values=rng.uniform(0.1, 1.0, (n, 12)),
                            channels=names)
    chans = data.channel_subset(m.channels)
    assert len(chans) == data.MAX_CHANNELS and chans[0] == 0 and chans[-1] == 11
    s = data.samples_dict(m, chans)
    assert s["n_shown"] == data.MAX_SAMPLES and s["n_total"] == n and s["seed"] is not None
    assert s["values"]["shape"] == [data.MAX_SAMPLES, data.MAX_CHANNELS]


@pytest.fixture(scope="module")
def measurement():
    return read_measurement(SYNTHETIC)


@pytest.fixture(scope="module")
def golden_result():
    return FitResult.from_json(GOLDEN.read_text(encoding="utf-8"))


@pytest.fixture(scope="module")
def viewer_folder(tmp_path_factory, measurement, golden_result):
    root = tmp_path_factory.mktemp("viewer")
    html = page.write_viewer(measurement, golden_result, None, root, param_rows)
    (root / "index.html").write_text(f"<!doctype html><html><head><meta charset='utf-8'>"
                                     f"</head><body>{html}</body></html>", encoding="utf-8")
    return root


def test_the_page_needs_no_network(viewer_folder):
    html = (viewer_folder / "index.html").read_text(encoding="utf-8")
    js = (viewer_folder / "viewer" / "viewer.js").read_text(encoding="utf-8")
    for text in (html, js):
        assert "http://" not in text and "https://" not in text and "fetch(" not in text
    for name in ("data.js", "viewer.js", "viewer.css"):
        assert (viewer_folder / "viewer" / name).is_file()
        assert f"viewer/{name}" in html


def test_data_holds_brdffit_values_and_the_fit(viewer_folder, measurement, golden_result):
    text = (viewer_folder / "viewer" / "data.js").read_text(encoding="utf-8")
    d = json.loads(text[text.index("=") + 1:].rstrip().rstrip(";"))
    (m,) = d["models"]
    assert m["name"] == "cook-torrance"
    assert [p["name"] for p in m["params"]] == list(golden_result.params)
    assert all(p["stderr"] not in ("", "—") for p in m["params"] if not p["fixed"])
    v = np.frombuffer(__import__("base64").b64decode(m["table"]["f32"]), "<f4")
    v = v.reshape(m["table"]["shape"])
    evaluate, c = evaluator(golden_result.model)
    table = tables.model_table(evaluate, c, True)
    np.testing.assert_allclose(v, table.values, rtol=FLOAT32)
    assert d["samples"]["n_shown"] == d["samples"]["n_total"] == measurement.n_samples - int(
        (~measurement.mask.any(axis=1)).sum())
    res = m["residuals"]
    assert res["bins"] == data.RESIDUAL_BINS and res["mean"]["shape"] == [30, 30, 3]


def test_server_serves_the_folder_on_localhost(viewer_folder):
    server = serve.make_server(viewer_folder, 0)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        url = serve.address(server)
        assert url.startswith("http://127.0.0.1:")
        with urllib.request.urlopen(url, timeout=10) as r:
            assert b"brdf-viewer" in r.read()
    finally:
        server.shutdown()
        server.server_close()


runner = CliRunner()


def test_view_refuses_to_overwrite(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    r = runner.invoke(app, ["view", str(SYNTHETIC), str(GOLDEN), "-o", str(out), "--no-serve"])
    assert r.exit_code == 2 and "exists; use --force" in r.output


def test_view_names_a_missing_or_bad_fit_file(tmp_path):
    r = runner.invoke(app, ["view", str(SYNTHETIC), str(tmp_path / "no.json"),
                            "-o", str(tmp_path / "o"), "--no-serve"])
    assert r.exit_code == 2 and "no such fit file" in r.output and "no.json" in r.output
    bad = tmp_path / "bad.json"
    bad.write_text("{\"model\": 3", encoding="utf-8")
    with pytest.raises(ValueError, match="bad.json: not JSON"):
        serve.read_fit(bad)
    bad.write_text("[1, 2]", encoding="utf-8")
    with pytest.raises(ValueError, match="bad.json: expected a fit or comparison"):
        serve.read_fit(bad)


def test_read_fit_reads_a_comparison(tmp_path, golden_result):
    p = tmp_path / "cmp.json"
    d = {"criterion": "aic", "results": [golden_result.to_dict(), golden_result.to_dict()]}
    p.write_text(json.dumps(d), encoding="utf-8")
    c = serve.read_fit(p)
    assert [r.model_name for r in c.results] == ["cook-torrance", "cook-torrance"]
    assert page.results_of(c.best, c)[1] is True


@pytest.mark.slow
def test_view_writes_the_report_with_the_viewer(tmp_path):
    """The whole command (a full report: renders, figures, the viewer), without serving."""
    out = tmp_path / "view"
    r = runner.invoke(app, ["view", str(SYNTHETIC), str(GOLDEN), "-o", str(out), "--no-serve"])
    assert r.exit_code == 0, r.output
    html = (out / "index.html").read_text(encoding="utf-8")
    assert page.MARKER in html and html.index(page.MARKER) < html.index("<h2>Parameters")
    assert (out / "viewer" / "data.js").stat().st_size < data_budget(n_models=1)


def data_budget(n_models: int) -> int:
    """An upper bound on data.js (bytes): base64 float32 of the tables, samples, maps."""
    cells = tables.MODEL_VALUES
    per_model = 4 * cells + 8 * data.RESIDUAL_BINS**2 * data.MAX_CHANNELS
    shared = 4 * data.MAX_SAMPLES * (3 + data.MAX_CHANNELS)
    shared += 4 * int(np.prod(tables.MEASURED_MAX_BINS)) * data.MAX_CHANNELS
    return int(4 / 3 * (n_models * per_model + shared)) + 200_000  # + JSON text


@pytest.mark.slow
def test_a_merl_size_page_stays_under_5_mb(tmp_path, golden_result):
    """A noise-free MERL grid (90 × 90 × 180, 1.46 M rows, RGB): the page is ≤ 5 MB."""
    from brdffit._simulate import Gonioreflectometer, merl_grid, simulate

    m = simulate("red-plastic", merl_grid(), Gonioreflectometer.noise_free(channels="rgb"))
    html = page.write_viewer(m, golden_result, None, tmp_path, param_rows)
    size = sum(p.stat().st_size for p in (tmp_path / "viewer").iterdir()) + len(html)
    assert size <= 5_000_000
    text = (tmp_path / "viewer" / "data.js").read_text(encoding="utf-8")
    assert f'"n_shown":{data.MAX_SAMPLES}' in text
