"""A fit problem from a measurement and a model: the one boundary where fit options are
validated, the free parameters laid out, the starts chosen and the host buffers built."""

import dataclasses
import inspect
from collections.abc import Mapping, Sequence
from typing import Any

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from .._host import aligned, aligned_copy, aligned_ones, aligned_where
from .._losses import Loss, floor_of, get_loss
from .._measurement import Measurement
from .._models import AbstractBRDF, channel_value, check_names, model_class, suggest
from .._result import FitResult
from .defaults import (
    ATOL,
    BASE_MODELS_KEPT,
    BUCKET_GROWTH,
    BUCKET_MAX,
    BUCKET_MIN,
    DEFER_GEOMETRY_N,
    MAX_STEPS,
    N_STARTS,
    RTOL,
    SOLVERS,
    SUBSAMPLE,
)
from .fields import _geometry_fields, _geometry_jit, _with_geometry
from .lru import LRU
from .normal import _NormalEquations
from .problem import (
    _Config,
    _cost,
    _Data,
    _model_from_u,
    _model_from_x,
    _residual,
    _Slot,
)
from .start import (
    _grid_row_count,
    _grid_rows,
    _start_grid,
    _start_subsample_size,
    _subsample_rows,
)


@dataclasses.dataclass
class Problem:
    """A prepared fit: its static configuration ``cfg``, the base model (fixed and initial
    values), the data as the programs read them, the starts, and what the results need.

    The methods evaluate the problem at an unconstrained parameter vector u (P,), as the
    solver sees it (``cfg.slots`` say which entries of u belong to which parameter)."""

    cfg: _Config
    base: AbstractBRDF
    data: _Data
    mask: np.ndarray  # (N, C) numpy copy of the fitted values
    y: np.ndarray
    sigma: np.ndarray | None
    grid_u: Any
    extra_u: Any
    fixed: dict[str, Any]
    channels: tuple[str, ...]
    labels: list[str]
    loss: Loss
    n_starts: int
    cos_i: np.ndarray  # (N,) numpy cos θi, cos θo (diagnostics)
    cos_o: np.ndarray
    n_orig: int  # samples before padding (pad_to)
    wi: Any = None  # (N, 3) directions when the geometry is deferred (data.g None)
    wo: Any = None
    sub_rows: Any = None  # (n_sub,) rows of the start-finding subsample (None: all rows)
    base_params: dict | None = None  # base.params(), from the host values (_base_model)
    directions: tuple | None = None  # (ωi, ωo) (N, 3) as host arrays (the residual checks)
    labels_robust: Any = None  # (N,) int32 clusters when the program forms the robust sums

    def model(self, u) -> AbstractBRDF:
        """The model at unconstrained parameters ``u``."""
        return _model_from_u(self.cfg, self.base, jnp.asarray(u))

    def residuals(self, u) -> Array:
        """The residual vector (N·C,) at ``u`` (masked values: 0)."""
        return _residual(self.loss, self.model(u), self._data()).reshape(-1)

    def residuals_at_x(self, x) -> Array:
        """The residual vector (N·C,) at physical free parameters ``x`` (P,)."""
        model = _model_from_x(self.cfg, self.base, jnp.asarray(x))
        return _residual(self.loss, model, self._data()).reshape(-1)

    def cost(self, u) -> Array:
        """½ Σ r² at ``u``."""
        return _cost(self.loss, self.model(u), self._data())

    def normal_equations(self, u) -> tuple[Array, Array, Array]:
        """(JᵀJ, Jᵀr, rᵀr) at ``u``, J = ∂r/∂u, as the LM solver forms them."""
        return _NormalEquations(self.cfg, self.base, self._data())(jnp.asarray(u),
                                                                   with_cost=True)

    def _data(self) -> _Data:
        return _with_geometry(self.data, self.wi, self.wo)


# Base models by (class, parameter values): fits with the same fixed and initial values (the
# defaults, most often) share one instead of building it again. bench: #base-models
_BASE_MODELS = LRU(BASE_MODELS_KEPT)


def _base_model(cls: type, vals: dict) -> tuple[AbstractBRDF, dict]:
    """(``cls(**vals)``, its ``params()``) for host values ``vals`` (floats, or numpy arrays
    per channel, already checked by :func:`_channel_value`), shared between fits."""
    key = (cls, tuple((k, v) if isinstance(v, float) else (k, v.shape, v.tobytes())
                      for k, v in vals.items()))
    hit = _BASE_MODELS.get(key)
    if hit is None:
        base = cls(**vals)
        hit = _BASE_MODELS.put(key, (base, base.params()))
    return hit


def _as_model_instance(model) -> tuple[type, AbstractBRDF | None]:
    if isinstance(model, str):
        return model_class(model), None
    if isinstance(model, AbstractBRDF):
        return type(model), model
    if isinstance(model, type) and issubclass(model, AbstractBRDF):
        return model, None
    raise ValueError(
        f"model must be a registry name (e.g. 'cook-torrance') or a model instance, got "
        f"{type(model).__name__}"
    )


def _param_dict(cls: type, values, what: str) -> dict[str, Any]:
    """Parameter values given as a model, FitResult or mapping → dict (checked names)."""
    if values is None:
        return {}
    if isinstance(values, AbstractBRDF):
        if not isinstance(values, cls):
            raise ValueError(f"{what} is a '{values.NAME}' model, but the fit is of '{cls.NAME}'")
        return values.params()
    if isinstance(values, FitResult):
        return dict(values.params)
    if not isinstance(values, Mapping):
        raise ValueError(f"{what} must be a dict of parameter values or a model instance")
    check_names(cls, values, what)
    return dict(values)


def bucket_rows(n: int) -> int:
    """The size bucket of a measurement of ``n`` samples: BUCKET_MIN · BUCKET_GROWTH^k, the
    smallest that holds n, for n up to BUCKET_MAX (then BUCKET_MAX; larger data keep their
    size). A fit pads its data with masked rows to the bucket, so that one compiled program
    serves every size in it: the padding costs at most one block of the normal equations per
    solver step (:func:`.normal._normal_equations` skips the rest), a pass or two over it
    where the program touches all rows once (start grid, residuals), and changes no
    result. Buckets of ×16 (256, 4 096, 65 536, 131 072) put the shared real files' one-
    channel fits into two programs (benchmarks/README.md, "Spectral fits and real files")."""
    if n > BUCKET_MAX:
        return n
    b = BUCKET_MIN
    while b < n:
        b *= BUCKET_GROWTH
    return min(b, BUCKET_MAX)


def _pad(m: Measurement, n: int) -> Measurement:
    """``m`` extended to ``n`` samples by masked-out rows (normal incidence, never fitted)."""
    k = n - m.n_samples
    z = np.tile([0.0, 0.0, 1.0], (k, 1))
    ones = np.ones((k, m.n_channels))
    return Measurement(
        wi=np.vstack([m.wi, z]), wo=np.vstack([m.wo, z]),
        values=np.vstack([np.where(m.mask, m.values, 0.0), ones]),
        sigma=None if m.sigma is None else np.vstack([np.where(m.mask, m.sigma, 1.0), ones]),
        channels=m.channels, mask=np.vstack([m.mask, np.zeros((k, m.n_channels), bool)]),
        metadata=m.metadata,
    )

def sample_weights(weights, metadata: Mapping, loss: Loss, n: int, n_orig: int, shape,
                   mask: np.ndarray) -> np.ndarray:
    """The per-value weights (N, C) of one measurement: ``weights`` given as (N,) or (N, C)
    (rows beyond ``n_orig``, padding, get 1); for the ``ngan`` loss without weights, the
    measurement's ``solid_angle`` metadata; else ones (shared and read-only)."""
    if weights is None and loss.name == "ngan" and "solid_angle" in metadata:
        weights = metadata["solid_angle"]
    if weights is None:
        return aligned_ones(shape)
    w = np.asarray(weights, dtype=float)
    w = w[:, None] if w.ndim == 1 else w
    if w.ndim == 2 and w.shape[0] == n_orig < n:
        w = np.concatenate([w, np.ones((n - n_orig,) + w.shape[1:])])
    if w.ndim != 2 or w.shape[0] != n or w.shape[1] not in (1, shape[1]):
        raise ValueError(f"weights must have shape ({n_orig},) or ({n_orig}, {shape[1]}) (one "
                         f"row per sample), got {np.shape(weights)}")
    w = aligned_copy(np.broadcast_to(w, shape))
    if np.any(~np.isfinite(w[mask])) or np.any(w[mask] < 0):
        raise ValueError("weights must be finite and ≥ 0")
    return w


def prepare(
    measurement: Measurement, model="cook-torrance", *, loss=None, fixed=None, init=None,
    starts=None, max_theta=None, weights=None, solver="lm", rtol=RTOL, atol=ATOL,
    max_steps=MAX_STEPS, subsample=SUBSAMPLE, pad_to=None, defer_geometry=False,
) -> Problem:
    """The fit problem of ``measurement`` and ``model`` with :func:`~brdffit.fit`'s options:
    every option validated here (the same messages for every caller), the free parameters
    laid out as slots of a flat vector, the starts chosen, the data as host buffers.

    ``defer_geometry``: leave the geometry to the fit program (``data.g`` None; None: for up
    to ``DEFER_GEOMETRY_N`` samples). With the default False the problem carries its geometry,
    as the methods of :class:`Problem` and :func:`~.seam.solve` need.
    """
    if not isinstance(measurement, Measurement):
        raise ValueError(
            f"fit needs a brdffit.Measurement, got {type(measurement).__name__} "
            "(read one with brdffit.read_measurement or build one with brdffit.Measurement)"
        )
    cls, instance = _as_model_instance(model)
    solver = str(solver).strip().lower().replace("_", "-")
    if solver not in SOLVERS:
        raise ValueError(
            f"unknown solver '{solver}'{suggest(solver, SOLVERS)}; known: {', '.join(SOLVERS)}"
        )
    if max_theta is not None:
        measurement = measurement.mask_max_theta(float(max_theta))
    loss_obj = get_loss(loss, measurement.sigma is not None)
    n_orig = measurement.n_samples
    if pad_to is not None and int(pad_to) > n_orig:
        measurement = _pad(measurement, int(pad_to))
    c = measurement.n_channels
    n = measurement.n_samples
    mask = aligned_copy(measurement.mask)  # the fit's own (aligned: see _host)
    y = measurement.values
    if loss_obj.positive_data:
        mask &= y > 0
    w = sample_weights(weights, measurement.metadata, loss_obj, n, n_orig, y.shape, mask)
    fixed_d = _param_dict(cls, fixed, "fixed")
    init_d = _param_dict(cls, init if init is not None else instance, "init")
    free = [p for p in cls.PARAMS if p.name not in fixed_d]
    slots, labels, k = [], [], 0
    for p in free:
        channelled = p.per_channel and c > 1
        size = c if channelled else 1
        slots.append(_Slot(p.name, p, k, size, channelled, p.per_channel))
        labels += [f"{p.name}[{ch}]" for ch in measurement.channels] if channelled else [p.name]
        k += size
    n_valid = int(np.count_nonzero(mask))
    if n_valid <= k:
        raise ValueError(
            f"too few values to fit: {n_valid} valid values for {k} free parameters of "
            f"'{cls.NAME}'" + (f" (max_theta={max_theta}° masks samples)" if max_theta else "")
        )
    # The base model: fixed values, else the init's, else defaults.
    vals = {}
    for p in cls.PARAMS:
        v = fixed_d.get(p.name, init_d.get(p.name, p.default))
        vals[p.name] = channel_value(p, v, c, cls.NAME)
    base, base_params = _base_model(cls, vals)
    # Starts: explicit ones (init, a list of starts) and/or the best points of the grid.
    extra = []
    if init is not None or instance is not None:
        extra.append(init_d)
    # a model may ask for more starts (layered models' flakes: brdffit._models.compose)
    n_grid = (getattr(cls, "N_STARTS", None) or N_STARTS) if not extra else 0
    if starts is not None:
        if isinstance(starts, (int, np.integer)) and not isinstance(starts, bool):
            if starts < 1:
                raise ValueError(f"starts must be ≥ 1, got {starts}")
            n_grid = int(starts) - len(extra)
        elif isinstance(starts, Sequence):
            extra += [_param_dict(cls, s, f"starts[{i}]") for i, s in enumerate(starts)]
            n_grid = 0
        else:
            raise ValueError("starts must be a number of starts or a list of parameter dicts")
    extra_u = None
    if extra:
        rows = []
        for e in extra:
            row = []
            for s in slots:
                v = channel_value(s.param, e.get(s.name, vals[s.name]), c, cls.NAME)
                row.append(np.asarray(s.param.to_unconstrained(np.atleast_1d(v)), dtype=float))
            rows.append(np.concatenate(row) if row else np.zeros(0))
        extra_u = np.stack(rows)
    grid_u = None
    if n_grid > 0:
        grid_u = _start_grid(cls, tuple(s.name for s in slots if not s.amplitude))
        n_grid = min(n_grid, len(grid_u))
    n_sub = _start_subsample_size(n, int(subsample))
    n_grid_rows = _grid_row_count(n, c) if n_sub >= n and n_grid > 0 else 0
    cfg = _Config(
        cls=cls, slots=tuple(slots), n_channels=c, loss=loss_obj.name, solver=solver,
        rtol=float(rtol), atol=float(atol), max_steps=int(max_steps), n_sub=n_sub,
        n_total=n, n_grid_starts=max(n_grid, 0), n_grid_rows=n_grid_rows,
    )
    sigma = measurement.sigma
    all_valid = n_valid == mask.size  # the common case: no copies with 1.0 filled in
    rows = aligned(_subsample_rows(mask, n_sub, all_valid)) if n_sub < n else (
        aligned(_grid_rows(mask, n_grid_rows)) if n_grid_rows else None)
    cos_i = aligned_copy(measurement.wi[:, 2])  # a copy (a column of wi), made once
    # Host (numpy) arrays, aligned so that the compiled programs read them in place (no
    # copy per call, see _host); no jax.device_put, which costs more per fit than the call
    # saves (benchmarks/README.md, "Fit engine measurements").
    wi, wo, y_d, sigma_d, cos_i_d, w_d, mask_d, rows_d = (
        aligned(measurement.wi), aligned(measurement.wo),
        aligned(y) if all_valid else aligned_where(mask, y, 1.0),
        aligned(np.broadcast_to(floor_of(y, mask, loss_obj, measurement.wi, measurement.wo),
                                   y.shape)) if loss_obj.floored
        else aligned_ones(y.shape) if sigma is None
        else aligned(sigma) if all_valid else aligned_where(mask, sigma, 1.0),
        cos_i, w, mask, rows)
    # Deferred: the fit program computes it (one compiled program less; small data only).
    if defer_geometry is None:
        defer_geometry = n <= DEFER_GEOMETRY_N
    g = None if defer_geometry else _geometry_jit(wi, wo, fields=_geometry_fields(base))
    data = _Data(g=g, y=y_d, sigma=sigma_d, cos_i=cos_i_d, weight=w_d, mask=mask_d)
    return Problem(
        cfg=cfg, base=base, data=data, mask=mask, y=y, sigma=sigma, grid_u=grid_u,
        extra_u=extra_u, fixed={k: vals[k] for k in fixed_d}, channels=measurement.channels,
        base_params=base_params,
        labels=labels, loss=loss_obj, n_starts=len(extra) + max(n_grid, 0),
        cos_i=cos_i, cos_o=np.ascontiguousarray(measurement.wo[:, 2]), n_orig=n_orig,
        wi=wi if defer_geometry else None, wo=wo if defer_geometry else None,
        sub_rows=rows_d, directions=(wi, wo),
    )


# The keyword options of fit (and of fit_many, which applies them to every item).
FIT_OPTIONS = frozenset(inspect.signature(prepare).parameters) - {
    "measurement", "model", "defer_geometry"} | {"per_channel"}
