"""FitResult: statistics from their definitions, and the JSON round trip."""

import json
import math

import numpy as np
import pytest

import brdffit
from tests.helpers import FIT_PAD_MONO, FIT_TRUTHS

N = 800
PLAN = brdffit.random_pairs(N, seed=11, theta_max_deg=80.0)
NOISY = brdffit.Gonioreflectometer().only("shot-noise", "read-noise")


@pytest.fixture(scope="module")
def result():
    truth = brdffit.make_model("phong", **FIT_TRUTHS["phong"])
    meas = brdffit.simulate(truth, PLAN, NOISY, seed=7)
    # classic errors: the covariance checked below is s²(JᵀJ)⁻¹ (the default here is robust)
    return meas, brdffit.fit(meas, "phong", loss="relative", pad_to=FIT_PAD_MONO,
                             errors="classic")


def test_statistics_follow_their_definitions(result):
    meas, res = result
    f = np.asarray(res.model(meas.wi, meas.wo))[:, None]
    r = f / meas.values - 1.0
    np.testing.assert_allclose(res.residuals, r, rtol=1e-9, atol=1e-12)
    ss = float(np.sum(r**2))
    assert res.cost == pytest.approx(0.5 * ss, rel=1e-9)
    assert res.rmse == pytest.approx(math.sqrt(ss / N), rel=1e-9)
    chi2 = float(np.sum(((f - meas.values) / meas.sigma) ** 2))
    assert res.chi2 == pytest.approx(chi2, rel=1e-9)
    assert res.reduced_chi2 == pytest.approx(chi2 / (N - 3), rel=1e-9)
    assert res.aic == pytest.approx(N * math.log(ss / N) + 6, rel=1e-9)
    assert res.bic == pytest.approx(N * math.log(ss / N) + 3 * math.log(N), rel=1e-9)
    assert res.n_samples == N and res.n_params == 3 and res.param_labels == ["kd", "ks", "n"]
    # Covariance from the Jacobian, scaled by the residual variance (σ not used by 'relative').
    eps = 1e-6
    x0 = np.array([res.params[k] for k in ("kd", "ks", "n")])
    J = []
    for i in range(3):
        xp, xm = x0.copy(), x0.copy()
        xp[i] *= 1 + eps
        xm[i] *= 1 - eps
        fp = np.asarray(brdffit.make_model("phong", kd=xp[0], ks=xp[1], n=xp[2])(meas.wi, meas.wo))
        fm = np.asarray(brdffit.make_model("phong", kd=xm[0], ks=xm[1], n=xm[2])(meas.wi, meas.wo))
        J.append((fp - fm) / (2 * eps * x0[i]) / meas.values[:, 0])
    J = np.stack(J, axis=1)
    cov = np.linalg.inv(J.T @ J) * ss / (N - 3)
    np.testing.assert_allclose(res.covariance, cov, rtol=1e-4)
    np.testing.assert_allclose(res.stderr["n"], math.sqrt(cov[2, 2]), rtol=1e-4)
    np.testing.assert_allclose(np.diag(res.correlation), 1.0)
    assert np.all(np.abs(res.correlation) <= 1.0)
    assert res.wall_time_s > 0 and res.n_steps > 0


def test_json_round_trip(result):
    meas, res = result
    text = res.to_json()
    d = json.loads(text)
    assert d["model_name"] == "phong" and d["loss"] == "relative" and d["converged"] is True
    back = brdffit.FitResult.from_json(text)
    for k in res.params:
        assert back.params[k] == res.params[k] and back.stderr[k] == res.stderr[k]
    np.testing.assert_array_equal(back.covariance, res.covariance)
    for f in ("cost", "rmse", "chi2", "reduced_chi2", "aic", "bic", "n_samples", "n_params",
              "converged", "message", "n_steps", "loss", "channels", "param_labels"):
        assert getattr(back, f) == getattr(res, f), f
    # The rebuilt model is the fitted model.
    np.testing.assert_allclose(back.model(meas.wi, meas.wo), res.model(meas.wi, meas.wo),
                               rtol=1e-15)
    assert "phong" in res.summary() and "±" in res.summary()


def test_json_of_channels_and_non_finite_values():
    wi = np.tile([0.0, 0.0, 1.0], (5, 1))
    meas = brdffit.Measurement(wi=wi, wo=wi, values=np.full((5, 2), 0.1), channels=("a", "b"))
    res = brdffit.fit(meas, "lambert")
    assert res.params["kd"].shape == (2,)
    res.stderr["kd"] = np.array([np.inf, 0.1])
    text = res.to_json()
    json.loads(text)  # strict JSON: inf is written as a string
    back = brdffit.FitResult.from_json(text)
    assert np.isinf(back.stderr["kd"][0]) and back.channels == ("a", "b")
    with pytest.raises(ValueError, match="not a brdffit fit result"):
        brdffit.FitResult.from_json('{"format": "other"}')
    with pytest.raises(ValueError, match="malformed"):
        brdffit.FitResult.from_json("{not json")


def test_covariance_of_determined_and_undetermined_parameters():
    import jax

    from brdffit._fit.statistics import _covariance

    cov_of = jax.jit(_covariance)
    rng = np.random.default_rng(0)
    A = rng.normal(size=(60, 3)) * [1.0, 1e3, 1e-2]  # columns on very different scales
    H = A.T @ A
    cov, corr, ident, se = (np.asarray(a) for a in cov_of(H, np.float64(2.5)))
    ref = 2.5 * np.linalg.inv(H)
    np.testing.assert_allclose(cov, ref, rtol=1e-10)
    np.testing.assert_allclose(se, np.sqrt(np.diag(ref)), rtol=1e-10)
    np.testing.assert_allclose(corr, ref / np.outer(se, se), rtol=1e-10, atol=1e-15)
    assert ident.all()
    # Two parameters that enter only through their sum, and one the data never touch, next
    # to a determined one; and a batch of two fits (leading axis).
    B = np.column_stack([A[:, 0], A[:, 1], A[:, 1], np.zeros(60)])
    Hb = np.stack([B.T @ B, np.eye(4)])
    cov, corr, ident, se = (np.asarray(a) for a in cov_of(Hb, np.array([1.0, 4.0])))
    assert ident.tolist() == [[True, False, False, False], [True, True, True, True]]
    assert np.isfinite(se[0, 0]) and np.all(np.isinf(se[0, 1:]))
    assert np.all(np.isinf(cov[0, 1:, :])) and np.all(np.isinf(cov[0, :, 1:]))
    np.testing.assert_array_equal(corr[0, 1:, 1:], np.eye(3))
    np.testing.assert_allclose(cov[1], 4.0 * np.eye(4), rtol=1e-14)
    # A non-finite JᵀJ (a failed fit) gives undetermined parameters, not an exception.
    _, _, ident, se = (np.asarray(a) for a in cov_of(np.full((2, 2), np.nan), np.float64(1.0)))
    assert not ident.any() and np.all(np.isinf(se))
    cov, corr, ident, se = cov_of(np.zeros((0, 0)), np.float64(1.0))
    assert cov.shape == (0, 0) and ident.shape == (0,)


def test_single_fit_at_a_bound_gets_the_direct_jacobian(monkeypatch):
    # No diffuse part: kd runs to its bound 0, where the solver's JᵀJ (in the unconstrained
    # u) cannot be turned into JᵀJ in x; the fit then evaluates JᵀJ at the optimum directly
    # (a program of its own) and its statistics are those of that JᵀJ.
    import jax

    from brdffit._fit import prepare, single
    from tests.helpers import random_hemisphere_pairs

    wi, wo = random_hemisphere_pairs(200, 3, lift=0.2)  # as tests/test_fit_pool.py's batch
    pure_lobe = brdffit.make_model("cook-torrance", kd=0.0, ks=0.6, m=0.9, eta=1.6)
    noise = np.random.default_rng(0).standard_normal(200)
    y = np.asarray(pure_lobe(wi, wo)) * (1.0 + 0.02 * noise)
    meas = brdffit.Measurement(wi=wi, wo=wo, values=y[:, None])
    calls = []
    real = single._direct_statistics_jit

    def counted(*a):
        calls.append(1)
        return real(*a)

    monkeypatch.setattr(single, "_direct_statistics_jit", counted)
    r = brdffit.fit(meas, "cook-torrance", loss="absolute", errors="classic")
    assert calls == [1]  # the solver's JᵀJ was not usable: evaluated directly
    assert r.params["kd"] < 1e-6 and "kd is at its lower bound" in r.message
    assert np.all(np.isfinite(r.covariance))
    # the reference: JᵀJ of the residuals w.r.t. the physical parameters at the optimum
    prob = prepare(meas, "cook-torrance", loss="absolute")
    x = np.array([r.params[k] for k in ("kd", "ks", "m", "eta")])
    J = np.asarray(jax.jit(jax.jacfwd(prob.residuals_at_x))(x))
    s2 = 2.0 * r.cost / (200 - 4)
    ref = s2 * np.linalg.inv(J.T @ J)
    np.testing.assert_allclose(r.covariance, ref, rtol=1e-6)
