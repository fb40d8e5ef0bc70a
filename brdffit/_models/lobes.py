"""Microfacet lobes for composed models: GGX, Beckmann, generalised Trowbridge–Reitz, and
anisotropic GGX and Beckmann, each with a choice of Fresnel term and masking.

Every lobe is the Walter et al. (2007) reflection form (docs/physics.md P35–P37)

    S = F(cosθd) · D(h) · G(ωi, ωo) / (4 cosθi cosθo),   ∫_H D cosθh dω = 1

per unit ks. Options (``ggx:schlick:separable``):

* Fresnel: ``dielectric`` (default, η, P30), ``schlick`` (F0, Schlick 1994), ``conductor``
  (η + iκ, P33), ``no-fresnel`` (F = 1); ``own-fresnel`` numbers the lobe's Fresnel
  parameters (η1, η2) instead of sharing one η between lobes and a Fresnel diffuse base.
* Masking: ``height-correlated`` Smith (default, Heitz 2014 eq. 99), ``separable`` Smith
  (eq. 98, Mitsuba's and pbrt-v3's), ``v-cavity`` (P37, Cook–Torrance's; isotropic lobes).
* Anisotropic lobes: ``tangent`` adds φt, the angle of the x roughness axis from the data's
  x axis (when the sample's frame is unknown).
* ``refracted``: the lobe lies under a smooth dielectric coat of index η (shared with the
  coat's other terms) and is evaluated on the refracted directions, times the coat's
  transmittance in and out over η² (:mod:`brdffit._models.coat`): a car paint's flakes, a
  lacquered metal. Its own Fresnel term defaults to ``no-fresnel`` (the flakes'
  reflectance is in ks); ``conductor`` gives the base metal its own η_base + iκ (relative to
  the coat); ``dielectric`` needs ``own-fresnel`` (its index η_base, numbered per lobe).
"""

import math

import jax.numpy as jnp

from .._constraints import Param
from .._fresnel import fresnel_conductor, fresnel_dielectric, fresnel_schlick
from .._microfacet import (
    a2_tan2,
    a2_tan2_aniso,
    beckmann_d,
    beckmann_d_aniso,
    ggx_d,
    ggx_d_aniso,
    gtr_d,
    smith_g,
    smith_lambda_beckmann,
    smith_lambda_ggx,
    v_cavity_g,
)
from .base import clamp_cos
from .coat import refracted
from .microfacet import ETA
from .terms import Term, TermKind, exclusive, register

ALPHA = Param(name="alpha", unit="1", lower=0.0, upper=1.5, lower_open=True, default=0.2,
              description="microfacet roughness α (GGX width; Beckmann RMS slope)")
GAMMA = Param(name="gamma", unit="1", lower=1.0, upper=4.0, lower_open=True, default=2.0,
              description="GTR tail exponent γ (2: GGX; → 1: longer tail)")
ALPHA_X = ALPHA.replace(name="alpha_x", default=0.1, description="roughness along the tangent x")
ALPHA_Y = ALPHA.replace(name="alpha_y", default=0.3,
                        description="roughness along the bitangent y")
PHI_T = Param(name="phi_t", unit="rad", lower=-math.pi / 2, upper=math.pi / 2, default=0.0,
              description="angle of the x roughness axis from the data's x axis")
F0 = Param(name="f0", unit="1", lower=0.0, upper=1.0, default=0.04,
           description="Fresnel reflectance at normal incidence (Schlick)")
ETA_METAL = Param(name="eta", unit="1", lower=0.0, upper=10.0, lower_open=True, default=1.0,
                  description="real part of a conductor's complex index η + iκ")
KAPPA = Param(name="kappa", unit="1", lower=0.0, upper=20.0, default=3.0,
              description="extinction coefficient κ of a conductor's index η + iκ")

FRESNEL = ("dielectric", "schlick", "conductor", "no-fresnel")
MASKING = ("height-correlated", "separable", "v-cavity")


def fresnel_choice(options, term: str):
    """(params, F(cosθd, values), formula) of the Fresnel option given."""
    kind = exclusive(options, FRESNEL, "dielectric", term)
    if kind == "dielectric":
        return (ETA,), lambda c, v: fresnel_dielectric(c, v["eta"]), "F = F_dielectric(η)"
    if kind == "schlick":
        return (F0,), lambda c, v: fresnel_schlick(c, v["f0"]), "F = F0 + (1 − F0)(1 − cosθd)⁵"
    if kind == "conductor":
        return ((ETA_METAL, KAPPA), lambda c, v: fresnel_conductor(c, v["eta"], v["kappa"]),
                "F = F_conductor(η + iκ)")
    return (), lambda c, v: 1.0, "F = 1"


def _rotated(x, y, phi):
    c, s = jnp.cos(phi), jnp.sin(phi)
    return c * x + s * y, -s * x + c * y


def _microfacet_term(name: str, options: tuple[str, ...], *, aniso: bool, dist: str,
                     reference: str) -> Term:
    under = "refracted" in options
    fparams, fresnel, fformula = fresnel_choice(
        options if not under or any(o in FRESNEL for o in options)
        else (*options, "no-fresnel"), name)
    if under and "dielectric" in options and "own-fresnel" in options:  # apart from the coat's
        fparams = (ETA.replace(name="eta_base", description="the base's index relative to "
                               "the coat"),)
        fresnel = lambda c, v: fresnel_dielectric(c, v["eta_base"])  # noqa: E731
        fformula = "F = F_dielectric(η_base)"
    if under and "conductor" in options:  # the base metal's index, apart from the coat's η
        fparams = (ETA_METAL.replace(name="eta_base", description="real part of the base "
                                     "metal's index η + iκ relative to the coat"), KAPPA)
        fresnel = lambda c, v: fresnel_conductor(c, v["eta_base"], v["kappa"])  # noqa: E731
        fformula = "F = F_conductor(η_base + iκ)"
    masking = exclusive(options, MASKING, "height-correlated", name)
    if masking == "v-cavity" and aniso:
        raise ValueError(f"term '{name}': v-cavity masking is isotropic; use Smith masking")
    lam = smith_lambda_beckmann if dist == "beckmann" else smith_lambda_ggx
    tangent = "tangent" in options
    if aniso:
        shape_params = (ALPHA_X, ALPHA_Y) + ((PHI_T,) if tangent else ())
    else:
        shape_params = (ALPHA,) + ((GAMMA,) if dist == "gtr" else ())

    def shape(g, v):
        if under:  # evaluated inside the coat (brdffit._models.coat)
            g, through = refracted(g, v["eta"])
            return through * lobe(g, v)
        return lobe(g, v)

    def lobe(g, v):
        ci, co = g.cos_theta_i, g.cos_theta_o
        if aniso:
            phi = v.get("phi_t", 0.0)
            ax, ay = v["alpha_x"], v["alpha_y"]
            hx, hy = _rotated(g.h_x, g.h_y, phi)
            d_fn = beckmann_d_aniso if dist == "beckmann" else ggx_d_aniso
            D = d_fn(hx, hy, g.cos_theta_h, ax, ay)
            ix, iy = _rotated(g.wi_x, g.wi_y, phi)
            ox, oy = _rotated(g.wo_x, g.wo_y, phi)
            t_i, t_o = a2_tan2_aniso(ix, iy, ci, ax, ay), a2_tan2_aniso(ox, oy, co, ax, ay)
        else:
            a = v["alpha"]
            D = (beckmann_d(g.cos_theta_h, a) if dist == "beckmann"
                 else gtr_d(g.cos_theta_h, a, v["gamma"]) if dist == "gtr"
                 else ggx_d(g.cos_theta_h, a))
            t_i, t_o = a2_tan2(ci, a), a2_tan2(co, a)
        if masking == "v-cavity":
            G = v_cavity_g(g.cos_theta_h, ci, co, g.cos_theta_d)
        else:
            G = smith_g(lam(t_i), lam(t_o), masking == "height-correlated")
        F = fresnel(g.cos_theta_d, v)
        # grazing: cos θi, cos θo → 0 (below the horizon the result is masked to 0)
        return F * D * G / (4.0 * clamp_cos(ci) * clamp_cos(co))

    g_text = {"height-correlated": "G = 1/(1 + Λi + Λo)",
              "separable": "G = 1/((1 + Λi)(1 + Λo))", "v-cavity": "G = V-cavity (P37)"}
    shared = frozenset() if "own-fresnel" in options else frozenset(p.name for p in fparams)
    if under:
        if any(p.name == "eta" for p in fparams) and "own-fresnel" not in options:
            raise ValueError(f"term '{name}:refracted': its Fresnel parameter would be the "
                             "coat's η; add ':own-fresnel', or use no-fresnel (the default) "
                             "or conductor")
        fparams = fparams + (ETA,)
        shared = shared | {"eta"}
        fformula += "; under a coat of index η: × T(θi) T(θo)/η², on (ωi', ωo')"
    return Term(
        key=":".join((name, *sorted(options))), kind="lobe", params=shape_params + fparams,
        shape=shape, shared=shared, isotropic=not aniso, reference=reference,
        formula=f"ks · F D G / (4 cosθi cosθo), D = {dist}{' (anisotropic)' if aniso else ''}"
                f", {g_text[masking]}, {fformula}")


_COMMON = FRESNEL + ("own-fresnel", "refracted")
_ISO = _COMMON + MASKING
_ANISO = _COMMON + ("height-correlated", "separable", "tangent")

for _name, _dist, _aniso, _opts, _summary, _ref in (
    ("ggx", "ggx", False, _ISO, "GGX / Trowbridge–Reitz lobe (α), Smith masking",
     "Walter et al. 2007 (EGSR) eq. 33; Heitz 2014 (JCGT 3(2)) eqs. 86, 98, 99"),
    ("beckmann", "beckmann", False, _ISO, "Beckmann lobe (α = RMS slope), Smith masking",
     "Beckmann & Spizzichino 1963; Walter et al. 2007 eq. 25; Heitz 2014 eq. 84"),
    ("gtr", "gtr", False, _ISO, "generalised Trowbridge–Reitz lobe (α, γ), GGX Smith masking",
     "Burley 2012 (SIGGRAPH course, Disney BRDF) appendix B.2"),
    ("ggx-aniso", "ggx", True, _ANISO, "anisotropic GGX lobe (αx, αy [, φt])",
     "Heitz 2014 (JCGT 3(2)) eqs. 80, 85, 86"),
    ("beckmann-aniso", "beckmann", True, _ANISO, "anisotropic Beckmann lobe (αx, αy [, φt])",
     "Heitz 2014 (JCGT 3(2)) eqs. 80, 83, 84"),
):
    register(TermKind(
        name=_name, kind="lobe", summary=_summary, options=_opts,
        build=lambda o, n=_name, d=_dist, a=_aniso, r=_ref: _microfacet_term(
            n, o, aniso=a, dist=d, reference=r)))
