"""Export to glTF 2.0: a ``.gltf`` (JSON) holding one metallic–roughness material with
``KHR_materials_ior``, ``KHR_materials_specular`` and, for a second lobe,
``KHR_materials_clearcoat``.

The glTF BRDF is never one of brdffit's models (Schlick's Fresnel, a diffuse weighted by
1 − max F, a clear coat weighted by a Fresnel term of N·V), so the export is always a refit
(brdffit/_export/refit.py) of ``GltfMaterial``, brdffit's transcription of the BRDF
of the glTF 2.0 specification, Appendix B "BRDF Implementation" (KhronosGroup/glTF,
specification/2.0/Specification.adoc, section "Sample Implementation"), with the extensions'
changes from their READMEs (extensions/2.0/Khronos/KHR_materials_{ior,specular,clearcoat}/
README.md, sections "Implementation"). V is the direction to the viewer (brdffit's ωo), L to
the light (ωi), H the half vector; F_w = (1 − |V·H|)⁵:

    α = roughness²
    D   = α² χ⁺(N·H) / (π ((N·H)² (α² − 1) + 1)²)                       (GGX)
    Vis = χ⁺(H·L) χ⁺(H·V) / (2 (|N·V| √(α² + (1 − α²)(N·L)²)
                               + |N·L| √(α² + (1 − α²)(N·V)²)))        (height-correlated Smith)
    spec(α) = Vis D
    f0_d = min(((ior − 1)/(ior + 1))² specularColor, 1) specular,  f90_d = specular
    F_d  = f0_d + (f90_d − f0_d) F_w                                  (per channel)
    dielectric = F_d spec(α) + (1 − max_c F_d) baseColor / π
    metal      = (baseColor + (1 − baseColor) F_w) spec(α)
    material   = (1 − metallic) dielectric + metallic metal
    F_c    = 0.04 + 0.96 (1 − |N·V|)⁵
    coated = (1 − clearcoat F_c) material + clearcoat F_c spec(clearcoatRoughness²)

Without the extensions ior = 1.5 (f0 = 0.04) and specular = specularColor = 1. The clear
coat's Fresnel depends on V alone, so a clear-coated glTF BRDF is not reciprocal (the
extension's "Discussion" accepts this for energy conservation); the core material is.

Mapping (brdffit → glTF; sources: Appendix B and the extensions' READMEs as above, the
schemas material.pbrMetallicRoughness.schema.json and the extensions' schema/ files): the
start of the refit, which moves the factors marked †; "held" values are written as mapped
and kept fixed.

===========================  =================================================================
brdffit term                 glTF 2.0
===========================  =================================================================
diffuse kd (Lambert)         † ``baseColorFactor`` = kd / (1 − max f0_d), clipped to [0, 1]
Fresnel-transmitted kd       as Lambert with kd (glTF has no Fresnel-transmitted diffuse)
dielectric lobe ks, α, η     † ``roughnessFactor`` = √α; ``KHR_materials_ior.ior`` = η (held);
                             † ``specularFactor`` = max ks, † ``specularColorFactor`` =
                             ks / max ks (f0 = F0(η) ks, f90 = max ks)
lobe without Fresnel ks      ior = 1.5 (held), † ``specularFactor`` = max ks,
                             † ``specularColorFactor`` = ks / (max ks · 0.04): f0 = f90 = ks
conductor lobe η + iκ, ks    ``metallicFactor`` = 1 (held), † ``baseColorFactor`` =
                             ks F(0°; η, κ) (Schlick's F0)
conductor lobe and diffuse   † ``metallicFactor`` = F0/(F0 + kd) (channel means),
                             † ``baseColorFactor`` = F0 + kd, † ``specularFactor`` from 0
a second, narrower lobe      ``KHR_materials_clearcoat``: † ``clearcoatRoughnessFactor`` =
                             √α₂, † ``clearcoatFactor`` = ks₂ F(0°)/0.04, clipped to [0, 1]
further lobes                dropped (a note says so; the refit makes up what it can)
anisotropic α (αx, αy)       √(αx αy) (no ``KHR_materials_anisotropy``)
spectral or one-channel fit  linear sRGB (glTF factors are linear RGB): colours and the
                             lobes' reflectances F(0°) are converted, ior is the mean η
===========================  =================================================================
"""

import dataclasses
import json
import math

import jax.numpy as jnp
import numpy as np

from .._fresnel import fresnel_conductor, fresnel_dielectric
from .._geometry import Geometry
from .._render.colour import channels_to_rgb
from .common import Export, channel_kind, narrowest_alpha
from .material import Slot
from .refit import fidelity, refit
from .source import Piece, pieces

RGB = ("r", "g", "b")
ROUGHNESS_RANGE = (0.01, 1.0)  # α = r² ∈ [1e-4, 1]: brdffit's narrowest α, GGX's widest
IOR_RANGE = (1.0001, 4.0)  # brdffit's dielectric η range
CLEARCOAT_F0 = 0.04  # the clear coat's fixed index 1.5 (KHR_materials_clearcoat)
DEFAULT_IOR = 1.5  # glTF's dielectric without KHR_materials_ior
SPECULAR_COLOR_MAX = 1000.0  # caps 1/F0(ior) as the upper end of specularColorFactor
START_MARGIN = 1e-3  # starts kept this share of a range inside it (sigmoid ends are flat)
EPS_VIS = 1e-300  # Vis denominator: zero only when N·L = N·V = 0 (both grazing)
EXTENSIONS = ("KHR_materials_ior", "KHR_materials_specular", "KHR_materials_clearcoat")


@dataclasses.dataclass(frozen=True)
class Part:
    """A descriptive component of a layered renderer material (for the export metadata)."""

    kind: str  # "diffuse" | "lobe" | "clearcoat"
    dist: str = "ggx"


def f0_from_ior(ior):
    """((ior − 1)/(ior + 1))², the normal-incidence reflectance of an index (Appendix B)."""
    return ((ior - 1.0) / (ior + 1.0)) ** 2


def specular_brdf(alpha, cos_theta_h, cos_theta_l, cos_theta_v, cos_theta_d):
    """Appendix B ``specular_brdf(α)`` = Vis D (see the module docstring), (N,) or broadcast;
    0 where a cosine is ≤ 0."""
    a2 = alpha * alpha
    nh = cos_theta_h
    D = jnp.where(nh > 0, a2 / (math.pi * (nh * nh * (a2 - 1.0) + 1.0) ** 2), 0.0)
    nl, nv = jnp.clip(cos_theta_l, 0.0, 1.0), jnp.clip(cos_theta_v, 0.0, 1.0)
    den = nv * jnp.sqrt(a2 + (1.0 - a2) * nl * nl) + nl * jnp.sqrt(a2 + (1.0 - a2) * nv * nv)
    vis = jnp.where(cos_theta_d > 0, 0.5 / jnp.maximum(den, EPS_VIS), 0.0)
    return vis * D


@dataclasses.dataclass(frozen=True)
class GltfMaterial:
    """The glTF 2.0 metallic–roughness BRDF with ``KHR_materials_ior``, ``_specular`` and
    (``clearcoat`` True) ``_clearcoat``, as :class:`~brdffit._export.material.RendererMaterial`
    presents a renderer's material to the refit: ``evaluate(values, g)`` → (N, 3) f_r in
    1/sr (no cosine, 0 below the horizon). ``values`` are keyed by the glTF property names
    (``baseColorFactor`` (3,), ``metallicFactor``, ``roughnessFactor``, ``ior``,
    ``specularFactor``, ``specularColorFactor`` (3,), ``clearcoatFactor``,
    ``clearcoatRoughnessFactor``); ``slots`` are those the refit moves."""

    target: str
    components: tuple[Part, ...]
    channels: tuple[str, ...]
    slots: tuple[Slot, ...]
    clearcoat: bool = False

    def evaluate(self, values: dict, g: Geometry):
        v = {k: jnp.asarray(x) for k, x in values.items()}
        base = jnp.reshape(v["baseColorFactor"], (1, -1))
        spec_color = jnp.reshape(v["specularColorFactor"], (1, -1))
        ci, co = g.cos_theta_i, g.cos_theta_o
        cd = g.cos_theta_d[:, None]
        fw = (1.0 - jnp.clip(cd, 0.0, 1.0)) ** 5  # (1 − |V·H|)⁵; V·H > 0 above the horizon
        r = v["roughnessFactor"]
        spec = specular_brdf(r * r, g.cos_theta_h, ci, co, g.cos_theta_d)[:, None]
        specular = v["specularFactor"]
        f0_d = jnp.minimum(f0_from_ior(v["ior"]) * spec_color, 1.0) * specular
        F_d = f0_d + (specular - f0_d) * fw  # (N, 3)
        dielectric = F_d * spec + (1.0 - jnp.max(F_d, axis=-1, keepdims=True)) * base / math.pi
        metal = (base + (1.0 - base) * fw) * spec
        m = v["metallicFactor"]
        f = (1.0 - m) * dielectric + m * metal
        if self.clearcoat:
            rc = v["clearcoatRoughnessFactor"]
            spec_c = specular_brdf(rc * rc, g.cos_theta_h, ci, co, g.cos_theta_d)[:, None]
            F_c = CLEARCOAT_F0 + (1.0 - CLEARCOAT_F0) * (1.0 - jnp.clip(co, 0.0, 1.0)) ** 5
            w = v["clearcoatFactor"] * F_c[:, None]
            f = (1.0 - w) * f + w * spec_c
        above = (ci > 0) & (co > 0)
        return jnp.where(above[:, None], jnp.broadcast_to(f, ci.shape + (3,)), 0.0)

    def slot(self, name: str) -> Slot:
        return next(s for s in self.slots if s.name == name)


# --- the fitted terms as a layered material's start -------------------------------------
HOFFMAN_COS = 1.0 / 7.0  # cos 81.8°, where Hoffman's F82 Schlick sets the reflectance


@dataclasses.dataclass
class Lobe:
    """A fitted lobe in RGB terms: ``amplitude``, ``f0`` and ``f82`` (its reflectance at
    normal incidence and at cos θ = 1/7, amplitude included) computed in the fitted channels
    and then converted to linear sRGB like reflectances; ``eta`` the mean dielectric index
    (NaN for other Fresnel terms); ``alpha`` = √(αx αy)."""

    source: str
    fresnel: str
    alpha: float
    amplitude: np.ndarray
    f0: np.ndarray
    f82: np.ndarray
    eta: float


@dataclasses.dataclass
class Layers:
    """The fitted BRDF read as a base (diffuse colour, one lobe) and an optional coat lobe,
    in linear sRGB: what the glTF and MaterialX layered materials start from."""

    diffuse: np.ndarray  # (3,) Lambert-equivalent kd
    lobe: Lobe | None  # the base specular lobe
    coat: Lobe | None  # the narrower second lobe
    notes: list


def _rgb(x, channels) -> np.ndarray:
    x = np.asarray(x, dtype=float).reshape(1, -1)
    return channels_to_rgb(np.broadcast_to(x, (1, len(channels))), channels)[0]


def _lobe(p: Piece, channels) -> Lobe:
    """The :class:`Lobe` of a fitted lobe piece (reflectances per fitted channel, then RGB:
    an index η or κ is not a colour and is never converted itself)."""
    amp = np.asarray(p.amplitude, dtype=float)
    if p.fresnel == "conductor":
        F = lambda c: np.asarray(fresnel_conductor(c, p.eta, p.k))  # noqa: E731
    elif p.fresnel == "dielectric":
        F = lambda c: np.asarray(fresnel_dielectric(c, p.eta))  # noqa: E731
    else:
        F = lambda c: 1.0  # noqa: E731 — no Fresnel term
    eta = float(np.mean(p.eta)) if p.fresnel == "dielectric" else math.nan
    return Lobe(p.source, p.fresnel, math.sqrt(p.alpha[0] * p.alpha[1]), _rgb(amp, channels),
                _rgb(amp * F(1.0), channels), _rgb(amp * F(HOFFMAN_COS), channels), eta)


def layers(result) -> Layers:
    """:class:`Layers` of ``result`` (see :class:`Layers`); notes say what is not kept."""
    from .._models.diffuse import fresnel_transmittance_mean

    ch = tuple(result.channels)
    notes = []
    kd = np.zeros(3)
    lobes = []
    for p in pieces(result):
        if p.kind == "lobe":
            lobes.append(p)
            continue
        a = _rgb(p.amplitude, ch)
        if p.kind == "plastic":  # a (1 − F_i)(1 − F_o)/π ≈ a T̄² / π as a Lambert term
            a = a * float(fresnel_transmittance_mean(float(np.mean(p.eta)))) ** 2
            notes.append(f"{p.source}: the Fresnel-transmitted diffuse becomes a Lambertian "
                         "base colour (refitted)")
        kd = kd + a
    if any(p.dist == "beckmann" for p in lobes):
        notes.append("Beckmann lobes become GGX lobes (refitted)")
    if any(p.anisotropic for p in lobes):
        notes.append("anisotropic lobes become isotropic with α = √(αx αy) (refitted)")
    lobes = sorted((_lobe(p, ch) for p in lobes), key=lambda q: q.alpha)
    coat = None
    if len(lobes) >= 2:
        coat = lobes.pop(0)  # the narrowest lobe: the coat's
        notes.append(f"{coat.source}: the narrowest lobe becomes the clear coat")
    lobe = max(lobes, key=lambda q: float(np.max(q.amplitude))) if lobes else None
    if len(lobes) > 1:
        notes.append(f"{len(lobes) - 1} further lobe(s) dropped: the target has one base "
                     "lobe and one coat (the refit makes up what it can)")
    return Layers(kd, lobe, coat, notes)


def inside(x, lo: float, hi: float):
    """``x`` clipped to the part of [lo, hi] that keeps START_MARGIN of the range clear."""
    m = START_MARGIN * (hi - lo)
    return np.clip(np.asarray(x, dtype=float), lo + m, hi - m)


def require_colour_channels(result) -> None:
    """Refuses a fit whose channels cannot be read as colour (glTF and MaterialX are RGB)."""
    if channel_kind(result.channels) == "other":
        raise ValueError(f"the fit's channels {tuple(result.channels)} are neither r, g, b, "
                         "one channel nor wavelengths ('550nm' …), so they cannot be read "
                         "as the RGB colours of this target; rename them or export to "
                         "Mitsuba or pbrt")


# --- glTF -----------------------------------------------------------------------------------
def build(result) -> tuple[GltfMaterial, dict, list[str]]:
    """(material, start values, notes) for ``result`` (see the module's mapping table)."""
    require_colour_channels(result)
    lay = layers(result)
    notes = list(lay.notes)
    v = {"metallicFactor": 0.0, "ior": DEFAULT_IOR, "specularFactor": 1.0,
         "specularColorFactor": np.ones(3), "roughnessFactor": 0.5}
    metal = lay.lobe is not None and lay.lobe.fresnel == "conductor"
    slots = [Slot("baseColorFactor", 0.0, 1.0, True), Slot("roughnessFactor",
                                                            *ROUGHNESS_RANGE, False)]
    p = lay.lobe
    if p is not None:
        v["roughnessFactor"] = math.sqrt(p.alpha)
    blend = metal and bool(np.any(lay.diffuse > 0))
    if metal and not blend:
        v["metallicFactor"] = 1.0
        v["baseColorFactor"] = p.f0
    elif blend:  # metal and dielectric share baseColor: m base ≈ F0, (1 − m) base ≈ kd
        f0, kd = float(np.mean(p.f0)), float(np.mean(lay.diffuse))
        v["metallicFactor"] = f0 / (f0 + kd)
        v["baseColorFactor"] = p.f0 + lay.diffuse
        v["specularFactor"] = 0.0  # the dielectric's own lobe: none fitted
        slots += [Slot("metallicFactor", 0.0, 1.0, False), Slot("specularFactor", 0.0, 1.0,
                                                                 False)]
        notes.append("a conductor lobe with a diffuse term: metallicFactor blends the metal "
                     "and a dielectric sharing baseColor (refitted)")
    else:
        if p is not None and p.fresnel == "dielectric":
            v["ior"] = float(np.clip(p.eta, *IOR_RANGE))
        amp = p.amplitude if p is not None else np.zeros(3)
        v["specularFactor"] = float(np.clip(np.max(amp), 0.0, 1.0))
        color = amp / max(v["specularFactor"], 1e-12)
        if p is None or p.fresnel == "none":
            color = color / f0_from_ior(v["ior"])  # f0 = f90 = ks: no Fresnel variation
        v["specularColorFactor"] = color
        f0_d = np.minimum(f0_from_ior(v["ior"]) * color, 1.0) * v["specularFactor"]
        v["baseColorFactor"] = lay.diffuse / max(1.0 - float(np.max(f0_d)), 1e-6)
        sc_max = min(1.0 / f0_from_ior(v["ior"]), SPECULAR_COLOR_MAX)
        slots += [Slot("specularFactor", 0.0, 1.0, False),
                  Slot("specularColorFactor", 0.0, sc_max, True)]
    parts = [Part("lobe")] if metal and not blend else [Part("diffuse"), Part("lobe")]
    if lay.coat is not None:
        parts.append(Part("clearcoat"))
        v["clearcoatRoughnessFactor"] = math.sqrt(lay.coat.alpha)
        v["clearcoatFactor"] = float(np.mean(lay.coat.f0)) / CLEARCOAT_F0
        slots += [Slot("clearcoatFactor", 0.0, 1.0, False),
                  Slot("clearcoatRoughnessFactor", *ROUGHNESS_RANGE, False)]
    start = {k: np.asarray(x, dtype=float) for k, x in v.items()}
    for s in slots:
        start[s.name] = inside(start[s.name], s.lower, s.upper)
    material = GltfMaterial("gltf", tuple(parts), RGB, tuple(slots), lay.coat is not None)
    return material, start, notes


def _num(x) -> float:
    return float(np.asarray(x, dtype=float))


def to_material(material: GltfMaterial, values: dict, name: str) -> dict:
    """The glTF ``material`` object for ``values`` (extensions only where they matter)."""
    base = [float(c) for c in np.asarray(values["baseColorFactor"]).reshape(3)] + [1.0]
    mat = {"name": name,
           "pbrMetallicRoughness": {"baseColorFactor": base,
                                    "metallicFactor": _num(values["metallicFactor"]),
                                    "roughnessFactor": _num(values["roughnessFactor"])}}
    ext = {}
    if _num(values["metallicFactor"]) < 1.0:  # the extensions change the dielectric only
        ext["KHR_materials_ior"] = {"ior": _num(values["ior"])}
        ext["KHR_materials_specular"] = {
            "specularFactor": _num(values["specularFactor"]),
            "specularColorFactor": [float(c) for c in
                                    np.asarray(values["specularColorFactor"]).reshape(3)]}
    if material.clearcoat:
        ext["KHR_materials_clearcoat"] = {
            "clearcoatFactor": _num(values["clearcoatFactor"]),
            "clearcoatRoughnessFactor": _num(values["clearcoatRoughnessFactor"])}
    if ext:
        mat["extensions"] = ext
    return mat


def document(mat: dict, extras: dict | None = None) -> dict:
    """A glTF 2.0 asset holding only ``mat`` (glTF requires only ``asset``; a material no
    mesh uses is valid, and a viewer applies it to its own geometry)."""
    if extras:
        mat = {**mat, "extras": extras}
    doc = {"asset": {"version": "2.0", "generator": "brdffit"}}
    used = [e for e in EXTENSIONS if e in mat.get("extensions", {})]
    if used:
        doc["extensionsUsed"] = used
    doc["materials"] = [mat]
    return doc


def json_safe(d):
    """``d`` with non-finite floats (ΔE not computed) as null: strict JSON has no NaN."""
    if isinstance(d, dict):
        return {k: json_safe(x) for k, x in d.items()}
    if isinstance(d, list | tuple):
        return [json_safe(x) for x in d]
    if isinstance(d, float) and not math.isfinite(d):
        return None
    return d


def _check(cond: bool, what: str) -> None:
    if not cond:
        raise ValueError(f"glTF material: {what}")


def read_values(text: str, index: int = 0) -> dict:
    """The :class:`GltfMaterial` values of material ``index`` of a ``.gltf`` text (the
    defaults of absent properties filled in), with the ranges of the glTF schemas checked:
    the inverse of :func:`to_material`."""
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as e:
        raise ValueError(f"not a glTF file (JSON error at line {e.lineno}: {e.msg})") from None
    _check(isinstance(doc, dict) and doc.get("asset", {}).get("version") == "2.0",
           "the file has no asset with version '2.0'")
    mats = doc.get("materials", [])
    _check(0 <= index < len(mats), f"no material {index} (the file has {len(mats)})")
    m = mats[index]
    pbr = m.get("pbrMetallicRoughness", {})
    ext = m.get("extensions", {})
    unused = [e for e in ext if e not in doc.get("extensionsUsed", [])]
    _check(not unused, f"extensions {unused} are not listed in extensionsUsed")
    base = pbr.get("baseColorFactor", [1.0, 1.0, 1.0, 1.0])
    _check(len(base) == 4 and all(0.0 <= c <= 1.0 for c in base),
           f"baseColorFactor {base} is not 4 numbers in [0, 1]")
    v = {"baseColorFactor": np.array(base[:3], dtype=float),
         "metallicFactor": pbr.get("metallicFactor", 1.0),
         "roughnessFactor": pbr.get("roughnessFactor", 1.0),
         "ior": ext.get("KHR_materials_ior", {}).get("ior", DEFAULT_IOR)}
    sp = ext.get("KHR_materials_specular", {})
    v["specularFactor"] = sp.get("specularFactor", 1.0)
    v["specularColorFactor"] = np.array(sp.get("specularColorFactor", [1.0] * 3), dtype=float)
    cc = ext.get("KHR_materials_clearcoat", {})
    v["clearcoatFactor"] = cc.get("clearcoatFactor", 0.0)
    v["clearcoatRoughnessFactor"] = cc.get("clearcoatRoughnessFactor", 0.0)
    for k in ("metallicFactor", "roughnessFactor", "specularFactor", "clearcoatFactor",
              "clearcoatRoughnessFactor"):
        _check(0.0 <= v[k] <= 1.0, f"{k} {v[k]} is outside [0, 1]")
    _check(v["ior"] == 0 or v["ior"] >= 1.0, f"ior {v['ior']} is neither 0 nor ≥ 1")
    _check(v["specularColorFactor"].shape == (3,) and np.all(v["specularColorFactor"] >= 0),
           "specularColorFactor is not 3 numbers ≥ 0")
    return {k: np.asarray(x, dtype=float) for k, x in v.items()}


def export(result, renders: bool = True) -> tuple[Export, dict[str, str]]:
    """(the export, {".gltf": text}): the refitted glTF material (see the module docstring)
    and its fidelity, also kept in the material's ``extras``."""
    material, start, notes = build(result)
    alpha = narrowest_alpha(pieces(result))
    values, steps = refit(material, start, result, alpha)
    fid = fidelity(material, values, result, alpha, steps, exact=False, renders=renders)
    mat = to_material(material, values, f"brdffit {result.model_name}")
    extras = {"brdffit": {"source_model": result.model_name,
                          "fidelity": json_safe(fid.to_dict()), "notes": notes}}
    text = json.dumps(document(mat, extras), indent=2, allow_nan=False) + "\n"
    return Export("gltf", material, values, fid, mat, notes=notes), {".gltf": text}
