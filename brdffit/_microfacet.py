"""Microfacet distributions and shadowing-masking (docs/physics.md, "Microfacets", (P35)–(P37)).

Distributions D(h) are normalised so that ∫_H D(h) cosθh dω_h = 1 (the projected facet
area equals the macro-surface area), the convention of Walter et al. (2007), eq. 4.
"""

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike

from ._geometry import EPS_COS

# Gauss–Legendre rule for the Gaussian-in-angle normalisation Z(σ) (fixed nodes keep Z
# a smooth, differentiable function of σ; 96 nodes give ~1e-14 relative accuracy).
_GL_X, _GL_W = np.polynomial.legendre.leggauss(96)
_GAUSS_TAIL = 7.0  # exp(-49) ≈ 5e-22: the Gaussian's tail beyond 7σ is irrelevant


def beckmann_d(cos_theta_h: ArrayLike, m: ArrayLike) -> Array:
    """Beckmann distribution D(θh) = exp(−tan²θh/m²) / (π m² cos⁴θh).

    ``m`` is the RMS slope of the facets (Beckmann & Spizzichino 1963; Cook & Torrance
    1982, eq. 5 written with the Walter et al. 2007 normalisation ∫ D cosθh dω = 1).
    Zero for cosθh ≤ 0.
    """
    c = jnp.asarray(cos_theta_h)
    m = jnp.asarray(m)
    valid = c > EPS_COS
    c_safe = jnp.where(valid, c, 1.0)  # grazing facets: cos θh → 0
    c2 = c_safe * c_safe
    tan2 = (1.0 - c2) / c2
    d = jnp.exp(-tan2 / (m * m)) / (jnp.pi * m * m * c2 * c2)
    return jnp.where(valid, d, 0.0)


def beckmann_d_and_slope(cos_theta_h: ArrayLike, m: ArrayLike) -> tuple[Array, Array]:
    """(D, ∂D/∂m) of :func:`beckmann_d`: ∂D/∂m = D (2 tan²θh/m³ − 2/m)."""
    c = jnp.asarray(cos_theta_h)
    m = jnp.asarray(m)
    c_safe = jnp.where(c > EPS_COS, c, 1.0)
    c2 = c_safe * c_safe
    tan2 = (1.0 - c2) / c2
    d = beckmann_d(c, m)
    return d, d * (2.0 * tan2 / (m * m) - 2.0) / m


def gaussian_normalization(sigma: ArrayLike) -> Array:
    """Z(σ) = ∫_H exp(−(θh/σ)²) cosθh dω = π σ ∫_0^{π/(2σ)} exp(−t²) sin(2σt) dt.

    Evaluated by a fixed Gauss–Legendre rule on t ∈ [0, min(π/(2σ), 7)], so it is
    accurate to ~1e-14 relative and differentiable in σ. For small σ, Z → π σ².
    """
    sigma = jnp.asarray(sigma)
    upper = jnp.minimum(jnp.pi / (2.0 * sigma), _GAUSS_TAIL)
    x = jnp.asarray(_GL_X, dtype=sigma.dtype)
    w = jnp.asarray(_GL_W, dtype=sigma.dtype)
    t = 0.5 * upper[..., None] * (x + 1.0)
    integrand = jnp.exp(-t * t) * jnp.sin(2.0 * sigma[..., None] * t)
    return jnp.pi * sigma * 0.5 * upper * jnp.sum(w * integrand, axis=-1)


def gaussian_d(theta_h: ArrayLike, sigma: ArrayLike) -> Array:
    """Torrance–Sparrow's Gaussian-in-angle distribution D = exp(−(θh/σ)²)/Z(σ).

    ``sigma`` (radians) is the angular width; Z(σ) from :func:`gaussian_normalization`
    makes ∫_H D cosθh dω = 1 (Torrance & Sparrow 1967 leave the constant free).
    """
    theta_h = jnp.asarray(theta_h)
    sigma = jnp.asarray(sigma)
    return jnp.exp(-((theta_h / sigma) ** 2)) / gaussian_normalization(sigma)


def gaussian_d_and_slope(theta_h: ArrayLike, sigma: ArrayLike) -> tuple[Array, Array]:
    """(D, ∂D/∂σ) of :func:`gaussian_d`: ∂D/∂σ = D (2θh²/σ³ − Z'(σ)/Z(σ)), Z' by forward
    mode through the (scalar) quadrature of :func:`gaussian_normalization`."""
    theta_h = jnp.asarray(theta_h)
    sigma = jnp.asarray(sigma)
    z, dz = jax.jvp(gaussian_normalization, (sigma,), (jnp.ones_like(sigma),))
    d = jnp.exp(-((theta_h / sigma) ** 2)) / z
    return d, d * (2.0 * theta_h * theta_h / (sigma * sigma * sigma) - dz / z)


def v_cavity_g(
    cos_theta_h: ArrayLike, cos_theta_i: ArrayLike, cos_theta_o: ArrayLike, cos_theta_d: ArrayLike
) -> Array:
    """V-cavity shadowing-masking G = min(1, 2 cosθh cosθo/cosθd, 2 cosθh cosθi/cosθd).

    Torrance & Sparrow (1967), Cook & Torrance (1982) eq. 3 (Blinn 1977's form).
    """
    ch = jnp.asarray(cos_theta_h)
    cd = jnp.maximum(jnp.asarray(cos_theta_d), EPS_COS)  # cos θd > 0 for upper-hemisphere pairs
    g_o = 2.0 * ch * jnp.asarray(cos_theta_o) / cd
    g_i = 2.0 * ch * jnp.asarray(cos_theta_i) / cd
    return jnp.clip(jnp.minimum(jnp.minimum(g_o, g_i), 1.0), 0.0, 1.0)


# --- Trowbridge–Reitz (GGX), generalised TR, anisotropic forms, Smith masking -------------
def ggx_d(cos_theta_h: ArrayLike, alpha: ArrayLike) -> Array:
    """GGX / Trowbridge–Reitz distribution D = α² / (π (1 + (α² − 1) cos²θh)²)
    (= α² / (π cos⁴θh (α² + tan²θh)²), Walter et al. 2007, eq. 33). Zero for cosθh ≤ 0."""
    c = jnp.asarray(cos_theta_h)
    a2 = jnp.asarray(alpha) ** 2
    den = 1.0 + (a2 - 1.0) * c * c
    return jnp.where(c > 0, a2 / (jnp.pi * den * den), 0.0)


def gtr_d(cos_theta_h: ArrayLike, alpha: ArrayLike, gamma: ArrayLike) -> Array:
    """Generalised Trowbridge–Reitz (Burley 2012, appendix B.2), normalised:

        D = (γ − 1)(α² − 1) / (π (1 − (α²)^(1−γ))) · (1 + (α² − 1) cos²θh)^(−γ)

    γ = 2 is GGX; γ → 1 Burley's clear-coat lobe. The constant is computed as
    expm1(L) (γ − 1) / (−expm1((1 − γ) L)) / π with L = ln α², finite through α = 1
    (there its series (1 + γL/2)/π) and γ → 1. Zero for cosθh ≤ 0."""
    c = jnp.asarray(cos_theta_h)
    alpha = jnp.asarray(alpha)
    gamma = jnp.asarray(gamma)
    log_a2 = 2.0 * jnp.log(alpha)
    near_one = jnp.abs(log_a2) < 1e-8
    lg = jnp.where(near_one, 1e-8, log_a2)
    ratio = jnp.expm1(lg) * (gamma - 1.0) / (-jnp.expm1((1.0 - gamma) * lg))
    ratio = jnp.where(near_one, 1.0 + 0.5 * gamma * log_a2, ratio)  # its series at α = 1
    base = 1.0 + (alpha * alpha - 1.0) * c * c
    return jnp.where(c > 0, ratio / jnp.pi * jnp.exp(-gamma * jnp.log(base)), 0.0)


def ggx_d_aniso(h_x, h_y, h_z, alpha_x, alpha_y) -> Array:
    """Anisotropic GGX: D = 1 / (π αx αy ((hx/αx)² + (hy/αy)² + hz²)²)
    (Heitz 2014, eq. 85; x the tangent). Zero for hz ≤ 0."""
    q = (h_x / alpha_x) ** 2 + (h_y / alpha_y) ** 2 + h_z * h_z
    return jnp.where(h_z > 0, 1.0 / (jnp.pi * alpha_x * alpha_y * q * q), 0.0)


def beckmann_d_aniso(h_x, h_y, h_z, alpha_x, alpha_y) -> Array:
    """Anisotropic Beckmann: D = exp(−((hx/αx)² + (hy/αy)²)/hz²) / (π αx αy hz⁴)
    (Heitz 2014, eq. 83). Zero for hz ≤ 0."""
    valid = h_z > EPS_COS
    z = jnp.where(valid, h_z, 1.0)
    z2 = z * z
    e = ((h_x / alpha_x) ** 2 + (h_y / alpha_y) ** 2) / z2
    return jnp.where(valid, jnp.exp(-e) / (jnp.pi * alpha_x * alpha_y * z2 * z2), 0.0)


def a2_tan2(cos_theta: ArrayLike, alpha: ArrayLike) -> Array:
    """α² tan²θ of a direction: the argument of Smith's Λ (isotropic roughness α)."""
    c = jnp.maximum(jnp.asarray(cos_theta), EPS_COS)  # grazing: tan θ → ∞
    return jnp.asarray(alpha) ** 2 * (1.0 - c * c) / (c * c)


def a2_tan2_aniso(v_x, v_y, v_z, alpha_x, alpha_y) -> Array:
    """α(φ)² tan²θ = (vx² αx² + vy² αy²) / vz² of a direction (Heitz 2014, eq. 80)."""
    z = jnp.maximum(v_z, EPS_COS)
    return ((v_x * alpha_x) ** 2 + (v_y * alpha_y) ** 2) / (z * z)


def smith_lambda_ggx(a2_tan2: ArrayLike) -> Array:
    """Smith's Λ for GGX: (√(1 + α² tan²θ) − 1) / 2 (Heitz 2014, eq. 86), written as
    α² tan²θ / (2 (√(1 + α² tan²θ) + 1)) so that it is accurate near the normal."""
    t = jnp.asarray(a2_tan2)
    return t / (2.0 * (jnp.sqrt(1.0 + t) + 1.0))


def smith_lambda_beckmann(a2_tan2: ArrayLike) -> Array:
    """Smith's Λ for Beckmann, exact: with a = 1/(α tanθ),
    Λ = (exp(−a²)/(a √π) − erfc(a)) / 2 (Heitz 2014, eq. 84)."""
    t = jnp.maximum(jnp.asarray(a2_tan2), 1e-300)
    a = 1.0 / jnp.sqrt(t)
    lam = 0.5 * (jnp.exp(-a * a) / (a * jnp.sqrt(jnp.pi)) - jax.scipy.special.erfc(a))
    return jnp.where(a > 30.0, 0.0, jnp.maximum(lam, 0.0))  # a > 30: Λ < 1e-390


def smith_g(lambda_i: ArrayLike, lambda_o: ArrayLike, height_correlated: bool = True) -> Array:
    """Smith shadowing-masking from the two directions' Λ: height-correlated
    1 / (1 + Λi + Λo) (Heitz 2014, eq. 99) or separable 1 / ((1 + Λi)(1 + Λo)) (eq. 98)."""
    if height_correlated:
        return 1.0 / (1.0 + lambda_i + lambda_o)
    return 1.0 / ((1.0 + lambda_i) * (1.0 + lambda_o))
