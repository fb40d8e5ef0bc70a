"""Diffuse terms for composed models: Lambert, Oren–Nayar and a Fresnel-transmitted diffuse
base (light that enters a dielectric coat, scatters below it and leaves through it)."""

import jax.numpy as jnp
import numpy as np

from .._constraints import Param
from .._fresnel import fresnel_dielectric
from .base import clamp_cos
from .microfacet import ETA
from .terms import Term, TermKind, register

SIGMA_ON = Param(name="sigma_on", unit="rad", lower=0.0, upper=1.5, default=0.3,
                 description="Oren–Nayar facet-slope standard deviation σ")
# Gauss–Legendre nodes on μ = cosθ ∈ [0, 1] for the Fresnel diffuse normalisation (the
# integrand is smooth for η > 1: 40 nodes give ~1e-13 relative accuracy)
_GL_X, _GL_W = np.polynomial.legendre.leggauss(40)
_MU, _MU_W = 0.5 * (_GL_X + 1.0), 0.5 * _GL_W


def lambert_shape(g, v):
    """S = 1/π (P16): kd is the albedo."""
    return jnp.full_like(g.cos_theta_i, 1.0 / jnp.pi)


def oren_nayar_shape(g, v):
    """Oren & Nayar (1994) qualitative model, eq. 30:
    S = (A + B · max(0, cos(φi − φo)) · sin α · tan β) / π, α = max(θi, θo), β = min(θi, θo),
    A = 1 − σ²/(2(σ² + 0.33)), B = 0.45 σ²/(σ² + 0.09).
    sin α tan β cos(φi − φo) = (ωi,x ωo,x + ωi,y ωo,y) / max(cosθi, cosθo)."""
    s2 = v["sigma_on"] ** 2
    a = 1.0 - 0.5 * s2 / (s2 + 0.33)
    b = 0.45 * s2 / (s2 + 0.09)
    proj = g.wi_x * g.wo_x + g.wi_y * g.wo_y  # sinθi sinθo cos(φi − φo)
    ratio = jnp.maximum(proj, 0.0) / clamp_cos(jnp.maximum(g.cos_theta_i, g.cos_theta_o))
    return (a + b * ratio) / jnp.pi


def fresnel_transmittance_mean(eta):
    """2 ∫₀¹ (1 − F(μ, η)) μ dμ: the hemispherical mean of the coat's transmittance."""
    return 2.0 * jnp.sum(_MU_W * _MU * (1.0 - fresnel_dielectric(jnp.asarray(_MU), eta)))


def fresnel_diffuse_shape(g, v):
    """S = (1 − F(θi, η)) (1 − F(θo, η)) / (π T̄(η)²), T̄ = 2 ∫₀¹ (1 − F(μ)) μ dμ: the
    normalisation that keeps kd the bi-hemispherical albedo, ∫∫ f cosθi cosθo dωi dωo / π
    = kd (docs/physics.md P52)."""
    eta = v["eta"]
    t_i = 1.0 - fresnel_dielectric(jnp.clip(g.cos_theta_i, 0.0, 1.0), eta)
    t_o = 1.0 - fresnel_dielectric(jnp.clip(g.cos_theta_o, 0.0, 1.0), eta)
    tbar = fresnel_transmittance_mean(eta)
    return t_i * t_o / (jnp.pi * tbar * tbar)


for _name, _params, _shape, _summary, _formula, _ref, _shared in (
    ("lambert", (), lambert_shape, "Lambertian diffuse (kd = albedo)", "kd/π",
     "Lambert 1760", frozenset()),
    ("oren-nayar", (SIGMA_ON,), oren_nayar_shape, "Oren–Nayar rough diffuse (σ)",
     "kd/π · (A + B max(0, cos Δφ) sin α tan β)", "Oren & Nayar 1994 (SIGGRAPH) eq. 30",
     frozenset()),
    ("fresnel-diffuse", (ETA,), fresnel_diffuse_shape,
     "diffuse base under a dielectric coat: (1 − F(θi))(1 − F(θo)), shares η with the lobes",
     "kd/π · (1 − F(θi, η))(1 − F(θo, η)) / T̄(η)²",
     "Ashikhmin & Shirley 2000 (JGT 5(2)) §4 (the transmitted-diffuse form); "
     "normalised to the bi-hemispherical albedo", frozenset({"eta"})),
):
    register(TermKind(
        name=_name, kind="diffuse", summary=_summary, options=(),
        build=lambda o, n=_name, p=_params, s=_shape, f=_formula, r=_ref, sh=_shared: Term(
            key=n, kind="diffuse", params=p, shape=s, formula=f, reference=r, shared=sh)))
