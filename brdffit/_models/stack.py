"""Independent per-channel models evaluated side by side, and models rebuilt from stored
parameters (:meth:`brdffit.FitResult.from_json`)."""

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from .._geometry import Geometry, geometry
from .registry import make_model


class ChannelStack(eqx.Module):
    """Independent single-channel fits of one model family, evaluated side by side.

    ``ChannelStack(models)(wi, wo)`` has a trailing channel axis: f[..., c] = models[c](wi, wo).
    This is what ``fit(..., per_channel=True)`` returns as its model.
    """

    models: tuple

    @property
    def NAME(self) -> str:
        return self.models[0].NAME

    @property
    def n_channels(self) -> int:
        return len(self.models)

    def evaluate(self, g: Geometry) -> Array:
        return jnp.stack([m.evaluate(g) for m in self.models], axis=-1)

    def __call__(self, wi, wo) -> Array:
        return self.evaluate(geometry(wi, wo))

    def params(self) -> dict[str, np.ndarray]:
        per = [m.params() for m in self.models]
        return {k: np.array([float(q[k]) for q in per]) for k in per[0]}


def rebuild_model(name: str, params: dict, n_channels: int, per_channel: bool = False):
    """The model of a stored fit result (``FitResult.from_json``)."""
    if per_channel:
        return ChannelStack(tuple(
            make_model(name, **{k: float(np.asarray(v)[c]) for k, v in params.items()})
            for c in range(n_channels)
        ))
    return make_model(name, **params)


class ScaledBRDF(eqx.Module):
    """A BRDF times a per-channel factor: the *signal* model of a measurement in arbitrary
    units, s · f_r(ωi, ωo) (:attr:`brdffit.FitResult.signal_model`)."""

    brdf: eqx.Module
    scale: Array

    @property
    def NAME(self) -> str:
        return self.brdf.NAME

    def evaluate(self, g: Geometry) -> Array:
        return self.scale * self.brdf.evaluate(g)

    def __call__(self, wi, wo) -> Array:
        return self.evaluate(geometry(wi, wo))
