"""Composed models (brdffit/_models/compose.py): names, parameters, the lobes' formulas
against independent ones, limits that tie them to the card's models, and the diffuse terms'
normalisations."""

import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.special import erfc

import brdffit as bf
from brdffit._microfacet import ggx_d, gtr_d, smith_lambda_beckmann, smith_lambda_ggx
from brdffit._models.compose import compose
from brdffit._models.registry import model_class
from tests.helpers import deg, random_hemisphere_pairs


def pairs(n=300, seed=3):
    wi, wo = random_hemisphere_pairs(n, seed)
    return np.asarray(wi), np.asarray(wo)


def test_names_parse_to_cached_classes_with_numbered_lobe_parameters():
    cls = model_class("Fresnel-Diffuse + GGX + ggx")
    assert cls is model_class("coated-2ggx") and cls.NAME == "coated-2ggx"
    assert [p.name for p in cls.PARAMS] == ["kd", "ks1", "ks2", "eta", "alpha1", "alpha2"]
    own = model_class("lambert+ggx:schlick+beckmann:conductor:own-fresnel")
    assert [p.name for p in own.PARAMS] == ["kd", "ks1", "ks2", "alpha1", "f0", "alpha2",
                                            "eta2", "kappa2"]
    assert model_class("beckmann:separable+lambert") is model_class("lambert+beckmann:separable")
    assert [p.per_channel for p in cls.PARAMS] == [True, True, True, False, False, False]


@pytest.mark.parametrize("spec, message", [
    ("lambert+gxx", "unknown term 'gxx'.*did you mean 'ggx'"),
    ("lambert+ggx:schlik", "no option 'schlik'.*did you mean 'schlick'"),
    ("lambert+oren-nayar", "at most one diffuse term"),
    ("lambert++ggx", "empty term"),
    ("ggx:schlick:conductor", "exclude each other"),
    ("ggx-aniso:v-cavity", "no option 'v-cavity'"),
    ("fresnel-diffuse+ggx:conductor", "'eta' means different things"),
    ("frobnicate", "unknown model 'frobnicate'"),
])
def test_malformed_names_are_clear_errors(spec, message):
    with pytest.raises(ValueError, match=message):
        bf.make_model(spec)


def test_ggx_lobe_matches_the_textbook_formula():
    """Walter et al. 2007 eqs. 20, 33, 34 with height-correlated Smith G (Heitz 2014 eq. 99)."""
    wi, wo = pairs()
    alpha, eta, ks = 0.23, 1.7, 0.8
    f = np.asarray(bf.make_model("ggx", kd=0.0, ks=ks, alpha=alpha, eta=eta)(wi, wo))
    h = (wi + wo) / np.linalg.norm(wi + wo, axis=1, keepdims=True)
    ch, ci, co, cd = h[:, 2], wi[:, 2], wo[:, 2], np.sum(wi * h, axis=1)
    D = alpha**2 / (np.pi * ch**4 * (alpha**2 + (1 - ch**2) / ch**2) ** 2)

    def lam(c):
        return (-1 + np.sqrt(1 + alpha**2 * (1 - c**2) / c**2)) / 2

    G = 1 / (1 + lam(ci) + lam(co))
    g = np.sqrt(eta**2 - 1 + cd**2)
    F = 0.5 * ((g - cd) / (g + cd)) ** 2 * (1 + ((cd * (g + cd) - 1) / (cd * (g - cd) + 1)) ** 2)
    np.testing.assert_allclose(f, ks * F * D * G / (4 * ci * co), rtol=1e-12)


def test_beckmann_with_v_cavity_is_cook_torrance():
    wi, wo = pairs()
    ct = bf.make_model("cook-torrance", kd=0.3, ks=0.5, m=0.2, eta=1.5)
    same = bf.make_model("lambert+beckmann:v-cavity", kd=0.3, ks=0.5, alpha=0.2, eta=1.5)
    np.testing.assert_allclose(np.asarray(same(wi, wo)), np.asarray(ct(wi, wo)), rtol=1e-12)


def test_gtr_with_gamma_two_is_ggx_and_is_normalised():
    c = np.linspace(0.0, 1.0, 101)[1:]
    for alpha in (0.05, 0.3, 0.999999999, 1.2):
        np.testing.assert_allclose(np.asarray(gtr_d(c, alpha, 2.0)), np.asarray(ggx_d(c, alpha)),
                                   rtol=1e-6 if abs(alpha - 1) < 1e-6 else 1e-12)
    # ∫_H D cosθh dω = 2π ∫₀¹ D(μ) μ dμ = 1 for every γ (Burley 2012, B.2)
    x, w = np.polynomial.legendre.leggauss(400)
    mu, wt = 0.5 * (x + 1), 0.5 * w
    for alpha in (0.1, 0.5):
        for gamma in (1.0 + 1e-9, 1.5, 3.0):
            total = 2 * np.pi * np.sum(wt * mu * np.asarray(gtr_d(mu, alpha, gamma)))
            assert total == pytest.approx(1.0, abs=2e-4), (alpha, gamma, total)


def test_smith_lambdas_against_their_closed_forms():
    t = np.logspace(-8, 4, 50)  # α² tan²θ
    # (√(1 + t) − 1)/2 without cancellation near the normal
    np.testing.assert_allclose(np.asarray(smith_lambda_ggx(t)), np.expm1(0.5 * np.log1p(t)) / 2,
                               rtol=1e-12)
    a = 1 / np.sqrt(t)
    exact = 0.5 * (np.exp(-a * a) / (a * np.sqrt(np.pi)) - erfc(a))
    np.testing.assert_allclose(np.asarray(smith_lambda_beckmann(t)), exact, rtol=1e-9,
                               atol=1e-300)


def test_anisotropic_lobes_reduce_to_isotropic_and_rotate_with_the_tangent():
    wi, wo = pairs()
    for dist in ("ggx", "beckmann"):
        iso = bf.make_model(f"lambert+{dist}", kd=0.1, ks=0.6, alpha=0.2, eta=1.5)
        aniso = bf.make_model(f"lambert+{dist}-aniso", kd=0.1, ks=0.6, alpha_x=0.2,
                              alpha_y=0.2, eta=1.5)
        np.testing.assert_allclose(np.asarray(aniso(wi, wo)), np.asarray(iso(wi, wo)),
                                   rtol=1e-12)
        # φt = 90° swaps the axes: (αx, αy) = (0.1, 0.3) rotated equals (0.3, 0.1)
        turned = bf.make_model(f"lambert+{dist}-aniso:tangent", kd=0.1, ks=0.6, alpha_x=0.1,
                               alpha_y=0.3, phi_t=math.pi / 2 - 1e-12, eta=1.5)
        swapped = bf.make_model(f"lambert+{dist}-aniso", kd=0.1, ks=0.6, alpha_x=0.3,
                                alpha_y=0.1, eta=1.5)
        np.testing.assert_allclose(np.asarray(turned(wi, wo)), np.asarray(swapped(wi, wo)),
                                   rtol=1e-9)


def test_fresnel_options():
    w = bf.spherical_to_direction(deg(35.0), 0.0)
    wo = bf.reflect(w)
    base = dict(kd=0.0, ks=1.0, alpha=0.2)
    none = float(bf.make_model("lambert+ggx:no-fresnel", **base)(w, wo))
    sch = float(bf.make_model("lambert+ggx:schlick", f0=0.04, **base)(w, wo))
    cond = float(bf.make_model("lambert+ggx:conductor", eta=0.2, kappa=3.6, **base)(w, wo))
    cd = math.cos(deg(35.0))  # specular: θd = θi
    assert sch == pytest.approx(none * (0.04 + 0.96 * (1 - cd) ** 5), rel=1e-12)
    f_gold = float(bf.fresnel_conductor(cd, 0.2, 3.6))
    assert cond == pytest.approx(none * f_gold, rel=1e-12) and 0.9 < f_gold < 1


def test_fresnel_diffuse_keeps_kd_the_bihemispherical_albedo():
    """(1/π) ∫∫ f cosθi cosθo dωi dωo = kd (docs/physics.md P49), for several η."""
    for eta in (1.2, 1.5, 2.5):
        model = bf.make_model("fresnel-diffuse", kd=0.7, eta=eta)
        thetas = np.linspace(0.0, 89.5, 180)
        rho = bf.albedo_curve(model, thetas)  # ρ(θ) = ∫ f cosθo dωo
        mu = np.cos(np.deg2rad(thetas))
        # (1/π) ∫ ρ(θi) cosθi dωi = 2 ∫₀¹ ρ(μ) μ dμ
        total = 2 * np.trapezoid(rho[::-1] * mu[::-1], mu[::-1])
        assert total == pytest.approx(0.7, rel=2e-3), (eta, total)


def test_oren_nayar_is_lambert_at_zero_roughness_and_brighter_backwards():
    wi, wo = pairs()
    on0 = bf.make_model("oren-nayar", kd=0.5, sigma_on=0.0)
    np.testing.assert_allclose(np.asarray(on0(wi, wo)), 0.5 / np.pi, rtol=1e-14)
    rough = bf.make_model("oren-nayar", kd=0.5, sigma_on=0.5)
    w = bf.spherical_to_direction(deg(60.0), 0.0)
    back = float(rough(w, w))  # retro: cos(φi − φo) = 1
    forward = float(rough(w, bf.reflect(w)))
    # Oren & Nayar 1994 eq. 30 at θi = θo = 60°: A + B sin60° tan60°, and A (forward)
    s2 = 0.25
    a, b = 1 - 0.5 * s2 / (s2 + 0.33), 0.45 * s2 / (s2 + 0.09)
    assert back == pytest.approx(0.5 / np.pi * (a + b * math.sin(deg(60)) * math.tan(deg(60))))
    assert forward == pytest.approx(0.5 / np.pi * a)


@pytest.mark.parametrize("spec", ["lambert+gtr", "oren-nayar+ggx:separable",
                                  "fresnel-diffuse+ggx-aniso:tangent+beckmann:schlick",
                                  "lambert+beckmann-aniso:conductor"])
def test_values_and_gradients_finite_at_edges(spec):
    """Normal, grazing, h = n, ωi = ωo: values and gradients in every parameter finite."""
    model = bf.make_model(spec)
    normal = jnp.array([0.0, 0.0, 1.0])
    graze = bf.spherical_to_direction(np.pi / 2 - 1e-9, 0.3)
    w45 = bf.spherical_to_direction(deg(45.0), 0.0)
    wi = jnp.stack([normal, w45, w45, graze, graze, normal])
    wo = jnp.stack([normal, bf.reflect(w45), w45, bf.reflect(graze), normal, graze])
    f = jax.vmap(model)(wi, wo)
    assert np.all(np.isfinite(np.asarray(f)))
    grads = jax.grad(lambda m: jnp.sum(jax.vmap(m)(wi, wo)))(model)
    for p in model.PARAMS:
        assert np.all(np.isfinite(np.asarray(getattr(grads, p.name)))), p.name


def test_composed_docstring_and_reference_name_every_term():
    cls = compose("oren-nayar+ggx+gtr")
    assert "Oren & Nayar 1994" in cls.REFERENCE and "Burley 2012" in cls.REFERENCE
    assert "ks1 · F D G" in cls.__doc__ and cls.RECIPROCAL


def test_cli_lists_building_blocks_and_shows_a_composition():
    from typer.testing import CliRunner

    from brdffit._cli import app

    runner = CliRunner()
    terms = json.loads(runner.invoke(app, ["models", "--terms", "--json"]).stdout)
    assert terms["ggx"]["kind"] == "lobe" and "schlick" in terms["ggx"]["options"]
    assert terms["fresnel-diffuse"]["kind"] == "diffuse"
    shown = json.loads(runner.invoke(app, ["models", "lambert+ggx+ggx", "--json"]).stdout)
    params = {p["name"]: p for p in shown["lambert+ggx+ggx"]["params"]}
    assert set(params) == {"kd", "ks1", "ks2", "alpha1", "alpha2", "eta"}
    assert "lobe 2: ggx" in params["alpha2"]["description"]
    assert json.loads(runner.invoke(app, ["models", "--json"]).stdout)["ggx"]["composition"] \
        == "lambert+ggx"
    bad = runner.invoke(app, ["models", "lambert+gxx"])
    assert bad.exit_code == 2 and "did you mean 'ggx'" in bad.output
