"""An additive background term for any model: stray light, fitted per channel.

A detector that sees a constant stray signal s besides the reflected light records
s + E f_r cos θi for an irradiance E; an instrument that divides the signal by E cos θi
(as every gonioreflectometer does to report a BRDF) then reports

    f_meas = f_r(ωi, ωo) + b / cos θi,      b = s/E ≥ 0 (1/sr)

— the simulator's ``stray_light`` (brdffit._simulate, docs/physics.md "Gonioreflectometer").
:func:`with_offset` adds this term to a model class: the model ``NAME+offset`` has the
base model's parameters and ``b`` (per channel, an amplitude: it enters linearly, so the
fit's start grid solves for it exactly and the fit reports it with its standard error).
The term is not reciprocal (b/cos θi ≠ b/cos θo), which is what lets it absorb a stray-light
break of reciprocity; b is not degenerate with a Lambertian kd/π (a constant).

| parameter | unit | range | meaning |
|---|---|---|---|
| b | 1/sr | [0, 1] | background (stray light) per unit cos θi, per channel |
"""

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array

from .._constraints import Param
from .._geometry import Geometry
from .base import AbstractBRDF, above_horizon, as_param, clamp_cos

OFFSET_SUFFIX = "+offset"
B = Param(name="b", unit="1/sr", lower=0.0, upper=1.0, per_channel=True, default=1e-4,
          description="additive background (stray light) b in f_meas = f_r + b/cos θi")

_CLASSES: dict[type, type] = {}


def _evaluate(self, g: Geometry) -> Array:
    """f_r of the base model plus b / cos θi (0 below the horizon)."""
    base = self.BASE(**{p.name: getattr(self, p.name) for p in self.BASE.PARAMS})
    f = base.evaluate(g)
    mask = above_horizon(g)
    bg = 1.0 / clamp_cos(g.cos_theta_i)  # grazing: cos θi → 0
    if self.channelled:
        f = f if base.channelled else f[..., None]
        bg, mask = bg[..., None], mask[..., None]
    return f + jnp.where(mask, self.b * bg, 0.0)


def with_offset(cls: type[AbstractBRDF]) -> type[AbstractBRDF]:
    """The class of model ``cls`` plus the background term b / cos θi (module docstring),
    named ``cls.NAME + "+offset"`` (one class per base class)."""
    if not (isinstance(cls, type) and issubclass(cls, AbstractBRDF)):
        raise ValueError(f"with_offset needs a model class, got {cls!r}")
    if getattr(cls, "BASE", None) is not None:
        raise ValueError(f"model '{cls.NAME}' already has an offset term")
    if any(p.name == B.name for p in cls.PARAMS):
        raise ValueError(f"model '{cls.NAME}' has a parameter 'b' already; it cannot take an "
                         "offset term")
    if cls in _CLASSES:
        return _CLASSES[cls]
    params = (*cls.PARAMS, B)
    namespace = {p.name: eqx.field(converter=as_param) for p in params}
    namespace.update(
        __annotations__={p.name: Array for p in params}, __module__=__name__,
        __doc__=f"{cls.NAME} plus a stray-light background: f_r + b / cos θi "
                f"(brdffit._models.offset).",
        NAME=cls.NAME + OFFSET_SUFFIX, PARAMS=params, BASE=cls,
        REFERENCE=f"{cls.REFERENCE}; background b / cos θi (stray light)",
        RECIPROCAL=False, evaluate=_evaluate,
    )
    new = type(f"OffsetBRDF[{cls.NAME}]", (AbstractBRDF,), namespace)
    _CLASSES[cls] = new
    return new
