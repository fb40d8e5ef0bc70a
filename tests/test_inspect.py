"""brdffit.inspect: the data's own defects before any fit — on the shared real files (the
brown vinyl's two outliers by line, the Cornell grazing offset, the 550 nm quantisation),
on simulated sessions with injected defects (one seed each here; the rates over many seeds
are the slow test and benchmarks/inspect_rates.py), the remedies, and the robust losses."""

import json
import sys

import jax
import numpy as np
import pytest
from typer.testing import CliRunner

import brdffit as bf
from brdffit._cli import app
from brdffit._fit.diagnostics import data_reciprocity
from brdffit._losses import CAUCHY_C, HUBER_K, LOSSES
from tests.helpers import EXACT, REPO, real_file

runner = CliRunner()
sys.path.insert(0, str(REPO / "benchmarks"))
import inspect_rates  # noqa: E402 — the benchmark's scenarios, shared with the slow test


@pytest.fixture(scope="module")
def vinyl():
    return bf.read_measurement(real_file("zemax", "BrownVinyl.bsdf"))


@pytest.fixture(scope="module")
def acryl():
    return bf.read_measurement(real_file("cornell", "acryl_blue.astm"))


def test_brown_vinyl_outliers_by_file_line(vinyl):
    r = bf.inspect(vinyl)
    found = r.finding("outliers")
    assert found is not None and found.data["n"] == 2
    listed = {(o["line"], o["column"]) for o in found.data["entries"]}
    assert listed == {(26, 11), (27, 11)}  # AOI 15°, radial 80°: 9.277E-03 and 3.492E-03
    values = sorted(o["value"] for o in found.data["entries"])
    assert values == [0.003492, 0.009277]
    text = (real_file("zemax", "BrownVinyl.bsdf")).read_text().splitlines()
    assert text[26].split()[10] == "3.492E-03"  # line 27, column 11 of the file itself
    assert "reciprocity" not in r.kinds() and "quantisation" not in r.kinds()
    assert r.outlier_mask.sum() == sum(o["copies"] for o in r.outliers)  # edge ones included


def test_cornell_grazing_offset_and_550nm_quantisation(acryl):
    r = bf.inspect(acryl)
    d = r.reciprocity["diagnosis"]
    assert r.grazing_limit is not None and 60 <= r.grazing_limit <= 70
    assert d["darker"] and d["factor"] < 1 / 1.3 and d["kind"] == "offset-like"
    assert d["offset_diff"] < 0 and abs(d["offset_diff"]) > 5 * d["offset_diff_se"]
    rows = {row["theta"]: row for row in r.reciprocity["pooled"]}
    assert rows[70.0]["broken"] and rows[80.0]["broken"] and not rows[50.0]["broken"]
    q = {row["channel"]: row for row in r.noise}
    assert q["550nm"]["quantised"] and q["550nm"]["zeros"] > 0.8
    assert q["550nm"]["quantum"] == pytest.approx(1e-6, rel=1e-6)
    assert not q["450nm"]["quantised"]  # bright there: few values near the quantum
    spike = r.finding("undersampled-spike")
    assert spike is not None and 60.0 in spike.data["rows"] and spike.data["spacing_deg"] > 5
    assert "line " in r.table() and json.loads(r.to_json())["findings"]


def test_fit_warning_cites_the_datas_reciprocity(acryl):
    m = acryl.select_channels(["450nm"])
    flagged = data_reciprocity([["systematic residuals: …"]], (m.wi, m.wo), m.values, m.mask,
                               m.channels)
    assert "the data break reciprocity at θi ≥ 70°" in flagged[0][0] and "inspect" in flagged[0][0]
    # nothing computed for a fit without residual warnings, or for a batch
    assert data_reciprocity([[]], (m.wi, m.wo), m.values, m.mask, m.channels) == [[]]
    assert data_reciprocity([["x"], ["y"]], (m.wi, m.wo), m.values, m.mask,
                            m.channels) == [[], []]


@pytest.mark.parametrize("name", list(inspect_rates.SCENARIOS))
def test_each_injected_defect_is_found_one_seed(name):
    truth, inst, check = inspect_rates.SCENARIOS[name]
    m = bf.simulate(inspect_rates.truth(**truth), "hemispherical",
                    bf.Gonioreflectometer(**inst), seed=1)
    assert check(bf.inspect(m), m), name


@pytest.mark.slow
def test_detection_rates_over_seeds():
    res = inspect_rates.rates(np.arange(40))
    for name, r in res.items():
        if not name.startswith("…"):  # the gain/offset diagnosis: reported, not required
            assert r["rate"] >= 0.95, (name, r)


def test_remedies_mask_and_never_modify(vinyl):
    before = vinyl.mask.copy()
    g = bf.exclude_grazing(vinyl, 60)
    assert not g.mask[vinyl.wi[:, 2] <= np.cos(np.deg2rad(60)) + 1e-12].any()
    assert g.mask.sum() < before.sum()
    o = bf.mask_outliers(vinyl)
    assert before.sum() - o.mask.sum() == bf.inspect(vinyl).outlier_mask.sum()
    np.testing.assert_array_equal(vinyl.mask, before)
    for bad in (0, 95, "x"):
        with pytest.raises(ValueError, match="exclude_grazing"):
            bf.exclude_grazing(vinyl, bad)
    with pytest.raises(ValueError, match="Measurement"):
        bf.inspect("not a measurement")


def test_cli_inspect(tmp_path):
    path = real_file("zemax", "BrownVinyl.bsdf")
    res = runner.invoke(app, ["inspect", str(path), "--json", str(tmp_path / "r.json"),
                              "--figures", str(tmp_path / "fig")])
    assert res.exit_code == 0, res.output
    assert "line 27 column 11" in res.output and "outliers" in res.output
    data = json.loads((tmp_path / "r.json").read_text())
    assert {f["kind"] for f in data["findings"]} == {"outliers", "edge"}
    assert (tmp_path / "fig" / "coverage.png").stat().st_size > 0
    res = runner.invoke(app, ["inspect", str(tmp_path / "missing.bsdf")])
    assert res.exit_code == 2 and "no such file" in res.output
    res = runner.invoke(app, ["fit", str(path), "--exclude-grazing", "0"])
    assert res.exit_code == 2 and "exclude_grazing must be in (0, 90]" in res.output


def test_robust_residuals_follow_huber_and_cauchy():
    e = np.linspace(-0.6, 0.6, 25)[:, None]
    f, y, s = np.exp(e), np.ones_like(e), np.full_like(e, 0.1)
    w = np.ones_like(e)
    u = e / 0.1
    r_h = np.asarray(LOSSES["huber"].residual(f, y, s, None, w))
    rho_h = np.where(np.abs(u) <= HUBER_K, u**2 / 2, HUBER_K * np.abs(u) - HUBER_K**2 / 2)
    np.testing.assert_allclose(r_h**2 / 2, 0.01 * rho_h, rtol=1e-10, atol=EXACT)
    inner = np.abs(u) <= HUBER_K
    np.testing.assert_allclose(r_h[inner], e[inner], rtol=1e-10, atol=EXACT)  # log residual
    r_c = np.asarray(LOSSES["cauchy"].residual(f, y, s, None, w))
    rho_c = CAUCHY_C**2 / 2 * np.log1p((u / CAUCHY_C) ** 2)
    np.testing.assert_allclose(r_c**2 / 2, 0.01 * rho_c, rtol=1e-8, atol=EXACT)
    assert np.all(np.sign(r_c) == np.sign(e)) and np.all(np.sign(r_h) == np.sign(e))
    for name in ("huber", "cauchy"):  # finite gradients at a zero residual
        g = jax.grad(lambda x, n=name: LOSSES[n].residual(x, 1.0, 0.1, None, 1.0))(1.0)
        assert np.isfinite(g) and g == pytest.approx(1.0, rel=1e-6)


def test_offset_model_recovers_stray_light_and_huber_resists_outliers():
    # one small model (Lambert) and size for every fit here: few compilations
    cls = bf.with_offset(bf.Lambert)
    assert cls.NAME == "lambert+offset" and bf.model_class("lambert+offset") is cls
    assert [p.name for p in cls.PARAMS] == ["kd", "b"] and not cls.RECIPROCAL
    plan = bf.hemispherical(theta_step_deg=20.0, phi_step_deg=30.0, theta_max_deg=80.0)
    m = bf.simulate(cls(kd=0.3, b=0.004), plan, bf.Gonioreflectometer.noise_free(), seed=0)
    r = bf.fit(m, cls, loss="log")
    assert r.params["kd"] == pytest.approx(0.3, rel=1e-6)
    assert r.params["b"] == pytest.approx(0.004, rel=1e-5) and r.stderr["b"] < 1e-6
    plain = bf.fit(m, "lambert", loss="log")
    assert abs(plain.params["kd"] - 0.3) > 0.01  # without the term, kd absorbs the offset
    # outliers: a Huber fit of Lambert ignores them, a log fit is pulled
    clean = bf.simulate(bf.Lambert(kd=0.3), plan, bf.Gonioreflectometer.noise_free(), seed=0)
    values = clean.values.copy()
    rows = np.random.default_rng(0).choice(len(values), len(values) // 20, replace=False)
    values[rows] *= 0.05  # one value in twenty corrupted, ×20 too dark
    bad = clean._replace(values=values)
    huber = bf.fit(bad, "lambert", loss="huber").params["kd"]
    log = bf.fit(bad, "lambert", loss="log").params["kd"]
    assert huber == pytest.approx(0.3, rel=1e-3) and abs(log / 0.3 - 1) > 0.1
    with pytest.raises(ValueError, match="already has an offset"):
        bf.with_offset(cls)


def test_spearman_matches_scipy():
    """The reciprocity diagnosis's rank correlation (written out so that a fit does not
    import scipy.stats) equals scipy's, ties included."""
    import scipy.stats

    from brdffit._inspect.reciprocity import spearman

    rng = np.random.default_rng(1)
    for n in (5, 60, 700):
        x = np.round(rng.normal(size=n), 1)  # rounded: ties
        y = 0.3 * x + np.round(rng.normal(size=n), 1)
        ref = scipy.stats.spearmanr(x, y)
        rho, p = spearman(x, y)
        assert rho == pytest.approx(float(ref.statistic), rel=1e-12)
        assert p == pytest.approx(float(ref.pvalue), rel=1e-9)
