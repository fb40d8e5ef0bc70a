"""Named materials to start a simulation from (``brdffit simulate --preset red-plastic``).

A :class:`Preset` names a truth model and its parameters; amplitude parameters (kd, ks, …)
may be reflectance *spectra* (:class:`~brdffit._simulate.spectral.Step`,
:class:`~brdffit._simulate.spectral.Bump`), projected onto the detector's channels
(mono, RGB camera, spectral bands) under an illuminant when the truth is built. The
Lambertian albedos of snow, grass, soil and clouds are the source lecture's table of real
albedos (docs/physics.md, "Albedo").
"""

import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from .._models import MODELS, AbstractBRDF
from .._models.extra import TRUTHS
from .spectral import DEFAULT_CAMERA, DEFAULT_ILLUMINANT, Bump, Step, project, resolve_channels


def truth_class(name: str) -> type[AbstractBRDF]:
    """A registry model (``MODELS``) or an extra truth (``TRUTHS``) by name."""
    from .._models import suggest

    key = name.strip().lower().replace("_", "-")
    known = {**MODELS, **TRUTHS}
    if key not in known:
        raise ValueError(
            f"unknown truth model '{name}'{suggest(key, known)}; known: {', '.join(known)}"
        )
    return known[key]


@dataclasses.dataclass(frozen=True)
class Preset:
    """A named material: a truth model, its parameters (spectra allowed), a suggested plan."""

    name: str
    description: str
    model: str
    params: Mapping[str, Any]
    plan: str = "hemispherical"
    reference: str = ""

    def truth(
        self,
        channels: str | Sequence[str] = "mono",
        illuminant: str = DEFAULT_ILLUMINANT,
        camera: str = DEFAULT_CAMERA,
    ) -> AbstractBRDF:
        """The truth model for ``channels``: spectra projected to one value per channel.

        With one channel ("mono") every parameter is a scalar; otherwise per-channel
        parameters are (C,) arrays (equal entries for a spectrally flat parameter).
        """
        cls = truth_class(self.model)
        names = resolve_channels(channels)
        per_channel = {p.name for p in cls.PARAMS if p.per_channel}
        values: dict[str, Any] = {}
        for p in cls.PARAMS:
            v = self.params.get(p.name, p.default)
            if p.name in per_channel:
                rho = project(v, names, illuminant, camera)
                values[p.name] = float(rho[0]) if len(names) == 1 else rho
            else:
                values[p.name] = float(v)
        for p in cls.PARAMS:
            p.check(values[p.name], cls.NAME)
        return cls(**values)

    def to_dict(self) -> dict[str, Any]:
        """JSON description: the parameters with their spectra written out."""
        params = {
            k: (v.to_dict() if hasattr(v, "to_dict") else float(v)) for k, v in self.params.items()
        }
        return {
            "name": self.name,
            "description": self.description,
            "model": self.model,
            "params": params,
            "reference": self.reference,
        }


def _lambert(name: str, albedo: float, what: str) -> Preset:
    return Preset(
        name,
        f"{what}: Lambertian, albedo {albedo:g} (spectrally flat)",
        "lambert",
        {"kd": albedo},
        "hemispherical",
        "docs/physics.md: Albedo (real albedos), Lambert",
    )


PRESETS: dict[str, Preset] = {
    p.name: p
    for p in (
        Preset(
            "red-plastic",
            "red plastic: Cook–Torrance, red diffuse spectrum, white dielectric highlight",
            "cook-torrance",
            {"kd": Step(0.03, 0.55, 595.0, 15.0), "ks": 0.4, "m": 0.15, "eta": 1.5},
            "hemispherical",
            "Cook & Torrance 1982 (plastics: coloured diffuse, white specular)",
        ),
        Preset(
            "phong-plastic",
            "grey glossy plastic: modified Phong, n = 60",
            "phong",
            {"kd": 0.3, "ks": 0.4, "n": 60.0},
            "in-plane",
            "Lewis 1994 (modified Phong)",
        ),
        Preset(
            "brushed-metal",
            "brushed aluminium: anisotropic Ward lobe, slopes 0.06 along x and 0.30 along y",
            "anisotropic-ward",
            {"kd": 0.02, "ks": 0.8, "alpha_x": 0.06, "alpha_y": 0.3},
            "hemispherical",
            "Ward 1992 (brushed metals)",
        ),
        Preset(
            "polished-metal",
            "polished metal (gold-like tint): narrow Cook–Torrance, high index η = 3.5",
            "cook-torrance",
            {"kd": 0.01, "ks": Step(0.55, 0.95, 520.0, 25.0), "m": 0.05, "eta": 3.5},
            "in-plane",
            "Cook & Torrance 1982 (metals: coloured specular)",
        ),
        Preset(
            "matte-paper",
            "matte paper: near-Lambertian (albedo 0.78) with a faint broad sheen",
            "cook-torrance",
            {"kd": 0.78, "ks": 0.04, "m": 0.5, "eta": 1.5},
            "hemispherical",
            "docs/physics.md: Lambert (near-Lambertian surfaces)",
        ),
        Preset(
            "glossy-paint",
            "blue glossy paint: coloured glossy base under a sharp clear coat (two lobes)",
            "two-lobe",
            {
                "kd": Bump(0.04, 0.45, 455.0, 45.0),
                "ks1": Bump(0.1, 0.5, 455.0, 45.0),
                "m1": 0.3,
                "ks2": 1.0,
                "m2": 0.04,
                "eta": 1.5,
            },
            "random",
            "Cook & Torrance 1982 eq. 6 (two Beckmann lobes)",
        ),
        Preset(
            "car-paint",
            "red metallic car paint: a clear coat (sharp GTR lobe, η = 1.5) over a red "
            "Fresnel-transmitted base and two sparkle-free Beckmann flake lobes under the coat",
            "car-paint",
            {
                "kd": Step(0.02, 0.22, 590.0, 20.0),
                "ks1": 0.12, "alpha1": 0.02, "gamma1": 2.4, "eta": 1.5,
                "ks2": Step(0.02, 0.25, 590.0, 20.0), "alpha2": 0.15,
                "ks3": Step(0.01, 0.12, 590.0, 20.0), "alpha3": 0.45,
            },
            "hemispherical",
            "Günther, Chen, Goesele, Wald & Seidel 2005 (car paint: coat, base, flakes); "
            "docs/physics.md, Coated materials",
        ),
        Preset(
            "retroreflector",
            "retroreflective sheeting (road sign): Lambertian base and a back-scatter lobe",
            "retroreflective",
            {"kd": 0.2, "ks": 0.6, "n": 40.0},
            "in-plane",
            "docs/physics.md, Microfacets: retroreflection",
        ),
        _lambert("fresh-snow", 0.8, "fresh snow"),
        _lambert("old-snow", 0.4, "old snow"),
        _lambert("grass", 0.3, "grass"),
        _lambert("soil", 0.15, "soil"),
        _lambert("clouds", 0.8, "clouds"),
    )
}
"""The named presets."""


def preset(name: str) -> Preset:
    """The preset ``name`` (a clear ``ValueError`` listing the known ones otherwise)."""
    from .._models import suggest

    key = name.strip().lower().replace("_", "-")
    if key not in PRESETS:
        raise ValueError(
            f"unknown preset '{name}'{suggest(key, PRESETS)}; known presets: {', '.join(PRESETS)}"
        )
    return PRESETS[key]


def truth_dict(model: AbstractBRDF) -> dict[str, Any]:
    """``{"model": name, "params": {name: float or list}}`` (lobes of a sum listed too)."""

    def plain(v):
        a = np.asarray(v, dtype=float)
        return float(a) if a.ndim == 0 else [float(x) for x in a]

    d: dict[str, Any] = {
        "model": model.NAME,
        "params": {k: plain(v) for k, v in model.params().items()},
    }
    lobes = getattr(model, "lobes", None)
    if lobes is not None:
        d["lobes"] = [truth_dict(b) for b in lobes]
    return d
