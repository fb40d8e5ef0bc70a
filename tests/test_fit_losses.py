"""The residual definitions (brdffit.LOSSES): formulas, masking, and fits with each loss."""

import dataclasses

import numpy as np
import pytest

import brdffit
from brdffit._losses import CBRT_FLOOR, LOSSES
from tests.helpers import EXACT, FIT_PAD_MONO, FIT_TRUTHS, RECOVERY_NOISE_FREE

F = np.array([[0.5], [2.0], [0.1]])
Y = np.array([[0.4], [2.5], [0.1]])
SIG = np.array([[0.1], [0.2], [0.05]])
COS = np.array([[0.9], [0.5], [0.2]])
W = np.array([[1.0], [4.0], [0.25]])


def residual(name, w=W):
    return np.asarray(LOSSES[name].residual(F, Y, SIG, COS, w))


def test_every_loss_is_documented_with_its_formula():
    assert set(LOSSES) == {"relative", "absolute", "chi2", "log", "log-floor", "ngan", "low-log",
                           "cube-root", "huber", "cauchy"}
    doc = brdffit._losses.__doc__
    for name, loss in LOSSES.items():
        assert f"``{name}``" in doc and loss.description
    assert "Ngan" in doc and "Löw" in doc


def test_residual_formulas():
    sw = np.sqrt(W)
    np.testing.assert_allclose(residual("relative"), sw * (F / Y - 1), rtol=EXACT)
    np.testing.assert_allclose(residual("absolute"), sw * (F - Y), rtol=EXACT)
    np.testing.assert_allclose(residual("chi2"), sw * (F - Y) / SIG, rtol=EXACT)
    np.testing.assert_allclose(residual("log"), sw * np.log(F / Y), rtol=EXACT, atol=EXACT)
    np.testing.assert_allclose(residual("ngan"), sw * (F - Y) * COS, rtol=EXACT)
    # log-floor: its sigma argument is the floor ε
    np.testing.assert_allclose(residual("log-floor"), sw * np.log((F + SIG) / (Y + SIG)),
                               rtol=EXACT, atol=EXACT)
    np.testing.assert_allclose(
        residual("low-log"), sw * (np.log1p(F * COS) - np.log1p(Y * COS)), rtol=EXACT, atol=EXACT)
    np.testing.assert_allclose(
        residual("cube-root"), sw * (np.cbrt(F * COS) - np.cbrt(Y * COS)), rtol=EXACT, atol=EXACT)


def test_guards_keep_values_and_gradients_finite():
    import jax
    import jax.numpy as jnp

    zero = jnp.zeros((1, 1))
    for name in ("log", "cube-root", "low-log"):
        loss = LOSSES[name]

        def r(f, loss=loss):
            return jnp.sum(loss.residual(f, jnp.ones((1, 1)), 1.0, jnp.ones((1, 1)), 1.0))

        assert np.isfinite(float(r(zero))) and np.isfinite(float(jax.grad(r)(zero)[0, 0]))
    assert CBRT_FLOOR > 0


def test_loss_selection_and_masking():
    wi = np.tile([0.0, 0.0, 1.0], (4, 1))
    vals = np.array([0.1, 0.0, 0.2, 0.3])
    m = brdffit.Measurement(wi=wi, wo=wi, values=vals)
    assert brdffit._losses.get_loss(None, False).name == "log"
    assert brdffit._losses.get_loss(None, True).name == "chi2"
    res = brdffit.fit(m, "lambert", loss="log")  # f_meas = 0 is masked for log
    assert res.n_samples == 3 and np.isnan(res.residuals[1, 0])
    assert res.loss == "log" and np.isfinite(res.params["kd"])
    with pytest.raises(ValueError, match="did you mean 'low-log'"):
        brdffit.fit(m, "lambert", loss="lowlog")


@pytest.mark.parametrize("loss", ["relative", "log", "ngan"])
def test_noise_free_recovery_with_loss(loss):
    truth = FIT_TRUTHS["phong"]
    meas = brdffit.simulate(brdffit.make_model("phong", **truth),
                            brdffit.random_pairs(800, seed=11, theta_max_deg=80.0),
                            brdffit.Gonioreflectometer.noise_free(), seed=0)
    res = brdffit.fit(meas, "phong", loss=loss, pad_to=FIT_PAD_MONO)
    assert res.converged and res.loss == loss
    for k, v in truth.items():
        np.testing.assert_allclose(res.params[k], v, rtol=RECOVERY_NOISE_FREE)


@pytest.mark.slow
@pytest.mark.parametrize("loss", ["absolute", "low-log", "cube-root", "chi2"])
def test_noise_free_recovery_with_other_losses(loss):
    truth = FIT_TRUTHS["phong"]
    meas = brdffit.simulate(brdffit.make_model("phong", **truth),
                            brdffit.random_pairs(800, seed=11, theta_max_deg=80.0),
                            brdffit.Gonioreflectometer.noise_free(), seed=0)
    meas = brdffit.Measurement(wi=meas.wi, wo=meas.wo, values=meas.values,
                               sigma=0.01 * meas.values)
    res = brdffit.fit(meas, "phong", loss=loss)
    assert res.converged and res.loss == loss
    for k, v in truth.items():
        np.testing.assert_allclose(res.params[k], v, rtol=RECOVERY_NOISE_FREE)


def test_weights_and_solid_angle_for_ngan():
    truth = brdffit.make_model("lambert", kd=0.3)
    meas = brdffit.simulate(truth, brdffit.random_pairs(60, seed=1),
                            brdffit.Gonioreflectometer.noise_free(), seed=0)
    w = np.linspace(0.5, 2.0, 60)
    res = brdffit.fit(meas, "lambert", loss="ngan", weights=w)
    np.testing.assert_allclose(res.params["kd"], 0.3, rtol=RECOVERY_NOISE_FREE)
    with pytest.raises(ValueError, match=r"weights must have shape \(60,\)"):
        brdffit.fit(meas, "lambert", loss="ngan", weights=np.ones(5))
    with pytest.raises(ValueError, match="finite and ≥ 0"):
        brdffit.fit(meas, "lambert", weights=-w)


def test_log_floor_takes_its_floor_from_each_channel_and_ignores_sigma():
    truth = brdffit.make_model("phong", kd=[0.3, 0.03], ks=[0.4, 0.1], n=40.0)
    instrument = dataclasses.replace(brdffit.Gonioreflectometer.noise_free(),
                                     channels="450nm,550nm")
    meas = brdffit.simulate(truth, brdffit.random_pairs(800, seed=11, theta_max_deg=80.0),
                            instrument, seed=0)
    eps = brdffit._losses.floor_of(meas.values, meas.mask)
    np.testing.assert_allclose(eps, 1e-3 * np.median(meas.values, axis=0), rtol=EXACT)
    noisy = brdffit.Measurement(wi=meas.wi, wo=meas.wo, channels=meas.channels,
                                values=meas.values * (1 + 0.02 * np.random.default_rng(0)
                                                      .standard_normal(meas.values.shape)))
    res = brdffit.fit(noisy, "phong", loss="log-floor", pad_to=FIT_PAD_MONO * 2)
    f = np.asarray(res.model(noisy.wi, noisy.wo))
    eps = brdffit._losses.floor_of(noisy.values, noisy.mask)
    by_hand = 0.5 * np.sum(np.log((f + eps) / (noisy.values + eps)) ** 2)
    assert res.cost == pytest.approx(by_hand, rel=1e-10)
    with_sigma = brdffit.Measurement(wi=noisy.wi, wo=noisy.wo, values=noisy.values,
                                     channels=noisy.channels, sigma=0.02 * noisy.values)
    same = brdffit.fit(with_sigma, "phong", loss="log-floor", pad_to=FIT_PAD_MONO * 2)
    assert same.cost == pytest.approx(res.cost, rel=1e-12)
    many = brdffit.fit_many([noisy], "phong", loss="log-floor", pad_to=FIT_PAD_MONO * 2,
                            starts=4)
    assert many[0].cost == pytest.approx(res.cost, rel=1e-9)
