"""brdffit's microfacet functions (brdffit/_microfacet.py) against Mitsuba 3's.

Mitsuba 3's ``MicrofacetDistribution`` (include/mitsuba/render/microfacet.h, shipped in the
wheel) evaluates, with x the tangent (``alpha_u``) and y the bitangent (``alpha_v``):

* ``eval(m)``: Beckmann exp(−((mx/αu)² + (my/αv)²)/mz²) / (π αu αv mz⁴); GGX
  1 / (π αu αv ((mx/αu)² + (my/αv)² + mz²)²); 0 where D·mz ≤ 1e-20.
* ``smith_g1(v, m)`` with t = (αu² vx² + αv² vy²)/vz²: GGX 2/(1 + √(1 + t)) (= 1/(1 + Λ),
  exact); Beckmann, with a = 1/√t, the rational approximation of Walter et al. (2007)
  eq. 27, (3.535a + 2.181a²)/(1 + 2.276a + 2.577a²) for a < 1.6 and 1 beyond, documented
  there and in Mitsuba's source as "< 0.35 % rel. error"; 1 at t = 0; 0 when v·m and vz
  differ in sign.
* ``G(wi, wo, m)`` = smith_g1(wi, m) · smith_g1(wo, m): Smith's separable form.

What is checked, at deterministic directions (θ from 0 through 10⁻³° and 0.5° to 89.9°,
nine azimuths; αu = αv from 0.02 to 1.5 and anisotropic pairs):

1. D (``ggx_d``, ``beckmann_d``, ``ggx_d_aniso``, ``beckmann_d_aniso``, ``gtr_d`` at γ = 2),
   GGX G1 = 1/(1 + Λ) (``a2_tan2``, ``a2_tan2_aniso``, ``smith_lambda_ggx``) and the
   separable G (``smith_g(..., height_correlated=False)``) agree with Mitsuba at ≤ 1e-5
   relative.
2. Beckmann G1: Mitsuba's is the rational approximation, so brdffit's exact form is
   compared with Mitsuba within the approximation's documented 0.35 %, and (a) the
   approximation, transcribed in float64 numpy, reproduces Mitsuba at 1e-5 (so the 0.35 %
   is the approximation's error, not another disagreement) and (b) brdffit's exact form
   agrees at 1e-12 with the exact G1 = 2/(1 + erf a + e^(−a²)/(a√π)) computed here
   independently with scipy.special.erf (Walter et al. 2007 eq. 27's exact form).
3. Mitsuba's formulas transcribed in float64 numpy agree with brdffit at 1e-12 (D, GGX G1).
4. Whole lobes, at ≤ 1e-5 (GGX; Beckmann within twice the approximation's error):
   brdffit's ``ggx:no-fresnel:separable`` (and ``ggx-aniso``, ``beckmann``)
   times cosθo against Mitsuba's ``roughconductor`` BSDF with ``material = none`` (F = 1).

Precision. The Mitsuba wheel ships only single-precision variants (``scalar_rgb``, no
``scalar_rgb_double``), so Mitsuba computes in float32 (unit roundoff u = 2⁻²⁴ ≈ 6e-8).
Both sides get the same inputs: the directions are rounded to float32 first and brdffit
evaluates those very numbers in float64 (and α as Mitsuba stores it, in float32); for the
isotropic functions, which take cosθ, cosθ = vz/‖v‖ of the rounded vector, since Beckmann's
exponent tan²θ/α² and Smith's α² tan²θ are invariant under scaling v and the remaining
‖v‖⁴ ≈ 1 ± 4u changes D by < 5e-7. What is left is Mitsuba's float32 arithmetic: a few u per
operation plus, in Beckmann's exp(−e), an absolute error ≈ 3u·e in e: ≤ (8 + 3e)·u relative
in D (seen: ≤ 0.8 of that). Mitsuba's cut D·mz > 1e-20 keeps e ≤ 46 + ln(1/(π αu αv mz³));
on this grid e ≤ 47.2 where D is kept (asserted: ≤ 50), so ≤ 9.4e-6 < 1e-5, the bound used
(where a double variant is installed it is used instead, under the same bound). The whole
lobes (4.) compute the half vector in float32 inside Mitsuba (≈ 2u rad), so D's sensitivity
to h enters too: GGX's |∂ln D/∂θh| ≤ 2/α, ≤ 20 at α ≥ 0.1, adds ≤ 2.4e-6, still < 1e-5.

Worst relative differences seen (Mitsuba 3.9.1, scalar_rgb, x86-64): D 5.0e-6 (Beckmann),
4.4e-7 (GGX, GTR γ = 2); GGX G1 1.3e-7, separable G 2.5e-7, lobes 7.7e-7; Beckmann G1 vs
the rational approximation 3.1e-3 (separable G 5.9e-3); float64 checks ≤ 1.4e-12.
"""

import itertools
import math

import jax.numpy as jnp
import numpy as np
import pytest
from scipy import integrate, special

import brdffit as bf
from brdffit import _microfacet as mf

mi = pytest.importorskip("mitsuba")

VARIANT = "scalar_rgb_double" if "scalar_rgb_double" in mi.variants() else "scalar_rgb"
mi.set_variant(VARIANT)
FLOAT = np.float64 if VARIANT.endswith("_double") else np.float32

RTOL = 1e-5  # float32 Mitsuba (see the module docstring)
EXACT = 1e-12  # float64 against float64
BECKMANN_APPROX = 3.5e-3  # Walter et al. 2007 / Mitsuba: "< 0.35 % rel. error"
MI_D_FLOOR = 1e-20  # Mitsuba's eval() returns 0 where D·cosθh ≤ 1e-20

THETA_DEG = (0.0, 1e-3, 0.5, 2.0, 5.0, 15.0, 30.0, 45.0, 60.0, 70.0, 80.0, 85.0, 88.0, 89.5, 89.9)
PHI_DEG = (0.0, 10.0, 45.0, 80.0, 90.0, 135.0, 180.0, 250.0, 315.0)
ALPHAS = (0.02, 0.1, 0.3, 0.7, 1.0, 1.5)
ANISO = ((0.05, 0.4), (0.3, 0.1), (1.0, 0.2), (0.01, 1.2), (0.5, 0.6))
TYPES = {"ggx": "GGX", "beckmann": "Beckmann"}


def directions(theta_deg=THETA_DEG, phi_deg=PHI_DEG) -> np.ndarray:
    """Unit vectors on the (θ, φ) grid, rounded to Mitsuba's precision (as float64)."""
    t, p = np.meshgrid(np.radians(theta_deg), np.radians(phi_deg), indexing="ij")
    v = np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], -1).reshape(-1, 3)
    return v.astype(FLOAT).astype(np.float64)


DIRS = directions()


def distribution(kind: str, au: float, av: float):
    d = mi.MicrofacetDistribution(getattr(mi.MicrofacetType, TYPES[kind]), au, av)
    return d, d.alpha_u(), d.alpha_v()  # α as Mitsuba stores it


def vec(v) -> "mi.Vector3f":
    return mi.Vector3f(*(float(x) for x in v))


def cos_of(v: np.ndarray) -> np.ndarray:
    return v[:, 2] / np.linalg.norm(v, axis=-1)


def rel(a, b) -> np.ndarray:
    a, b = np.asarray(a, float), np.asarray(b, float)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(a == b, 0.0, np.abs(a - b) / np.abs(b))  # both 0 (underflow): equal


def assert_close(ours, ref, rtol, what):
    err = rel(ours, ref)
    worst = int(np.argmax(err))
    assert err[worst] <= rtol, f"{what}: relative error {err[worst]:.3g} at sample {worst} " \
        f"(brdffit {np.asarray(ours)[worst]!r}, reference {np.asarray(ref)[worst]!r})"


def configs():
    """(kind, αu, αv) of every distribution checked: isotropic and anisotropic."""
    iso = [(k, a, a) for k in TYPES for a in ALPHAS]
    return iso + [(k, ax, ay) for k in TYPES for ax, ay in ANISO]


CONFIGS = configs()
IDS = [f"{k}-{ax}-{ay}" for k, ax, ay in CONFIGS]


# --- Mitsuba's formulas, transcribed in float64 numpy (from microfacet.h) -------------------
def mitsuba_d64(kind, h, ax, ay):
    x, y, z = h[:, 0], h[:, 1], h[:, 2]
    if kind == "beckmann":
        return np.exp(-((x / ax) ** 2 + (y / ay) ** 2) / z**2) / (np.pi * ax * ay * z**4)
    return 1.0 / (np.pi * ax * ay * ((x / ax) ** 2 + (y / ay) ** 2 + z**2) ** 2)


def mitsuba_g1_64(kind, v, ax, ay):
    xy = (ax * v[:, 0]) ** 2 + (ay * v[:, 1]) ** 2
    t = xy / v[:, 2] ** 2
    with np.errstate(divide="ignore", invalid="ignore"):  # t = 0: replaced by 1 below
        if kind == "beckmann":
            a = 1.0 / np.sqrt(t)
            g = np.where(a >= 1.6, 1.0, (3.535 * a + 2.181 * a * a)
                         / (1.0 + 2.276 * a + 2.577 * a * a))
        else:
            g = 2.0 / (1.0 + np.sqrt(1.0 + t))
    return np.where(xy == 0.0, 1.0, g)


def beckmann_g1_exact(t):
    """Exact Beckmann Smith G1 = 2/(1 + erf a + e^(−a²)/(a√π)), a = 1/√t (scipy)."""
    t = np.asarray(t, float)
    with np.errstate(divide="ignore", over="ignore"):
        a = 1.0 / np.sqrt(t)
        g = 2.0 / (1.0 + special.erf(a) + np.exp(-a * a) / (a * math.sqrt(math.pi)))
    return np.where(t == 0.0, 1.0, g)


# --- brdffit's side ----------------------------------------------------------------------------
def brdffit_d(kind, h, ax, ay, *, isotropic: bool):
    if isotropic:
        c = jnp.asarray(cos_of(h))
        return np.asarray(mf.beckmann_d(c, ax) if kind == "beckmann" else mf.ggx_d(c, ax))
    fn = mf.beckmann_d_aniso if kind == "beckmann" else mf.ggx_d_aniso
    x, y, z = (jnp.asarray(h[:, i]) for i in range(3))
    return np.asarray(fn(x, y, z, ax, ay))


def brdffit_t(v, ax, ay, *, isotropic: bool):
    """α² tan²θ of each direction, brdffit's way."""
    if isotropic:
        return mf.a2_tan2(jnp.asarray(cos_of(v)), ax)
    x, y, z = (jnp.asarray(v[:, i]) for i in range(3))
    return mf.a2_tan2_aniso(x, y, z, ax, ay)


def brdffit_lambda(kind, t):
    return (mf.smith_lambda_beckmann if kind == "beckmann" else mf.smith_lambda_ggx)(t)


def brdffit_g1(kind, v, ax, ay, *, isotropic: bool):
    return np.asarray(1.0 / (1.0 + brdffit_lambda(kind, brdffit_t(v, ax, ay,
                                                                   isotropic=isotropic))))


def exact_d(kind, alpha, isotropic):
    """Round-off bound of brdffit's D in float64. ggx_d's denominator 1 + (α² − 1) cos²θh
    cancels to ≈ α² near the normal, losing ≈ ε/α² relative (ε = 2.2e-16; 1.4e-12 seen at
    α = 0.02), where Mitsuba's (hx/α)² + (hy/α)² + hz² does not."""
    if kind == "ggx" and isotropic:
        return max(EXACT, 8 * np.finfo(float).eps / alpha**2)
    return EXACT


# --- D ---------------------------------------------------------------------------------------
@pytest.mark.parametrize(("kind", "au", "av"), CONFIGS, ids=IDS)
def test_distribution_d_matches_mitsuba(kind, au, av):
    d, ax, ay = distribution(kind, au, av)
    ref = np.array([d.eval(vec(h)) for h in DIRS])
    kept = ref > 0
    assert kept.sum() >= 3 * len(PHI_DEG)  # at least three rings of the grid are compared
    if kind == "beckmann":  # the exponent stays where float32's error is < 1e-5 (docstring)
        e = ((DIRS[:, 0] / ax) ** 2 + (DIRS[:, 1] / ay) ** 2) / DIRS[:, 2] ** 2
        assert e[kept].max() <= 50.0
    forms = [False] + ([True] if au == av else [])
    for iso in forms:
        ours = brdffit_d(kind, DIRS, ax, ay, isotropic=iso)
        what = f"{kind} D ({'isotropic' if iso else 'anisotropic'} form)"
        assert_close(ours[kept], ref[kept], RTOL, what)
        # where Mitsuba cuts D to 0 (D·cosθh ≤ 1e-20), brdffit's D is that small too
        assert np.all(ours[~kept] * DIRS[~kept, 2] <= MI_D_FLOOR * (1 + RTOL)), what
        # Mitsuba's formula in float64 (on unit vectors): the same function to round-off
        # (XLA's CPU code flushes float64 subnormals, < 2.2e-308, to zero: compared above that)
        unit = DIRS / np.linalg.norm(DIRS, axis=-1, keepdims=True)
        ours64 = brdffit_d(kind, unit, ax, ay, isotropic=iso)
        ref64 = mitsuba_d64(kind, unit, ax, ay)
        normal = ref64 > 1e-300
        assert_close(ours64[normal], ref64[normal], exact_d(kind, ax, iso), what + ", float64")
        assert np.all(ours64[~normal] <= 1e-300), what
    if kind == "ggx" and au == av:  # GTR at γ = 2 is GGX
        gtr = np.asarray(mf.gtr_d(jnp.asarray(cos_of(DIRS)), ax, 2.0))
        assert_close(gtr[kept], ref[kept], RTOL, "gtr_d(γ=2)")
        assert_close(gtr, brdffit_d("ggx", DIRS, ax, ay, isotropic=True), EXACT, "gtr_d = ggx_d")


@pytest.mark.parametrize("alpha", [0.05, 0.5, 1.0, 1.0 + 1e-6, 1.4])
def test_gtr_at_gamma_two_is_ggx_and_normalised(alpha):
    """γ = 2 is GGX to round-off; ∫ D cosθh dω = 1 for other γ (quadrature)."""
    c = np.cos(np.radians(np.linspace(0.0, 89.9, 200)))
    gtr = np.asarray(mf.gtr_d(jnp.asarray(c), alpha, 2.0))
    assert_close(gtr, np.asarray(mf.ggx_d(jnp.asarray(c), alpha)), EXACT, "gtr_d(γ=2)")
    for gamma in (1.2, 1.5, 2.0, 3.0, 4.0):
        def integrand(x, g=gamma):
            return 2.0 * np.pi * x * float(mf.gtr_d(x, alpha, g))
        peak = [1.0 - min(alpha, 0.5) ** 2]  # GGX's mass sits at 1 − cosθh ~ α²/2
        total, _ = integrate.quad(integrand, 0.0, 1.0, points=peak, limit=200,
                                  epsabs=0.0, epsrel=1e-11)
        assert abs(total - 1.0) < 1e-9, (alpha, gamma, total)


# --- G1 -------------------------------------------------------------------------------------
@pytest.mark.parametrize(("kind", "au", "av"), CONFIGS, ids=IDS)
def test_smith_g1_matches_mitsuba(kind, au, av):
    d, ax, ay = distribution(kind, au, av)
    normal = mi.Vector3f(0.0, 0.0, 1.0)  # m only enters Mitsuba's sign test (v·m > 0 here)
    ref = np.array([d.smith_g1(vec(v), normal) for v in DIRS])
    assert np.all(ref > 0)
    # Mitsuba's formula transcribed in float64 reproduces Mitsuba (we know what it computes)
    assert_close(mitsuba_g1_64(kind, DIRS, ax, ay), ref, RTOL, f"{kind} G1 transcription")
    for iso in [False] + ([True] if au == av else []):
        ours = brdffit_g1(kind, DIRS, ax, ay, isotropic=iso)
        what = f"{kind} G1 ({'isotropic' if iso else 'anisotropic'} form)"
        if kind == "ggx":
            assert_close(ours, ref, RTOL, what)
            assert_close(ours, mitsuba_g1_64(kind, DIRS, ax, ay), EXACT, what + ", float64")
        else:  # brdffit's exact Λ against Mitsuba's rational approximation of G1
            assert_close(ours, ref, BECKMANN_APPROX, what + " vs the rational approximation")
            t = (ax * DIRS[:, 0]) ** 2 + (ay * DIRS[:, 1]) ** 2
            t = t / DIRS[:, 2] ** 2
            assert_close(ours, beckmann_g1_exact(t), EXACT, what + " vs exact (scipy erf)")


def test_beckmann_lambda_is_exact_over_its_range():
    """Λ_Beckmann (exact, Heitz 2014 eq. 84) against scipy over a = 1/√t from 1e-4 to 40,
    and Mitsuba's rational approximation within its documented 0.35 % of it."""
    a = np.geomspace(1e-4, 40.0, 2001)
    t = 1.0 / (a * a)
    ours = np.asarray(1.0 / (1.0 + mf.smith_lambda_beckmann(jnp.asarray(t))))
    assert_close(ours, beckmann_g1_exact(t), EXACT, "Beckmann G1")
    d = mi.MicrofacetDistribution(mi.MicrofacetType.Beckmann, 1.0)  # α = 1: t = tan²θ
    theta = np.arctan(1.0 / a)
    v = np.stack([np.sin(theta), 0 * theta, np.cos(theta)], -1).astype(FLOAT).astype(float)
    ref = np.array([d.smith_g1(vec(w), mi.Vector3f(0.0, 0.0, 1.0)) for w in v])
    assert_close(beckmann_g1_exact((v[:, 0] / v[:, 2]) ** 2), ref, BECKMANN_APPROX,
                 "Mitsuba's rational Beckmann G1 vs exact")


# --- separable G ------------------------------------------------------------------------------
PAIRS_I = directions(THETA_DEG[::2] + (89.9,), (0.0, 45.0, 130.0, 200.0))
PAIRS_O = directions(THETA_DEG[1::2], (0.0, 90.0, 180.0, 300.0))
WI, WO = (np.array(x) for x in zip(*itertools.product(PAIRS_I, PAIRS_O), strict=True))


@pytest.mark.parametrize(("kind", "au", "av"), CONFIGS, ids=IDS)
def test_separable_g_matches_mitsuba(kind, au, av):
    d, ax, ay = distribution(kind, au, av)
    h = WI + WO
    h = (h / np.linalg.norm(h, axis=-1, keepdims=True)).astype(FLOAT).astype(float)
    ref = np.array([d.G(vec(i), vec(o), vec(m)) for i, o, m in zip(WI, WO, h, strict=True)])
    assert np.all(ref > 0)
    for iso in [False] + ([True] if au == av else []):
        lam_i = brdffit_lambda(kind, brdffit_t(WI, ax, ay, isotropic=iso))
        lam_o = brdffit_lambda(kind, brdffit_t(WO, ax, ay, isotropic=iso))
        ours = np.asarray(mf.smith_g(lam_i, lam_o, height_correlated=False))
        what = f"{kind} separable G ({'isotropic' if iso else 'anisotropic'} form)"
        if kind == "ggx":
            assert_close(ours, ref, RTOL, what)
        else:  # two rational G1 factors: within twice the approximation's error
            assert_close(ours, ref, 2 * BECKMANN_APPROX, what)
            g1 = beckmann_g1_exact
            ti = ((ax * WI[:, 0]) ** 2 + (ay * WI[:, 1]) ** 2) / WI[:, 2] ** 2
            to = ((ax * WO[:, 0]) ** 2 + (ay * WO[:, 1]) ** 2) / WO[:, 2] ** 2
            assert_close(ours, g1(ti) * g1(to), EXACT, what + " vs exact")
        hc = np.asarray(mf.smith_g(lam_i, lam_o, height_correlated=True))
        assert np.all(hc >= ours * (1 - EXACT))  # height-correlated ≥ separable (Heitz §6)


# --- whole lobes --------------------------------------------------------------------------------
LOBES = [
    ("ggx:no-fresnel:separable", "ggx", 0.3, 0.3),
    ("ggx:no-fresnel:separable", "ggx", 0.1, 0.1),
    ("ggx:no-fresnel:separable", "ggx", 1.2, 1.2),
    ("ggx-aniso:no-fresnel:separable", "ggx", 0.15, 0.6),
    ("ggx-aniso:no-fresnel:separable", "ggx", 0.8, 0.2),
    ("beckmann:no-fresnel:separable", "beckmann", 0.3, 0.3),
]


@pytest.mark.parametrize(("spec", "kind", "au", "av"), LOBES,
                         ids=[f"{s.split(':')[0]}-{a}-{b}" for s, _, a, b in LOBES])
def test_lobe_matches_mitsuba_roughconductor(spec, kind, au, av):
    """f·cosθo of brdffit's lobe (F = 1) = Mitsuba's roughconductor with material 'none'."""
    bsdf = mi.load_dict({"type": "roughconductor", "distribution": kind, "material": "none",
                         "alpha_u": au, "alpha_v": av})
    _, ax, ay = distribution(kind, au, av)
    si, ctx = mi.SurfaceInteraction3f(), mi.BSDFContext()
    ref = []
    for wi, wo in zip(WI, WO, strict=True):
        si.wi = vec(wi)
        ref.append(bsdf.eval(ctx, si, vec(wo))[0])
    ref = np.array(ref)
    shape = dict(alpha=ax) if "aniso" not in spec else dict(alpha_x=ax, alpha_y=ay)
    ours = np.asarray(bf.make_model(spec, ks=1.0, **shape)(WI, WO)) * WO[:, 2]
    kept = ref > 1e-12
    assert kept.sum() > len(ref) // 2
    tol = RTOL if kind == "ggx" else 2 * BECKMANN_APPROX + RTOL
    assert_close(ours[kept], ref[kept], tol, spec)
