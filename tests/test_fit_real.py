"""Real measured data: the Cornell and Zemax files of the shared real-data folder.

Every registered model is fitted to each file (the Cornell files at 550 nm) and must
converge to a cost no worse than a careful scipy ``least_squares`` multi-start (trust-region
reflective with bounds, the exact Jacobian, starts over a grid of the shape parameters)
minimising the same loss, computed here.
"""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import least_squares

import brdffit
from tests.helpers import FIT_PAD_MONO, REAL_COST_SLACK, SCIPY_CHECKED_MODELS, real_file

FILES = [("cornell", "acryl_blue.astm"), ("cornell", "cayman.astm"), ("zemax", "BrownVinyl.bsdf")]
# The acrylic's scipy multi-start takes ~50 s per model (its lobe is finer than the sampling,
# so every start works hard); it runs with the slow tests, the other two files by default.
SLOW_FILES = {"acryl_blue.astm"}
CORNELL_CHANNEL = "550nm"
OPEN_END = 1e-9  # scipy's bounds are closed: open ends are moved inside by this (relative)
GRID = 3  # scipy starts per shape parameter


def load(parts) -> brdffit.Measurement:
    meas = brdffit.read_measurement(real_file(*parts))
    if meas.n_channels > 1:
        meas = meas.select_channels(CORNELL_CHANNEL)
    return meas


@pytest.fixture(scope="module", ids=[f[1] for f in FILES], params=[
    pytest.param(f, marks=pytest.mark.slow) if f[1] in SLOW_FILES else f for f in FILES])
def measurement(request):
    return load(request.param)


def scipy_best_cost(meas: brdffit.Measurement, name: str) -> float:
    """½ Σ (f_model/f_meas − 1)² minimised by scipy from a grid of starts."""
    cls = brdffit.model_class(name)
    keep = meas.mask[:, 0] & (meas.values[:, 0] > 0)
    # Pad to one shape so the jitted residual compiles once per model for all files.
    n = FIT_PAD_MONO
    wi = np.tile([0.0, 0.0, 1.0], (n, 1))
    wo = wi.copy()
    y = np.ones(n)
    w = np.zeros(n)
    k = int(keep.sum())
    wi[:k], wo[:k], y[:k], w[:k] = meas.wi[keep], meas.wo[keep], meas.values[keep, 0], 1.0
    g = brdffit.geometry(jnp.asarray(wi), jnp.asarray(wo))
    names = [p.name for p in cls.PARAMS]

    def resid(x, g, y, w):
        model = cls(**{nm: x[i] for i, nm in enumerate(names)})
        return w * (model.evaluate(g) / y - 1.0)

    r = jax.jit(resid)
    jac = jax.jit(jax.jacfwd(resid))
    lo = [p.lower + (OPEN_END * max(1.0, abs(p.lower)) if p.lower_open else 0.0)
          for p in cls.PARAMS]
    hi = [p.upper for p in cls.PARAMS]
    shape = [p for p in cls.PARAMS if not p.per_channel]
    axes = [p.spread(GRID) for p in shape]
    best = np.inf
    for combo in itertools.product(*axes) if shape else [()]:
        x0 = np.array([p.default for p in cls.PARAMS], float)
        for p, v in zip(shape, combo, strict=True):
            x0[names.index(p.name)] = v
        sol = least_squares(lambda x: np.asarray(r(x, g, y, w)), x0,
                            jac=lambda x: np.asarray(jac(x, g, y, w)), bounds=(lo, hi),
                            method="trf", x_scale="jac", xtol=1e-10, ftol=1e-10, gtol=1e-10,
                            max_nfev=500)
        best = min(best, float(sol.cost))
    return best


@pytest.mark.parametrize("name", SCIPY_CHECKED_MODELS)
def test_real_fit_converges_and_matches_scipy(measurement, name):
    res = brdffit.fit(measurement, name, loss="relative", pad_to=FIT_PAD_MONO)
    assert res.converged, res.message
    for v in res.params.values():
        assert np.all(np.isfinite(v))
    ref = scipy_best_cost(measurement, name)
    assert res.cost <= ref * (1 + REAL_COST_SLACK) + 1e-12, (
        f"{name}: brdffit cost {res.cost:.10g} > scipy multi-start {ref:.10g}")


# The default loss on real spectral files: the diffuse level far from the mirror direction
# (θh > DIFFUSE_THETA_H) as the fit predicts it, against the data, per wavelength, for the
# registered model that meets it best on each file (on cayman torrance-sparrow has the lower
# AIC but a diffuse level 0.37–2.5× the data's at 510–570 nm; cook-torrance 0.57–1.47×).
DIFFUSE_THETA_H = 40.0
DIFFUSE_RATIO = (0.5, 2.0)
DIFFUSE_BAND = (420.0, 680.0)  # nm
# Wavelengths where most far values are printed as 0 (below the file's print quantum: the
# blue acrylic at 530–680 nm) carry no diffuse level to compare with: the median of the few
# positive values is the noise's, biased high.
DIFFUSE_MIN_POSITIVE = 0.5
BEST_MODEL = {"acryl_blue.astm": "torrance-sparrow", "cayman.astm": "cook-torrance"}


@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow) if n in SLOW_FILES
                                  else n for n in sorted(BEST_MODEL)])
def test_default_loss_fits_the_diffuse_level_of_real_paints(name):
    meas = brdffit.read_measurement(real_file("cornell", name))
    assert meas.sigma is None
    best = brdffit.fit(meas, BEST_MODEL[name])  # the default loss
    assert best.loss == "log" and best.converged, best.message
    g = brdffit.geometry(meas.wi, meas.wo)
    far = np.degrees(np.arccos(np.clip(np.asarray(g.cos_theta_h), -1.0, 1.0))) > DIFFUSE_THETA_H
    f = np.asarray(best.model(meas.wi, meas.wo)).reshape(meas.n_samples, -1)
    checked, bad = 0, {}
    for i, ch in enumerate(meas.channels):
        if not DIFFUSE_BAND[0] <= float(ch.removesuffix("nm")) <= DIFFUSE_BAND[1]:
            continue
        pos = far & meas.mask[:, i] & (meas.values[:, i] > 0)
        if pos.sum() < DIFFUSE_MIN_POSITIVE * (far & meas.mask[:, i]).sum():
            continue
        ratio = float(np.median(f[pos, i] / meas.values[pos, i]))
        checked += 1
        if not DIFFUSE_RATIO[0] <= ratio <= DIFFUSE_RATIO[1]:
            bad[ch] = round(ratio, 3)
    assert checked >= 10, checked
    assert not bad, f"{name}: median f_model/f_meas at θh > {DIFFUSE_THETA_H}°: {bad}"
