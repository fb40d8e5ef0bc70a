"""Noisy data: are the reported uncertainties honest? (issue 5, item 2)

For every model of NOISY_MODELS (every registered one with ``-m slow``), ≥ 30 noisy
measurements (shot + read noise, ~2 %, from the simulator) are fitted in one batch
(``fit_many``: one compiled program per model). The truth must lie inside the reported 95 %
interval (±1.96 σ) for 90–99 % of the (seed, parameter) pairs: neither too wide nor too
narrow. A hand-made data set (multiplicative Gaussian noise drawn here with numpy) checks the
same independently of the simulator. More seeds: ``-m slow``.
"""

import numpy as np
import pytest

import brdffit
from tests.helpers import CARD_MODELS, COVERAGE_95, FIT_TRUTHS, Z_95

N = 800
SEEDS = 30
SEEDS_SLOW = 200
PLAN = brdffit.random_pairs(N, seed=11, theta_max_deg=80.0)
# Only the detector noise: apertures, jitter, calibration, ... would bias the fits.
NOISY = brdffit.Gonioreflectometer().only("shot-noise", "read-noise")
# The default suite checks the card's families, a long-tailed lobe and a coat with two
# exchangeable lobes (suite time); ``-m slow`` checks every registered model (the
# non-microfacet lobes' own tests check a noisy recovery within 4σ each).
NOISY_MODELS = CARD_MODELS + ("ggx",)  # coated-2ggx (~14 s) joins them with -m slow


def noisy_batch(name: str, n_seeds: int) -> tuple[brdffit.Measurement, np.ndarray, np.ndarray]:
    truth = brdffit.make_model(name, **FIT_TRUTHS[name])
    sims = [brdffit.simulate(truth, PLAN, NOISY, seed=s) for s in range(n_seeds)]
    for s in sims:
        assert s.mask.all(), "this instrument configuration should mask nothing"
    return sims[0], np.stack([s.values for s in sims]), np.stack([s.sigma for s in sims])


def coverage(results, truth: dict) -> tuple[float, list]:
    inside = []
    for r in results:
        for k, v in truth.items():
            inside.append(abs(r.params[k] - v) <= Z_95 * r.stderr[k])
    return float(np.mean(inside)), inside


def check_coverage(name: str, n_seeds: int):
    base, vals, sig = noisy_batch(name, n_seeds)
    results = brdffit.fit_many(base, name, values=vals, sigma=sig)
    assert len(results) == n_seeds
    assert all(r.converged for r in results), [r.message for r in results if not r.converged]
    rel_noise = np.median(sig / vals)
    assert 0.005 < rel_noise < 0.05  # "~2 %" noise, as the issue asks
    frac, _ = coverage(results, FIT_TRUTHS[name])
    lo, hi = COVERAGE_95
    assert lo <= frac <= hi, f"{name}: 95 % intervals hold the truth in {frac:.1%} of cases"
    # σ is honest, so the reduced χ² is ≈ 1.
    red = np.mean([r.reduced_chi2 for r in results])
    assert 0.9 < red < 1.1
    return results, base, vals, sig


@pytest.mark.parametrize("name", NOISY_MODELS)
def test_uncertainties_are_honest(name):
    results, base, vals, sig = check_coverage(name, SEEDS)
    if name == "lambert":
        # fit_many and fit run the same program: the same answer for one item.
        one = brdffit.Measurement(wi=base.wi, wo=base.wo, values=vals[3], sigma=sig[3])
        single = brdffit.fit(one, name)
        np.testing.assert_allclose(single.params["kd"], results[3].params["kd"], rtol=1e-10)
        np.testing.assert_allclose(single.stderr["kd"], results[3].stderr["kd"], rtol=1e-8)


@pytest.mark.slow
@pytest.mark.parametrize("name", list(brdffit.MODELS))
def test_uncertainties_are_honest_many_seeds(name):
    check_coverage(name, SEEDS_SLOW)


def test_handmade_multiplicative_noise_coverage():
    # Independent of the simulator: 2 % multiplicative Gaussian noise with σ reported.
    name = "cook-torrance"
    truth = brdffit.make_model(name, **FIT_TRUTHS[name])
    base, _, _ = noisy_batch(name, 1)
    f = np.asarray(truth(base.wi, base.wo))[:, None]
    sig = 0.02 * f
    rng = np.random.default_rng(2024)
    vals = f + sig * rng.standard_normal((SEEDS,) + f.shape)
    results = brdffit.fit_many(base, name, values=vals, sigma=sig)
    frac, _ = coverage(results, FIT_TRUTHS[name])
    lo, hi = COVERAGE_95
    assert lo <= frac <= hi, f"coverage {frac:.1%}"
    # The scatter of the estimates matches the reported standard errors (within sampling).
    est = np.array([r.params["ks"] for r in results])
    se = np.median([r.stderr["ks"] for r in results])
    assert 0.6 < np.std(est, ddof=1) / se < 1.5


def test_fit_many_list_of_measurements_with_different_geometry():
    truth = brdffit.make_model("lambert", kd=0.4)
    ms = [brdffit.simulate(truth, brdffit.random_pairs(50, seed=s), NOISY, seed=s)
          for s in range(3)]
    ms.append(brdffit.simulate(truth, brdffit.random_pairs(40, seed=9), NOISY, seed=9))
    results = brdffit.fit_many(ms, "lambert")
    assert [r.n_samples for r in results] == [50, 50, 50, 40]
    for r in results:
        assert r.converged and abs(r.params["kd"] - 0.4) < 5 * r.stderr["kd"]
    with pytest.raises(ValueError, match="per_channel"):
        brdffit.fit_many(ms, "lambert", per_channel=True)
    with pytest.raises(ValueError, match=r"values must have shape \(B, 50, 1\)"):
        brdffit.fit_many(ms[0], "lambert", values=np.ones((2, 49, 1)))
