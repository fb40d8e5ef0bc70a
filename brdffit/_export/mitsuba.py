"""Export to Mitsuba 3: a scene-description XML ``<bsdf>`` and the equivalent dict for
``mitsuba.load_dict``.

Mapping (brdffit → Mitsuba 3; sources: Mitsuba 3's src/bsdfs/*.cpp and
include/mitsuba/render/{microfacet,fresnel}.h, the plugin documentation):

==========================  ==================================================================
brdffit term                Mitsuba 3
==========================  ==================================================================
Lambert kd                  ``diffuse``, ``reflectance`` R = kd / w  (f = R/π)
Fresnel diffuse kd, η       ``plastic`` with ``specular_reflectance`` = 0 (its delta
                            reflection off), ``int_ior`` = η, ``ext_ior`` = 1 (the default is
                            air, 1.000277), ``nonlinear`` = false, ``diffuse_reflectance``
                            R = a (1 − F_dr(1/η)) η² / w with a = kd / T̄(η)² — plastic's
                            diffuse is R/(1 − F_dr,int) (1 − F_i)(1 − F_o)/(π η²), F_dr
                            Mitsuba's own fit (``fresnel_diffuse_reflectance``)
GGX / Beckmann lobe ks, α   ``roughconductor``, ``distribution`` = ggx or beckmann, ``alpha``
                            = α (Beckmann α is the RMS slope = brdffit's α and
                            Cook–Torrance's m; anisotropic: ``alpha_u`` = αx along the
                            tangent, ``alpha_v`` = αy), ``specular_reflectance`` = ks / w
  dielectric Fresnel η      ``eta`` = η, ``k`` = 0 (the conductor Fresnel with κ = 0 is the
                            dielectric one for light from outside)
  conductor Fresnel η + iκ  ``eta`` = η, ``k`` = κ (spectra)
  no Fresnel                ``material`` = none (F = 1)
masking                     Mitsuba: separable Smith G1(ωi) G1(ωo), Beckmann G1 by Walter's
                            rational approximation — brdffit's height-correlated (default)
                            and V-cavity lobes are refitted to it
a sum of terms              nested ``blendbsdf``: f = (1 − weight) f₀ + weight f₁, the terms'
                            shares w_j (Σ w_j = 1) ∝ their largest channel amplitude, so
                            that every reflectance R_j = amplitude / w_j is ≤ 1 (Mitsuba
                            refuses RGB reflectances above 1); where no such split exists,
                            refitted with R ≤ 1
==========================  ==================================================================

Not written: ``roughplastic`` — its diffuse part uses the transmittance of the *rough*
interface, a table Mitsuba precomputes numerically at load time (``MI_ROUGH_TRANSMITTANCE_RES``),
which brdffit cannot evaluate, so its fidelity to a fit could not be stated; the blend of
``plastic``'s diffuse part and a ``roughconductor`` coat lobe above is the closed-form
equivalent of brdffit's coated models. ``principled`` — Burley's model with sheen,
clear-coat and retro-reflective diffuse terms, none of them a brdffit term: a refit to it
would have no exact case; the blend reproduces every fitted microfacet model exactly or by a
stated refit. Smooth ``plastic``'s delta reflection would put a mirror on top of the fitted
lobes, so it is switched off.

``bsdf.eval`` returns f·cosθo; the verification in the tests divides by it. Reflectances are
spectra (``<spectrum value="λ:v, …">``) for spectral fits, ``<rgb>`` for RGB, ``<float>``
for one channel.
"""

import json
from xml.sax.saxutils import quoteattr

import numpy as np

from .common import Export, Rules, channel_kind, solve, wavelengths

RULES = Rules(plastic=True, beckmann=True, height_correlated=False, mitsuba_g1=True,
              lobe_amplitude_per_channel=True)


def _channels(result) -> tuple[str, ...]:
    return tuple(result.channels) if channel_kind(result.channels) != "other" \
        else ("r", "g", "b")


def _spectrum(values: np.ndarray, channels) -> dict | float:
    """A Mitsuba dict value for a per-channel quantity."""
    v = np.asarray(values, dtype=float).reshape(-1)
    kind = channel_kind(channels)
    if kind == "mono" or np.all(v == v[0]):
        return float(v[0])
    if kind == "spectral":
        return {"type": "spectrum",
                "value": [(float(lam), float(x)) for lam, x in zip(wavelengths(channels), v,
                                                                    strict=True)]}
    return {"type": "rgb", "value": [float(x) for x in v]}


def _component_dict(c, values: dict, channels) -> dict:
    j = c.index
    r = np.asarray(values[f"R{j}"], dtype=float)
    if c.kind == "diffuse":
        return {"type": "diffuse", "reflectance": _spectrum(r, channels)}
    eta = float(values["eta"]) if "eta" in values else None
    if c.kind == "plastic":
        return {"type": "plastic", "int_ior": eta, "ext_ior": 1.0, "nonlinear": False,
                "diffuse_reflectance": _spectrum(r, channels), "specular_reflectance": 0.0}
    d = {"type": "roughconductor", "distribution": c.dist}
    if c.anisotropic:
        d["alpha_u"] = float(values[f"alpha_x{j}"])
        d["alpha_v"] = float(values[f"alpha_y{j}"])
    else:
        d["alpha"] = float(values[f"alpha{j}"])
    if c.fresnel == "dielectric":
        d["eta"], d["k"] = eta, 0.0
    elif c.fresnel == "conductor":
        d["eta"] = _spectrum(values[f"eta{j}"], channels)
        d["k"] = _spectrum(values[f"k{j}"], channels)
    else:
        d["material"] = "none"
    d["specular_reflectance"] = _spectrum(r, channels)
    return d


def to_dict(material, values) -> dict:
    """The material as a ``mitsuba.load_dict`` dictionary: nested ``blendbsdf`` of the
    components with weights w_j (the last component innermost)."""
    comps = list(material.components)
    ch = material.channels
    node = _component_dict(comps[-1], values, ch)
    rest = float(values[f"w{comps[-1].index}"])
    for c in comps[-2::-1]:
        wc = float(values[f"w{c.index}"])
        # blend(c, node): f = (1 − t) f_c + t f_node, t the share of what follows
        t = rest / (rest + wc)
        node = {"type": "blendbsdf", "weight": t,
                "bsdf_0": _component_dict(c, values, ch), "bsdf_1": node}
        rest += wc
    return node


def _xml_value(name: str, v, indent: str) -> str:
    if isinstance(v, bool):
        return f'{indent}<boolean name="{name}" value="{str(v).lower()}"/>'
    if isinstance(v, float | int):
        return f'{indent}<float name="{name}" value="{v!r}"/>'
    if isinstance(v, str):
        return f"{indent}<string name=\"{name}\" value={quoteattr(v)}/>"
    if v["type"] == "spectrum":
        text = ", ".join(f"{lam!r}:{x!r}" for lam, x in v["value"])
        return f'{indent}<spectrum name="{name}" value="{text}"/>'
    text = ", ".join(repr(x) for x in v["value"])
    return f'{indent}<rgb name="{name}" value="{text}"/>'


def to_xml(d: dict, indent: str = "") -> str:
    """A Mitsuba 3 scene-format ``<bsdf>`` element for a :func:`to_dict` dictionary."""
    lines = [f'{indent}<bsdf type="{d["type"]}">']
    for k, v in d.items():
        if k == "type":
            continue
        if isinstance(v, dict) and v.get("type") not in ("spectrum", "rgb"):
            lines.append(to_xml(v, indent + "    "))
        else:
            lines.append(_xml_value(k, v, indent + "    "))
    lines.append(f"{indent}</bsdf>")
    return "\n".join(lines)


def export(result, renders: bool = True) -> tuple[Export, dict[str, str]]:
    """(the export, {file suffix: text}): ``.xml`` (scene format) and ``.json`` (the
    ``load_dict`` dictionary; spectra as lists of (λ, value))."""
    material, values, fid, notes = solve("mitsuba", result, _channels(result), RULES, renders)
    d = to_dict(material, values)
    header = (f"<!-- brdffit export of a {result.model_name} fit to Mitsuba 3. "
              f"{fid.summary()}. -->")
    xml = f'<?xml version="1.0" encoding="utf-8"?>\n{header}\n{to_xml(d)}\n'
    exp = Export("mitsuba", material, values, fid, d, notes=notes)
    return exp, {".xml": xml, ".json": json.dumps(d, indent=2) + "\n"}
