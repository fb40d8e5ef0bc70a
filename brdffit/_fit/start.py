"""Starting points of a fit without a guess: a grid over the shape parameters, each point's
best amplitudes from a small linear least-squares problem (they enter the model linearly),
on a strided subsample of the data. See the package docstring (``brdffit/_fit/__init__.py``),
item 3.
"""

import dataclasses
import itertools
import math

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from .._constraints import Param
from .._geometry import Geometry
from .._losses import LOSSES
from .._models import AbstractBRDF
from .._models.base import AbstractLobeBRDF, above_horizon
from .defaults import (
    AMP_FLOOR,
    AMP_MARGIN,
    GRID_POINTS,
    GRID_RIDGE,
    GRID_ROWS_MIN,
    GRID_VALUES,
    START_FRACTION,
    START_SUBSAMPLE_MIN,
    UNBOUNDED_DECADES,
)
from .linalg import spd_solve
from .normal import _slot_tangents
from .problem import _Config, _Data, _set, _slot_value


# --- starting points -----------------------------------------------------------------------
def _grid_columns(cfg: _Config, base: AbstractBRDF, g: Geometry, grid_u: Array, shape):
    """Model values at every grid point of the shape parameters, split by amplitude.

    Every amplitude (kd, ks) enters the model linearly, so at grid point k
    f = f0[k] + Σ_j a_j · B[k, j] exactly, with f0 the model at zero amplitudes and B[k, j]
    the change from amplitude j = 1. Depends on the geometry only (not on the measured
    values), so a batch sharing one geometry computes it once. Returns f0 (G, C, N) and
    B (G, C, A, N): samples on the last axis, where XLA's reductions over them are fast
    (benchmarks/README.md, "Fit engine measurements").
    """
    amp = [s for s in cfg.slots if s.amplitude]
    shp = [s for s in cfg.slots if not s.amplitude]
    zeros = [_slot_value(s, jnp.zeros(s.size)) for s in amp]
    cfg_amp = dataclasses.replace(cfg, slots=tuple(amp))

    def one(us):
        shape_vals = [
            _slot_value(s, s.param.to_physical(jnp.full((s.size,), us[i])))
            for i, s in enumerate(shp)
        ]
        m0 = _set(_set(base, [s.name for s in shp], shape_vals), [s.name for s in amp], zeros)
        # Linear in the amplitudes: column j is ∂f/∂a_j (at zero amplitudes, exactly), from
        # the fit's slot tangents — closed form for a lobe model (the lobe evaluated once per
        # point, not one model evaluation per column), else forward mode
        # (benchmarks/README.md, "Fit engine measurements").
        f0, cols = _slot_tangents(cfg_amp, m0, g, shape)
        f0 = f0.T  # (C, N)
        B = (jnp.stack(cols, axis=0).transpose(2, 0, 1) if cols
             else jnp.zeros((shape[1], 0, shape[0]), f0.dtype))
        return f0, B

    return jax.vmap(one)(grid_u)


def _exact_quadratic(cfg: _Config) -> bool:
    """Whether the start grid's linear problem is the loss itself (see _grid_starts)."""
    amp = [s for s in cfg.slots if s.amplitude]
    return LOSSES[cfg.loss].affine and (cfg.n_channels == 1 or all(s.channelled for s in amp))


def _grid_weights(cfg: _Config, d: _Data) -> Array:
    """Local weight of each value (C, N): |∂r/∂f_model| at f_model = f_meas (1/σ for chi2,
    1/f for relative/log, cos θi for ngan, …), so the linear problem approximates the loss;
    0 where a value is not fitted."""
    loss = LOSSES[cfg.loss]
    _, wl = jax.jvp(lambda f: loss.residual(f, d.y, d.sigma, d.cos_i[:, None], d.weight),
                    (d.y,), (jnp.ones_like(d.y),))
    return jnp.where(d.mask & jnp.isfinite(wl), jnp.abs(wl), 0.0).T


def _grid_starts(cfg: _Config, base: AbstractBRDF, d: _Data, grid_u: Array, columns=None):
    """For every grid point of the shape parameters: best amplitudes → (u (G, P), cost (G,)).

    At each point the amplitudes a minimise the weighted linear problem
    ½ Σ w_n² (f0_n + Σ_j a_j B_jn − y_n)², w the loss's local slope |∂r/∂f| at f = y, over
    every active set (amplitudes held at their lower bound or free), clipped to their range.
    For a loss affine in f (relative, absolute, chi2, ngan: r = w (f − y) exactly) this *is*
    the cost, so its value comes from the same normal equations,
    ½ (aᵀMa − 2vᵀa + tᵀt); for the others the residual is evaluated at every point.
    ``columns``: :func:`_grid_columns` of ``d``'s geometry, when already computed.
    """
    loss = LOSSES[cfg.loss]
    if columns is None:
        fast = _separable_grid_starts(cfg, base, d, grid_u)
        if fast is not None:
            return fast
        columns = _grid_columns(cfg, base, d.g, grid_u, d.y.shape)
    wl = _grid_weights(cfg, d)  # (C, N)
    y = d.y.T
    exact = _exact_quadratic(cfg)

    def res_cost(f):  # f (C, N): the loss's cost, exactly
        r = jnp.where(d.mask, loss.residual(f.T, d.y, d.sigma, d.cos_i[:, None], d.weight),
                      0.0)
        return 0.5 * jnp.sum(r * r)

    def one(us, f0, B0):  # f0 (C, N), B0 (C, A, N)
        t = wl * (y - f0)  # (C, N)
        B = B0 * wl[:, None]  # (C, A, N)
        M = jnp.sum(B[:, :, None] * B[:, None, :], axis=-1)  # (C, A, A)
        v = jnp.sum(B * t[:, None], axis=-1)  # (C, A)
        return _grid_amplitudes(cfg, us, M, v, jnp.sum(t * t),
                                None if exact else (lambda x: res_cost(f0 + jnp.einsum(
                                    "ca,can->cn", x, B0))))

    return jax.vmap(one)(grid_u, *columns)


def _product_grid(axes: list[np.ndarray]) -> np.ndarray:
    """The start grid (G, S): every combination of the shape parameters' axis values, the
    last parameter varying fastest (:func:`_product_axes` inverts it)."""
    if not axes:
        return np.zeros((1, 0))  # amplitudes only: the linear start is the whole grid
    return np.array(list(itertools.product(*axes)), dtype=float)


def _product_axes(grid_u: Array) -> list[Array] | None:
    """The axes of a :func:`_product_grid` (equal length k per parameter), or None when
    ``grid_u``'s shape is not k^S rows."""
    n, dims = grid_u.shape
    if dims == 0:
        return []
    k = round(n ** (1.0 / dims))
    if k**dims != n:
        return None
    return [grid_u[:: k ** (dims - 1 - j), j][:k] for j in range(dims)]


def _separable_grid_starts(cfg: _Config, base: AbstractBRDF, d: _Data, grid_u: Array):
    """:func:`_grid_starts` for a lobe model whose lobe factorises by shape parameter
    (:meth:`AbstractLobeBRDF.lobe_factors`), on a product grid, for a loss where the linear
    problem is exact: (u (G, P), cost (G,)), or None where that does not apply.

    With K = 1/π (kd's column) and L_g = L0 Π_p φ_p(x_p,g) (ks's column) above the horizon,
    W = w² and y per channel, the grid's normal equations need
    Σ W K², Σ W K y, Σ W y² (one value) and, per grid point,
    Σ W K L_g, Σ W y L_g, Σ W L_g²; since L_g² = L0² Π φ_p², each of these is a contraction
    of the φ_p tables (k values each) — matrix products, instead of evaluating the lobe at
    every grid point and reducing over the samples there. Fixed amplitudes (α, β at the
    model's values) enter as f0 = αK + βL_g. The starts and costs are those of
    :func:`_grid_starts` to rounding, in much less time (benchmarks/README.md, "Fit engine
    measurements").
    """
    if not (isinstance(base, AbstractLobeBRDF) and _exact_quadratic(cfg)):
        return None
    amp = [s for s in cfg.slots if s.amplitude]
    shp = [s for s in cfg.slots if not s.amplitude]
    names = [s.name for s in amp]
    # One shape parameter: its table is the lobe at every grid point, as in the generic
    # path, which is as fast or faster (benchmarks/README.md, "Fit engine measurements").
    if len(shp) < 2 or not set(names) <= {"kd", "ks"} or any(s.size != 1 for s in shp):
        return None
    factors = base.lobe_factors(d.g)
    axes = _product_axes(grid_u)
    if factors is None or axes is None or not {s.name for s in shp} <= set(factors[1]):
        return None
    L0, phi = factors
    # Below the horizon the lobe is 0 by definition, its factors need not be finite there.
    mask = above_horizon(d.g)
    lobe0 = L0  # (N,): L0 and the fixed shape parameters' factors
    for name, fn in phi.items():
        if name not in {s.name for s in shp}:
            lobe0 = lobe0 * fn(getattr(base, name))
    lobe0 = jnp.where(mask, lobe0, 0.0)
    tables = [  # (k, N) per shape slot, in the grid's column order
        jnp.where(mask, jax.vmap(lambda u, s=s, fn=phi[s.name]: fn(s.param.to_physical(u)))(ax),
                  0.0)
        for s, ax in zip(shp, axes, strict=True)
    ]
    K = jnp.where(mask, 1.0 / jnp.pi, 0.0)
    wl = _grid_weights(cfg, d)  # (C, N)
    W, y = wl * wl, d.y.T
    c = cfg.n_channels

    def over_grid(rows, power):  # Σ_n rows_n (lobe0 Π φ)^power → (R, G)
        # Outer products over all tables but the last, then one matrix product with it.
        acc = rows * lobe0**power  # (R, N)
        for t in tables[:-1]:
            acc = (acc[:, None, :] * (t**power)[None]).reshape(-1, acc.shape[-1])
        return (acc @ (tables[-1] ** power).T).reshape(rows.shape[0], -1)

    s_kk, s_ky, s_yy = jnp.sum(W * K * K, 1), jnp.sum(W * K * y, 1), jnp.sum(W * y * y, 1)
    s_kl, s_ly = jnp.split(over_grid(jnp.concatenate([W * K, W * y]), 1), 2)  # (C, G)
    s_ll = over_grid(W, 2)
    fixed = {n: jnp.broadcast_to(getattr(base, n), (c,))[:, None]
             for n in ("kd", "ks") if n not in names}
    al, be = fixed.get("kd", 0.0), fixed.get("ks", 0.0)
    s_kk = jnp.broadcast_to(s_kk[:, None], s_kl.shape)
    v = {"kd": s_ky[:, None] - al * s_kk - be * s_kl, "ks": s_ly - al * s_kl - be * s_ll}
    gram = {("kd", "kd"): s_kk, ("kd", "ks"): s_kl, ("ks", "kd"): s_kl, ("ks", "ks"): s_ll}
    n_grid = grid_u.shape[0]
    if names:
        M = jnp.stack([jnp.stack([gram[a, b] for b in names], -1) for a in names], -2)
        v = jnp.stack([v[a] for a in names], -1)  # (C, G, A, A), (C, G, A)
    else:
        M, v = jnp.zeros((c, n_grid, 0, 0)), jnp.zeros((c, n_grid, 0))
    tt = jnp.sum(s_yy[:, None] - 2.0 * al * s_ky[:, None] - 2.0 * be * s_ly + al * al * s_kk
                 + 2.0 * al * be * s_kl + be * be * s_ll, axis=0)  # (G,)
    return jax.vmap(lambda us, M, v, tt: _grid_amplitudes(cfg, us, M, v, tt))(
        grid_u, M.transpose(1, 0, 2, 3), v.transpose(1, 0, 2), tt)


def _grid_features(columns) -> dict:
    """Products of the shared start-grid columns for :func:`_grid_starts_shared` (computed
    once for a batch sharing one geometry)."""
    f0, B0 = columns  # (G, C, N), (G, C, A, N)
    return {"BB": B0[:, :, :, None] * B0[:, :, None, :], "B": B0, "Bf0": B0 * f0[:, :, None],
            "f0": f0, "f0f0": f0 * f0}


def _grid_starts_shared(cfg: _Config, d: _Data, grid_u: Array, feats: dict):
    """:func:`_grid_starts` for one item of a batch sharing one geometry, for a loss where
    the linear problem is exact (:func:`_exact_quadratic`): (u (G, P), cost (G,)).

    The normal equations at every grid point are weighted sums over the samples of products
    of the shared columns (``feats``, :func:`_grid_features`) with the item's weights
    W = w²,

        M = Σ_n B_a B_b W,  v = Σ_n B_a W y − Σ_n B_a f0 W,
        tᵀt = Σ_n W y² − 2 Σ_n f0 W y + Σ_n f0² W,

    matrix-vector products that become matrix products when items are vectorised (fit_many
    maps this over chunks of items), instead of a pass over the samples per point.
    """
    wl = _grid_weights(cfg, d)  # (C, N)
    W = wl * wl
    y = d.y.T
    Wy = W * y
    M = jnp.einsum("gcabn,cn->gcab", feats["BB"], W)
    v = jnp.einsum("gcan,cn->gca", feats["B"], Wy) - jnp.einsum("gcan,cn->gca", feats["Bf0"], W)
    tt = (jnp.sum(Wy * y) - 2.0 * jnp.einsum("gcn,cn->g", feats["f0"], Wy)
          + jnp.einsum("gcn,cn->g", feats["f0f0"], W))
    return jax.vmap(lambda us, M, v, tt: _grid_amplitudes(cfg, us, M, v, tt))(grid_u, M, v, tt)


def _grid_amplitudes(cfg: _Config, us: Array, M: Array, v: Array, tt: Array, cost_of=None):
    """The start at one grid point ``us`` (shape parameters, unconstrained) from its linear
    problem's normal equations M (C, A, A), v (C, A) and tᵀt: (u (P,), cost).

    The amplitudes are the best over every active set, clipped to their range; the cost is
    ½ (aᵀMa − 2vᵀa + tᵀt), or ``cost_of(a)`` (a (C, A) physical amplitudes) where the
    linear problem only approximates the loss."""
    amp = [s for s in cfg.slots if s.amplitude]
    n_amp = len(amp)
    c = cfg.n_channels
    lo = jnp.array([[_amp_lo(s.param)] for s in amp]).reshape(n_amp)
    hi = jnp.array([[_amp_hi(s.param)] for s in amp]).reshape(n_amp)
    # All subsets of amplitudes allowed to move off their lower bound (active sets).
    subsets = jnp.array(list(itertools.product([False, True], repeat=n_amp)), dtype=bool)
    if n_amp:
        ridge = GRID_RIDGE * jnp.trace(M, axis1=1, axis2=2)[:, None, None] + 1e-300
        eye = jnp.eye(n_amp)

        def solve_subset(sub):
            outer = sub[:, None] & sub[None, :]
            Ms = jnp.where(outer, M, 0.0) + eye * (ridge + jnp.where(sub, 0.0, 1.0))
            vs = jnp.where(sub, v, 0.0)
            a = spd_solve(Ms, vs)
            a = jnp.where(jnp.isfinite(a), a, lo)
            a = jnp.clip(jnp.where(sub, a, lo), lo, hi)
            obj = jnp.einsum("ca,cab,cb->c", a, M, a) - 2.0 * jnp.einsum("ca,ca->c", v, a)
            return a, obj

        a_all, obj_all = jax.vmap(solve_subset)(subsets)  # (S, C, A), (S, C)
        best = jnp.argmin(jnp.where(jnp.isfinite(obj_all), obj_all, jnp.inf), axis=0)
        a = a_all[best, jnp.arange(c)]  # (C, A)
        obj = jnp.sum(obj_all[best, jnp.arange(c)])
    else:
        a = jnp.zeros((c, 0), tt.dtype)
        obj = jnp.zeros((), tt.dtype)
    parts = []
    k = 0
    for s in cfg.slots:
        if s.amplitude:
            j = amp.index(s)
            x = a[:, j] if s.channelled else a[:1, j]
            parts.append(s.param.to_unconstrained(x))
        else:
            parts.append(jnp.full((s.size,), us[k]))
            k += 1
    u = jnp.concatenate(parts) if parts else jnp.zeros(0)
    if cost_of is None:
        return u, 0.5 * (obj + tt)
    # The model at the start, exactly (linear in the amplitudes as they enter u).
    xs = []
    for s in amp:
        x = s.param.to_physical(u[s.start : s.start + s.size])
        xs.append(jnp.broadcast_to(x if s.channelled else x[:1], (c,)))
    return u, cost_of(jnp.stack(xs, axis=1) if xs else jnp.zeros((c, 0), u.dtype))


def _amp_lo(p: Param) -> float:
    if p.bounded_above:
        return p.lower + AMP_MARGIN * (p.upper - p.lower)
    return p.lower + AMP_FLOOR


def _amp_hi(p: Param) -> float:
    if p.bounded_above:
        return p.upper - AMP_MARGIN * (p.upper - p.lower)
    return math.inf


def _grid_values(p: Param, k: int) -> np.ndarray:
    """``k`` physical values spanning a shape parameter's range for the start grid."""
    if p.bounded_above:
        return p.spread(k)
    base = max(p.default - p.lower, 1e-3)
    return p.lower + base * np.logspace(*UNBOUNDED_DECADES, k)


def _subsample_rows(mask: np.ndarray, n_sub: int, all_valid: bool = False) -> np.ndarray:
    """Rows of ``n_sub`` fitted samples, evenly strided over the valid ones. Chosen on the
    host from the mask (an in-program ``nonzero`` pass is slow at MERL size;
    benchmarks/README.md, "Fit engine measurements");
    ``all_valid``: every value of ``mask`` is True (the rows are then the positions)."""
    n_rows = mask.shape[0]
    rows = None
    if not all_valid:
        rows = np.flatnonzero(mask[:, 0] if mask.shape[1] == 1 else mask.any(axis=1))
        if rows.size == 0:
            rows = np.zeros(1, dtype=np.int64)
        n_rows = rows.size
    pos = np.floor(np.arange(n_sub) * ((n_rows - 1) / max(n_sub - 1, 1))).astype(np.int64)
    return (pos if rows is None else rows[pos]).astype(np.int32)


# --- the start grid and the start subsample, on the host -------------------------------------
_START_GRIDS: dict = {}  # (model class, shape parameters) → the start grid


def _start_grid(cls: type, shape_names: tuple[str, ...]) -> np.ndarray:
    """The start grid (G, S) over a model's free shape parameters, in unconstrained
    coordinates: GRID_POINTS points in all, evenly spread per parameter (host values, made
    once per model and free set, read-only)."""
    key = (cls, shape_names)
    grid = _START_GRIDS.get(key)
    if grid is None:
        params = {p.name: p for p in cls.PARAMS}
        per_dim = max(2, round(GRID_POINTS ** (1.0 / len(shape_names)))) if shape_names else 1
        grid = _product_grid([
            np.asarray(params[k].to_unconstrained(_grid_values(params[k], per_dim)),
                       dtype=float)
            for k in shape_names
        ])
        grid.setflags(write=False)
        grid = _START_GRIDS[key] = grid
    return grid


def _grid_row_count(n: int, c: int) -> int:
    """Rows the start grid ranks its points on when the starts run on all ``n`` rows of ``c``
    channels: about GRID_VALUES values (a power of two of rows, at least GRID_ROWS_MIN), or 0
    (all rows) when that is not fewer than n. The grid's cost grows with points × values; it
    only ranks basins, which a strided subset of the directions shows as well (the solves
    then run on all data)."""
    rows = max(GRID_ROWS_MIN, 1 << max(0, (GRID_VALUES // max(1, c)).bit_length() - 1))
    return rows if rows < n else 0


def _grid_rows(mask: np.ndarray, n_rows: int) -> np.ndarray:
    """``n_rows`` row indices for the start grid: evenly strided over the rows holding a
    fitted value, or all of them topped up with rows holding none (masked: they add
    nothing) when there are fewer."""
    fitted = mask.any(axis=1)
    valid = np.flatnonzero(fitted)
    if valid.size >= n_rows:
        pos = np.floor(np.arange(n_rows) * ((valid.size - 1) / max(n_rows - 1, 1)))
        return valid[pos.astype(np.int64)].astype(np.int32)
    spare = np.flatnonzero(~fitted)[: n_rows - valid.size]
    return np.concatenate([valid, spare]).astype(np.int32)


def _start_subsample_size(n: int, subsample: int) -> int:
    """Values the starts are found on: all ``n`` up to ``subsample``, else n / START_FRACTION
    within [START_SUBSAMPLE_MIN, subsample]."""
    if n <= subsample:
        return n
    return min(subsample, max(START_SUBSAMPLE_MIN, n // START_FRACTION))

