"""A fit problem's static description and its flat parameter vector (used by every module
of the package).

The free parameters of a model form one flat vector: each slot (kd, ks, m, η, …) holds one
value, or one per channel for the per-channel amplitudes; ``u`` is the unconstrained
vector the solver moves, ``x`` the physical one (each x_i = Param.to_physical(u_i)).
"""

import dataclasses
from collections.abc import Sequence
from typing import NamedTuple

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array

from .._constraints import Param
from .._geometry import Geometry
from .._losses import Loss
from .._models import AbstractBRDF


# --- the static description of a problem -------------------------------------------------
@dataclasses.dataclass(frozen=True)
class _Slot:
    """One free parameter's place in the flat vector."""

    name: str
    param: Param
    start: int
    size: int  # 1, or C for a per-channel parameter of a C-channel fit
    channelled: bool  # the model field is a (C,) array
    amplitude: bool  # enters the model linearly (per-channel parameters: kd, ks)


@dataclasses.dataclass(frozen=True)
class _Config:
    """Everything static about a fit: one compile per distinct config and data shape."""

    cls: type
    slots: tuple[_Slot, ...]
    n_channels: int
    loss: str
    solver: str
    rtol: float
    atol: float
    max_steps: int
    n_sub: int  # size of the start-finding subsample (== n_total: use all)
    n_total: int
    n_grid_starts: int  # solver starts taken from the grid (0: no grid)
    shared_geometry: bool = False  # fit_many: one geometry for the whole batch
    # a single fit's program also forms the robust covariances' sums in this many cluster
    # segments (0: it does not; robust.robust_layout), with the per-cluster A_g or not
    robust_segments: int = 0
    robust_per_cluster: bool = False
    # starts on all data (n_sub == n_total): the start grid ranks its points on this many
    # rows (0: all), held by the subsample-rows leaf (start._grid_rows)
    n_grid_rows: int = 0

    @property
    def n_free(self) -> int:
        return sum(s.size for s in self.slots)


class _Data(NamedTuple):
    """Arrays of one measurement (host numpy arrays, which the compiled program's call
    transfers, or device arrays); every leaf has the sample axis first."""

    g: Geometry
    y: Array  # (N, C) measured values (1 where not fitted)
    sigma: Array  # (N, C) σ (1 where unknown)
    cos_i: Array  # (N,) cos θi (for the cosine-weighted losses)
    weight: Array  # (N, C) sample weights
    mask: Array  # (N, C) bool: fitted


# --- building models from the flat vector -------------------------------------------------
def _set(model: AbstractBRDF, names: Sequence[str], values: Sequence[Array]) -> AbstractBRDF:
    if not names:
        return model
    return eqx.tree_at(lambda m: tuple(getattr(m, n) for n in names), model, tuple(values))


def _slot_value(slot: _Slot, x: Array) -> Array:
    return x if slot.channelled else x[0]


def _model_from_u(cfg: _Config, base: AbstractBRDF, u: Array) -> AbstractBRDF:
    vals = [
        _slot_value(s, s.param.to_physical(u[s.start : s.start + s.size])) for s in cfg.slots
    ]
    return _set(base, [s.name for s in cfg.slots], vals)


def _model_from_x(cfg: _Config, base: AbstractBRDF, x: Array) -> AbstractBRDF:
    vals = [_slot_value(s, x[s.start : s.start + s.size]) for s in cfg.slots]
    return _set(base, [s.name for s in cfg.slots], vals)


def _u_to_x(cfg: _Config, u: Array) -> Array:
    if not cfg.slots:
        return u
    return jnp.concatenate(
        [s.param.to_physical(u[s.start : s.start + s.size]) for s in cfg.slots]
    )


def _values_at(model: AbstractBRDF, g: Geometry, shape: tuple[int, int]) -> Array:
    """The model's values at the direction pairs ``g``, broadcast to ``shape`` (N, C)."""
    f = model.evaluate(g)
    if f.ndim == 1:
        f = f[:, None]
    return jnp.broadcast_to(f, shape)


def _model_values(model: AbstractBRDF, d: _Data) -> Array:
    return _values_at(model, d.g, d.y.shape)


def _residual(loss: Loss, model: AbstractBRDF, d: _Data) -> Array:
    """(N, C) residuals of the loss, 0 where a value is not fitted."""
    f = _model_values(model, d)
    r = loss.residual(f, d.y, d.sigma, d.cos_i[:, None], d.weight)
    return jnp.where(d.mask, r, 0.0)


def _cost(loss: Loss, model: AbstractBRDF, d: _Data) -> Array:
    r = _residual(loss, model, d)
    return 0.5 * jnp.sum(r * r)
