"""Structured normal equations (issue 26, items 1 and 2): the block-arrow JᵀJ of a
multi-channel fit equals the dense one of the full Jacobian, its block elimination equals
the dense solve, and padding to a size bucket changes no result."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import brdffit
from brdffit._fit.linalg import block_arrow_solve
from brdffit._fit.normal import _block_layout, _block_rows
from brdffit._fit.preparation import bucket_rows, prepare
from tests.helpers import EXACT, TIGHT, random_hemisphere_pairs

C = 7  # channels: 2·7 + 2 = 16 parameters, beyond the unrolled Cholesky (8)


def _u_near_truth(prob, scale=1.1):
    """An unconstrained point near (×``scale``) the simulated truth: kd, ks per channel, m, η."""
    truth = {"kd": np.linspace(0.05, 0.6, C), "ks": np.linspace(0.3, 0.05, C), "m": 0.25,
             "eta": 1.6}
    parts = []
    for s in prob.cfg.slots:
        v = np.asarray(truth[s.name], float) * scale
        v = v[: s.size] if v.ndim else np.full(s.size, v)
        parts.append(np.asarray(s.param.to_unconstrained(v)))
    return jnp.asarray(np.concatenate(parts))


@pytest.fixture(scope="module")
def spectral():
    wi, wo = random_hemisphere_pairs(300, seed=3, lift=0.2)
    kd = np.linspace(0.05, 0.6, C)
    ks = np.linspace(0.3, 0.05, C)
    truth = brdffit.make_model("cook-torrance", kd=kd, ks=ks, m=0.25, eta=1.6)
    f = np.asarray(truth(wi, wo))
    rng = np.random.default_rng(0)
    values = f * np.exp(0.05 * rng.standard_normal(f.shape))
    return brdffit.Measurement(wi=wi, wo=wo, values=values,
                               channels=tuple(f"{400 + 40 * i}nm" for i in range(C)))


def test_block_arrow_normal_equations_equal_the_dense_jacobian(spectral):
    prob = prepare(spectral, "cook-torrance", loss="log")
    assert _block_layout(prob.cfg) is not None  # the structured solve applies
    u = _u_near_truth(prob)
    jtj, jtr, rr = prob.normal_equations(u)
    J = jax.jacfwd(prob.residuals)(u)  # (N·C, P): every column, dense
    r = prob.residuals(u)
    scale = float(jnp.max(jnp.abs(J.T @ J)))
    np.testing.assert_allclose(jtj, J.T @ J, rtol=0, atol=TIGHT * scale)
    np.testing.assert_allclose(jtr, J.T @ r, rtol=0, atol=TIGHT * float(jnp.max(jnp.abs(J.T @ r))))
    assert float(rr) == pytest.approx(float(r @ r), rel=EXACT)


def test_block_arrow_solve_equals_the_dense_solve(spectral):
    prob = prepare(spectral, "cook-torrance", loss="log")
    amp, shared = _block_layout(prob.cfg)
    u = _u_near_truth(prob)
    jtj, jtr, _ = prob.normal_equations(u)
    a = jtj + 1e-3 * jnp.trace(jtj) / jtj.shape[0] * jnp.eye(jtj.shape[0])
    x = block_arrow_solve(amp, shared, a, jtr)
    ref = np.linalg.solve(np.asarray(a), np.asarray(jtr))
    np.testing.assert_allclose(x, ref, rtol=0, atol=TIGHT * np.max(np.abs(ref)))
    # no shared rows: the channels' systems are independent
    d = jnp.diag(jnp.arange(1.0, 5.0))
    np.testing.assert_allclose(block_arrow_solve(np.arange(4)[:, None], np.array([], int), d,
                                                 jnp.ones(4)), 1.0 / np.arange(1.0, 5.0),
                               rtol=EXACT)


def test_bucket_rows_are_powers_of_two_within_the_range():
    assert bucket_rows(1) == bucket_rows(256) == 256
    assert bucket_rows(257) == bucket_rows(1439) == bucket_rows(4096) == 4096
    assert bucket_rows(4097) == 65536
    assert bucket_rows(70000) == bucket_rows(1 << 17) == 1 << 17
    assert bucket_rows((1 << 17) + 1) == (1 << 17) + 1  # large data keep their size
    for n in (300, 5000, 70000, 1_458_000):
        for c in (1, 3, 31):
            b = _block_rows(n, c)
            assert b == n or (b & (b - 1) == 0 and n // b >= 2 and b * c >= 8192)


def test_padding_to_the_bucket_changes_no_result(spectral):
    """The default fit (padded to the bucket, padding rows skipped by the block loop) and an
    unpadded one (pad_to=0) reach the same optimum, errors and residuals."""
    one = spectral.select_channels([0, 3])
    a = brdffit.fit(one, "cook-torrance", loss="log", errors="classic")
    b = brdffit.fit(one, "cook-torrance", loss="log", errors="classic", pad_to=0)
    assert a.n_samples == b.n_samples == one.values.size  # fitted values, padding not counted
    assert a.residuals.shape == b.residuals.shape == one.values.shape
    assert a.cost == pytest.approx(b.cost, rel=TIGHT)
    for k in a.params:
        np.testing.assert_allclose(a.params[k], b.params[k], rtol=1e-7)
        np.testing.assert_allclose(a.stderr[k], b.stderr[k], rtol=1e-6)


def test_block_loop_over_padded_data_equals_the_unpadded_normal_equations(spectral):
    """The normal equations of data padded far beyond their size (several blocks, the loop
    stopping after the last one holding a fitted value) equal the unpadded ones."""
    small = spectral.select_channels([1])
    p0 = prepare(small, "cook-torrance", loss="log")
    p1 = prepare(small, "cook-torrance", loss="log", pad_to=65536)
    assert _block_rows(65536) < 65536
    u = _u_near_truth(p0)
    a, b = p0.normal_equations(u), p1.normal_equations(u)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_allclose(x, y, rtol=TIGHT, atol=0)


def test_robust_sums_by_slot_equal_the_dense_jacobian(spectral):
    """The sandwich and cluster estimators' sums (A, meat, S_g, A_g), formed per channel over
    the slots, equal those of the dense N·C × P Jacobian."""
    from brdffit._fit.errors import _robust_sums

    prob = prepare(spectral, "cook-torrance", loss="log")
    u = _u_near_truth(prob)
    x = jnp.concatenate([s.param.to_physical(u[s.start:s.start + s.size])
                         for s in prob.cfg.slots])
    n = spectral.n_samples
    labels = np.arange(n) % 5
    out = _robust_sums(prob.cfg, prob.base, prob.data, prob.wi, prob.wo, x,
                       jnp.asarray(labels), 8, True)
    J = np.asarray(jax.jacfwd(prob.residuals_at_x)(x)).reshape(n, C, -1)  # (N, C, P)
    r = np.asarray(prob.residuals_at_x(x)).reshape(n, C)
    sv = J * r[..., None]
    ref = {"A": np.einsum("ncp,ncq->pq", J, J), "meat": np.einsum("ncp,ncq->pq", sv, sv),
           "S": np.stack([sv[labels == g].sum(axis=(0, 1)) for g in range(8)]),
           "Ag": np.stack([np.einsum("ncp,ncq->pq", J[labels == g], J[labels == g])
                           for g in range(8)])}
    for k, v in ref.items():
        np.testing.assert_allclose(out[k], v, rtol=0, atol=TIGHT * np.max(np.abs(v)), err_msg=k)
