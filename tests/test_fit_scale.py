"""Fitting data of unknown scale (issue 22, item 3: the pab-opto detector current): the
overall scale is profiled out of the amplitudes, the BRDF is normalised to a stated albedo
at the measured incidence, and the scale is reported with its error."""

import dataclasses
import json
import math

import numpy as np
import pytest
from typer.testing import CliRunner

import brdffit
from brdffit._cli import app
from brdffit._fit.scale import reference_theta
from brdffit._properties import directional_albedo
from tests.helpers import FIT_PAD_MONO, FIT_PAD_RGB, FIT_TRUTHS, real_file

N = 800
PLAN = brdffit.random_pairs(N, seed=11, theta_max_deg=80.0)
GAIN = 250.0  # signal per 1/sr: amplitudes in signal units would break kd ≤ 1


def in_signal_units(m: brdffit.Measurement, gain) -> brdffit.Measurement:
    """A measurement as a relative instrument records it: gain × f_r, units unknown."""
    g = np.broadcast_to(np.asarray(gain, dtype=float), (m.n_channels,))
    return brdffit.Measurement(
        wi=m.wi, wo=m.wo, values=m.values * g, mask=m.mask, channels=m.channels,
        sigma=None if m.sigma is None else m.sigma * g,
        metadata={"unknown_scale": True, "signal_units": "nA"})


def ref_direction(m):
    t = reference_theta(m)
    return np.array([math.sin(t), 0.0, math.cos(t)])


def truth_albedo(truth, m):
    return np.atleast_1d(directional_albedo(truth, ref_direction(m), fixed="wi"))


def test_free_scale_recovers_the_brdf_and_the_gain_from_noise_free_data():
    truth = brdffit.make_model("cook-torrance", **FIT_TRUTHS["cook-torrance"])
    f = brdffit.simulate(truth, PLAN, brdffit.Gonioreflectometer.noise_free(), seed=0)
    m = in_signal_units(f, GAIN)
    rho = truth_albedo(truth, m)
    res = brdffit.fit(m, "cook-torrance", albedo=float(rho[0]), loss="relative",
                      pad_to=FIT_PAD_MONO)
    assert res.converged, res.message
    for k, v in FIT_TRUTHS["cook-torrance"].items():
        np.testing.assert_allclose(res.params[k], v, rtol=2e-3, err_msg=k)
    np.testing.assert_allclose(res.scale.value, [GAIN], rtol=2e-3)
    assert res.scale.units == "nA"
    # the reported BRDF has the stated albedo at the reference incidence
    np.testing.assert_allclose(truth_albedo(res.model, m), rho, rtol=1e-3)
    # and s · f_r reproduces the signal
    pred = np.asarray(res.signal_model(m.wi, m.wo))
    np.testing.assert_allclose(pred, m.values[:, 0], rtol=1e-5)


def test_a_fit_in_signal_units_without_the_scale_is_pinned_at_the_kd_bound():
    """Why the scale must be free: the same data taken as f_r in 1/sr cannot be fitted."""
    truth = brdffit.make_model("lambert", kd=0.45)
    f = brdffit.simulate(truth, PLAN, brdffit.Gonioreflectometer.noise_free(), seed=0)
    m = in_signal_units(f, GAIN)
    known = brdffit.fit(m, "lambert", scale="known", loss="relative", pad_to=FIT_PAD_MONO)
    assert known.scale is None
    assert any("upper bound" in w for w in known.warnings), known.warnings
    free = brdffit.fit(m, "lambert", loss="relative", pad_to=FIT_PAD_MONO)
    assert free.params["kd"] == pytest.approx(1.0, rel=1e-9)  # per unit albedo: all of it
    assert free.stderr["kd"] < 1e-9  # fixed by the convention, not by the data
    np.testing.assert_allclose(free.scale.value, [GAIN * 0.45], rtol=2e-3)


def test_the_scale_error_matches_its_scatter_over_noisy_sessions():
    """The delta-method error of s against the scatter of s over 40 noisy sessions. The noise
    is Gaussian with the stated σ (2 % of f_r), so the fit's own covariance is right and the
    test sees only the propagation to s (the simulator's sessions add a calibration error
    and σ that the fit's covariance does not carry: the uncertainty issue's subject)."""
    truth = brdffit.make_model("phong", **FIT_TRUTHS["phong"])
    f = brdffit.simulate(truth, brdffit.random_pairs(300, seed=3, theta_max_deg=75.0),
                         brdffit.Gonioreflectometer.noise_free(), seed=0)
    rng = np.random.default_rng(7)
    values, errors = [], []
    for _ in range(40):
        noisy = dataclasses.replace(f, values=f.values * (1 + 0.02 * rng.standard_normal(
            f.values.shape)), sigma=0.02 * f.values)
        res = brdffit.fit(in_signal_units(noisy, GAIN), "phong", pad_to=FIT_PAD_MONO)
        assert res.converged, res.message
        values.append(res.scale.value[0])
        errors.append(res.scale.stderr[0])
    ratio = np.std(values, ddof=1) / np.median(errors)
    assert 0.7 < ratio < 1.35, (ratio, np.std(values, ddof=1), np.median(errors))
    expected = GAIN * truth_albedo(truth, f)[0]
    assert abs(np.mean(values) - expected) < 4 * np.median(errors) / math.sqrt(40) + 1e-3 * expected


def test_per_channel_fits_report_one_scale_per_channel():
    truth = brdffit.make_model("phong", kd=np.array([0.3, 0.2, 0.1]),
                               ks=np.array([0.4, 0.4, 0.4]), n=40.0)
    f = brdffit.simulate(truth, PLAN, brdffit.Gonioreflectometer.noise_free(), seed=0)
    gains = [10.0, 200.0, 3000.0]
    m = in_signal_units(f, gains)
    shared = brdffit.fit(m, "phong", loss="relative", pad_to=FIT_PAD_RGB,
                         subsample=FIT_PAD_RGB)
    split = brdffit.fit(m, "phong", loss="relative", per_channel=True, pad_to=FIT_PAD_MONO)
    rho = truth_albedo(truth, m)
    for res in (shared, split):
        assert res.converged, res.message
        assert res.scale.value.shape == (3,)
        np.testing.assert_allclose(res.scale.value, np.array(gains) * rho, rtol=2e-3)
        np.testing.assert_allclose(res.params["n"], 40.0, rtol=2e-3)
        np.testing.assert_allclose(truth_albedo(res.model, m), 1.0, rtol=1e-3)
    back = brdffit.FitResult.from_json(split.to_json())
    np.testing.assert_array_equal(back.scale.value, split.scale.value)


def test_scale_options_are_checked():
    m = in_signal_units(brdffit.simulate(brdffit.make_model("lambert", kd=0.45), PLAN,
                                         brdffit.Gonioreflectometer.noise_free(), seed=0),
                        GAIN)
    with pytest.raises(ValueError, match="kd cannot be held fixed"):
        brdffit.fit(m, "phong", fixed={"kd": 0.2})
    with pytest.raises(ValueError, match="albedo must lie in"):
        brdffit.fit(m, "lambert", albedo=1.5)
    with pytest.raises(ValueError, match="scale must be"):
        brdffit.fit(m, "lambert", scale="fixed")
    with pytest.raises(ValueError, match="albedo normalises"):
        brdffit.fit(m, "lambert", scale="known", albedo=0.5)


@pytest.fixture(scope="module")
def golden():
    return brdffit.read_measurement(real_file("pab-opto", "golden_paper.txt"))


def test_the_golden_paper_is_fitted_with_a_free_scale_by_default(golden):
    res = brdffit.fit(golden, "torrance-sparrow")
    assert res.converged, res.message
    assert res.scale is not None and res.scale.units == "uA"
    assert res.scale.theta_ref_deg == pytest.approx(26.8421, abs=1e-3)
    assert 0 < res.scale.stderr[0] < 0.05 * res.scale.value[0]
    np.testing.assert_allclose(truth_albedo(res.model, golden), 1.0, rtol=1e-3)
    known = brdffit.fit(golden, "torrance-sparrow", scale="known")
    # the same fit: the signal model agrees with the fit in signal units
    np.testing.assert_allclose(np.asarray(res.signal_model(golden.wi, golden.wo)),
                               np.asarray(known.model(golden.wi, golden.wo)), rtol=1e-6)
    assert res.cost == pytest.approx(known.cost, rel=1e-9)
    back = brdffit.FitResult.from_json(res.to_json())
    assert back.scale.describe() == res.scale.describe()
    assert "uA·sr" in res.summary()


def test_cli_reports_the_scale_and_checks_its_options(tmp_path):
    path = real_file("pab-opto", "golden_paper.txt")
    runner = CliRunner()
    out = runner.invoke(app, ["fit", str(path), "-m", "lambert", "--json"])
    assert out.exit_code == 0, out.output
    scale = json.loads(out.output)["scale"]
    assert scale["units"] == "uA" and scale["albedo"] == [1.0]
    half = runner.invoke(app, ["fit", str(path), "-m", "lambert", "--json", "--albedo", "0.5"])
    assert json.loads(half.output)["scale"]["value"][0] == pytest.approx(2 * scale["value"][0])
    known = runner.invoke(app, ["fit", str(path), "-m", "lambert", "--json", "--scale", "known"])
    assert "scale" not in json.loads(known.output)
    for bad in (["--scale", "maybe"], ["--albedo", "0"], ["--albedo", "x"],
                ["--fix", "kd=0.5"]):
        r = runner.invoke(app, ["fit", str(path), "-m", "lambert", *bad])
        assert r.exit_code == 2, (bad, r.output)
        assert "Traceback" not in r.output


def test_fit_many_profiles_the_scale_of_the_items_that_need_it():
    truth = brdffit.make_model("phong", **FIT_TRUTHS["phong"])
    f = brdffit.simulate(truth, PLAN, brdffit.Gonioreflectometer.noise_free(), seed=0)
    g = in_signal_units(f, GAIN)
    opts = dict(loss="relative", pad_to=FIT_PAD_MONO, starts=4)
    many = brdffit.fit_many([g, f], "phong", **opts)
    one = brdffit.fit(g, "phong", **opts)
    assert many[1].scale is None
    np.testing.assert_allclose(many[0].scale.value, one.scale.value, rtol=1e-8)
    for k in ("kd", "ks", "n"):
        np.testing.assert_allclose(many[0].params[k], one.params[k], rtol=1e-8)
        np.testing.assert_allclose(many[0].params[k], many[1].params[k] * (
            1.0 if k == "n" else GAIN / one.scale.value[0]), rtol=1e-6)
    stacked = brdffit.fit_many(g, "phong", values=np.stack([g.values, 2 * g.values]), **opts)
    np.testing.assert_allclose(stacked[1].scale.value, 2 * stacked[0].scale.value, rtol=1e-8)
