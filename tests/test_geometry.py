"""Geometry identities: spherical ↔ vectors, half/difference angles, reflect, refract."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import brdffit as bf
from tests.helpers import EXACT, TIGHT, deg


def test_spherical_round_trip():
    theta = np.linspace(0.0, np.pi / 2, 7)
    phi = np.linspace(-3.0, 3.0, 7)
    w = bf.spherical_to_direction(theta, phi)
    np.testing.assert_allclose(np.linalg.norm(w, axis=-1), 1.0, atol=EXACT)
    t, p = bf.direction_to_spherical(w)
    np.testing.assert_allclose(t, theta, atol=TIGHT)
    np.testing.assert_allclose(p[1:], phi[1:], atol=TIGHT)  # φ is undefined at the pole


def test_reflect_mirror_angles():
    """Seed eq. 14: θr = θi, φr = φi ± π, and reflecting twice is the identity."""
    w = bf.spherical_to_direction(deg(35.0), deg(20.0))
    r = bf.reflect(w)
    t, p = bf.direction_to_spherical(r)
    assert abs(float(t) - deg(35.0)) < TIGHT
    assert abs(float(p) - (deg(20.0) - np.pi)) < TIGHT
    np.testing.assert_allclose(bf.reflect(r), w, atol=EXACT)


def test_half_diff_round_trip_and_specular():
    rng = np.random.default_rng(3)
    th = rng.uniform(0, 1.4, 50)
    td = rng.uniform(0, 1.4, 50)
    pd = rng.uniform(-3.1, 3.1, 50)
    wi, wo = bf.from_half_diff(th, td, pd)
    h, d, p = bf.to_half_diff(wi, wo)
    np.testing.assert_allclose(h, th, atol=1e-9)
    np.testing.assert_allclose(d, td, atol=1e-9)
    # In the specular configuration θh = 0 and θd = θi.
    wi = bf.spherical_to_direction(deg(40.0), 0.0)
    h, d, _ = bf.to_half_diff(wi, bf.reflect(wi))
    assert abs(float(h)) < TIGHT and abs(float(d) - deg(40.0)) < TIGHT


def test_refract_snell_and_tir():
    eta = 1.5
    w = bf.spherical_to_direction(deg(50.0), deg(10.0))
    wt, ok = bf.refract(w, eta)
    assert bool(ok)
    assert float(wt[2]) < 0  # into the lower medium
    np.testing.assert_allclose(np.linalg.norm(wt), 1.0, atol=EXACT)
    sin_t = float(jnp.hypot(wt[0], wt[1]))
    assert abs(np.sin(deg(50.0)) - eta * sin_t) < TIGHT  # Snell, eq. 21
    # Coplanar with w and n, on the other side of the normal.
    assert np.sign(wt[0]) == -np.sign(w[0])
    # From inside glass beyond the critical angle: total internal reflection.
    theta_c = float(bf.critical_angle(eta))
    assert abs(theta_c - np.arcsin(1 / eta)) < EXACT
    w_in = bf.spherical_to_direction(np.pi - (theta_c + 0.05), 0.0)  # below the surface
    _, ok_in = bf.refract(w_in, eta)
    assert not bool(ok_in)
    w_in2 = bf.spherical_to_direction(np.pi - (theta_c - 0.05), 0.0)
    wt2, ok2 = bf.refract(w_in2, eta)
    assert bool(ok2) and float(wt2[2]) > 0


def test_refract_normal_incidence_straight_through():
    wt, ok = bf.refract(jnp.array([0.0, 0.0, 1.0]), 1.33)
    np.testing.assert_allclose(wt, [0.0, 0.0, -1.0], atol=EXACT)
    assert bool(ok)


@pytest.mark.parametrize(
    "fn",
    [
        lambda w: bf.direction_to_spherical(w)[0],
        lambda w: bf.to_half_diff(w, bf.reflect(w))[0],
        lambda w: bf.refract(w, 1.5)[0].sum(),
        lambda w: bf.geometry(w, bf.reflect(w)).theta_h,
    ],
)
def test_gradients_finite_at_normal_and_specular(fn):
    for w in (jnp.array([0.0, 0.0, 1.0]), jnp.array([0.6, 0.0, 0.8])):
        g = jax.grad(fn)(w)
        assert np.all(np.isfinite(np.asarray(g)))


def test_numpy_twins_match_the_jax_functions():
    """Readers, writers and figures use numpy twins of the geometry: same numbers."""
    from brdffit._geometry import (
        direction_to_spherical_np,
        spherical_to_direction_np,
        to_half_diff_np,
    )

    rng = np.random.default_rng(7)
    theta = rng.uniform(0, np.pi / 2, 64)
    phi = rng.uniform(-np.pi, np.pi, 64)
    np.testing.assert_allclose(
        spherical_to_direction_np(theta, phi), bf.spherical_to_direction(theta, phi), atol=EXACT
    )
    w = spherical_to_direction_np(theta, phi)
    for a, b in zip(direction_to_spherical_np(w), bf.direction_to_spherical(w), strict=True):
        np.testing.assert_allclose(a, b, atol=TIGHT)
    wo = spherical_to_direction_np(theta[::-1], phi[::-1])
    for a, b in zip(to_half_diff_np(w, wo), bf.to_half_diff(w, wo), strict=True):
        np.testing.assert_allclose(a, b, atol=TIGHT)


def test_portable_spherical_angles_are_the_c_librarys_and_match_numpy():
    # The file writers' angles: math.atan2/math.hypot element by element (no CPU-specific
    # vector code), equal to the vectorised numpy twin to rounding.
    import math

    from brdffit._geometry import direction_to_spherical_np, direction_to_spherical_portable

    rng = np.random.default_rng(7)
    w = rng.standard_normal((500, 3))
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    theta, phi = direction_to_spherical_portable(w)
    assert theta.dtype == phi.dtype == np.float64 and theta.shape == (500,)
    assert [math.atan2(math.hypot(x, y), z) for x, y, z in w.tolist()] == theta.tolist()
    assert [math.atan2(y, x) for x, y, _ in w.tolist()] == phi.tolist()
    for a, b in zip(direction_to_spherical_np(w), (theta, phi), strict=True):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-15)
