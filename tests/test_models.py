"""The model family: invariants from one parametrised table (seed §2.1, §4, §5)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import brdffit as bf
from brdffit._models.compose import is_isotropic
from tests.helpers import ALBEDO, EXACT, FIT_TRUTHS, TIGHT, deg

# One representative, energy-conserving parameter set per model: the card's six here, the
# composed families (brdffit/_models/compose.py) from their recovery truths.
CASES = {
    "lambert": dict(kd=0.6),
    "phong": dict(kd=0.4, ks=0.5, n=40.0),
    "phong-classic": dict(kd=0.4, ks=0.3, n=20.0),
    "blinn-phong": dict(kd=0.4, ks=0.4, n=60.0),
    "torrance-sparrow": dict(kd=0.3, ks=0.6, sigma=0.15, eta=1.5),
    "cook-torrance": dict(kd=0.3, ks=0.6, m=0.2, eta=1.5),
}
CASES.update({k: v for k, v in FIT_TRUTHS.items() if k not in CASES})


def test_registry_has_exactly_the_families():
    assert set(bf.MODELS) == set(CASES)
    for name, cls in bf.MODELS.items():
        assert cls.NAME == name
        assert sorted(p.name for p in cls.PARAMS) == sorted(CASES[name])


@pytest.mark.parametrize("name", list(CASES))
def test_reciprocity(name):
    res = bf.check_reciprocity(bf.make_model(name, **CASES[name]))
    # phong-classic's 1/cosθi breaks Helmholtz reciprocity (seed eq. 2); it must be reported.
    assert res.passed == (name != "phong-classic"), str(res)
    assert bf.MODELS[name].RECIPROCAL == res.passed


@pytest.mark.parametrize("name", list(CASES))
def test_isotropy(name):
    res = bf.check_isotropy(bf.make_model(name, **CASES[name]))
    # the anisotropic lobes (αx ≠ αy; Ashikhmin–Shirley's ν ≠ ν') must be reported as such
    assert res.passed == is_isotropic(bf.MODELS[name]), str(res)


@pytest.mark.parametrize("name", ["lambert", "phong", "torrance-sparrow", "cook-torrance"])
def test_energy_conservation(name):
    res = bf.check_energy_conservation(bf.make_model(name, **CASES[name]))
    assert res.passed, str(res)
    assert 0 < res.worst <= 1


def test_phong_classic_breaks_energy_conservation_at_grazing():
    """Its 1/cosθi makes the reflected fraction grow without bound toward grazing incidence."""
    model = bf.make_model("phong-classic", kd=0.3, ks=1.0, n=10.0)
    normal = float(bf.directional_albedo(model, np.array([0.0, 0.0, 1.0]), fixed="wi"))
    assert normal < 1  # kd + ks·2π/(n+2) = 0.87 at normal incidence
    res = bf.check_energy_conservation(model)
    assert not res.passed and res.where == "θi=89°" and res.worst > 2, str(res)
    # Integrating over the incident hemisphere instead (eq. 8) hides the violation.
    assert float(bf.directional_albedo(model, bf.spherical_to_direction(deg(89.0), 0.0))) < 1


def test_albedo_forms_agree_for_reciprocal_models():
    for name in ("phong", "cook-torrance"):
        model = bf.make_model(name, **CASES[name])
        w = bf.spherical_to_direction(deg(50.0), 0.0)
        a = float(bf.directional_albedo(model, w))
        b = float(bf.directional_albedo(model, w, fixed="wi"))
        assert abs(a - b) < ALBEDO


def test_energy_violation_detected():
    res = bf.check_energy_conservation(bf.make_model("phong", kd=0.8, ks=0.6, n=10.0))
    assert not res.passed and res.worst > 1.3


def test_lambert_albedo_is_kd():
    model = bf.make_model("lambert", kd=0.37)
    for t in (0.0, 30.0, 75.0, 89.0):
        rho = bf.directional_albedo(model, bf.spherical_to_direction(deg(t), 0.4))
        assert abs(float(rho) - 0.37) < ALBEDO


@pytest.mark.parametrize("n", [10.0, 1000.0, 10000.0])
def test_phong_albedo_at_normal_incidence(n):
    """Modified Phong at θo = 0: ρ = kd + ks exactly ((n+2)/(2π) ∫ cos^(n+1)θ dω = 1)."""
    model = bf.make_model("phong", kd=0.2, ks=0.7, n=n)
    rho = float(bf.directional_albedo(model, np.array([0.0, 0.0, 1.0])))
    assert abs(rho - 0.9) < ALBEDO


def test_albedo_quadrature_converged():
    """Doubling the quadrature order changes the albedo by less than the stated accuracy."""
    for name in ("cook-torrance", "torrance-sparrow", "blinn-phong"):
        model = bf.make_model(name, **CASES[name])
        wo = bf.spherical_to_direction(deg(60.0), 0.0)
        a = bf.directional_albedo(model, wo, order=12)
        b = bf.directional_albedo(model, wo, order=24)
        assert abs(float(a) - float(b)) < ALBEDO


def test_albedo_never_exceeds_one_where_theory_says():
    """Lambert kd ≤ 1 and modified Phong with kd + ks ≤ 1 conserve energy at every angle."""
    curve = bf.albedo_curve(bf.make_model("phong", kd=0.5, ks=0.5, n=5.0), [0, 30, 60, 85])
    assert np.all(curve <= 1 + ALBEDO)
    assert abs(curve[0] - 1.0) < ALBEDO


def test_closed_forms_against_formulas():
    """Each model against its formula, evaluated independently in numpy."""
    ti, to, phi = deg(30.0), deg(40.0), deg(170.0)
    wi = np.array([np.sin(ti), 0.0, np.cos(ti)])
    wo = np.array([np.sin(to) * np.cos(phi), np.sin(to) * np.sin(phi), np.cos(to)])
    h = (wi + wo) / np.linalg.norm(wi + wo)
    ci, co, ch, cd = wi[2], wo[2], h[2], wi @ h
    ca = max(0.0, (2 * ci * np.array([0, 0, 1.0]) - wi) @ wo)
    kd, ks, n = 0.3, 0.5, 25.0
    assert (
        abs(
            bf.make_model("phong", kd=kd, ks=ks, n=n)(wi, wo)
            - (kd / np.pi + ks * (n + 2) / (2 * np.pi) * ca**n)
        )
        < TIGHT
    )
    assert (
        abs(
            bf.make_model("phong-classic", kd=kd, ks=ks, n=n)(wi, wo)
            - (kd / np.pi + ks * ca**n / ci)
        )
        < TIGHT
    )
    assert (
        abs(
            bf.make_model("blinn-phong", kd=kd, ks=ks, n=n)(wi, wo)
            - (kd / np.pi + ks * (n + 8) / (8 * np.pi) * ch**n)
        )
        < TIGHT
    )
    eta, m = 1.6, 0.3
    sin_t = np.sqrt(1 - cd**2) / eta
    cos_t = np.sqrt(1 - sin_t**2)
    F = 0.5 * (
        ((cd - eta * cos_t) / (cd + eta * cos_t)) ** 2
        + ((eta * cd - cos_t) / (eta * cd + cos_t)) ** 2
    )
    G = min(1, 2 * ch * co / cd, 2 * ch * ci / cd)
    tan2 = (1 - ch**2) / ch**2
    D = np.exp(-tan2 / m**2) / (np.pi * m**2 * ch**4)
    ct = bf.make_model("cook-torrance", kd=kd, ks=ks, m=m, eta=eta)(wi, wo)
    assert abs(ct - (kd / np.pi + ks * F * D * G / (4 * ci * co))) < TIGHT


@pytest.mark.parametrize("name", list(CASES))
def test_zero_below_horizon_and_nonnegative(name):
    model = bf.make_model(name, **CASES[name])
    rng = np.random.default_rng(0)
    wi = bf.spherical_to_direction(rng.uniform(0, np.pi, 200), rng.uniform(-np.pi, np.pi, 200))
    wo = bf.spherical_to_direction(rng.uniform(0, np.pi, 200), rng.uniform(-np.pi, np.pi, 200))
    f = np.asarray(model(wi, wo))
    assert np.all(np.isfinite(f)) and np.all(f >= 0)
    below = (np.asarray(wi)[:, 2] <= 0) | (np.asarray(wo)[:, 2] <= 0)
    assert np.all(f[below] == 0)


@pytest.mark.parametrize("name", list(CASES))
def test_jit_vmap_grad_finite_at_edges(name):
    """Normal incidence, grazing, ωi = ωo, exact specular h = n: values and gradients finite."""
    model = bf.make_model(name, **CASES[name])
    normal = jnp.array([0.0, 0.0, 1.0])
    graze = bf.spherical_to_direction(np.pi / 2 - 1e-9, 0.0)
    w45 = bf.spherical_to_direction(deg(45.0), 0.0)
    pairs = [
        (normal, normal),  # normal incidence, h = n, ωi = ωo
        (w45, bf.reflect(w45)),  # exact specular configuration
        (w45, w45),  # retro: ωi = ωo
        (graze, bf.reflect(graze)),  # grazing
        (graze, normal),
    ]
    wi = jnp.stack([p[0] for p in pairs])
    wo = jnp.stack([p[1] for p in pairs])
    f = jax.jit(jax.vmap(lambda a, b: model(a, b)))(wi, wo)
    assert np.all(np.isfinite(np.asarray(f)))
    # Gradients with respect to every parameter and to the directions.
    grads = jax.grad(lambda mdl: jnp.sum(jax.vmap(mdl)(wi, wo)))(model)
    for p in model.PARAMS:
        assert np.all(np.isfinite(np.asarray(getattr(grads, p.name)))), p.name
    gw = jax.grad(lambda a: jnp.sum(jax.vmap(model)(a, wo)))(wi)
    assert np.all(np.isfinite(np.asarray(gw)))


def test_near_mirror_lobes_stay_finite():
    """Roughness → 0 approaches the Dirac mirror lobe (seed eqs. 15–20) without overflow."""
    w = bf.spherical_to_direction(deg(30.0), 0.0)
    for name, kw in (("cook-torrance", dict(m=1e-3)), ("torrance-sparrow", dict(sigma=1e-3))):
        model = bf.make_model(name, kd=0.1, ks=0.5, eta=1.5, **kw)
        f = float(model(w, bf.reflect(w)))
        assert np.isfinite(f) and f > 1e3


def test_channels():
    model = bf.make_model("cook-torrance", kd=[0.5, 0.2, 0.1], ks=0.4, m=0.2, eta=1.5)
    w = bf.spherical_to_direction(deg(20.0), 0.0)
    f = np.asarray(model(jnp.stack([w, w]), jnp.stack([bf.reflect(w), w])))
    assert f.shape == (2, 3)
    assert model.n_channels == 3
    mono = bf.make_model("cook-torrance", kd=0.2, ks=0.4, m=0.2, eta=1.5)
    assert abs(f[0, 1] - float(mono(w, bf.reflect(w)))) < EXACT
    with pytest.raises(ValueError, match="different lengths"):
        bf.make_model("phong", kd=[0.1, 0.2], ks=[0.1, 0.2, 0.3])
    with pytest.raises(ValueError, match="'n'.*scalar"):
        bf.make_model("phong", n=[1.0, 2.0])


def test_make_model_errors_name_the_parameter_and_range():
    with pytest.raises(
        ValueError, match="unknown model 'cook-torance'.*did you mean 'cook-torrance'"
    ):
        bf.make_model("cook-torance")
    with pytest.raises(ValueError, match=r"'m'.*\(0, 1\.5\]"):
        bf.make_model("cook-torrance", m=2.0)
    with pytest.raises(ValueError, match=r"'eta'.*\(1, 4\]"):
        bf.make_model("cook-torrance", eta=1.0)
    with pytest.raises(ValueError, match=r"'kd'.*\[0, 1\]"):
        bf.make_model("lambert", kd=-0.1)
    with pytest.raises(ValueError, match="no parameter 'sigma'.*parameters are: kd, ks, m, eta"):
        bf.make_model("cook-torrance", sigma=0.1)
    with pytest.raises(ValueError, match="'ks'"):
        bf.Phong(kd=0.1, ks=np.nan, n=3.0)


def test_constraint_bijections_round_trip():
    for cls in bf.MODELS.values():
        for p in cls.PARAMS:
            xs = p.spread(5)
            assert np.all(p.contains(xs)), p
            back = np.asarray(p.to_physical(p.to_unconstrained(xs)))
            np.testing.assert_allclose(back, xs, rtol=1e-10)
            assert np.all(
                p.contains(np.asarray(p.to_physical(jnp.array([-40.0, 0.0, 40.0]))))
                | ~np.isfinite(p.upper)
            )
