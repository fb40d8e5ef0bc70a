"""Every item of a fit_many batch is fitted as fit would fit it alone: the same loss, its own
weights (given per item, or its own solid angles for the ngan loss), every fit option (pad_to);
and fit's per-channel fits take a per-channel model instance as their start."""

import numpy as np
import pytest

import brdffit
from brdffit._fit.defaults import BATCH_STARTS
from tests.helpers import random_hemisphere_pairs

N = 160
SAME = 1e-6  # relative: an item of a batch against its own fit


def _item(seed: int, kd: float, ks: float, m: float, eta: float, n: int = N):
    wi, wo = random_hemisphere_pairs(n, seed, lift=0.2)
    truth = brdffit.make_model("cook-torrance", kd=kd, ks=ks, m=m, eta=eta)
    rng = np.random.default_rng(seed)
    y = np.asarray(truth(wi, wo)) * (1.0 + 0.03 * rng.standard_normal(n))
    sigma = 0.03 * np.abs(y) + 1e-4
    solid_angle = rng.uniform(0.5, 2.0, n)  # as a reader of a sampled instrument gives it
    return brdffit.Measurement(wi=wi, wo=wo, values=y[:, None], sigma=sigma[:, None],
                               metadata={"solid_angle": solid_angle})


@pytest.fixture(scope="module")
def items():
    # the same size, another geometry each: one group, per-item geometry
    return [_item(1, 0.3, 0.5, 0.2, 1.5), _item(2, 0.2, 0.6, 0.3, 1.4)]


def _same(a, b, rtol=SAME):
    assert a.loss == b.loss and a.converged == b.converged
    for k in a.params:
        np.testing.assert_allclose(a.params[k], b.params[k], rtol=rtol, err_msg=k)
    np.testing.assert_allclose(a.cost, b.cost, rtol=rtol)


# Every loss compiles its own batch program (~6 s each): the default suite takes the losses
# of the defaults (chi2 with σ, log without); the others run with the slow tests.
DEFAULT_SUITE_LOSSES = {"chi2", "log"}


@pytest.mark.parametrize("loss", [
    loss if loss in DEFAULT_SUITE_LOSSES else pytest.param(loss, marks=pytest.mark.slow)
    for loss in sorted(brdffit.LOSSES)])
def test_every_item_is_fitted_as_fit_fits_it(items, loss):
    batch = brdffit.fit_many(items, "cook-torrance", loss=loss)
    for m, r in zip(items, batch, strict=True):
        _same(r, brdffit.fit(m, "cook-torrance", loss=loss, starts=BATCH_STARTS))


@pytest.mark.slow  # ~14 s (two more batch programs): kept out of the default suite's time
def test_groups_of_different_size_keep_the_loss():
    # Two sizes (two groups): the second group was fitted with the default loss (chi2)
    m1 = brdffit.simulate(brdffit.make_model("cook-torrance", kd=0.3, ks=0.5, m=0.2, eta=1.5),
                          brdffit.hemispherical(), brdffit.Gonioreflectometer(), seed=1)
    m2 = brdffit.simulate(brdffit.make_model("cook-torrance", kd=0.2, ks=0.6, m=0.3, eta=1.4),
                          brdffit.in_plane(), brdffit.Gonioreflectometer(), seed=2)
    options = {"loss": "log"}
    batch = brdffit.fit_many([m1, m2], "cook-torrance", **options)
    assert options == {"loss": "log"}  # the caller's options are not consumed
    for m, r in zip((m1, m2), batch, strict=True):
        assert r.loss == "log"
        _same(r, brdffit.fit(m, "cook-torrance", loss="log", starts=BATCH_STARTS))


def test_weights_per_item_or_shared(items):
    rng = np.random.default_rng(5)
    w = [rng.uniform(0.2, 3.0, N) for _ in items]
    batch = brdffit.fit_many(items, "cook-torrance", loss="relative", weights=w)
    for m, wi, r in zip(items, w, batch, strict=True):
        _same(r, brdffit.fit(m, "cook-torrance", loss="relative", weights=wi,
                             starts=BATCH_STARTS))
    shared = brdffit.fit_many(items, "cook-torrance", loss="relative", weights=w[0])
    _same(shared[1], brdffit.fit(items[1], "cook-torrance", loss="relative", weights=w[0],
                                 starts=BATCH_STARTS))
    with pytest.raises(ValueError, match="a list of 1 arrays for 2 measurements"):
        brdffit.fit_many(items, "cook-torrance", weights=w[:1])


def test_pad_to_is_a_fit_option_of_fit_many(items):
    short = _item(3, 0.25, 0.55, 0.25, 1.45, n=120)
    plain = brdffit.fit_many([items[0], short], "cook-torrance", loss="relative")
    padded = brdffit.fit_many([items[0], short], "cook-torrance", loss="relative", pad_to=200)
    for a, b in zip(plain, padded, strict=True):
        _same(a, b, rtol=1e-9)
        assert a.residuals.shape == b.residuals.shape
    with pytest.raises(ValueError, match="unknown fit option 'pad_ot' \\(did you mean 'pad_to'"):
        brdffit.fit_many(items, "cook-torrance", pad_ot=200)


def test_per_channel_fit_from_a_per_channel_model_instance():
    wi, wo = random_hemisphere_pairs(N, 4, lift=0.2)
    truth = brdffit.make_model("cook-torrance", kd=[0.4, 0.2, 0.1], ks=0.5, m=0.2, eta=1.5)
    y = np.asarray(truth(wi, wo))
    meas = brdffit.Measurement(wi=wi, wo=wo, values=y, channels=("r", "g", "b"))
    start = brdffit.make_model("cook-torrance", kd=[0.3, 0.3, 0.3], ks=0.4, m=0.25, eta=1.6)
    res = brdffit.fit(meas, start, per_channel=True, loss="relative")
    assert res.per_channel and res.converged
    np.testing.assert_allclose(res.params["kd"], [0.4, 0.2, 0.1], rtol=1e-5)
    one = brdffit.fit(meas.select_channels(1), "cook-torrance", loss="relative",
                      init={"kd": 0.3, "ks": 0.4, "m": 0.25, "eta": 1.6})
    np.testing.assert_allclose(res.params["m"][1], one.params["m"], rtol=1e-12)
