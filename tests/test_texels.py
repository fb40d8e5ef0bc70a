"""fit_texels: a small texture with known per-texel parameters is recovered, every texel is
fitted as fit_many fits that item (same compiled program), the maps round-trip through
OpenEXR, and bad input is refused before anything compiles.

The default suite compiles one texel program (8 lanes: no tail phase to compile); the
comparison with fit_many compiles fit_many's program as well and runs with the slow tests.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import brdffit
from brdffit._fit.texels import NOT_FITTED
from tests.helpers import EXACT, random_hemisphere_pairs

H, W, N, C = 8, 8, 48, 3
NOISE = 0.01  # multiplicative (log-normal) noise of the simulated texture
LANES = 8  # ≤ the pool's tail narrowing: one phase, the quickest program to compile
SAME = 1e-10  # relative: a texel against the same item of fit_many
RECOVERED = {"kd": 0.05, "ks": 0.25, "m": 0.05, "eta": 0.1}  # |x/x_true − 1|, 90 % of texels
FLOAT32 = 1e-7  # relative: a map stored as EXR FLOAT and read back


def _truth_maps():
    """Smooth per-texel parameter maps (kd, ks per channel; m, eta shared)."""
    yy, xx = np.meshgrid(np.linspace(0, 1, H), np.linspace(0, 1, W), indexing="ij")
    kd = np.stack([0.1 + 0.4 * xx, 0.15 + 0.3 * yy, 0.3 - 0.2 * xx * yy], axis=-1)
    ks = np.stack([0.4 + 0.3 * yy, 0.5 + 0.2 * xx, 0.6 - 0.2 * yy], axis=-1)
    return {"kd": kd, "ks": ks, "m": 0.15 + 0.25 * xx, "eta": 1.3 + 0.5 * yy}


@pytest.fixture(scope="module")
def texture():
    wi, wo = random_hemisphere_pairs(N, 3, lift=0.2)
    truth = _truth_maps()

    def values(kd, ks, m, eta):
        return brdffit.make_model("cook-torrance", kd=kd, ks=ks, m=m, eta=eta)(wi, wo)

    flat = {k: jnp.asarray(v.reshape((H * W,) + v.shape[2:])) for k, v in truth.items()}
    f = np.asarray(jax.vmap(values)(flat["kd"], flat["ks"], flat["m"], flat["eta"]))
    rng = np.random.default_rng(0)
    vals = (f * np.exp(NOISE * rng.standard_normal(f.shape))).reshape(H, W, N, C)
    vals[0, 0] = np.nan  # no valid value: not fitted
    vals[0, 1, 3:] = np.nan  # 9 valid values for 8 free parameters: fitted
    vals[0, 2, 2:] = np.nan  # 6 valid values: not fitted
    geometry = brdffit.Measurement(wi=wi, wo=wo, values=f[0], channels=("r", "g", "b"))
    fit = brdffit.fit_texels(geometry, vals, "cook-torrance", lanes=LANES)
    return geometry, vals, truth, fit


def test_recovers_the_known_maps(texture):
    _, _, truth, fit = texture
    assert fit.shape == (H, W) and fit.channels == ("r", "g", "b")
    assert fit.params_map("kd").shape == (H, W, C) and fit.params_map("m").shape == (H, W)
    assert fit.params_map("kd", "g").shape == (H, W)
    assert fit.loss == "log" and fit.units["kd"] == "1"
    good = np.ones((H, W), bool)
    good[0, :3] = False
    assert fit.converged[good].all(), fit.result[good]
    for name, tol in RECOVERED.items():
        err = np.abs(fit.params[name] / truth[name] - 1.0)
        err = err[good] if err.ndim == 2 else err[good].ravel()
        assert np.quantile(err, 0.9) < tol, (name, np.quantile(err, 0.9))
        se = fit.stderr[name][good]
        assert np.all(np.isfinite(se) & (se > 0)), name
    # the classic errors are of the right size: the truth lies within 4 σ in most texels
    z = np.abs(fit.params["m"] - truth["m"]) / fit.stderr["m"]
    assert np.mean(z[good] < 4) > 0.9


def test_texels_with_too_few_values_are_not_fitted(texture):
    _, _, _, fit = texture
    assert fit.n_fitted[0, 0] == 0 and fit.n_fitted[0, 2] == 6 and fit.n_fitted[0, 1] == 9
    for t in ((0, 0), (0, 2)):
        assert fit.result[t] == NOT_FITTED and not fit.converged[t]
        assert np.isnan(fit.params["m"][t]) and np.isnan(fit.cost[t])
        assert "not fitted" in fit.message(fit.result[t])
    assert fit.result[0, 1] != NOT_FITTED and np.isfinite(fit.params["m"][0, 1])
    assert "converged" in fit.summary() and fit.message(0) == "converged."


def test_exr_round_trip(texture, tmp_path):
    _, _, _, fit = texture
    path = tmp_path / "maps.exr"
    fit.to_exr(path)
    chans, head = brdffit.read_exr_image(path, with_header=True)
    for name in ("kd.R", "kd.G", "kd.B", "ks.B", "m", "eta", "stderr.kd.R", "stderr.m",
                 "cost", "n_steps", "result", "converged", "n_fitted"):
        assert name in chans and chans[name].shape == (H, W), name
    assert chans["m"].dtype == np.float32 and chans["converged"].dtype == np.uint32
    assert '"cook-torrance"' not in head["brdffit_model"]  # stored as a plain string
    assert head["brdffit_model"] == "cook-torrance" and head["brdffit_loss"] == "log"
    assert "float32" in head["brdffit_pixel_type"]
    back = brdffit.read_texel_fit(path)
    assert back.model == fit.model and back.shape == fit.shape and back.loss == fit.loss
    assert back.channels == fit.channels and back.units == fit.units
    for name in fit.params:
        for a, b in ((back.params[name], fit.params[name]),
                     (back.stderr[name], fit.stderr[name])):
            np.testing.assert_allclose(a, b.astype(np.float32), rtol=FLOAT32)
    np.testing.assert_array_equal(back.result, fit.result)
    np.testing.assert_array_equal(back.converged, fit.converged)
    np.testing.assert_array_equal(back.n_steps, fit.n_steps)
    np.testing.assert_array_equal(back.n_fitted, fit.n_fitted)
    with pytest.raises(FileExistsError):
        fit.to_exr(path)
    fit.to_exr(path, overwrite=True)
    brdffit.write_exr_image(tmp_path / "other.exr", {"R": np.zeros((2, 2))})
    with pytest.raises(brdffit.FormatError, match="not a brdffit texel fit"):
        brdffit.read_texel_fit(tmp_path / "other.exr")


def test_bad_input_is_refused_naming_the_argument():
    wi, wo = random_hemisphere_pairs(N, 3, lift=0.2)
    vals = np.full((2, 2, N, C), 0.1)
    with pytest.raises(ValueError, match="values must have shape"):
        brdffit.fit_texels((wi, wo), vals[0, 0])
    with pytest.raises(ValueError, match=r"values have 47 direction pairs"):
        brdffit.fit_texels((wi, wo), vals[:, :, :47])
    bad = wi.copy()
    bad[5] = np.nan
    with pytest.raises(ValueError, match=r"geometry: wi\[5\].*not finite"):
        brdffit.fit_texels((bad, wo), vals)
    with pytest.raises(ValueError, match="geometry: .*not a unit vector"):
        brdffit.fit_texels((wi * 2.0, wo), vals)
    with pytest.raises(ValueError, match="geometry must be"):
        brdffit.fit_texels("pairs.csv", vals)
    with pytest.raises(ValueError, match="sigma must be broadcastable"):
        brdffit.fit_texels((wi, wo), vals, sigma=np.ones((N, 2)))
    with pytest.raises(ValueError, match="sigma must be finite and > 0"):
        brdffit.fit_texels((wi, wo), vals, sigma=np.zeros((N, C)))
    with pytest.raises(ValueError, match="mask must be broadcastable"):
        brdffit.fit_texels((wi, wo), vals, mask=np.ones((3, N, C), bool))
    with pytest.raises(ValueError, match="does not take per_channel"):
        brdffit.fit_texels((wi, wo), vals, per_channel=True)
    with pytest.raises(ValueError, match="unknown fit option 'los'"):
        brdffit.fit_texels((wi, wo), vals, los="log")
    with pytest.raises(ValueError, match="chunk must be a whole number"):
        brdffit.fit_texels((wi, wo), vals, chunk=0)
    m = brdffit.Measurement(wi=wi, wo=wo, values=np.ones((N, 1)))
    with pytest.raises(ValueError, match="values have 3 channels but the geometry"):
        brdffit.fit_texels(m, vals)


def test_select_free_grid_losses_equal_the_losses():
    # the start grid's select-free forms of the log losses (batch_starts._SELECT_FREE)
    from brdffit._fit.batch_starts import _SELECT_FREE

    rng = np.random.default_rng(1)
    f = np.concatenate([rng.uniform(1e-6, 10.0, 50), [0.0, -1.0, 1e-310, np.inf]])
    y = rng.uniform(1e-3, 5.0, f.size)
    w = rng.uniform(0.5, 2.0, f.size)
    eps = np.full(f.size, 1e-3)
    for name, fast in _SELECT_FREE.items():
        want = brdffit.LOSSES[name].residual(f, y, eps, np.ones(f.size), w)
        np.testing.assert_allclose(fast(f, y, eps, np.ones(f.size), w), want, rtol=EXACT,
                                   err_msg=name)


@pytest.mark.slow  # ~15 s: fit_many's batch program and a second texel program (chunks of 16)
def test_every_texel_is_fitted_as_fit_many_fits_it(texture):
    geometry, vals, _, fit = texture
    flat = vals.reshape(H * W, N, C)
    keep = np.flatnonzero(fit.result.ravel() != NOT_FITTED)
    many = brdffit.fit_many(geometry, "cook-torrance", values=flat[keep], lanes=LANES,
                            workers=1)
    for name in fit.params:
        got = fit.params[name].reshape(H * W, -1)[keep]
        want = np.stack([np.atleast_1d(r.params[name]) for r in many])
        np.testing.assert_allclose(got, want, rtol=SAME, err_msg=name)
        got = fit.stderr[name].reshape(H * W, -1)[keep]
        want = np.stack([np.atleast_1d(r.stderr[name]) for r in many])
        np.testing.assert_allclose(got, want, rtol=1e-8, err_msg=name)
    np.testing.assert_allclose(fit.cost.ravel()[keep], [r.cost for r in many], rtol=SAME)
    np.testing.assert_array_equal(fit.converged.ravel()[keep], [r.converged for r in many])
    # chunks and threads change nothing: 4 chunks of 16 on two threads
    again = brdffit.fit_texels(geometry, vals, lanes=LANES, chunk=16, workers=2)
    for name in fit.params:
        np.testing.assert_allclose(again.params[name], fit.params[name], rtol=SAME)
    np.testing.assert_array_equal(again.n_steps, fit.n_steps)


@pytest.mark.slow  # ~20 s: two more programs (chi2 with a fixed parameter)
def test_sigma_mask_fixed_and_max_theta_as_fit_many(texture):
    geometry, vals, _, _ = texture
    flat = vals.reshape(H * W, N, C)[3:19]  # texels with all their values
    sigma = NOISE * np.abs(flat) + 1e-4
    mask = np.ones(flat.shape, bool)
    mask[:, :5, 1] = False  # the first five pairs' green values are not fitted
    opts = {"fixed": {"eta": 1.5}, "max_theta": 75.0}
    fit = brdffit.fit_texels(geometry, flat, sigma=sigma, mask=mask, lanes=LANES, **opts)
    assert fit.loss == "chi2" and fit.shape == (16,) and "eta" not in fit.params
    assert fit.fixed == {"eta": 1.5}
    many = brdffit.fit_many(geometry, "cook-torrance", values=np.where(mask, flat, np.nan),
                            sigma=sigma, lanes=LANES, workers=1, **opts)
    assert list(fit.n_fitted) == [r.n_samples for r in many]
    for name in fit.params:
        want = np.stack([np.atleast_1d(r.params[name]) for r in many])
        np.testing.assert_allclose(fit.params[name].reshape(16, -1), want, rtol=SAME)


@pytest.mark.slow  # ~15 s: a start program per loss, two ways
@pytest.mark.parametrize("loss", ["log", "log-floor", "chi2", "huber"])
def test_batch_start_grid_equals_each_items_grid(loss):
    # batch_starts' blocks (matrix products, select-free float32 ranking + float64 recheck)
    # pick the grid points and amplitudes the per-item grid (start._grid_starts) picks
    import dataclasses

    from brdffit._fit.batch_starts import _batch_starts
    from brdffit._fit.preparation import prepare
    from brdffit._fit.problem import _Data
    from brdffit._fit.program import _start_points
    from brdffit._fit.start import _grid_columns, _grid_features
    from brdffit._losses import floor_of

    wi, wo = random_hemisphere_pairs(N, 5, lift=0.2)
    rng = np.random.default_rng(2)
    b = 12
    f = np.stack([np.asarray(brdffit.make_model(
        "cook-torrance", kd=rng.uniform(0.05, 0.5, C), ks=rng.uniform(0.2, 0.9, C),
        m=rng.uniform(0.1, 0.5), eta=rng.uniform(1.3, 1.9))(wi, wo)) for _ in range(b)])
    y = f * np.exp(0.03 * rng.standard_normal(f.shape))
    sigma = 0.03 * y if loss == "chi2" else None
    m = brdffit.Measurement(wi=wi, wo=wo, values=y[0], sigma=None if sigma is None
                            else sigma[0], channels=("r", "g", "b"))
    prob = prepare(m, "cook-torrance", loss=loss, starts=3)
    cfg = dataclasses.replace(prob.cfg, shared_geometry=True)
    lossobj = prob.loss
    s = (np.stack([np.broadcast_to(floor_of(v, np.ones_like(v, bool), lossobj, wi, wo),
                                   v.shape) for v in y]) if lossobj.floored
         else sigma if sigma is not None else np.ones_like(y))
    batched = {"y": jnp.asarray(y), "sigma": jnp.asarray(s), "weight": jnp.ones_like(y),
               "mask": jnp.ones(y.shape, bool)}
    g, cos_i = prob.data.g, prob.data.cos_i
    cols = _grid_columns(cfg, prob.base, g, prob.grid_u, y.shape[1:])
    got = _batch_starts(cfg, g, cos_i, batched, prob.grid_u, prob.extra_u,
                        _grid_features(cols), 5)  # blocks of 5: a remainder block too
    want = jax.vmap(lambda yy, ss: _start_points(
        cfg, prob.base, _Data(g, yy, ss, cos_i, jnp.ones_like(yy), jnp.ones(yy.shape, bool)),
        prob.grid_u, prob.extra_u, cols))(batched["y"], batched["sigma"])
    np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-10, atol=1e-12)
