"""A renderer's material as brdffit evaluates it: a weighted sum of the renderer's own BSDF
components, each transcribed from the renderer's code, with the parameters a refit may move.

A :class:`RendererMaterial` is what an exporter writes. Its components are the renderers'
building blocks (f_r in 1/sr, no cosine; a_j the component's per-channel amplitude):

* ``diffuse``: a / π (Mitsuba ``diffuse``, pbrt-v4 ``diffuse``);
* ``plastic``: a (1 − F(θi, η))(1 − F(θo, η)) / π — Mitsuba 3 ``plastic``'s diffuse part
  (src/bsdfs/plastic.cpp, ``eval``: R / (1 − F_dr,int) · (1 − F_i)(1 − F_o) / (π η²), so
  a = R / ((1 − F_dr,int) η²)); its delta reflection is switched off by the exporter;
* ``lobe``: a F(θd) D(h) G(ωi, ωo) / (4 cosθi cosθo) with D GGX or Beckmann (isotropic or
  αx ≠ αy along the tangent), G separable Smith G1(ωi) G1(ωo) (Mitsuba 3's
  ``MicrofacetDistribution::G``, with its rational Beckmann G1) or height-correlated
  1/(1 + Λi + Λo) (pbrt-v4's ``TrowbridgeReitzDistribution::G``), and F a dielectric of
  index η, a conductor of index η + iκ (per channel), or 1.

The parameters are the renderer's own: f_r = Σ_j w_j A_j S_j with ``w{j}`` the component's
share of the blend (scalars summing to 1: Mitsuba's ``blendbsdf`` weights, pbrt-v4's ``mix``
amounts) and A_j its amplitude from the reflectance ``R{j}`` ∈ [0, 1] (per channel): A = R
for ``diffuse`` and ``lobe`` (``specular_reflectance``), A = R / ((1 − F_dr(1/η)) η²) for
``plastic``, A = 1 for a lobe without a reflectance (pbrt-v4's conductor). Shape: ``alpha{j}``
or ``alpha_x{j}, alpha_y{j}``, ``eta`` (one index shared by every dielectric component),
``eta{j}, k{j}`` for a conductor lobe (per channel). ``slots`` says which of them a refit may
move, with their ranges; the weights move together on the simplex.
"""

import dataclasses
import math

import jax.numpy as jnp

from .._fresnel import fresnel_conductor, fresnel_dielectric
from .._geometry import Geometry
from .._microfacet import (
    a2_tan2_aniso,
    beckmann_d_aniso,
    ggx_d_aniso,
    smith_g,
    smith_lambda_beckmann,
    smith_lambda_ggx,
)
from .._models.base import clamp_cos

KINDS = ("diffuse", "plastic", "lobe")
FRESNEL = ("dielectric", "conductor", "none")


@dataclasses.dataclass(frozen=True)
class Slot:
    """One parameter of a renderer material: its range and whether it has one value per
    channel (a spectrum or colour) or one for all (a float in the renderer)."""

    name: str
    lower: float
    upper: float
    per_channel: bool
    simplex: bool = False  # a blend weight: the weights move together, summing to 1


@dataclasses.dataclass(frozen=True)
class Component:
    """One BSDF of a renderer's material (see the module docstring); ``index`` numbers its
    parameters (``a{index}``, ``alpha{index}``…)."""

    kind: str
    index: int
    dist: str = "ggx"  # "ggx" | "beckmann"
    anisotropic: bool = False
    height_correlated: bool = False
    mitsuba_g1: bool = False  # Mitsuba's rational Beckmann G1 instead of the exact one
    fresnel: str = "dielectric"
    has_reflectance: bool = True  # False: a lobe with amplitude 1 (pbrt-v4's conductor)

    def amplitude(self, v: dict):
        """A_j (C,) or a scalar: the component's amplitude per unit weight."""
        if not self.has_reflectance:
            return 1.0
        r = jnp.reshape(v[f"R{self.index}"], (-1,))
        if self.kind == "plastic":
            eta = v["eta"]
            return r / ((1.0 - mitsuba_fdr(1.0 / eta)) * eta * eta)
        return r


def mitsuba_beckmann_g1(t):
    """Mitsuba 3's Beckmann G1 from t = α² tan²θ: with a = 1/√t, the rational approximation
    (3.535a + 2.181a²)/(1 + 2.276a + 2.577a²) for a < 1.6, else 1 (Walter et al. 2007 eq. 27;
    include/mitsuba/render/microfacet.h ``smith_g1``)."""
    a = 1.0 / jnp.sqrt(jnp.maximum(t, 1e-300))
    r = (3.535 * a + 2.181 * a * a) / (1.0 + 2.276 * a + 2.577 * a * a)
    return jnp.where(a < 1.6, r, 1.0)


def mitsuba_fdr(eta):
    """Mitsuba 3's diffuse Fresnel reflectance F_dr(η) (include/mitsuba/render/fresnel.h
    ``fresnel_diffuse_reflectance``): Egan & Hilgeman's fit for η < 1, d'Eon & Irving's
    polynomial in 1/η otherwise."""
    inv = 1.0 / eta
    approx_1 = 0.0636 * inv + eta * (eta * -1.4399 + 0.7099) + 0.6681
    c = (0.919317, -3.4793, 6.75335, -7.80989, 4.98554, -1.36881)
    approx_2 = sum(ci * inv**i for i, ci in enumerate(c))
    return jnp.where(eta < 1.0, approx_1, approx_2)


def _lobe(c: Component, v: dict, g: Geometry):
    j = c.index
    ci, co = g.cos_theta_i, g.cos_theta_o
    if c.anisotropic:
        ax, ay = v[f"alpha_x{j}"], v[f"alpha_y{j}"]
    else:
        ax = ay = v[f"alpha{j}"]
    ax, ay = ax[..., None], ay[..., None]  # scalars broadcast against (N, 1)
    hx, hy, hz = g.h_x[:, None], g.h_y[:, None], g.cos_theta_h[:, None]
    D = (beckmann_d_aniso if c.dist == "beckmann" else ggx_d_aniso)(hx, hy, hz, ax, ay)
    t_i = a2_tan2_aniso(g.wi_x[:, None], g.wi_y[:, None], ci[:, None], ax, ay)
    t_o = a2_tan2_aniso(g.wo_x[:, None], g.wo_y[:, None], co[:, None], ax, ay)
    if c.dist == "beckmann" and c.mitsuba_g1:
        G = mitsuba_beckmann_g1(t_i) * mitsuba_beckmann_g1(t_o)
    else:
        lam = smith_lambda_beckmann if c.dist == "beckmann" else smith_lambda_ggx
        G = smith_g(lam(t_i), lam(t_o), c.height_correlated)
    cd = g.cos_theta_d[:, None]
    if c.fresnel == "dielectric":
        F = fresnel_dielectric(cd, v["eta"])
    elif c.fresnel == "conductor":
        F = fresnel_conductor(cd, v[f"eta{j}"], v[f"k{j}"])
    else:
        F = 1.0
    return F * D * G / (4.0 * clamp_cos(ci)[:, None] * clamp_cos(co)[:, None])


def component_shape(c: Component, v: dict, g: Geometry):
    """(N, C or 1) shape of one component per unit amplitude."""
    if c.kind == "diffuse":
        return jnp.full(g.cos_theta_i.shape + (1,), 1.0 / math.pi)
    if c.kind == "plastic":
        t_i = 1.0 - fresnel_dielectric(jnp.clip(g.cos_theta_i, 0.0, 1.0)[:, None], v["eta"])
        t_o = 1.0 - fresnel_dielectric(jnp.clip(g.cos_theta_o, 0.0, 1.0)[:, None], v["eta"])
        return t_i * t_o / math.pi
    return _lobe(c, v, g)


@dataclasses.dataclass(frozen=True)
class RendererMaterial:
    """A renderer's material: f_r = Σ_j w_j A_j S_j (0 below the horizon), ``channels`` its
    channel names (the measurement's, or ``r, g, b`` for an RGB-only target)."""

    target: str
    components: tuple[Component, ...]
    channels: tuple[str, ...]
    slots: tuple[Slot, ...]

    def evaluate(self, values: dict, g: Geometry):
        """(N, C) f_r at the geometry ``g`` for parameter ``values`` (jax arrays)."""
        f = 0.0
        for c in self.components:
            w = values[f"w{c.index}"]
            f = f + w * c.amplitude(values) * component_shape(c, values, g)
        above = (g.cos_theta_i > 0) & (g.cos_theta_o > 0)
        f = jnp.broadcast_to(f, g.cos_theta_i.shape + (len(self.channels),))
        return jnp.where(above[:, None], f, 0.0)

    def slot(self, name: str) -> Slot:
        return next(s for s in self.slots if s.name == name)
