"""Report folders (write_report) and the notebook figure functions (brdffit.plot_…)."""

import json
import os

import numpy as np
import pytest
from matplotlib.figure import Figure
from PIL import Image

import brdffit
from brdffit._render import read_exr_channels
from brdffit._report import run_demo

FIT_KEYS = {"model", "params", "stderr", "converged", "message", "cost", "rmse", "reduced_chi2",
            "aic", "bic", "n_samples", "channels", "loss", "brdffit_version"}


@pytest.fixture(scope="module")
def measurement():
    """The demo's measurement (same shape as `brdffit demo`: the fit compiles once)."""
    return brdffit.simulate("red-plastic", brdffit.hemispherical(),
                            brdffit.Gonioreflectometer(channels="rgb"), seed=3)


@pytest.fixture(scope="module")
def result(measurement):
    r = brdffit.fit(measurement, "cook-torrance")
    assert r.converged, r.message
    return r


@pytest.fixture(scope="module")
def report(tmp_path_factory, measurement, result):
    out = tmp_path_factory.mktemp("rep") / "report"
    return brdffit.write_report(measurement, result, out, resolution=40, exports=("pbrt",))


def test_report_files(report):
    out = report.out_dir
    assert report.index == out / "index.html"
    expected = [f"figures/{n}.png" for n in ("in_plane", "residuals", "residual_image",
                                              "residual_histogram", "correlation", "spheres",
                                              "slices")]
    expected += [f"renders/{k}_{lt}.{ext}" for k in ("measured", "fitted", "difference")
                 for lt in ("point", "environment") for ext in ("png", "exr")]
    expected += [f"slices/{k}_theta_h_theta_d.exr" for k in ("measured", "fitted", "difference")]
    for rel in expected + ["result.json", "index.html"]:
        p = out / rel
        assert p.is_file() and p.stat().st_size > 0, rel
    page = report.index.read_text(encoding="utf-8")
    for rel in expected:
        assert rel in page, rel  # the page shows or links everything
    assert "ΔE" in page and "cook-torrance" in page
    assert not [p for p in out.parent.iterdir() if p.name.startswith(".")]  # no temp left


def test_report_has_the_inspection_and_the_exports(report):
    import json

    out = report.out_dir
    page = report.index.read_text(encoding="utf-8")
    assert "Data quality (<code>brdffit inspect</code>)" in page
    inspection = json.loads((out / "inspection.json").read_text(encoding="utf-8"))
    assert inspection["n_samples"] > 0
    assert "Renderer exports" in page and "exports/material-pbrt.pbrt" in page
    meta = json.loads((out / "exports" / "material-pbrt.export.json").read_text())
    rms = meta["fidelity"]["rms_log_difference"]
    assert meta["target"] == "pbrt" and f"{rms:.3g}" in page


def test_report_refuses_an_unknown_export_target(measurement, result, tmp_path):
    with pytest.raises(ValueError, match="unknown export target 'blender'"):
        brdffit.write_report(measurement, result, tmp_path / "r", exports=("blender",))
    assert not (tmp_path / "r").exists()


def test_report_json(report, result):
    d = json.loads((report.out_dir / "result.json").read_text(encoding="utf-8"))
    assert FIT_KEYS <= set(d)
    assert d["model"] == "cook-torrance" and d["converged"] is True
    assert d["reduced_chi2"] == pytest.approx(result.reduced_chi2)
    for lighting in ("point", "environment"):
        de = d["delta_e"][lighting]
        assert 0 <= de["median"] <= de["p95"] <= de["max"]
    # The fitted model is close to the noisy data where it is well sampled (point light).
    assert d["delta_e"]["point"]["median"] < 2.0
    again = brdffit.FitResult.from_json(json.dumps(d))
    assert again.params.keys() == result.params.keys()


def test_report_images_have_content(report):
    img = np.asarray(Image.open(report.out_dir / "renders" / "fitted_point.png"))
    sphere = img[..., 3] > 0
    assert 0.5 < sphere.mean() < 0.9  # a disc of area π/4 of the frame
    assert img[sphere][:, :3].std() > 5
    ch = read_exr_channels(report.out_dir / "renders" / "measured_point.exr")
    assert {"R", "G", "B", "A"} <= set(ch)  # r, g, b channels are written as linear sRGB
    defined = ch["A"] > 0
    assert defined.mean() > 0.3
    for v in ch.values():
        assert np.all(np.isfinite(v))
    assert ch["R"][defined].max() > 0 and ch["R"][defined].std() > 0
    dif = read_exr_channels(report.out_dir / "renders" / "difference_point.exr")
    assert "dE" in dif and np.all(dif["dE"] >= 0) and dif["dE"].max() > 0
    sl = read_exr_channels(report.out_dir / "slices" / "fitted_theta_h_theta_d.exr")
    assert sl["r"].shape == (90, 90) and sl["r"].max() > sl["r"].min() >= 0


def test_report_refuses_to_overwrite(report, measurement, result):
    with pytest.raises(FileExistsError):
        brdffit.write_report(measurement, result, report.out_dir)


def test_demo_files_have_the_mode_open_gives(tmp_path):
    """Under umask 022 every file the demo writes is 0644 and every folder 0755 (as open()
    and mkdir() make them), not the 0600 / 0700 of mkstemp / mkdtemp."""
    old = os.umask(0o022)
    try:
        # One model, the one this module already fitted: its compiled fit is reused.
        run_demo(tmp_path / "demo", models=("cook-torrance",))
    finally:
        os.umask(old)
    written = sorted((tmp_path / "demo").rglob("*"))
    names = {p.relative_to(tmp_path / "demo").as_posix() for p in written}
    assert {"measurement.csv", "comparison.json", "report/index.html", "report/result.json",
            "report/renders/fitted_point.png", "report/renders/fitted_point.exr"} <= names
    wrong = {p.relative_to(tmp_path).as_posix(): oct(p.stat().st_mode & 0o777) for p in written
             if p.stat().st_mode & 0o777 != (0o755 if p.is_dir() else 0o644)}
    assert not wrong
    assert not [p for p in written if p.name.startswith(".")]  # no temporary files left


def _labelled(fig):
    axes = [ax for ax in fig.axes if ax.get_visible() and ax.get_label() != "<colorbar>"]
    assert axes
    for ax in axes:
        assert ax.get_xlabel() or ax.get_ylabel()
    return axes


def test_plot_functions(measurement, result):
    figs = {
        "in_plane": brdffit.plot_in_plane(measurement, result),
        "residuals": brdffit.plot_residuals(measurement, result),
        "image": brdffit.plot_residual_image(measurement, result),
        "hist": brdffit.plot_residual_histogram(measurement, result),
        "corr": brdffit.plot_correlation(result),
    }
    for fig in figs.values():
        assert isinstance(fig, Figure)
        _labelled(fig)
    panel = figs["in_plane"].axes[0]
    assert "°" in panel.get_xlabel() and "1/sr" in panel.get_ylabel()
    assert len(panel.lines) >= 3  # measured points (per channel) and the fitted curves
    assert all("°" in ax.get_xlabel() for ax in figs["residuals"].axes)
    corr = figs["corr"].axes[0].images[0].get_array()
    assert corr.shape == (result.n_params, result.n_params)
    np.testing.assert_allclose(np.diag(corr), 1.0)


def test_plot_sphere(result):
    r = brdffit.render_sphere(result.model, "point", 24)
    de = brdffit.delta_e_2000(r, r)
    fig = brdffit.plot_sphere({"fit": r}, delta_e=de)
    assert isinstance(fig, Figure)
    assert len(_labelled(fig)) == 2
