"""What every exporter shares: the renderer material built from the fitted terms, the
exact-or-refit decision, and the result an export returns."""

import dataclasses
import math
import re

import numpy as np

from .material import Component, RendererMaterial, Slot
from .refit import Fidelity, fidelity, refit
from .source import Piece, pieces

_WAVELENGTH = re.compile(r"^(\d+(?:\.\d+)?)\s*nm$", re.IGNORECASE)

ALPHA_RANGE = (1e-4, 1.5)
ETA_RANGE = (1.0001, 4.0)  # a dielectric coat's index (brdffit's η range)
METAL_ETA_RANGE = (0.01, 10.0)
KAPPA_RANGE = (0.0, 20.0)


@dataclasses.dataclass(frozen=True)
class Rules:
    """What a target's components can be: ``plastic`` (a Fresnel-transmitted diffuse
    block), ``beckmann`` (a Beckmann lobe), the lobes' masking and Beckmann G1, whether a
    lobe has its own per-channel amplitude (Mitsuba's ``specular_reflectance``) or only a
    share of a mix (pbrt-v4's ``mix`` amount), anisotropy."""

    plastic: bool
    beckmann: bool
    height_correlated: bool
    mitsuba_g1: bool
    lobe_amplitude_per_channel: bool
    anisotropic: bool = True


@dataclasses.dataclass
class Export:
    """An exported material: ``target``, the renderer ``material`` and its ``values``
    (brdffit's evaluation of what the file says), the ``fidelity`` against the fit,
    ``parameters`` (the renderer's own names and numbers, for the report), ``files``
    written, and ``notes`` (mapping decisions a user should know)."""

    target: str
    material: RendererMaterial
    values: dict
    fidelity: Fidelity
    parameters: dict
    files: list = dataclasses.field(default_factory=list)
    notes: list = dataclasses.field(default_factory=list)

    def metadata(self) -> dict:
        return {"target": self.target, "fidelity": self.fidelity.to_dict(),
                "parameters": self.parameters, "notes": list(self.notes),
                "components": [c.kind if c.kind != "lobe" else f"lobe ({c.dist})"
                               for c in self.material.components]}


def channel_kind(channels) -> str:
    """"spectral" (every channel a wavelength, e.g. ``550nm``), "rgb", "mono" or "other"."""
    names = [c.lower() for c in channels]
    if names == ["r", "g", "b"]:
        return "rgb"
    if len(names) == 1:
        return "mono"
    if all(_WAVELENGTH.match(c) for c in channels):
        return "spectral"
    return "other"


def wavelengths(channels) -> np.ndarray:
    return np.array([float(_WAVELENGTH.match(c).group(1)) for c in channels])


def blend_weights(comps, ps, eta) -> tuple[dict, dict, bool]:
    """({j: w_j}, {j: R_j}, scaled): blend weights and reflectances reproducing the fitted
    amplitudes s_j = w_j A_j(R_j) when Σ w = 1 and R ≤ 1 allow it (``scaled`` False);
    otherwise the amplitudes scaled down to fit (``scaled`` True, to be refitted).

    Components without a reflectance (amplitude 1) take w_j = mean s_j; the others share
    what is left in proportion to m_j = max_c r_j,c, r_j the reflectance that gives s_j at
    w = 1 (for ``plastic`` r = s (1 − F_dr(1/η)) η²)."""
    from .material import mitsuba_fdr

    w, r_eq = {}, {}
    for c, p in zip(comps, ps, strict=True):
        s = np.asarray(p.amplitude, dtype=float)
        if not c.has_reflectance:
            w[c.index] = float(np.clip(np.mean(s), 1e-6, 0.99))
        else:
            conv = float((1.0 - mitsuba_fdr(1.0 / eta)) * eta * eta) if c.kind == "plastic" \
                else 1.0
            r_eq[c.index] = np.maximum(s * conv, 0.0)
    scaled = any(abs(np.mean(p.amplitude) - w[c.index]) > 1e-12 * max(w[c.index], 1)
                 or np.ptp(p.amplitude) > 0 for c, p in zip(comps, ps, strict=True)
                 if not c.has_reflectance)
    budget = 1.0 - sum(w.values())
    if budget <= 0:
        scale = 0.98 / sum(w.values())
        w = {k: v * scale for k, v in w.items()}
        budget, scaled = 0.02, True
    m = {k: max(float(np.max(r)), 1e-9) for k, r in r_eq.items()}
    total = sum(m.values())
    refl = {}
    for k, r in r_eq.items():
        w[k] = budget * m[k] / total if total > 0 else budget / len(m)
        refl[k] = np.clip(r / w[k], 0.0, 1.0)
        if np.any(r / w[k] > 1.0 + 1e-12):
            scaled = True
            refl[k] = r / m[k]
    return w, refl, scaled


def narrowest_alpha(ps: list[Piece]) -> float:
    lobes = [min(p.alpha) for p in ps if p.kind == "lobe"]
    return min(lobes) if lobes else 0.3


def build(target: str, ps: list[Piece], channels, rules: Rules
          ) -> tuple[RendererMaterial, dict, list[str]]:
    """(material, start values, notes) of the target's components for the fitted pieces."""
    comps, start, slots, notes = [], {}, [], []
    etas = [float(np.mean(p.eta)) for p in ps if p.kind == "plastic"
            or (p.kind == "lobe" and p.fresnel == "dielectric" and
                rules.lobe_amplitude_per_channel)]
    if len(set(np.round(etas, 12))) > 1:
        notes.append("the fitted terms have different indices η; the target has one η for "
                     "all its dielectric components (refitted)")
    for j, p in enumerate(ps):
        kind = p.kind
        if kind == "plastic" and not rules.plastic:
            kind = "diffuse"
            notes.append(f"term {j} ({p.source}): the target has no Fresnel-transmitted "
                         "diffuse block; a Lambertian diffuse is refitted in its place")
        dist = p.dist
        if kind == "lobe" and dist == "beckmann" and not rules.beckmann:
            dist = "ggx"
            notes.append(f"term {j} ({p.source}): Beckmann lobe replaced by GGX "
                         "(the target has only Trowbridge–Reitz), refitted")
        if kind == "lobe" and "refracted" in p.source.split(":"):
            notes.append(f"term {j} ({p.source}): a lobe under the clear coat becomes a lobe "
                         "on the surface (the target has no refracted lobes), refitted")
        aniso = p.anisotropic and rules.anisotropic
        has_r = rules.lobe_amplitude_per_channel or kind != "lobe"
        fresnel = p.fresnel if kind == "lobe" else "dielectric"
        if not has_r and fresnel == "dielectric":
            # no amplitude of its own: a per-channel complex index carries a per-channel ks
            # (κ = 0 is the dielectric Fresnel, so an exact mapping stays exact)
            fresnel = "conductor"
            p = dataclasses.replace(p, eta=np.asarray(p.eta, dtype=float),
                                    k=np.zeros(len(channels)))
        c = Component(kind=kind, index=j, dist=dist, anisotropic=aniso,
                      height_correlated=rules.height_correlated, mitsuba_g1=rules.mitsuba_g1,
                      fresnel=fresnel, has_reflectance=has_r)
        comps.append(c)
        if kind == "lobe":
            if aniso:
                for ax, a in zip(("x", "y"), p.alpha, strict=True):
                    start[f"alpha_{ax}{j}"] = np.asarray(np.clip(a, *ALPHA_RANGE))
                    slots.append(Slot(f"alpha_{ax}{j}", *ALPHA_RANGE, False))
            else:
                start[f"alpha{j}"] = np.asarray(np.clip(math.sqrt(p.alpha[0] * p.alpha[1]),
                                                        *ALPHA_RANGE))
                slots.append(Slot(f"alpha{j}", *ALPHA_RANGE, False))
            if fresnel == "conductor":
                start[f"eta{j}"] = np.clip(p.eta, *METAL_ETA_RANGE)
                start[f"k{j}"] = np.clip(p.k, *KAPPA_RANGE)
                slots += [Slot(f"eta{j}", *METAL_ETA_RANGE, True),
                          Slot(f"k{j}", *KAPPA_RANGE, True)]
    if any(c.kind == "plastic" or (c.kind == "lobe" and c.fresnel == "dielectric")
           for c in comps):
        start["eta"] = np.asarray(np.clip(np.mean(etas) if etas else 1.5, *ETA_RANGE))
        slots.append(Slot("eta", *ETA_RANGE, False))
    if not any(c.has_reflectance for c in comps):  # a mix needs something to mix with
        comps.append(Component(kind="diffuse", index=len(comps)))
        ps = [*ps, Piece("diffuse", np.zeros(len(channels)), "black diffuse (mix partner)")]
    weights, refl, scaled = blend_weights(comps, ps, start.get("eta", 1.5))
    if scaled:
        notes.append("the fitted amplitudes exceed what the target's reflectances (≤ 1) "
                     "and blend weights (sum 1) can hold; refitted within those bounds")
    for c in comps:
        start[f"w{c.index}"] = np.asarray(weights[c.index])
        slots.append(Slot(f"w{c.index}", 0.0, 1.0, False, simplex=True))
        if c.has_reflectance:
            start[f"R{c.index}"] = refl[c.index]
            slots.append(Slot(f"R{c.index}", 0.0, 1.0, True))
    return RendererMaterial(target, tuple(comps), tuple(channels), tuple(slots)), start, notes


def solve(target: str, result, channels, rules: Rules, renders: bool = True
          ) -> tuple[RendererMaterial, dict, Fidelity, list[str]]:
    """The target material for ``result``: the mapped values when they reproduce the fit
    (:data:`EXACT_RMS`), else refitted; with its fidelity."""
    ps = pieces(result)
    material, start, notes = build(target, ps, channels, rules)
    alpha = narrowest_alpha(ps)
    at_start = fidelity(material, start, result, alpha, renders=False)
    if at_start.exact:
        values, steps, exact = start, 0, True
    else:
        values, steps = refit(material, start, result, alpha)
        exact = False
    fid = fidelity(material, values, result, alpha, steps, exact=exact, renders=renders)
    return material, values, fid, notes
