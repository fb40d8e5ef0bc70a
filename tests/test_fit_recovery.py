"""Noise-free parameter recovery (issue 5, item 1) and the fit options around it.

Every registered model is fitted from the default multi-start (no initial guess) to
noise-free data and must give back its parameters to RECOVERY_NOISE_FREE relative. The data
come from the simulator and, independently, from directions built here with numpy.
Single-channel fits are padded to one shape (FIT_PAD_MONO) and use the relative loss, so
each model compiles once for the whole test suite (see tests/helpers.py).
"""

import numpy as np
import pytest

import brdffit
from tests.helpers import (
    CARD_MODELS,
    FIT_PAD_MONO,
    FIT_PAD_RGB,
    FIT_TRUTHS,
    LAYERED_MODELS,
    RECOVERY_NOISE_FREE,
)

N = 800
PLAN = brdffit.random_pairs(N, seed=11, theta_max_deg=80.0)
NOISE_FREE = brdffit.Gonioreflectometer.noise_free()


def fit(meas, model, **kw):
    """brdffit.fit on the shared padded shape (RGB: starts on all values, as the goldens)."""
    if meas.n_channels == 1:
        return brdffit.fit(meas, model, pad_to=FIT_PAD_MONO, **kw)
    return brdffit.fit(meas, model, pad_to=FIT_PAD_RGB, subsample=FIT_PAD_RGB, **kw)


def simulated(name: str, **over) -> brdffit.Measurement:
    truth = brdffit.make_model(name, **{**FIT_TRUTHS[name], **over})
    return brdffit.simulate(truth, PLAN, NOISE_FREE, seed=0)


def handmade(name: str, seed: int = 5) -> brdffit.Measurement:
    """Directions drawn here with numpy (half of them near the mirror direction)."""
    rng = np.random.default_rng(seed)
    theta_i = np.arccos(rng.uniform(np.cos(np.deg2rad(75)), 1.0, N))
    theta_o = np.arccos(rng.uniform(np.cos(np.deg2rad(75)), 1.0, N))
    phi_o = rng.uniform(-np.pi, np.pi, N)
    k = N // 2
    theta_o[:k] = np.clip(np.abs(theta_i[:k] + rng.normal(0, 0.2, k)), 0, np.deg2rad(80))
    phi_o[:k] = np.pi + rng.normal(0, 0.2, k)
    wi = np.stack([np.sin(theta_i), np.zeros(N), np.cos(theta_i)], axis=1)
    wo = np.stack([np.sin(theta_o) * np.cos(phi_o), np.sin(theta_o) * np.sin(phi_o),
                   np.cos(theta_o)], axis=1)
    truth = brdffit.make_model(name, **FIT_TRUTHS[name])
    f = np.asarray(truth(wi, wo))
    return brdffit.Measurement(wi=wi, wo=wo, values=f)


def assert_recovered(res: brdffit.FitResult, truth: dict, tol: float = RECOVERY_NOISE_FREE):
    assert res.converged, res.message
    for k, v in truth.items():
        got = np.asarray(res.params[k])
        np.testing.assert_allclose(got, v, rtol=tol, err_msg=f"{res.model_name}.{k}")


# The default suite recovers the card's families and the composed ones a renderer uses
# (ggx, coated-ggx); every other registry model (each compiles its own program, 3–9 s)
# and the layered ones (~40 s) are recovered with the slow tests.
DEFAULT_SUITE_MODELS = set(CARD_MODELS) | {"ggx", "coated-ggx"}


@pytest.mark.parametrize("name", [
    n if n in DEFAULT_SUITE_MODELS and n not in LAYERED_MODELS
    else pytest.param(n, marks=pytest.mark.slow) for n in brdffit.MODELS])
def test_noise_free_recovery_every_model(name):
    assert name in FIT_TRUTHS, f"add a truth for the new model '{name}' to FIT_TRUTHS"
    res = fit(simulated(name), name)
    assert_recovered(res, FIT_TRUTHS[name])
    assert res.loss == "log"  # the default without σ
    assert res.n_samples == N and res.n_params == len(FIT_TRUTHS[name])
    assert res.cost < 1e-12
    if name != "lambert":  # lambert has no shape parameter, so no multi-start
        cls = brdffit.model_class(name)
        assert res.n_starts == (getattr(cls, "N_STARTS", None) or brdffit._fit.defaults.N_STARTS)


@pytest.mark.parametrize("name", ["cook-torrance", "phong", "torrance-sparrow"])
def test_noise_free_recovery_handmade_directions(name):
    res = fit(handmade(name), name)
    assert_recovered(res, FIT_TRUTHS[name])


def test_narrow_and_wide_lobes_recovered_without_a_guess():
    # The grid spans the range: a sharp and a broad lobe are both found from no guess.
    for m in (0.06, 0.9):
        res = fit(simulated("cook-torrance", m=m), "cook-torrance")
        assert_recovered(res, {**FIT_TRUTHS["cook-torrance"], "m": m})
    res = fit(simulated("phong", n=400.0), "phong")
    assert_recovered(res, {**FIT_TRUTHS["phong"], "n": 400.0})


def test_fixed_parameter_is_held_and_others_recovered():
    truth = FIT_TRUTHS["cook-torrance"]
    res = fit(simulated("cook-torrance"), "cook-torrance", fixed={"eta": truth["eta"]})
    assert res.params["eta"] == truth["eta"] and res.stderr["eta"] == 0.0
    assert res.fixed == {"eta": truth["eta"]}
    assert res.n_params == 3 and res.param_labels == ["kd", "ks", "m"]
    assert res.covariance.shape == (3, 3)
    assert_recovered(res, truth)


def test_wrong_fixed_value_shows_in_the_cost():
    truth = FIT_TRUTHS["cook-torrance"]
    good = fit(simulated("cook-torrance"), "cook-torrance", fixed={"eta": truth["eta"]})
    bad = fit(simulated("cook-torrance"), "cook-torrance", fixed={"eta": 2.5})
    assert bad.cost > 1e3 * max(good.cost, 1e-12)


def test_init_and_explicit_starts():
    truth = FIT_TRUTHS["phong"]
    meas = simulated("phong")
    res = fit(meas, "phong", init={"kd": 0.5, "ks": 1.0, "n": 5.0})
    assert res.n_starts == 1
    assert_recovered(res, truth)
    start = brdffit.make_model("phong", kd=0.5, ks=1.0, n=200.0)
    res2 = fit(meas, start)  # a model instance is the starting point
    assert_recovered(res2, truth)
    res3 = fit(meas, "phong", starts=[{"n": 10.0}])
    assert res3.n_starts == 1
    assert_recovered(res3, truth)



def test_rgb_shared_shape_per_channel_amplitudes():
    truth = brdffit.make_model("cook-torrance", kd=[0.5, 0.2, 0.1], ks=[0.4, 0.5, 0.6],
                               m=0.25, eta=1.5)
    meas = brdffit.simulate(truth, PLAN, NOISE_FREE.replace(channels="rgb"), seed=0)
    assert meas.channels == ("r", "g", "b")
    res = fit(meas, "cook-torrance")
    assert res.converged, res.message
    np.testing.assert_allclose(res.params["kd"], [0.5, 0.2, 0.1], rtol=RECOVERY_NOISE_FREE)
    np.testing.assert_allclose(res.params["ks"], [0.4, 0.5, 0.6], rtol=RECOVERY_NOISE_FREE)
    np.testing.assert_allclose(res.params["m"], 0.25, rtol=RECOVERY_NOISE_FREE)
    assert res.n_params == 8
    assert res.param_labels[:3] == ["kd[r]", "kd[g]", "kd[b]"]
    assert res.stderr["kd"].shape == (3,) and res.residuals.shape == (N, 3)
    assert np.asarray(res.model(meas.wi[:2], meas.wo[:2])).shape == (2, 3)


def test_per_channel_independent_fits():
    # Each channel has its own exponent: only independent fits can recover all three.
    ns = [20.0, 40.0, 120.0]
    cols = []
    for n in ns:
        m = simulated("phong", n=n)
        cols.append(m.values[:, 0])
    base = simulated("phong")
    vals = np.stack(cols, axis=1)
    meas = brdffit.Measurement(wi=base.wi, wo=base.wo, values=vals, channels=("r", "g", "b"))
    res = fit(meas, "phong", per_channel=True)
    assert res.converged and res.per_channel
    np.testing.assert_allclose(res.params["n"], ns, rtol=RECOVERY_NOISE_FREE)
    np.testing.assert_allclose(res.params["kd"], 0.3, rtol=RECOVERY_NOISE_FREE)
    assert res.param_labels[:3] == ["kd[r]", "ks[r]", "n[r]"] and res.n_params == 9
    f = np.asarray(res.model(meas.wi, meas.wo))
    np.testing.assert_allclose(f, vals, rtol=1e-6)
    # Shared shape parameters cannot fit three exponents: a clearly worse cost.
    shared = fit(meas, "phong")
    assert shared.cost > 1e3 * max(res.cost, 1e-12)


def test_max_theta_drops_grazing_samples():
    meas = simulated("cook-torrance")
    res = fit(meas, "cook-torrance", max_theta=60.0)
    keep = (meas.wi[:, 2] >= np.cos(np.deg2rad(60)) - 1e-12) & (
        meas.wo[:, 2] >= np.cos(np.deg2rad(60)) - 1e-12)
    assert res.n_samples == int(keep.sum()) < N
    assert np.all(np.isnan(res.residuals[~keep]))
    assert_recovered(res, FIT_TRUTHS["cook-torrance"])


def test_subsampled_start_then_full_refinement():
    # A subsample smaller than the data: starts on the subsample, refinement on everything.
    res = fit(simulated("phong"), "phong", subsample=200)
    assert_recovered(res, FIT_TRUTHS["phong"])
    assert res.n_samples == N


@pytest.mark.parametrize("solver", ["gauss-newton", "dogleg"])
def test_other_solvers(solver):
    res = fit(simulated("phong"), "phong", solver=solver)
    assert res.solver == solver
    assert_recovered(res, FIT_TRUTHS["phong"])


def test_padding_keeps_results():
    meas = simulated("lambert")
    a = brdffit.fit(meas, "lambert")
    b = brdffit.fit(meas, "lambert", pad_to=FIT_PAD_MONO)
    assert b.n_samples == a.n_samples == N and b.residuals.shape == a.residuals.shape == (N, 1)
    np.testing.assert_allclose(b.params["kd"], a.params["kd"], rtol=1e-12)
    np.testing.assert_allclose(b.cost, a.cost, rtol=1e-9, atol=1e-20)


def test_bad_input_gives_one_clear_value_error():
    meas = simulated("phong")
    with pytest.raises(ValueError, match="unknown model 'cook-torrence'.*did you mean"):
        fit(meas, "cook-torrence")
    with pytest.raises(ValueError, match="has no parameter 'eta'"):
        fit(meas, "phong", fixed={"eta": 1.5})
    with pytest.raises(ValueError, match="out of range"):
        fit(meas, "phong", fixed={"kd": 1.5})
    with pytest.raises(ValueError, match="unknown loss"):
        fit(meas, "phong", loss="squared")
    with pytest.raises(ValueError, match="unknown solver"):
        fit(meas, "phong", solver="bfgs")
    no_sigma = brdffit.Measurement(wi=meas.wi, wo=meas.wo, values=meas.values)
    with pytest.raises(ValueError, match="needs measurement uncertainties"):
        fit(no_sigma, "phong", loss="chi2")
    tiny = meas.subset(np.arange(3))
    with pytest.raises(ValueError, match="too few values to fit: 3 valid values for 3"):
        fit(tiny, "phong")
    with pytest.raises(ValueError, match="needs a brdffit.Measurement"):
        brdffit.fit(meas.values, "phong")
