"""The Jacobian of a fit, reduced to the normal equations JᵀJ, Jᵀr (no optimistix here).

One forward-mode tangent per parameter *slot* (closed form for lobe models), combined with
the loss's elementwise slope and streamed over blocks of samples: the N×P Jacobian is never
stored. The solver (:mod:`.solver`), the start grid (:mod:`.start`) and the covariance
(:mod:`.statistics`) use it; keeping it apart from optimistix lets a process that only runs
a stored fit program (the CLI with a warm cache) skip importing optimistix and lineax.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from .._geometry import Geometry
from .._losses import LOSSES
from .._models import AbstractBRDF
from .._models.base import AbstractLobeBRDF, above_horizon
from .defaults import NORMAL_BLOCK, NORMAL_BLOCK_SPLIT, NORMAL_BLOCK_VALUES
from .linalg import UNROLL_MAX
from .problem import _Config, _Data, _model_from_x, _set, _u_to_x, _values_at


# --- the Jacobian, reduced to the normal equations -----------------------------------------
def _slot_tangents(cfg: _Config, model: AbstractBRDF, g: Geometry, shape: tuple[int, int]):
    """Model values f (N, C) = ``shape`` at the direction pairs ``g`` and their derivatives
    along every slot, T (K, N, C).

    One tangent per *slot*, not per free parameter: a per-channel parameter's tangent is
    all-ones over its channels, and since channel c of every registered model depends only
    on the channel-c amplitudes (f_c = f_c(kd_c, ks_c, shape)), T[k][:, c] is exactly
    ∂f_c/∂a_c. A 3-channel Cook–Torrance fit thus needs 4 tangents, not 8. Each slot has its
    own jvp (XLA shares the primal between them), so a tangent only runs through the part of
    the model its parameter enters: kd and ks skip the lobe, m skips the Fresnel term, η the
    facet distribution (faster than one vmapped jvp of all slots; benchmarks/README.md, "Fit
    engine measurements").
    """
    closed = _lobe_slot_tangents(cfg, model, g, shape)
    if closed is not None:
        return closed

    T = []
    f = None
    for s in cfg.slots:
        v = getattr(model, s.name)
        f, t = jax.jvp(lambda v, s=s: _values_at(_set(model, [s.name], [v]), g, shape),
                       (v,), (jnp.ones_like(v),))
        T.append(t)
    if f is None:
        f = _values_at(model, g, shape)
    return f, T


def _lobe_slot_tangents(cfg: _Config, model: AbstractBRDF, g: Geometry, shape):
    """:func:`_slot_tangents` in closed form for a lobe model whose lobe has closed-form
    shape derivatives (:meth:`AbstractLobeBRDF.lobe_partials`: Cook–Torrance,
    Torrance–Sparrow): with
    f = kd/π + ks·L above the horizon (0 below), ∂f/∂kd = 1/π, ∂f/∂ks = L and
    ∂f/∂p = ks ∂L/∂p; with only amplitude slots (the start grid's columns) any lobe model's
    :meth:`~AbstractLobeBRDF.lobe` serves. None otherwise, or when the model overrides that
    f (forward mode then). The formulas cost less than the lobe's forward-mode tangents
    (benchmarks/README.md, "Fit engine measurements").
    """
    if not isinstance(model, AbstractLobeBRDF) or type(model).evaluate is not (
            AbstractLobeBRDF.evaluate):
        return None
    names = {s.name for s in cfg.slots}
    if not names:
        return None
    if names <= {"kd", "ks"}:  # amplitudes only: no partials needed
        lobe, dlobe = model.lobe(g), {}
    else:
        partials = model.lobe_partials(g)
        if partials is None or not names <= {"kd", "ks"} | set(partials[1]):
            return None
        lobe, dlobe = partials
    mask = above_horizon(g)

    def per_channel(a):  # (N,) → (N, C), as _values_at broadcasts the model's values
        return jnp.broadcast_to(a[:, None], shape)

    ks = model.ks  # scalar, or (C,) per channel
    f = jnp.broadcast_to(jnp.where(mask[:, None], model.kd / jnp.pi + ks * lobe[:, None], 0.0),
                         shape)
    T = []
    for s in cfg.slots:
        if s.name == "kd":
            T.append(per_channel(jnp.where(mask, 1.0 / jnp.pi, 0.0)))
        elif s.name == "ks":
            T.append(per_channel(jnp.where(mask, lobe, 0.0)))
        else:
            T.append(jnp.broadcast_to(
                jnp.where(mask[:, None], ks * dlobe[s.name][:, None], 0.0), shape))
    return f, T


def _slot_scatter(cfg: _Config) -> tuple[np.ndarray, np.ndarray]:
    """Where each entry of the per-channel Gram matrices lands in the dense JᵀJ and Jᵀr.

    The residuals of channel c depend on the channel-c entries of the per-channel slots and
    on the shared slots only, so JᵀJ is block-arrow shaped: one K×K Gram matrix G_c per
    channel (K slots) holds every nonzero entry. G_c[k, l] goes to (row of slot k at
    channel c, row of slot l at channel c), a shared slot's row being the same for every
    channel; ``.at[].add`` sums the C contributions to the shared-shared entries. Static
    (numpy) index maps: (C·K·K,) into the flat P×P matrix and (C·K,) into Jᵀr.
    """
    c, p = cfg.n_channels, cfg.n_free
    rows = np.array([[s.start + (j if s.channelled else 0) for s in cfg.slots]
                     for j in range(c)])  # (C, K): slot k's row at channel j
    h = rows[:, :, None] * p + rows[:, None, :]
    return h.reshape(-1), rows.reshape(-1)


def _block_layout(cfg: _Config) -> tuple[np.ndarray, np.ndarray] | None:
    """(rows of each channel's per-channel parameters (C, A), rows of the shared ones (S,))
    of a multi-channel problem whose normal equations are worth solving block by block
    (:func:`.linalg.block_arrow_solve`): more than UNROLL_MAX parameters (smaller systems
    are unrolled whole), more than one channel; None otherwise."""
    c = cfg.n_channels
    amp = [s for s in cfg.slots if s.channelled]
    if c < 2 or not amp or cfg.n_free <= UNROLL_MAX:
        return None
    rows = np.array([[s.start + j for s in amp] for j in range(c)])
    shared = np.array([s.start for s in cfg.slots if not s.channelled], dtype=int)
    return rows, shared


def _weighted_tangents(cfg: _Config, base: AbstractBRDF, d: _Data, x: Array, dxdv: Array):
    """(J, r (N, C), r_fit (N, C)): the Jacobian of the residuals by slot, a list of K
    arrays (N, C), J[k][n, c] = ρ'(f_nc) · ∂f_nc/∂x_(k,c) · dx_(k,c)/dv, where x_(k,c) is
    slot k's parameter of channel c (its one parameter for a shared slot); 0 where a value
    is not fitted or not finite. r: the residuals there (0 where J is); r_fit: the residuals
    as :func:`_residual` gives them (0 where not fitted, non-finite values kept).

    This is the whole N·C × P Jacobian: the column of slot k's channel-j parameter is J[k]
    on channel j and 0 on the others (the block-arrow structure, :func:`_slot_scatter`).
    """
    loss = LOSSES[cfg.loss]
    f, T = _slot_tangents(cfg, _model_from_x(cfg, base, x), d.g, d.y.shape)
    r, w = jax.jvp(lambda f: loss.residual(f, d.y, d.sigma, d.cos_i[:, None], d.weight),
                   (f,), (jnp.ones_like(f),))
    r_fit = jnp.where(d.mask, r, 0.0)
    ok = d.mask & jnp.isfinite(r)
    w = jnp.where(ok, w, 0.0)
    r = jnp.where(ok, r, 0.0)
    J = []
    for t, s in zip(T, cfg.slots, strict=True):
        j = t * w * (dxdv[s.start:s.start + s.size] if s.channelled else dxdv[s.start])
        J.append(jnp.where(jnp.isfinite(j), j, 0.0))
    return J, r, r_fit


def _channel_grams(cols: list) -> Array:
    """G (C, M, M): G[c, k, l] = Σ_n cols[k][n, c] cols[l][n, c] for M arrays (N, C), each
    distinct pair one fused product and column sum (faster on the CPU than one batched
    contraction over the channels; benchmarks/README.md, "Spectral fits and real files")."""
    m = len(cols)
    G = [[None] * m for _ in range(m)]
    for k in range(m):
        for j in range(k, m):
            G[k][j] = G[j][k] = jnp.sum(cols[k] * cols[j], axis=0)
    return jnp.stack([jnp.stack(row, axis=-1) for row in G], axis=-2)


def _dense_normal(cfg: _Config, G: Array, g: Array) -> tuple[Array, Array]:
    """The dense JᵀJ (P, P) and Jᵀr (P,) from the per-channel Gram matrices G (C, K, K)
    and gradients g (C, K) (:func:`_slot_scatter`)."""
    p = cfg.n_free
    ih, ig = _slot_scatter(cfg)
    jtj = jnp.zeros((p * p,), G.dtype).at[ih].add(G.reshape(-1)).reshape(p, p)
    jtr = jnp.zeros((p,), g.dtype).at[ig].add(g.reshape(-1))
    return jtj, jtr


def _normal_block(cfg: _Config, base: AbstractBRDF, d: _Data, x: Array, dxdv: Array,
                  with_cost: bool = False):
    """The per-channel Gram matrices G (C, K, K) = Σ_n J[:, n, c] J[:, n, c]ᵀ and gradients
    g (C, K) = Σ_n J[:, n, c] r_nc of one block of samples (:func:`_weighted_tangents`),
    J with respect to v where x = x(v) elementwise with slope ``dxdv`` (u-space in the
    solver, x-space for the covariance); with ``with_cost`` also rᵀr, the sum of the
    squared residuals as :func:`_residual` gives them (0 where not fitted, non-finite
    values kept: a non-finite residual makes it non-finite), from the same evaluation.

    N·C·K² products rather than the dense N·C·P²: for a 31-channel Cook–Torrance fit
    (K = 4 slots, P = 64 parameters) 256× fewer (benchmarks/README.md, "Spectral fits and
    real files").
    """
    J, r, r_fit = _weighted_tangents(cfg, base, d, x, dxdv)
    Ge = _channel_grams([*J, r])  # (C, K+1, K+1): the last row and column hold Jᵀr
    G, g = Ge[:, :-1, :-1], Ge[:, :-1, -1]
    return (G, g, jnp.sum(r_fit * r_fit)) if with_cost else (G, g)


def _block_rows(n: int, c: int = 1) -> int:
    """Rows per block of the streamed normal equations for ``n`` rows of ``c`` values: n/16
    rounded down to a power of two, at least NORMAL_BLOCK_VALUES / c values' worth (each
    loop iteration has a fixed cost: blocks smaller than that cost more than the padding
    they skip), at most NORMAL_BLOCK; n itself when that leaves one block. Blocks this
    small let a size bucket's padding rows be skipped (:func:`_normal_equations`); blocks of
    NORMAL_BLOCK bound the memory at MERL size."""
    least = 1 << max(0, (NORMAL_BLOCK_VALUES // max(1, c) - 1).bit_length())
    b = 1 << max(0, (n // NORMAL_BLOCK_SPLIT).bit_length() - 1)
    b = min(NORMAL_BLOCK, max(least, b))
    return n if 2 * b > n else b


def _normal_equations(cfg: _Config, base: AbstractBRDF, d: _Data, x: Array, dxdv: Array,
                      with_cost: bool = False):
    """JᵀJ and Jᵀr over all samples (and rᵀr, see :func:`_normal_block`), summed over blocks
    of :func:`_block_rows` rows in a loop (plus one block for the remainder), so the N×P
    Jacobian is never stored.

    The loop stops after the last block holding a fitted value: the rows that pad a
    measurement to its size bucket (:func:`.preparation.bucket_rows`, masked and at the end)
    cost one partial block at most, so that one compiled program serves every size of the
    bucket at the speed of its own size."""
    n = d.y.shape[0]
    rows = _block_rows(n, d.y.shape[1])
    nb = n // rows
    if nb < 2:
        acc = _normal_block(cfg, base, d, x, dxdv, with_cost)
        return _dense_normal(cfg, *acc[:2]) + acc[2:]
    m = nb * rows

    def add(i, acc):
        # each block sliced inside the loop (slicing all blocks up front copies the data)
        db = jax.tree_util.tree_map(
            lambda a: jax.lax.dynamic_slice_in_dim(a, i * rows, rows), d)
        out = _normal_block(cfg, base, db, x, dxdv, with_cost)
        return tuple(a + o for a, o in zip(acc, out, strict=True))

    c, k = cfg.n_channels, len(cfg.slots)
    zero = (jnp.zeros((c, k, k), x.dtype), jnp.zeros((c, k), x.dtype))
    zero += (jnp.zeros((), x.dtype),) if with_cost else ()
    fitted = jnp.any(d.mask[:m], axis=1)
    last = jnp.max(jnp.where(fitted, jnp.arange(m), -1))  # the last fitted row (−1: none)
    acc = jax.lax.fori_loop(0, last // rows + 1, add, zero)
    if m < n:
        tail = _normal_block(cfg, base, jax.tree_util.tree_map(lambda a: a[m:], d), x, dxdv,
                             with_cost)
        acc = tuple(a + t for a, t in zip(acc, tail, strict=True))
    return _dense_normal(cfg, *acc[:2]) + acc[2:]


class _NormalEquations(eqx.Module):
    """u ↦ (JᵀJ, Jᵀr) of one problem in the solver's unconstrained coordinates."""

    cfg: _Config = eqx.field(static=True)
    base: AbstractBRDF
    d: _Data

    def __call__(self, u: Array, with_cost: bool = False):
        x, dxdu = jax.jvp(lambda u: _u_to_x(self.cfg, u), (u,), (jnp.ones_like(u),))
        return _normal_equations(self.cfg, self.base, self.d, x, dxdu, with_cost)
