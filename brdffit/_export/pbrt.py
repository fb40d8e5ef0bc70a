"""Export to pbrt-v4: ``MakeNamedMaterial`` scene directives (and a ``NamedMaterial`` line).

Mapping (brdffit → pbrt-v4; sources: pbrt-v4's src/pbrt/materials.{h,cpp} ``DiffuseMaterial``,
``ConductorMaterial``, ``MixMaterial``; src/pbrt/bxdfs.h ``ConductorBxDF::f``;
src/pbrt/util/scattering.h ``TrowbridgeReitzDistribution``, ``FrComplex``):

==========================  ==================================================================
brdffit term                pbrt-v4
==========================  ==================================================================
Lambert kd                  ``diffuse``, ``reflectance`` R = kd / w (pbrt clamps R to [0, 1])
GGX lobe ks, α, Fresnel     ``conductor``: f = F D G / (4 cosθi cosθo), D Trowbridge–Reitz,
                            G = 1/(1 + Λi + Λo) (height-correlated Smith, brdffit's default),
                            ``"float roughness"`` = α with ``"bool remaproughness" false``
                            (the default true maps roughness r to α = √r, see
                            github.com/mmp/pbrt-v4/issues/479; anisotropic:
                            ``uroughness`` = αx, ``vroughness`` = αy)
  dielectric η              ``eta`` = η, ``k`` = 0 (FrComplex with κ = 0 is the dielectric
                            Fresnel for light from outside)
  conductor η + iκ          ``eta`` = η, ``k`` = κ (spectra)
a sum of terms              nested ``mix``: pbrt chooses ``materials[1]`` with probability
                            ``amount`` per shading point (``MixMaterial::ChooseMaterial``), so
                            the average is (1 − amount) f₀ + amount f₁
amplitudes                  a conductor has no amplitude of its own: a lobe's ks is its mix
                            share w, one number for all channels; a per-channel ks (or one
                            that leaves the diffuse R above 1) is refitted, η and κ per channel
other terms                 Beckmann and V-cavity lobes: refitted to the GGX conductor above
                            (pbrt-v4 has only Trowbridge–Reitz); the Fresnel-transmitted
                            diffuse: a Lambertian ``diffuse``, refitted
==========================  ==================================================================

``coateddiffuse`` and ``coatedconductor`` are pbrt-v4's stochastic layered models (a random
walk between the interfaces, no closed form), so their fidelity to a fit cannot be computed
here; they are not written. α < 10⁻³ is "effectively smooth" in pbrt-v4 (a mirror): the
exporter keeps α ≥ 10⁻³ and says so.
"""

import numpy as np

from .common import Export, Rules, channel_kind, solve, wavelengths

RULES = Rules(plastic=False, beckmann=False, height_correlated=True, mitsuba_g1=False,
              lobe_amplitude_per_channel=False)
SMOOTH_ALPHA = 1e-3  # pbrt-v4 TrowbridgeReitzDistribution::EffectivelySmooth below this


def _channels(result) -> tuple[str, ...]:
    return tuple(result.channels) if channel_kind(result.channels) != "other" \
        else ("r", "g", "b")


def _spectrum(name: str, values, channels, bounded: bool) -> str:
    """A pbrt-v4 spectrum parameter: piecewise-linear (λ, v) pairs for spectral fits,
    ``rgb`` for RGB ones, a flat spectrum over 360–830 nm for one value."""
    v = [float(x) for x in np.asarray(values, dtype=float).reshape(-1)]  # repr: 17 digits
    kind = channel_kind(channels)
    if kind == "spectral" and len(set(v)) > 1:
        pairs = " ".join(f"{float(lam)!r} {x!r}" for lam, x in zip(wavelengths(channels), v,
                                                                    strict=True))
        return f'"spectrum {name}" [ {pairs} ]'
    if kind == "rgb" and len(set(v)) > 1:
        return f'"rgb {name}" [ {v[0]!r} {v[1]!r} {v[2]!r} ]'
    x = v[0]
    if bounded:
        return f'"rgb {name}" [ {x!r} {x!r} {x!r} ]'
    return f'"spectrum {name}" [ 360.0 {x!r} 830.0 {x!r} ]'


def _component(c, values, channels) -> list[str]:
    j = c.index
    if c.kind == "diffuse":
        return ['"string type" "diffuse"',
                _spectrum("reflectance", values[f"R{j}"], channels, bounded=True)]
    lines = ['"string type" "conductor"']
    if c.fresnel == "dielectric":
        lines += [_spectrum("eta", values["eta"], channels, bounded=False),
                  _spectrum("k", 0.0, channels, bounded=False)]
    elif c.fresnel == "conductor":
        lines += [_spectrum("eta", values[f"eta{j}"], channels, bounded=False),
                  _spectrum("k", values[f"k{j}"], channels, bounded=False)]
    else:  # F = 1: a perfect conductor (κ → ∞); pbrt has no F = 1, so a very large κ
        lines += [_spectrum("eta", 1.0, channels, bounded=False),
                  _spectrum("k", 1e8, channels, bounded=False)]
    if c.anisotropic:
        lines += [f'"float uroughness" {float(values[f"alpha_x{j}"])!r}',
                  f'"float vroughness" {float(values[f"alpha_y{j}"])!r}']
    else:
        lines.append(f'"float roughness" {float(values[f"alpha{j}"])!r}')
    lines.append('"bool remaproughness" false')
    return lines


def to_text(material, values, name: str = "brdffit") -> tuple[str, dict]:
    """(scene text, {material name: parameter lines}) of nested ``mix`` materials."""
    comps = list(material.components)
    ch = material.channels
    blocks: dict[str, list[str]] = {}
    for c in comps:
        blocks[f"{name}-{c.index}"] = _component(c, values, ch)
    node = f"{name}-{comps[-1].index}"
    rest = float(values[f"w{comps[-1].index}"])
    for n, c in enumerate(comps[-2::-1]):
        wc = float(values[f"w{c.index}"])
        amount = rest / (rest + wc)  # the probability of materials[1] (what follows)
        mix = name if n == len(comps) - 2 else f"{name}-mix{c.index}"
        blocks[mix] = ['"string type" "mix"',
                       f'"string materials" [ "{name}-{c.index}" "{node}" ]',
                       f'"float amount" {amount!r}']
        node, rest = mix, rest + wc
    if len(comps) == 1:
        blocks[name] = blocks.pop(node)
        node = name
    text = []
    for key, lines in blocks.items():
        text.append(f'MakeNamedMaterial "{key}"\n    ' + "\n    ".join(lines))
    text.append(f'NamedMaterial "{node}"')
    return "\n".join(text) + "\n", blocks


def export(result, renders: bool = True) -> tuple[Export, dict[str, str]]:
    """(the export, {".pbrt": scene text})."""
    material, values, fid, notes = solve("pbrt", result, _channels(result), RULES, renders)
    alphas = [float(v) for k, v in values.items() if k.startswith("alpha")]
    if alphas and min(alphas) < SMOOTH_ALPHA:
        notes.append(f"a lobe width α = {min(alphas):.2e} is below pbrt-v4's 1e-3: pbrt "
                     "renders it as a mirror")
    text, blocks = to_text(material, values)
    header = "\n".join(f"# {line}" for line in (
        f"brdffit export of a {result.model_name} fit to pbrt-v4.", fid.summary() + ".",
        "mix: materials[1] is chosen with probability 'amount' per shading point "
        "(MixMaterial::ChooseMaterial); the average is the blend.", *notes))
    exp = Export("pbrt", material, values, fid, blocks, notes=notes)
    return exp, {".pbrt": header + "\n" + text}
