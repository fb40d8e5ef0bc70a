"""Layered models: lobes under a clear coat (``:refracted``, brdffit/_models/coat.py) and the
named ``coated-diffuse``, ``car-paint``, ``coated-conductor``.

Checked: the coat formula f = T(θi) T(θo) f_b(ωi', ωo')/η² against an independent numpy
computation (Snell's law in vector form, the unpolarised Fresnel equations written out);
reciprocity; energy conservation (directional albedo ≤ 1 for amplitudes summing to ≤ 1,
over random parameters in their ranges); finite gradients at the normal and at grazing;
clear errors for impossible option sets. Recovery of a simulated car-paint session: slow.
"""


import jax.numpy as jnp
import numpy as np
import pytest

import brdffit as bf
from brdffit._properties import check_energy_conservation, check_reciprocity
from tests.helpers import random_hemisphere_pairs


def fresnel_np(cos_i, eta):
    """Unpolarised dielectric reflectance, Born & Wolf's r_s, r_p written out."""
    sin_t2 = (1 - cos_i**2) / eta**2
    cos_t = np.sqrt(1 - sin_t2)
    rs = (cos_i - eta * cos_t) / (cos_i + eta * cos_t)
    rp = (eta * cos_i - cos_t) / (eta * cos_i + cos_t)
    return 0.5 * (rs**2 + rp**2)


def refract_np(w, eta):
    """Snell's law, vector form (Pharr et al., PBR 4th ed. §9.5.2), for ω pointing away from
    the surface: the refracted direction inside, pointing away from the base."""
    n = np.array([0.0, 0.0, 1.0])
    cos_i = w[:, 2]
    sin2_t = (1 - cos_i**2) / eta**2
    t = -w / eta + (cos_i / eta - np.sqrt(1 - sin2_t))[:, None] * n  # toward the base
    return -t


def beckmann_np(wi, wo, alpha):
    """Beckmann lobe F = 1 with height-correlated Smith (exact Λ)."""
    from scipy.special import erfc

    h = wi + wo
    h /= np.linalg.norm(h, axis=1, keepdims=True)
    c = h[:, 2]
    D = np.exp(-(1 - c**2) / (c**2 * alpha**2)) / (np.pi * alpha**2 * c**4)

    def lam(w):
        a = w[:, 2] / (alpha * np.sqrt(1 - w[:, 2] ** 2))
        return (np.exp(-a * a) / (a * np.sqrt(np.pi)) - erfc(a)) / 2

    G = 1 / (1 + lam(wi) + lam(wo))
    return D * G / (4 * wi[:, 2] * wo[:, 2])


def test_refracted_lobe_is_the_coat_formula():
    eta, alpha = 1.55, 0.25
    m = bf.make_model("beckmann:refracted", ks=1.0, alpha=alpha, eta=eta)
    wi, wo = random_hemisphere_pairs(500, 11, lift=0.02)
    ours = np.asarray(m(wi, wo))
    wi_in, wo_in = refract_np(wi, eta), refract_np(wo, eta)
    assert np.allclose(np.linalg.norm(wi_in, axis=1), 1) and np.all(wi_in[:, 2] > 0)
    theirs = ((1 - fresnel_np(wi[:, 2], eta)) * (1 - fresnel_np(wo[:, 2], eta)) / eta**2
              * beckmann_np(wi_in, wo_in, alpha))
    np.testing.assert_allclose(ours, theirs, rtol=1e-11)


DRAWS = 2  # random parameter sets per model (each check evaluates ~10⁵ direction pairs)


@pytest.mark.parametrize("name", ["car-paint", pytest.param("coated-conductor",
                                                             marks=pytest.mark.slow),
                                  pytest.param("coated-diffuse", marks=pytest.mark.slow)])
def test_layered_models_are_reciprocal_and_conserve_energy(name):
    cls = bf.model_class(name)
    rng = np.random.default_rng(5)
    amps = [p for p in cls.PARAMS if p.per_channel]
    for _ in range(DRAWS):
        vals = {}
        for p in cls.PARAMS:
            lo, hi = max(p.lower, 1e-3), min(p.upper, 4.0)
            vals[p.name] = float(np.exp(rng.uniform(np.log(lo), np.log(hi))))
        share = rng.dirichlet(np.ones(len(amps))) * rng.uniform(0.5, 1.0)
        vals.update({p.name: float(s) for p, s in zip(amps, share, strict=True)})
        m = bf.make_model(name, **vals)
        assert check_reciprocity(m).passed, vals
        energy = check_energy_conservation(m)
        assert energy.passed, (vals, energy)


def test_layered_gradients_are_finite_at_the_normal_and_at_grazing():
    m = bf.make_model("car-paint", kd=0.1, ks1=0.1, alpha1=0.03, gamma1=2.0, eta=1.5,
                      ks2=0.2, alpha2=0.1, ks3=0.1, alpha3=0.4)
    th = np.radians([0.0, 1e-4, 45.0, 89.0, 89.99])
    wi = np.stack([np.sin(th), 0 * th, np.cos(th)], axis=-1)
    wo = np.stack([-np.sin(th[::-1]) * 0.6, np.sin(th[::-1]) * 0.8, np.cos(th[::-1])], axis=-1)

    def total(model):
        return jnp.sum(jnp.log(model(wi, wo) + 1e-12))

    import equinox as eqx

    grads = eqx.filter_jit(eqx.filter_grad(total))(m)
    for p in m.PARAMS:
        assert np.all(np.isfinite(np.asarray(getattr(grads, p.name)))), p.name


def test_refracted_option_errors_name_the_problem():
    with pytest.raises(ValueError, match="coat's η"):
        bf.model_class("lambert+ggx:dielectric:refracted")
    cls = bf.model_class("lambert+ggx:dielectric:own-fresnel:refracted")
    assert {"eta", "eta_base"} <= {p.name for p in cls.PARAMS}


def test_layered_models_ask_for_more_starts():
    assert bf.model_class("car-paint").N_STARTS == 8
    assert bf.model_class("coated-ggx").N_STARTS is None


@pytest.mark.slow
def test_car_paint_session_is_recovered():
    """A simulated car-paint session (hemispherical plan, σ known) fitted by car-paint:
    every parameter within 4 of its reported standard errors or 5 % of the truth."""
    truth = bf.preset("car-paint").truth("mono")
    hits = 0
    for seed in range(3):
        m = bf.simulate(truth, "hemispherical", seed=seed)
        r = bf.fit(m, "car-paint")
        ok = all(abs(r.params[p.name] - float(getattr(truth, p.name)))
                 <= max(4 * r.stderr[p.name], 0.05 * abs(float(getattr(truth, p.name))))
                 for p in truth.PARAMS)
        hits += ok
    assert hits >= 2
