"""The model registry: name → BRDF class, :func:`make_model`, and the one validation path of
parameter values (:func:`check_params`) that the fit engine and the command line use too."""

from collections.abc import Mapping

import numpy as np

from .._constraints import Param
from .base import AbstractBRDF
from .compose import compose
from .lambert import Lambert
from .lobes_other import COMBINATIONS as OTHER_COMBINATIONS
from .microfacet import CookTorrance, TorranceSparrow
from .offset import OFFSET_SUFFIX, with_offset
from .phong import BlinnPhong, Phong, PhongClassic
from .terms import TERM_KINDS, suggest

MODELS: dict[str, type[AbstractBRDF]] = {
    cls.NAME: cls
    for cls in (Lambert, Phong, PhongClassic, BlinnPhong, TorranceSparrow, CookTorrance)
}
# Named combinations of the composed models' building blocks (brdffit._models.terms): the
# families that fit real materials (GGX's long tail, a coat's Fresnel-transmitted diffuse).
COMBINATIONS: dict[str, str] = {
    "ggx": "lambert+ggx",
    "beckmann": "lambert+beckmann",
    "gtr": "lambert+gtr",
    "ggx-aniso": "lambert+ggx-aniso",
    "beckmann-aniso": "lambert+beckmann-aniso",
    "oren-nayar": "oren-nayar",
    "oren-nayar-ggx": "oren-nayar+ggx",
    "coated-ggx": "fresnel-diffuse+ggx",
    "coated-2ggx": "fresnel-diffuse+ggx+ggx",
    # layered: a clear coat (its GTR lobe, index η) over a Fresnel-transmitted diffuse base
    # and flakes (Beckmann lobes on the refracted directions), or over a metal lobe whose
    # reflectance is ks2: a conductor's Fresnel curve is nearly flat at the refracted angles
    # (θ' ≤ asin(1/η)), so fitting its η + iκ as well leaves ks2, η, κ undetermined
    # (correlations ±1.000 in a noise-free fit)
    "coated-diffuse": "fresnel-diffuse+gtr",
    "car-paint": "fresnel-diffuse+gtr+beckmann:refracted+beckmann:refracted",
    "coated-conductor": "ggx+ggx:refracted",
}
COMBINATIONS.update(OTHER_COMBINATIONS)
MODELS.update({name: compose(spec, name) for name, spec in COMBINATIONS.items()})


def model_class(name: str) -> type[AbstractBRDF]:
    """The registered class for ``name``; a clear ``ValueError`` for unknown names."""
    key = name.strip().lower().replace("_", "-")
    if key in MODELS:
        return MODELS[key]
    if key.endswith(OFFSET_SUFFIX):  # any model plus a stray-light background
        return with_offset(model_class(key[: -len(OFFSET_SUFFIX)]))
    if "+" in key or ":" in key or key in TERM_KINDS:
        return compose(key)  # a composition of building blocks (ValueError when malformed)
    raise ValueError(
        f"unknown model '{name}'{suggest(key, list(MODELS) + list(TERM_KINDS))}; known "
        f"models: {', '.join(MODELS)}; or compose terms with '+' (e.g. 'lambert+ggx+ggx'), "
        f"from: {', '.join(TERM_KINDS)}"
    )


def check_names(cls: type[AbstractBRDF], names, what: str | None = None) -> None:
    """Raise ``ValueError`` for the first of ``names`` that is not a parameter of ``cls``
    (with the closest name and the list of its parameters)."""
    known = [p.name for p in cls.PARAMS]
    for k in names:
        if k not in known:
            where = f"{what}: " if what else ""
            raise ValueError(
                f"{where}model '{cls.NAME}' has no parameter '{k}'{suggest(str(k), known)}; "
                f"its parameters are: {', '.join(known)}"
            )


def channel_value(p: Param, value, n_channels: int = 1, model: str = ""):
    """``value`` of parameter ``p`` checked (range, shape) and shaped for an
    ``n_channels``-channel fit: a float, or for a per-channel parameter with
    ``n_channels`` > 1 an (n_channels,) array (a scalar broadcast to every channel)."""
    if type(value) is float and not (p.per_channel and n_channels > 1):  # plain, as given
        p.check(value, model)
        return value
    v = np.asarray(value, dtype=float)
    p.check(v, model)
    where = f" of model '{model}'" if model else ""
    if p.per_channel and n_channels > 1:
        if v.ndim == 1 and v.shape[0] != n_channels:
            raise ValueError(
                f"parameter '{p.name}'{where} has {v.shape[0]} values, but the measurement has "
                f"{n_channels} channels"
            )
        return np.broadcast_to(v, (n_channels,)).copy()
    if v.ndim == 1:
        if v.shape[0] != 1:
            raise ValueError(
                f"parameter '{p.name}'{where} has {v.shape[0]} values, but the measurement "
                "has 1 channel (give one value, or fit per_channel)"
            )
        v = v[0]
    return float(v)


def check_params(cls: type[AbstractBRDF], values: Mapping, n_channels: int | None = None,
                 what: str | None = None) -> dict:
    """The one validation path of parameter values given for model class ``cls`` (by
    :func:`make_model`, the fit functions and the command line): names known (else the
    closest one is suggested), values inside their declared ranges, per-channel values one
    per channel. Returns the checked values; with ``n_channels`` they are shaped for a fit
    of that many channels (:func:`channel_value`)."""
    check_names(cls, values, what)
    params = {p.name: p for p in cls.PARAMS}
    if n_channels is None:
        for k, v in values.items():
            params[k].check(v, cls.NAME)
        return dict(values)
    return {k: channel_value(params[k], v, n_channels, cls.NAME) for k, v in values.items()}


def make_model(name: str, **params) -> AbstractBRDF:
    """Build a registered model, e.g. ``make_model("cook-torrance", kd=0.3, ks=0.5, m=0.2)``.

    Parameters not given take their declared defaults (see ``brdffit models``). Unknown
    names and out-of-range values raise ``ValueError`` naming the parameter and its range
    (:func:`check_params`).
    """
    cls = model_class(name)
    values = {p.name: p.default for p in cls.PARAMS} | check_params(cls, params)
    return cls(**values)
