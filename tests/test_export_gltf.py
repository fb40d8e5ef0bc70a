"""The glTF 2.0 export (brdffit/_export/gltf.py).

* brdffit's JAX glTF BRDF against a numpy transcription of the glTF 2.0 specification's
  Appendix B ("Sample Implementation", the full code) with the changes of
  KHR_materials_specular, _ior and _clearcoat (their READMEs, "Implementation"), written
  from the vectors L, V, N, H here (not from brdffit's Geometry): ≤ 1e-12 relative.
* Where glTF coincides with brdffit's own microfacet functions: Appendix B's D is
  ``ggx_d`` and its visibility Vis is the height-correlated Smith G / (4 |N·L| |N·V|) built
  from ``smith_lambda_ggx`` (≤ 1e-12); those functions are checked against Mitsuba 3's
  ``MicrofacetDistribution`` in tests/test_mitsuba_microfacet.py. No Mitsuba BSDF coincides
  with a whole glTF lobe (``roughconductor``'s masking is separable), so none is compared.
* Physics: the core material is reciprocal, the clear-coated one is not (its weight is a
  Fresnel term of N·V); the white furnace (metallic 1, baseColor 1: F = 1) stays ≤ 1 and
  loses only the single-scattering energy, which grows with roughness.
* An export of a known model, written by ``brdffit._export.export``: read back by
  pygltflib, its values read back from the file reproduce the fidelity it reports.
"""

import json
import math
import types
import warnings

import jax.numpy as jnp
import numpy as np
import pytest

from brdffit._export import export, gltf
from brdffit._export.refit import fidelity, material_function
from brdffit._geometry import geometry
from brdffit._microfacet import a2_tan2, ggx_d, smith_g, smith_lambda_ggx
from brdffit._models.compose import compose
from brdffit._properties import hemisphere_rule
from brdffit._render.colour import channels_to_rgb
from tests.helpers import ALBEDO, EXACT, random_hemisphere_pairs

pygltflib = pytest.importorskip("pygltflib")
from pygltflib.validator import validate  # noqa: E402 — after the skip


def fake_result(spec, channels, **params):
    """The part of a FitResult an export reads: the fitted model and its channels."""
    model = compose(spec)(**{k: jnp.asarray(v, dtype=float) for k, v in params.items()})
    return types.SimpleNamespace(model=model, channels=tuple(channels), model_name=spec,
                                 params=params)


def rel(a, b):
    return np.max(np.abs(a - b) / np.maximum(np.abs(b), 1e-300))


def gltf_numpy(L, V, p):
    """Appendix B's full code with the extensions, in numpy, per pair (L, V) → (n, 3)."""
    N = np.array([0.0, 0.0, 1.0])
    H = (L + V) / np.linalg.norm(L + V, axis=-1, keepdims=True)
    NdotL, NdotV, NdotH = L @ N, V @ N, H @ N
    VdotH, LdotH = np.sum(V * H, -1), np.sum(L * H, -1)

    def specular_brdf(alpha):
        a2 = alpha**2
        D = a2 * (NdotH > 0) / (math.pi * (NdotH**2 * (a2 - 1) + 1) ** 2)
        Vis = (LdotH > 0) * (VdotH > 0) / (2 * (abs(NdotV) * np.sqrt(a2 + (1 - a2) * NdotL**2)
                                                + abs(NdotL) * np.sqrt(a2 + (1 - a2) * NdotV**2)))
        return (Vis * D)[:, None]

    fresnel_w = ((1 - abs(VdotH)) ** 5)[:, None]
    bc = np.asarray(p["baseColorFactor"])
    spec = specular_brdf(p["roughnessFactor"] ** 2)
    f0 = np.minimum(((p["ior"] - 1) / (p["ior"] + 1)) ** 2 * np.asarray(p["specularColorFactor"]),
                    1.0) * p["specularFactor"]
    dielectric_fresnel = f0 + (p["specularFactor"] - f0) * fresnel_w
    dielectric = (dielectric_fresnel * spec
                  + (1 - dielectric_fresnel.max(-1, keepdims=True)) * bc / math.pi)
    metal = (bc + (1 - bc) * fresnel_w) * spec
    material = (1 - p["metallicFactor"]) * dielectric + p["metallicFactor"] * metal
    clearcoat_fresnel = (0.04 + 0.96 * (1 - abs(NdotV)) ** 5)[:, None]
    w = p["clearcoatFactor"] * clearcoat_fresnel
    coated = (1 - w) * material + w * specular_brdf(p["clearcoatRoughnessFactor"] ** 2)
    return np.where(((NdotL > 0) & (NdotV > 0))[:, None], coated, 0.0)


COATED = gltf.GltfMaterial("gltf", (), gltf.RGB, (), clearcoat=True)
CORE = gltf.GltfMaterial("gltf", (), gltf.RGB, ())
PARAMS = [  # dielectric with coloured f0 and a coat; a metal/dielectric blend; a clamped f0
    {"baseColorFactor": [0.6, 0.3, 0.1], "metallicFactor": 0.0, "roughnessFactor": 0.35,
     "ior": 1.6, "specularFactor": 0.7, "specularColorFactor": [1.0, 0.8, 1.3],
     "clearcoatFactor": 0.8, "clearcoatRoughnessFactor": 0.2},
    {"baseColorFactor": [0.9, 0.7, 0.2], "metallicFactor": 0.4, "roughnessFactor": 0.6,
     "ior": 1.45, "specularFactor": 1.0, "specularColorFactor": [1.0, 1.0, 1.0],
     "clearcoatFactor": 0.3, "clearcoatRoughnessFactor": 0.25},
    {"baseColorFactor": [0.2, 0.2, 0.5], "metallicFactor": 0.0, "roughnessFactor": 0.2,
     "ior": 2.5, "specularFactor": 0.5, "specularColorFactor": [9.0, 2.0, 0.5],
     "clearcoatFactor": 0.0, "clearcoatRoughnessFactor": 0.5},
]


@pytest.mark.parametrize("p", PARAMS, ids=["coated", "metal-blend", "clamped-f0"])
def test_brdf_is_appendix_b_with_the_extensions(p):
    wi, wo = random_hemisphere_pairs(3000, 11, lift=0.02)
    ours = material_function(COATED, p)(wi, wo)
    assert rel(ours, gltf_numpy(wi, wo, p)) <= EXACT


def test_d_and_visibility_are_brdffits_ggx_and_height_correlated_smith():
    wi, wo = random_hemisphere_pairs(3000, 12, lift=0.02)
    g = geometry(jnp.asarray(wi), jnp.asarray(wo))
    for alpha in (0.04, 0.1, 0.5, 1.0):
        ours = np.asarray(gltf.specular_brdf(alpha, g.cos_theta_h, g.cos_theta_i,
                                             g.cos_theta_o, g.cos_theta_d))
        lam_i = smith_lambda_ggx(a2_tan2(g.cos_theta_i, alpha))
        lam_o = smith_lambda_ggx(a2_tan2(g.cos_theta_o, alpha))
        theirs = np.asarray(ggx_d(g.cos_theta_h, alpha) * smith_g(lam_i, lam_o, True)
                            / (4 * g.cos_theta_i * g.cos_theta_o))
        assert rel(ours, theirs) <= EXACT, alpha


def test_core_material_is_reciprocal_and_the_clear_coat_is_not():
    wi, wo = random_hemisphere_pairs(2000, 13, lift=0.02)
    for p in PARAMS:
        f = material_function(CORE, p)
        assert rel(f(wo, wi), f(wi, wo)) <= EXACT
    coated = material_function(COATED, PARAMS[0])
    assert rel(coated(wo, wi), coated(wi, wo)) > 0.01  # 1 − c F_c(N·V) weights by V only


def test_white_furnace_metal_loses_only_single_scattering_energy():
    """metallic 1, baseColor 1 (F = 1): ρ(θo) = ∫ D Vis cosθi dωi ≤ 1, ≈ 1 for a smooth
    surface, decreasing with roughness (the single-scattering loss; no multiple scattering
    in glTF's BRDF)."""
    degs = (0.0, 45.0, 75.0)
    rules = []  # the quadrature of each θo, evaluated in one call per roughness
    for deg in degs:
        wo = np.array([math.sin(math.radians(deg)), 0.0, math.cos(math.radians(deg))])
        v, W = hemisphere_rule(wo)
        rules.append((np.asarray(v).reshape(-1, 3), wo, W.reshape(-1)))
    wi = np.concatenate([v for v, _, _ in rules])
    wo = np.concatenate([np.broadcast_to(w, v.shape) for v, w, _ in rules])
    albedo = {}
    for r in (0.2, 0.5, 1.0):
        p = {**PARAMS[0], "metallicFactor": 1.0, "baseColorFactor": [1.0] * 3,
             "roughnessFactor": r}
        f = material_function(CORE, p)(wi, wo)[:, 0]
        start = 0
        for deg, (_, _, W) in zip(degs, rules, strict=True):
            albedo[r, deg] = float(np.sum(W * f[start:start + len(W)]))
            start += len(W)
    assert max(albedo.values()) <= 1.0 + ALBEDO
    assert albedo[0.2, 0.0] > 0.99 and albedo[0.2, 45.0] > 0.99
    for deg in (0.0, 45.0, 75.0):
        assert albedo[0.2, deg] > albedo[0.5, deg] > albedo[1.0, deg]
    assert albedo[1.0, 75.0] < 0.9  # the loss is real at α = 1


RGB_FIT = fake_result("lambert+ggx", "rgb", kd=[0.5, 0.3, 0.1], ks=[0.6, 0.5, 0.4],
                      alpha=0.15, eta=1.6)


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    base = tmp_path_factory.mktemp("gltf") / "paint"
    exp = export(RGB_FIT, "gltf", base)  # renders: the ΔE of sphere renders too
    return exp, base.with_name("paint.gltf")


def test_export_is_a_valid_gltf_that_pygltflib_reads_back(written):
    exp, path = written
    doc = pygltflib.GLTF2().load(str(path))
    assert doc.asset.version == "2.0"
    with warnings.catch_warnings():  # the validator says it is provisional
        warnings.simplefilter("ignore", UserWarning)
        assert validate(doc, warning=True) == []
    assert doc.extensionsUsed == ["KHR_materials_ior", "KHR_materials_specular"]
    (mat,) = doc.materials
    pbr = exp.parameters["pbrMetallicRoughness"]
    assert mat.pbrMetallicRoughness.baseColorFactor == pbr["baseColorFactor"]
    assert mat.pbrMetallicRoughness.roughnessFactor == pbr["roughnessFactor"]
    assert mat.pbrMetallicRoughness.metallicFactor == 0.0
    assert mat.extensions == exp.parameters["extensions"]
    assert mat.extras["brdffit"]["fidelity"] == exp.fidelity.to_dict()
    meta = json.loads(path.with_name("paint.export.json").read_text())
    assert meta["target"] == "gltf" and meta["parameters"] == exp.parameters


def test_export_values_read_back_reproduce_the_reported_fidelity(written):
    exp, path = written
    values = gltf.read_values(path.read_text())
    for k, v in exp.values.items():
        assert np.array_equal(values[k], np.asarray(v, dtype=float)), k
    alpha = 0.15  # the fitted lobe's (the fidelity's direction set)
    again = fidelity(exp.material, values, RGB_FIT, alpha, renders=False)
    assert again.rms_log == exp.fidelity.rms_log and again.max_log == exp.fidelity.max_log
    # the glTF lobe is this fit's own GGX up to Schlick's Fresnel and the diffuse weighting
    assert exp.fidelity.rms_log < 0.1 and exp.fidelity.delta_e_point[0] < 1.0, exp.fidelity
    assert not exp.fidelity.exact and exp.fidelity.refit_steps > 0


def test_start_mapping_of_two_lobes_a_conductor_and_a_coated_diffuse():
    two = fake_result("fresnel-diffuse+ggx+ggx", "rgb", kd=[0.3, 0.2, 0.1], ks1=0.3,
                      ks2=0.5, eta=1.5, alpha1=0.3, alpha2=0.04)
    mat, start, notes = gltf.build(two)
    assert mat.clearcoat and [c.kind for c in mat.components] == ["diffuse", "lobe",
                                                                 "clearcoat"]
    assert start["clearcoatRoughnessFactor"] == pytest.approx(0.2)  # √α of the narrower
    assert start["roughnessFactor"] == pytest.approx(math.sqrt(0.3))
    assert start["clearcoatFactor"] == pytest.approx(0.5)  # ks₂ F(0°; 1.5) / 0.04
    assert any("clear coat" in n for n in notes) and any("Lambertian" in n for n in notes)
    f0 = ((0.2 - 1) ** 2 + 3.9**2) / ((0.2 + 1) ** 2 + 3.9**2)  # conductor F at normal
    for kd in (0.0, 0.1):  # a metal; a metal blended with a diffuse dielectric
        metal = fake_result("lambert+ggx:conductor", "rgb", kd=kd, ks=1.0, alpha=0.2, eta=0.2,
                            kappa=3.9)
        mat, start, notes = gltf.build(metal)
        slots = {s.name for s in mat.slots}
        assert start["metallicFactor"] == pytest.approx(f0 / (f0 + kd))
        assert start["baseColorFactor"][0] == pytest.approx(min(f0 + kd, 0.999))
        assert ("metallicFactor" in slots) == ("specularFactor" in slots) == (kd > 0)
        assert any("blends the metal" in n for n in notes) == (kd > 0)
    spectral = fake_result("lambert+ggx", ("450nm", "550nm", "650nm"), kd=[0.1, 0.3, 0.5],
                           ks=0.4, alpha=0.2, eta=1.5)
    _, start, _ = gltf.build(spectral)
    kd_rgb, ks_rgb = channels_to_rgb(np.array([[0.1, 0.3, 0.5], [0.4] * 3]), spectral.channels)
    f0 = 0.04 * np.max(ks_rgb)  # max_c min(F0(1.5) ks_c / max ks, 1) · max ks
    assert np.allclose(start["baseColorFactor"], np.clip(kd_rgb / (1 - f0), 1e-3, 0.999))


def test_bad_input_is_refused_with_a_reason():
    odd = fake_result("lambert+ggx", ("u", "v"), kd=[0.5, 0.3], ks=0.5, alpha=0.2, eta=1.5)
    with pytest.raises(ValueError, match="cannot be read as the RGB colours"):
        gltf.export(odd, renders=False)
    good = json.dumps(gltf.document(gltf.to_material(
        CORE, {k: np.asarray(v) for k, v in PARAMS[1].items()}, "m")))
    assert gltf.read_values(good)["roughnessFactor"] == 0.6
    bad = {
        "JSON error": "{",
        "version '2.0'": good.replace('"2.0"', '"1.0"'),
        "outside \\[0, 1\\]": good.replace('"roughnessFactor": 0.6', '"roughnessFactor": 1.5'),
        "not listed in extensionsUsed": good.replace('"KHR_materials_ior",', ""),
        "no material 0": json.dumps({"asset": {"version": "2.0"}}),
    }
    for reason, text in bad.items():
        with pytest.raises(ValueError, match=reason):
            gltf.read_values(text)


def test_gradients_are_finite_at_grazing_angles():
    """What the refit differentiates: ∂f/∂(every factor) at pairs down to 0.006° above the
    horizon, and at the mirror direction, is finite."""
    import jax

    from brdffit._geometry import spherical_to_direction

    theta = np.deg2rad([0.0, 30.0, 89.0, 89.994])
    wi = np.asarray(spherical_to_direction(jnp.asarray(theta), jnp.zeros(4)))
    wo = np.asarray(spherical_to_direction(jnp.asarray(theta[::-1]), jnp.full(4, math.pi)))
    g = geometry(jnp.asarray(np.vstack([wi, wi])), jnp.asarray(np.vstack([wo, wi * [-1, -1, 1]])))
    p = {k: jnp.asarray(v, dtype=float) for k, v in PARAMS[0].items()}
    # one forward-mode pass along every factor at once: a NaN or inf partial shows in the sum
    ones = {k: jnp.ones_like(v) for k, v in p.items()}
    _, df = jax.jit(lambda q, t: jax.jvp(lambda x: COATED.evaluate(x, g), (q,), (t,)))(p, ones)
    assert bool(jnp.all(jnp.isfinite(df)))
