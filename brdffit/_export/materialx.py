"""Export to MaterialX: a ``.mtlx`` document with an ``open_pbr_surface`` shader (OpenPBR
Surface, MaterialX 1.39's libraries/bxdf/open_pbr_surface.mtlx, nodedef version 1.1.1) and
a ``surfacematerial``.

MaterialX describes a material as a node graph; how it reflects light is up to each shading
back end. ``OpenPbrMaterial`` evaluates what MaterialX's own GLSL back end computes for
direct light (the reflection closure, ``DIRECTIONAL_ALBEDO_METHOD`` 0, the default of the
generated shaders) for the opaque subset brdffit writes, transcribed from
AcademySoftwareFoundation/MaterialX, libraries/pbrlib/genglsl: ``mx_dielectric_bsdf.glsl``,
``mx_generalized_schlick_bsdf.glsl``, ``mx_oren_nayar_diffuse_bsdf.glsl``,
``mx_layer_bsdf.glsl`` (response = top + base · top's throughput), ``mx_add_bsdf.glsl``,
``mx_multiply_bsdf_float.glsl`` and lib/``mx_microfacet_{specular,diffuse}.glsl``, wired as
open_pbr_surface.mtlx's node graph (checked against the GLSL MaterialX 1.39.5 generates for
it). With V the view direction (brdffit's ωo), L the light's (ωi), every cosine clamped to
[10⁻⁸, 1] as the GLSL does:

    α_s = r_eff², r_eff = (1 − c) r_s + c min(1, 2 r_c⁴ + r_s⁴)^¼      (coat-roughened)
    η_s = (1 − c) η + c max(η/η_c, η_c/η);   η_m: F0(η_m) = w_s F0(η_s)   (specular_weight)
    lobe(F, α, w) = w D(α) F G₂(α) C / (4 N·V N·L),  C = 1 + F (1 − E(N·V, α; 1, 1)) / E
    throughput(α, η, w) = 1 − w E(N·V, α; F0(η), 1) C
    f = coat + T_coat [m metal + (1 − m)(spec + T_spec base_color / π)]
    coat  = lobe(F_d(V·H; η_c), α_c = r_c², c)           spec  = tint ⊙ lobe(F_d(V·H; η_m), α_s, 1)
    metal = lobe(F_hs(V·H; base_color, specular_color, 1, 5), α_s, w_s)

D is GGX (``mx_ggx_NDF``), G₂ the height-correlated Smith (``mx_ggx_smith_G2``), F_d the
exact unpolarised dielectric Fresnel (``mx_fresnel_dielectric``), F_hs Hoffman's F82 Schlick
(``mx_fresnel_hoffman_schlick``), E(μ, α; F0, F90) = F0 A + F90 B MaterialX's rational fit
of the GGX directional albedo (``mx_ggx_dir_albedo_analytic``), C Turquin's energy
compensation (``mx_ggx_energy_compensation``). The diffuse is energy-compensated Oren–Nayar
(``mx_oren_nayar_compensated_diffuse``) at base_diffuse_roughness 0: base_color/π plus its
multiple-scattering term, 10⁻⁸ base_color²/π (M_FLOAT_EPS).

What this evaluation is, and is not: it reproduces the GLSL back end's formulas, including
its approximations — the albedo-scaling layering (no inter-reflection between layers), the
fitted albedo tables E and the energy compensation C (both functions of N·V, so the BRDF is
not reciprocal). It is not the OpenPBR specification's reference (a physically layered
model) nor what other back ends (OSL, MDL) or renderers' own OpenPBR implementations compute;
on those the fidelity reported here holds only as far as they agree with MaterialX's GLSL.
Held fixed and written: base_weight 1, base_diffuse_roughness 0, specular_weight 1,
coat_color 1, coat_darkening 0 (the coat's darkening of the base, an albedo estimate, is off),
and no anisotropy, transmission, subsurface, fuzz, thin film or emission.

Mapping (brdffit → OpenPBR Surface; sources: open_pbr_surface.mtlx's node graph and the
genglsl files above): the start of the refit, which moves the inputs marked †; "held" values
are written as mapped and kept fixed.

===========================  =================================================================
brdffit term                 open_pbr_surface
===========================  =================================================================
diffuse kd (Lambert)         † ``base_color`` = kd / (1 − F0(η)), clipped to [0, 1]
Fresnel-transmitted kd       as Lambert with kd (refitted)
dielectric lobe ks, α, η     † ``specular_roughness`` = √α, † ``specular_ior`` = η,
                             † ``specular_color`` = ks (clipped to [0, 1])
lobe without Fresnel ks      † ``specular_ior`` = (1 + √ks)/(1 − √ks) (F0 = ks), color 1
conductor lobe η + iκ, ks    ``base_metalness`` = 1 (held), † ``base_color`` = ks F(0°),
                             † ``specular_color`` = F(82°)/Schlick(82°) (the F82 tint)
conductor lobe and diffuse   † ``base_metalness`` = F0/(F0 + kd) (channel means),
                             † ``base_color`` = F0 + kd, † ``specular_ior`` from 1.5
a second, narrower lobe      † ``coat_weight`` = ks₂, † ``coat_roughness`` = √α₂,
                             † ``coat_ior`` = η₂ (1.5 for a lobe without dielectric Fresnel)
further lobes                dropped (a note says so; the refit makes up what it can)
spectral or one-channel fit  linear sRGB colours; the lobes' reflectances F(0°), F(82°) are
                             converted, the indices are the mean η
===========================  =================================================================
"""

import dataclasses
import math
from xml.sax.saxutils import quoteattr

import jax.numpy as jnp
import numpy as np

from .._geometry import Geometry, safe_sqrt
from .common import Export, narrowest_alpha
from .gltf import (
    HOFFMAN_COS,
    RGB,
    ROUGHNESS_RANGE,
    Part,
    inside,
    layers,
    require_colour_channels,
)
from .material import Slot
from .refit import fidelity, refit
from .source import pieces

M_FLOAT_EPS = 1e-8  # MaterialX's stdlib/genglsl/lib/mx_math.glsl
IOR_RANGE = (1.0001, 4.0)
COS_THETA_MAX = HOFFMAN_COS  # Hoffman's F82 angle: cos 81.8°
# mx_ggx_dir_albedo_analytic: r = c0 + c1 x + c2 y + c3 x y + c4 x² + c5 y² + c6 x² y
# + c7 x y² + c8 x² y² (x = N·V, y = α), four components; A, B = r₀/r₂, r₁/r₃
ALBEDO_FIT = np.array([
    [0.1003, 0.9345, 1.0, 1.0], [-0.6303, -2.323, -1.765, 0.2281],
    [9.748, 2.229, 8.263, 15.94], [-2.038, -3.748, 11.53, -55.83],
    [29.34, 1.424, 28.96, 13.08], [-8.245, -0.7684, -7.507, 41.26],
    [-26.44, 1.436, -36.11, 54.9], [19.99, 0.2913, 15.86, 300.2],
    [-5.448, 0.6286, 33.37, -285.1]])
# the shader inputs brdffit holds at these values (written to the file)
FIXED = {"base_weight": 1.0, "base_diffuse_roughness": 0.0, "specular_weight": 1.0,
         "coat_color": np.ones(3), "coat_darkening": 0.0}


def f0_from_ior(ior):
    """``mx_ior_to_f0``: ((η − 1)/(η + 1))²."""
    return ((ior - 1.0) / (ior + 1.0)) ** 2


def ggx_dir_albedo(NdotV, alpha):
    """(A, B) of ``mx_ggx_dir_albedo_analytic``: E(μ, α; F0, F90) = F0 A + F90 B."""
    x, y = jnp.broadcast_arrays(jnp.asarray(NdotV), jnp.asarray(alpha))
    terms = jnp.stack([jnp.ones_like(x), x, y, x * y, x * x, y * y, x * x * y, x * y * y,
                       x * x * y * y], axis=-1)
    r = terms @ ALBEDO_FIT  # (…, 4): one product, not 36 (compile time of the refit)
    return (jnp.clip(r[..., 0] / r[..., 2], 0.0, 1.0),
            jnp.clip(r[..., 1] / r[..., 3], 0.0, 1.0))


def fresnel_dielectric(c, ior):
    """``mx_fresnel_dielectric`` (Lagarde's form of the unpolarised Fresnel reflectance)."""
    g2 = ior * ior + c * c - 1.0
    tir = g2 < 0.0  # total internal reflection
    g = jnp.sqrt(jnp.where(tir, 1.0, g2))
    f = 0.5 * ((g - c) / (g + c)) ** 2 * (1.0 + (((g + c) * c - 1.0) / ((g - c) * c + 1.0)) ** 2)
    return jnp.where(tir, 1.0, f)


def fresnel_hoffman_schlick(c, F0, F82, F90, exponent=5.0):
    """``mx_fresnel_hoffman_schlick``: Schlick's curve minus Hoffman's term that sets the
    reflectance near 82° to F82 times Schlick's there."""
    factor = 1.0 / (COS_THETA_MAX * (1.0 - COS_THETA_MAX) ** 6)
    a = (F0 + (F90 - F0) * (1.0 - COS_THETA_MAX) ** exponent) * (1.0 - F82) * factor
    x = jnp.clip(c, 0.0, 1.0)
    return F0 + (F90 - F0) * (1.0 - x) ** exponent - a * x * (1.0 - x) ** 6


def _cosines(g: Geometry):
    clamp = lambda c: jnp.clip(c, M_FLOAT_EPS, 1.0)[:, None]  # noqa: E731 — the GLSL's clamp
    return clamp(g.cos_theta_i), clamp(g.cos_theta_o), clamp(g.cos_theta_d)


def microfacet(F, alpha, weight, g: Geometry, F0, F90):
    """(f, throughput) of a GGX reflection closure (``mx_dielectric_bsdf`` /
    ``mx_generalized_schlick_bsdf``, reflection branch): f = w D F G₂ C / (4 N·V N·L),
    throughput = 1 − w E(N·V, α; F0, F90) C (per channel; the generalized Schlick closure
    averages it over channels, which only matters for a closure with something beneath)."""
    NdotL, NdotV, _ = _cosines(g)
    alpha = jnp.clip(alpha, M_FLOAT_EPS, 1.0)
    hz = g.cos_theta_h[:, None]
    q = (g.h_x[:, None] ** 2 + g.h_y[:, None] ** 2) / (alpha * alpha) + hz * hz
    D = 1.0 / (math.pi * alpha * alpha * q * q)  # mx_ggx_NDF, αx = αy
    a2 = alpha * alpha
    lam_l = jnp.sqrt(a2 + (1.0 - a2) * NdotL * NdotL)
    lam_v = jnp.sqrt(a2 + (1.0 - a2) * NdotV * NdotV)
    G = 2.0 * NdotL * NdotV / (lam_l * NdotV + lam_v * NdotL)  # mx_ggx_smith_G2
    A, B = ggx_dir_albedo(NdotV, alpha)
    comp = 1.0 + F * (1.0 - (A + B)) / (A + B)  # mx_ggx_energy_compensation
    throughput = 1.0 - (F0 * A + F90 * B) * comp * weight
    return weight * D * F * G * comp / (4.0 * NdotV * NdotL), throughput


@dataclasses.dataclass(frozen=True)
class OpenPbrMaterial:
    """OpenPBR Surface as MaterialX's GLSL evaluates it (see the module docstring), with the
    interface of :class:`~brdffit._export.material.RendererMaterial`: ``evaluate(values, g)``
    → (N, 3) f_r in 1/sr (no cosine, 0 below the horizon); ``values`` keyed by the shader's
    input names (colours (3,)), ``FIXED`` among them. ``base_metalness`` is read only when
    ``blend`` (else it is 1 if ``metal``, 0 if not), ``coat_darkening`` is 0, as brdffit
    writes them."""

    target: str
    components: tuple[Part, ...]
    channels: tuple[str, ...]
    slots: tuple[Slot, ...]
    metal: bool = False  # the metal base is evaluated (base_metalness 1 unless ``blend``)
    blend: bool = False  # both bases, mixed by base_metalness (else 0 or 1 by ``metal``)
    coat: bool = False  # coat_weight > 0: the coat is evaluated (else it is 0)

    def evaluate(self, values: dict, g: Geometry):
        v = {k: jnp.asarray(x) for k, x in values.items()}
        col = lambda k: jnp.reshape(v[k], (1, -1))  # noqa: E731 — a colour input, (1, 3)
        _, _, VdotH = _cosines(g)
        w_s, r_s, eta = v["specular_weight"], v["specular_roughness"], v["specular_ior"]
        c = v["coat_weight"] if self.coat else 0.0
        r_c, eta_c = v["coat_roughness"], v["coat_ior"]
        r_eff = (1.0 - c) * r_s + c * jnp.minimum(1.0, 2.0 * r_c**4 + r_s**4) ** 0.25
        alpha_s = r_eff * r_eff  # open_pbr_anisotropy at anisotropy 0: α = r²
        base = jnp.maximum(col("base_color"), 0.0)
        if self.metal:
            color0 = base * v["base_weight"]
            F = fresnel_hoffman_schlick(VdotH, color0, jnp.maximum(col("specular_color"), 0.0),
                                        1.0)
            metal, _ = microfacet(F, alpha_s, w_s, g, color0, 1.0)
            substrate = metal
        if self.blend or not self.metal:
            ratio = jnp.where(eta / eta_c > 1.0, eta / eta_c, eta_c / eta)  # the TIR fix
            eta_s = (1.0 - c) * eta + c * ratio
            # safe_sqrt: η_s = 1 (F0 = 0) keeps a finite gradient
            eps_m = jnp.sign(eta_s - 1.0) * safe_sqrt(jnp.clip(w_s * f0_from_ior(eta_s), 0.0,
                                                               0.99999))
            eta_m = (1.0 + eps_m) / (1.0 - eps_m)  # modulated_eta_s
            spec, t_spec = microfacet(fresnel_dielectric(VdotH, eta_m), alpha_s, 1.0, g,
                                      f0_from_ior(eta_m), 1.0)
            spec = spec * jnp.maximum(col("specular_color"), 0.0)  # the tint: response only
            # energy-compensated Oren–Nayar at roughness 0: its multiple scattering is ε base²
            diffuse = v["base_weight"] * (base + M_FLOAT_EPS * base * base) / math.pi
            substrate = spec + t_spec * diffuse
        if self.blend:
            m = jnp.clip(v["base_metalness"], 0.0, 1.0)  # mx_multiply_bsdf_float clamps it
            substrate = m * metal + (1.0 - m) * substrate
        f = substrate
        if self.coat:
            f = f * (1.0 - c + c * jnp.clip(col("coat_color"), 0.0, 1.0))  # coat_attenuation
            coat, t_coat = microfacet(fresnel_dielectric(VdotH, eta_c), r_c * r_c, c, g,
                                      f0_from_ior(eta_c), 1.0)
            f = coat + t_coat * f
        above = (g.cos_theta_i > 0) & (g.cos_theta_o > 0)
        return jnp.where(above[:, None], jnp.broadcast_to(f, g.cos_theta_i.shape + (3,)), 0.0)

    def slot(self, name: str) -> Slot:
        return next(s for s in self.slots if s.name == name)


def build(result) -> tuple[OpenPbrMaterial, dict, list[str]]:
    """(material, start values, notes) for ``result`` (see the module's mapping table)."""
    require_colour_channels(result)
    lay = layers(result)
    notes = list(lay.notes)
    v = {**FIXED, "base_metalness": 0.0, "specular_roughness": 0.5, "specular_ior": 1.5,
         "specular_color": np.ones(3), "coat_weight": 0.0, "coat_roughness": 0.0,
         "coat_ior": 1.6}
    slots = [Slot("base_color", 0.0, 1.0, True),
             Slot("specular_roughness", *ROUGHNESS_RANGE, False),
             Slot("specular_color", 0.0, 1.0, True)]
    p = lay.lobe
    if p is not None:
        v["specular_roughness"] = math.sqrt(p.alpha)
    metal = p is not None and p.fresnel == "conductor"
    blend = metal and bool(np.any(lay.diffuse > 0))
    if metal:
        v["base_metalness"] = 1.0
        v["base_color"] = p.f0
        schlick = p.f0 + (1.0 - p.f0) * (1.0 - COS_THETA_MAX) ** 5
        v["specular_color"] = p.f82 / np.maximum(schlick, 1e-12)  # F(82°) = F82 Schlick(82°)
    if blend:  # metal and dielectric share base_color: m base ≈ F0, (1 − m) base ≈ kd
        f0, kd = float(np.mean(p.f0)), float(np.mean(lay.diffuse))
        v["base_metalness"] = f0 / (f0 + kd)
        v["base_color"] = p.f0 + lay.diffuse
        slots += [Slot("base_metalness", 0.0, 1.0, False), Slot("specular_ior", *IOR_RANGE,
                                                                 False)]
        notes.append("a conductor lobe with a diffuse term: base_metalness blends the metal "
                     "and a dielectric sharing base_color and specular_color (refitted)")
    elif not metal:
        if p is None or p.fresnel == "none":
            ks = float(np.clip(np.mean(p.amplitude) if p is not None else 0.04, 1e-4, 0.9))
            v["specular_ior"] = (1.0 + math.sqrt(ks)) / (1.0 - math.sqrt(ks))
        else:
            v["specular_ior"] = p.eta
            v["specular_color"] = p.amplitude
        v["base_color"] = lay.diffuse / (1.0 - f0_from_ior(v["specular_ior"]))
        slots.append(Slot("specular_ior", *IOR_RANGE, False))
    parts = [Part("lobe")] if metal and not blend else [Part("diffuse"), Part("lobe")]
    if lay.coat is not None:
        parts.append(Part("clearcoat"))
        q = lay.coat
        v["coat_roughness"] = math.sqrt(q.alpha)
        v["coat_ior"] = q.eta if q.fresnel == "dielectric" else 1.5
        v["coat_weight"] = (float(np.mean(q.amplitude)) if q.fresnel == "dielectric" else
                            float(np.mean(q.f0)) / f0_from_ior(1.5))
        slots += [Slot("coat_weight", 0.0, 1.0, False),
                  Slot("coat_roughness", *ROUGHNESS_RANGE, False),
                  Slot("coat_ior", *IOR_RANGE, False)]
    start = {k: np.asarray(x, dtype=float) for k, x in v.items()}
    for s in slots:
        start[s.name] = inside(start[s.name], s.lower, s.upper)
    material = OpenPbrMaterial("materialx", tuple(parts), RGB, tuple(slots), metal=metal,
                               blend=blend, coat=lay.coat is not None)
    return material, start, notes


INPUT_ORDER = ("base_weight", "base_color", "base_diffuse_roughness", "base_metalness",
               "specular_weight", "specular_color", "specular_roughness", "specular_ior",
               "coat_weight", "coat_color", "coat_roughness", "coat_ior", "coat_darkening")


def shader_inputs(values: dict) -> dict:
    """{input name: float or [r, g, b]} of the shader, in the nodedef's order."""
    out = {}
    for k in INPUT_ORDER:
        x = np.asarray(values[k], dtype=float)
        out[k] = [float(c) for c in x.reshape(3)] if x.size == 3 else float(x)
    return out


def to_mtlx(inputs: dict, comment: str = "", name: str = "brdffit") -> str:
    """The ``.mtlx`` text: one ``open_pbr_surface`` and its ``surfacematerial``; numbers
    written with Python's shortest round-trip repr (MaterialX reads them as float32)."""
    lines = ['<?xml version="1.0"?>', '<materialx version="1.39">']
    if comment:
        lines.append(f"  <!-- {comment.replace('--', '- -')} -->")
    lines.append(f'  <open_pbr_surface name="{name}_shader" type="surfaceshader">')
    for k, x in inputs.items():
        kind, text = ("color3", ", ".join(repr(c) for c in x)) if isinstance(x, list) \
            else ("float", repr(x))
        lines.append(f'    <input name="{k}" type="{kind}" value={quoteattr(text)} />')
    lines += ["  </open_pbr_surface>",
              f'  <surfacematerial name="{name}_material" type="material">',
              f'    <input name="surfaceshader" type="surfaceshader" '
              f'nodename="{name}_shader" />',
              "  </surfacematerial>", "</materialx>", ""]
    return "\n".join(lines)


def read_values(text: str) -> dict:
    """The :class:`OpenPbrMaterial` values of the first ``open_pbr_surface`` of a ``.mtlx``
    written by :func:`to_mtlx` (float64, exactly as written; absent inputs: the nodedef's
    defaults for the ones brdffit evaluates)."""
    import xml.etree.ElementTree as ET

    try:
        root = ET.fromstring(text)
    except ET.ParseError as e:
        raise ValueError(f"not a MaterialX document (XML error: {e})") from None
    node = root.find("open_pbr_surface")
    if root.tag != "materialx" or node is None:
        raise ValueError("not a MaterialX document with an open_pbr_surface node")
    defaults = {**FIXED, "base_color": [0.8] * 3, "base_metalness": 0.0, "coat_darkening": 1.0,
                "specular_color": [1.0] * 3, "specular_roughness": 0.3, "specular_ior": 1.5,
                "coat_weight": 0.0, "coat_roughness": 0.0, "coat_ior": 1.6}
    v = {k: np.asarray(x, dtype=float) for k, x in defaults.items()}
    for inp in node.findall("input"):
        k = inp.get("name")
        try:
            x = np.array([float(t) for t in inp.get("value", "").split(",")])
        except ValueError:
            raise ValueError(f"input '{k}': value {inp.get('value')!r} is not numeric") \
                from None
        if k in v:
            v[k] = x.reshape(v[k].shape) if x.size == v[k].size else x
    return v


def export(result, renders: bool = True) -> tuple[Export, dict[str, str]]:
    """(the export, {".mtlx": text}): the refitted OpenPBR Surface (see the module
    docstring) and its fidelity against MaterialX's GLSL evaluation."""
    material, start, notes = build(result)
    alpha = narrowest_alpha(pieces(result))
    values, steps = refit(material, start, result, alpha)
    fid = fidelity(material, values, result, alpha, steps, exact=False, renders=renders)
    notes = notes + ["fidelity against MaterialX's GLSL closures (albedo-scaled layering, "
                     "fitted directional albedo, energy compensation); other back ends differ"]
    inputs = shader_inputs(values)
    text = to_mtlx(inputs, f"brdffit export of a {result.model_name} fit to OpenPBR Surface. "
                           f"{fid.summary()}.")
    return Export("materialx", material, values, fid, inputs, notes=notes), {".mtlx": text}
