"""The MaterialX export (brdffit/_export/materialx.py): an ``open_pbr_surface``.

* The document is valid by MaterialX's own rules: read by the ``MaterialX`` package with
  its standard libraries imported, ``doc.validate()`` passes and the shader resolves to
  ``ND_open_pbr_surface_surfaceshader``; MaterialX reads the written inputs back (float32).
* brdffit's evaluation is what MaterialX's GLSL back end computes: (a) the GLSL that
  MaterialX generates for the exported document has the closures, their wiring and the
  albedo method the evaluation transcribes; (b) the JAX evaluation agrees at ≤ 1e-12 with a
  numpy transcription of the GLSL functions (mx_dielectric_bsdf, mx_generalized_schlick_bsdf,
  mx_oren_nayar_compensated_diffuse, mx_layer_bsdf, lib/mx_microfacet_specular.glsl) written
  here from the vectors L, V, N, H.
* Its approximations, measured: MaterialX's fitted GGX directional albedo E(μ, α) against a
  quadrature of the GGX lobe it stands for; with the energy compensation 1/E a white metal
  reflects ≈ all the light (within that fit's error); the layered BRDF is not reciprocal.
* An export of a known two-lobe model: the values read back from the file reproduce the
  fidelity it reports.
"""

import math
import types

import jax.numpy as jnp
import numpy as np
import pytest

from brdffit._export import materialx as mxe
from brdffit._export.refit import fidelity, material_function
from brdffit._models.compose import compose
from brdffit._properties import hemisphere_rule
from tests.helpers import EXACT, random_hemisphere_pairs

mx = pytest.importorskip("MaterialX")
mx_glsl = pytest.importorskip("MaterialX.PyMaterialXGenGlsl")  # the GLSL back end
mx_gen = pytest.importorskip("MaterialX.PyMaterialXGenShader")

EPS = 1e-8  # M_FLOAT_EPS
ALBEDO_FIT_ERROR = 0.02  # |E_fit − E| of MaterialX's rational fit, seen ≤ 0.010 (α ≥ 0.04)


def fake_result(spec, channels, **params):
    model = compose(spec)(**{k: jnp.asarray(v, dtype=float) for k, v in params.items()})
    return types.SimpleNamespace(model=model, channels=tuple(channels), model_name=spec,
                                 params=params)


def rel(a, b):
    return np.max(np.abs(a - b) / np.maximum(np.abs(b), 1e-300))


# --- numpy transcription of MaterialX's GLSL (libraries/pbrlib/genglsl) -------------------
def np_albedo(x, y, F0, F90):
    """mx_ggx_dir_albedo_analytic, written out."""
    r = (np.array([0.1003, 0.9345, 1.0, 1.0]) + np.array([-0.6303, -2.323, -1.765, 0.2281]) * x
         + np.array([9.748, 2.229, 8.263, 15.94]) * y
         + np.array([-2.038, -3.748, 11.53, -55.83]) * x * y
         + np.array([29.34, 1.424, 28.96, 13.08]) * x**2
         + np.array([-8.245, -0.7684, -7.507, 41.26]) * y**2
         + np.array([-26.44, 1.436, -36.11, 54.9]) * x**2 * y
         + np.array([19.99, 0.2913, 15.86, 300.2]) * x * y**2
         + np.array([-5.448, 0.6286, 33.37, -285.1]) * x**2 * y**2)
    A, B = np.clip(r[..., 0] / r[..., 2], 0, 1), np.clip(r[..., 1] / r[..., 3], 0, 1)
    return F0 * A[..., None] + F90 * B[..., None]


def np_fresnel_dielectric(c, ior):
    g2 = ior * ior + c * c - 1.0
    g = np.sqrt(np.maximum(g2, 0.0))
    f = 0.5 * ((g - c) / (g + c)) ** 2 * (1 + (((g + c) * c - 1) / ((g - c) * c + 1)) ** 2)
    return np.where(g2 < 0, 1.0, f)


def np_hoffman(c, F0, F82, F90=1.0, exponent=5.0):
    cm = 1.0 / 7.0
    a = (F0 + (F90 - F0) * (1 - cm) ** exponent) * (1 - F82) / (cm * (1 - cm) ** 6)
    x = np.clip(c, 0, 1)
    return F0 + (F90 - F0) * (1 - x) ** exponent - a * x * (1 - x) ** 6


def np_closure(F, alpha, weight, L, V, H, F0, F90):
    """(response / N·L, throughput) of the reflection branch of mx_dielectric_bsdf."""
    NdotV = np.clip(V[:, 2], EPS, 1)[:, None]
    NdotL = np.clip(L[:, 2], EPS, 1)[:, None]
    alpha = np.clip(alpha, EPS, 1)
    He = H[:, :2] / alpha
    D = 1 / (math.pi * alpha * alpha * (np.sum(He * He, -1) + H[:, 2] ** 2) ** 2)[:, None]
    a2 = alpha**2
    G = 2 * NdotL * NdotV / (np.sqrt(a2 + (1 - a2) * NdotL**2) * NdotV
                             + np.sqrt(a2 + (1 - a2) * NdotV**2) * NdotL)
    Ess = np_albedo(NdotV, alpha, 1.0, 1.0)
    comp = 1 + F * (1 - Ess) / Ess
    dir_albedo = np_albedo(NdotV, alpha, F0, F90) * comp
    response = D * F * G * comp * weight / (4 * NdotV)
    return response / NdotL, 1 - dir_albedo * weight


def openpbr_numpy(L, V, p, metal, coat, blend=False):
    H = (L + V) / np.linalg.norm(L + V, axis=-1, keepdims=True)
    VdotH = np.clip(np.sum(V * H, -1), EPS, 1)[:, None]
    c = p["coat_weight"] if coat else 0.0
    r_eff = (1 - c) * p["specular_roughness"] + c * min(
        1.0, 2 * p["coat_roughness"] ** 4 + p["specular_roughness"] ** 4) ** 0.25
    base = np.asarray(p["base_color"])
    if metal:
        F = np_hoffman(VdotH, base, np.asarray(p["specular_color"]))
        substrate, _ = np_closure(F, r_eff**2, p["specular_weight"], L, V, H, base, 1.0)
    if blend or not metal:
        ratio = p["specular_ior"] / p["coat_ior"]
        eta_s = (1 - c) * p["specular_ior"] + c * (ratio if ratio > 1 else 1 / ratio)
        f0 = np.clip(p["specular_weight"] * ((eta_s - 1) / (eta_s + 1)) ** 2, 0, 0.99999)
        eta_m = (1 + np.sign(eta_s - 1) * np.sqrt(f0)) / (1 - np.sign(eta_s - 1) * np.sqrt(f0))
        spec, t = np_closure(np_fresnel_dielectric(VdotH, eta_m), r_eff**2, 1.0, L, V, H,
                             ((eta_m - 1) / (eta_m + 1)) ** 2, 1.0)
        # mx_oren_nayar_compensated_diffuse at roughness 0: A = 1, E_V = E_L = avg = 1
        diffuse = (base + base**2 * EPS * EPS / EPS) / math.pi
        dielectric = spec * np.asarray(p["specular_color"]) + t * diffuse
        m = p["base_metalness"] if blend else 0.0
        substrate = m * substrate + (1 - m) * dielectric if blend else dielectric
    if not coat:
        f = substrate
    else:
        top, t = np_closure(np_fresnel_dielectric(VdotH, p["coat_ior"]), p["coat_roughness"] ** 2,
                            c, L, V, H, ((p["coat_ior"] - 1) / (p["coat_ior"] + 1)) ** 2, 1.0)
        f = top + t * substrate  # mx_layer_bsdf; coat_color 1, coat_darkening 0
    return np.where(((L[:, 2] > 0) & (V[:, 2] > 0))[:, None], f, 0.0)


P = {"base_weight": 1.0, "base_color": [0.6, 0.3, 0.1], "base_diffuse_roughness": 0.0,
     "base_metalness": 0.0, "specular_weight": 1.0, "specular_color": [0.9, 0.7, 0.8],
     "specular_roughness": 0.35, "specular_ior": 1.7, "coat_weight": 0.6,
     "coat_color": [1.0] * 3, "coat_roughness": 0.2, "coat_ior": 1.45, "coat_darkening": 0.0}


@pytest.mark.parametrize("metal,blend,coat", [(False, False, True), (True, False, True),
                                              (True, True, True), (False, False, False)],
                         ids=["dielectric-coated", "metal-coated", "blend-coated", "dielectric"])
def test_evaluation_is_materialx_glsl_transcribed(metal, blend, coat):
    material = mxe.OpenPbrMaterial("materialx", (), mxe.RGB, (), metal=metal, blend=blend,
                                   coat=coat)
    wi, wo = random_hemisphere_pairs(3000, 21, lift=0.02)
    p = {**P, "specular_ior": 1.3} if coat else P  # η/η_c < 1: the other branch of the fix
    p = {**p, "base_metalness": 0.35} if blend else p
    ours = material_function(material, p)(wi, wo)
    assert rel(ours, openpbr_numpy(wi, wo, p, metal, coat, blend)) <= EXACT


def test_start_mapping_of_a_conductor_with_and_without_diffuse():
    f0 = ((0.2 - 1) ** 2 + 3.9**2) / ((0.2 + 1) ** 2 + 3.9**2)  # conductor F at normal
    for kd in (0.0, 0.1):
        result = fake_result("lambert+ggx:conductor", "rgb", kd=kd, ks=1.0, alpha=0.2,
                             eta=0.2, kappa=3.9)
        material, start, notes = mxe.build(result)
        assert material.metal and material.blend == (kd > 0)
        assert start["base_metalness"] == pytest.approx(f0 / (f0 + kd))
        assert ("base_metalness" in {s.name for s in material.slots}) == (kd > 0)
        # the F82 tint: F(82°) = tint · Schlick(82°; F0)
        c = 1 / 7
        ct = np.sqrt(1 - (1 - c * c) / complex(0.2, 3.9) ** 2)
        n = complex(0.2, 3.9)
        rs = (c - n * ct) / (c + n * ct)
        rp = (n * c - ct) / (n * c + ct)
        f82 = (abs(rs) ** 2 + abs(rp) ** 2) / 2
        tint = f82 / (f0 + (1 - f0) * (1 - c) ** 5)
        assert start["specular_color"][0] == pytest.approx(min(tint, 0.999))


def _albedos_by_quadrature(alphas, mus):
    """E(μ, α) = ∫ D G₂ / (4 N·L N·V) N·L dωL of the GGX lobe with F = 1, by quadrature:
    glTF's white metal (F = 1, the same D G₂ / (4 ..), tested in test_export_gltf.py), all
    μ in one evaluation per α."""
    from brdffit._export.gltf import RGB, GltfMaterial

    rules = []
    for mu in mus:
        wo = np.array([math.sqrt(1 - mu * mu), 0.0, mu])
        v, W = hemisphere_rule(wo)
        rules.append((np.asarray(v).reshape(-1, 3), wo, W.reshape(-1)))
    wi = np.concatenate([v for v, _, _ in rules])
    wo = np.concatenate([np.broadcast_to(w, v.shape) for v, w, _ in rules])
    white_metal = {"baseColorFactor": [1.0] * 3, "metallicFactor": 1.0, "ior": 1.5,
                   "specularFactor": 1.0, "specularColorFactor": [1.0] * 3}
    out = {}
    for alpha in alphas:
        f = material_function(GltfMaterial("gltf", (), RGB, ()), {
            **white_metal, "roughnessFactor": math.sqrt(alpha)})(wi, wo)[:, 0]
        start = 0
        for mu, (_, _, W) in zip(mus, rules, strict=True):
            out[alpha, mu] = float(np.sum(W * f[start:start + len(W)]))
            start += len(W)
    return out


def test_materialx_albedo_fit_and_energy_compensation():
    """E_fit(μ, α; 1, 1) = A + B against the quadrature E (seen: |E_fit − E| ≤ 0.010, at
    α = 0.04, μ = 0.5); with F = 1 the compensation is C = 1/E_fit, so a white metal
    reflects E C = E / E_fit of the light (seen 0.982–1.010) where E alone loses up to 67 %."""
    alphas, mus = (0.04, 0.25, 0.6, 1.0), (0.2, 0.5, 0.9)
    E = _albedos_by_quadrature(alphas, mus)
    fit = {k: float(sum(mxe.ggx_dir_albedo(k[1], k[0]))) for k in E}
    errors = {k: abs(fit[k] - E[k]) for k in E}
    assert max(errors.values()) < ALBEDO_FIT_ERROR, errors
    furnace = {k: E[k] / fit[k] for k in E}
    assert max(abs(x - 1.0) for x in furnace.values()) < ALBEDO_FIT_ERROR, furnace
    assert min(E.values()) < 0.5  # what the compensation makes up for


def test_layered_brdf_is_not_reciprocal():
    material = mxe.OpenPbrMaterial("materialx", (), mxe.RGB, (), coat=True)
    wi, wo = random_hemisphere_pairs(2000, 22, lift=0.02)
    f = material_function(material, P)
    assert rel(f(wo, wi), f(wi, wo)) > 1e-3  # the throughputs depend on N·V only


TWO_LOBES = fake_result("fresnel-diffuse+ggx+ggx", "rgb", kd=[0.3, 0.2, 0.1], ks1=0.3,
                        ks2=0.5, eta=1.5, alpha1=0.3, alpha2=0.04)


@pytest.fixture(scope="module")
def exported():
    return mxe.export(TWO_LOBES, renders=False)


@pytest.fixture(scope="module")
def library():
    lib = mx.createDocument()
    mx.loadLibraries(mx.getDefaultDataLibraryFolders(), mx.getDefaultDataSearchPath(), lib)
    return lib


def _document(text, library):
    doc = mx.createDocument()
    mx.readFromXmlString(doc, text)
    doc.importLibrary(library)
    return doc


def test_export_is_valid_materialx_and_reads_back(exported, library):
    exp, files = exported
    doc = _document(files[".mtlx"], library)
    valid, message = doc.validate()
    assert valid, message
    shader = doc.getChild("brdffit_shader")
    assert shader.getNodeDef().getName() == "ND_open_pbr_surface_surfaceshader"
    assert doc.getChild("brdffit_material").getType() == "material"
    for name, x in exp.parameters.items():
        theirs = shader.getInputValue(name)
        theirs = list(theirs.asTuple()) if isinstance(x, list) else theirs
        assert np.allclose(theirs, x, rtol=2**-23, atol=0), name  # float32 in MaterialX
    # what MaterialX refuses, it says: a colour declared as a float
    bad = files[".mtlx"].replace('name="base_color" type="color3"',
                                 'name="base_color" type="float"')
    assert not _document(bad, library).validate()[0]


def test_generated_glsl_is_what_the_evaluation_transcribes(exported, library):
    """MaterialX's GLSL for the exported material: the default albedo method (the rational
    fit), the coat layered over the coat-attenuated base, the specular over the diffuse."""
    _, files = exported
    doc = _document(files[".mtlx"], library)
    gen = mx_glsl.GlslShaderGenerator.create()
    ctx = mx_gen.GenContext(gen)
    ctx.registerSourceCodeSearchPath(mx.getDefaultDataSearchPath())
    src = gen.generate("brdffit", doc.getChild("brdffit_material"), ctx).getSourceCode(
        mx_gen.PIXEL_STAGE)
    expected = [
        "#define DIRECTIONAL_ALBEDO_METHOD 0",
        "mx_dielectric_bsdf(closureData, coat_weight, vec3(1.000000, 1.000000, 1.000000), "
        "coat_ior, coat_roughness_vector_out",
        "mx_layer_bsdf(closureData, coat_bsdf_out, coat_substrate_attenuated_out",
        "mx_layer_bsdf(closureData, dielectric_reflection_tf_mix_add_out, "
        "dielectric_substrate_add_out",
        "mx_oren_nayar_diffuse_bsdf(closureData, opaque_base_bg_weight_out, "
        "base_color_nonnegative_out, base_diffuse_roughness, geometry_normal, true",
        "response = D * F * G * comp * safeTint * closureData.occlusion * weight / (4.0 * NdotV)",
        "bsdf.throughput = 1.0 - dirAlbedo * weight",
        "result.response = top.response + base.response * top.throughput",
    ]
    missing = [e for e in expected if e not in src]
    assert not missing, missing


def test_export_values_read_back_reproduce_the_reported_fidelity(exported):
    exp, files = exported
    values = mxe.read_values(files[".mtlx"])
    for k, v in exp.values.items():
        assert np.array_equal(values[k], np.asarray(v, dtype=float)), k
    again = fidelity(exp.material, values, TWO_LOBES, 0.04, renders=False)
    assert again.rms_log == exp.fidelity.rms_log and again.max_log == exp.fidelity.max_log
    assert exp.fidelity.rms_log < 0.15, exp.fidelity  # two lobes as coat + specular
    assert [c.kind for c in exp.material.components] == ["diffuse", "lobe", "clearcoat"]
    assert any("other back ends differ" in n for n in exp.notes)


def test_bad_input_is_refused_with_a_reason():
    odd = fake_result("lambert+ggx", ("u", "v"), kd=[0.5, 0.3], ks=0.5, alpha=0.2, eta=1.5)
    with pytest.raises(ValueError, match="cannot be read as the RGB colours"):
        mxe.export(odd, renders=False)
    with pytest.raises(ValueError, match="XML error"):
        mxe.read_values("<materialx")
    with pytest.raises(ValueError, match="open_pbr_surface"):
        mxe.read_values('<materialx version="1.39"><standard_surface name="s"/></materialx>')
    text = mxe.to_mtlx({"coat_weight": 0.5})
    with pytest.raises(ValueError, match="'coat_weight'.*not numeric"):
        mxe.read_values(text.replace('"0.5"', '"half"'))


def test_gradients_are_finite_at_grazing_angles():
    """What the refit differentiates: ∂f/∂(every input) at pairs down to 0.006° above the
    horizon, at the mirror direction, and at η_s = 1 (the modulated index's square root);
    every branch at once (a coated blend of the metal and dielectric bases)."""
    import jax

    from brdffit._geometry import geometry, spherical_to_direction

    theta = np.deg2rad([0.0, 30.0, 89.0, 89.994])
    wi = np.asarray(spherical_to_direction(jnp.asarray(theta), jnp.zeros(4)))
    wo = np.asarray(spherical_to_direction(jnp.asarray(theta[::-1]), jnp.full(4, math.pi)))
    g = geometry(jnp.asarray(np.vstack([wi, wi])), jnp.asarray(np.vstack([wo, wi * [-1, -1, 1]])))
    material = mxe.OpenPbrMaterial("materialx", (), mxe.RGB, (), metal=True, blend=True,
                                   coat=True)
    derivative = jax.jit(lambda q, t: jax.jvp(lambda x: material.evaluate(x, g), (q,), (t,)))
    for p in ({**P, "base_metalness": 0.4},  # and η_s = η/η_c = 1:
              {**P, "base_metalness": 0.4, "specular_ior": 1.45, "coat_weight": 1.0}):
        q = {k: jnp.asarray(v, dtype=float) for k, v in p.items()}
        # one forward-mode pass along every input at once: a NaN or inf partial shows
        ones = {k: jnp.ones_like(v) for k, v in q.items()}
        _, df = derivative(q, ones)
        assert bool(jnp.all(jnp.isfinite(df)))
