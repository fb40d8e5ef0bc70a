"""The start grid of a batch whose items share one geometry (:func:`fit_many` on stacked
values, :func:`~brdffit.fit_texels`), for a block of items at once.

The same starts as :func:`.start._grid_starts` gives each item alone (to rounding): at every
grid point g of the shape parameters the amplitudes a minimise the weighted linear problem
½ Σ_n W_n (f0_gn + Σ_j a_j B_gjn − y_n)², W = w² with w = |∂r/∂f| at f = y, over every
active set (:func:`.start._grid_amplitudes`), and the grid points are ranked by the loss's
cost there. What differs is the layout. The model columns f0, B depend on the geometry only,
so they are computed once for the batch, and for a block of l items

    M[l, g] = Σ_n W_ln B_gan B_gbn,   v[l, g] = Σ_n B_gan (W_ln y_ln − W_ln f0_gn)

are matrix products over the samples (items × samples against samples × grid columns), not
a pass over the samples per item and grid point. For a loss affine in f the cost is
½ (aᵀMa − 2vᵀa + tᵀt) from the same products; otherwise it is the loss evaluated at every
grid point, f[l, g, c, n] = f0 + Σ_j a_j B_j with the samples on the last axis, where XLA's
element-wise loops vectorise (the per-item form, vmapped twice, ran about 2× slower at
128 samples × 3 channels × 49 grid points: benchmarks/README.md, "Texel batches").
"""

import itertools

import jax
import jax.numpy as jnp
from jaxtyping import Array

from .._losses import LOG_FLOOR, LOSSES
from .defaults import GRID_RIDGE
from .problem import _Config, _Data
from .start import _amp_hi, _amp_lo, _exact_quadratic, _grid_weights

# Grid points costed again in float64, beyond the starts taken, after the float32 ranking
# of a select-free loss's grid (_block_grid)
RECHECK = 3


def _cholesky_solve(a: list, b: list) -> list:
    """x with a x = b, ``a`` a symmetric positive definite matrix given as lists of equally
    shaped arrays (entry by entry), ``b`` a list: :func:`.linalg.spd_solve`'s unrolled
    Cholesky (Golub & Van Loan, *Matrix Computations*, Alg. 4.2.1) with the batch axes
    contiguous (every entry its own array, not the last two axes of one); NaN where ``a``
    is not positive definite."""
    n = len(b)
    L = [[None] * n for _ in range(n)]
    for j in range(n):
        d = jnp.sqrt(a[j][j] - sum(L[j][k] * L[j][k] for k in range(j)))
        L[j][j] = d
        for i in range(j + 1, n):
            L[i][j] = (a[i][j] - sum(L[i][k] * L[j][k] for k in range(j))) / d
    z = []
    for i in range(n):
        z.append((b[i] - sum(L[i][k] * z[k] for k in range(i))) / L[i][i])
    x = [None] * n
    for i in reversed(range(n)):
        x[i] = (z[i] - sum(L[k][i] * x[k] for k in range(i + 1, n))) / L[i][i]
    return x


def _block_amplitudes(cfg: _Config, grid_u: Array, M: list, v: list, lead: tuple):
    """:func:`.start._grid_amplitudes` over leading axes (l, G, C) at once, written out
    elementwise: the same active sets in the same order, the same solves (each active set's
    block of the masked system: the other rows are exact zeros there), clipping and choice.
    ``M``: the amplitudes' normal matrix as lists of (l, G, C) arrays, ``v`` a list;
    ``lead``: (l, G).
    Returns (u (l, G, P), the start's physical amplitudes (l, G, C, A), ½·(aᵀMa − 2vᵀa)
    summed over the channels (l, G))."""
    amp = [s for s in cfg.slots if s.amplitude]
    n_amp = len(amp)
    c = cfg.n_channels
    if n_amp:
        lo = [_amp_lo(s.param) for s in amp]
        hi = [_amp_hi(s.param) for s in amp]
        shape = M[0][0].shape
        ridge = GRID_RIDGE * sum(M[k][k] for k in range(n_amp)) + 1e-300
        best_a = best_obj = None
        # every subset of amplitudes allowed off their lower bound, in _grid_amplitudes' order
        for sub in itertools.product([False, True], repeat=n_amp):
            free = [k for k in range(n_amp) if sub[k]]
            sol = _cholesky_solve([[M[i][j] + (ridge if i == j else 0.0) for j in free]
                                   for i in free], [v[i] for i in free]) if free else []
            a = [jnp.full(shape, lo[k], M[0][0].dtype) for k in range(n_amp)]
            for k, x in zip(free, sol, strict=True):
                a[k] = jnp.clip(jnp.where(jnp.isfinite(x), x, lo[k]), lo[k], hi[k])
            obj = sum(a[i] * M[i][j] * a[j] for i in range(n_amp) for j in range(n_amp))
            obj = obj - 2.0 * sum(v[i] * a[i] for i in range(n_amp))
            obj = jnp.where(jnp.isfinite(obj), obj, jnp.inf)  # (l, G, C)
            if best_a is None:
                best_a, best_obj = a, obj
            else:  # strictly lower only: the first of equal subsets, as argmin picks
                better = obj < best_obj
                best_a = [jnp.where(better, x, y) for x, y in zip(a, best_a, strict=True)]
                best_obj = jnp.where(better, obj, best_obj)
        a, obj = jnp.stack(best_a, axis=-1), jnp.sum(best_obj, axis=-1)
    else:
        a = obj = None
    parts, xs = [], []
    k = 0
    for s in cfg.slots:
        if s.amplitude:
            j = amp.index(s)
            u_s = s.param.to_unconstrained(a[..., :, j] if s.channelled else a[..., :1, j])
            x = s.param.to_physical(u_s)  # the start's amplitude, as the model sees it
            xs.append(jnp.broadcast_to(x, lead + (c,)))
        else:
            u_s = jnp.broadcast_to(grid_u[:, k][None, :, None], lead + (s.size,))
            k += 1
        parts.append(u_s)
    u = jnp.concatenate(parts, axis=-1)
    x = jnp.stack(xs, axis=-1) if xs else jnp.zeros(lead + (c, 0), u.dtype)
    return u, x, (0.5 * obj if obj is not None else jnp.zeros(lead, u.dtype))


def _block_grid(cfg: _Config, g, cos_i: Array, items: dict, grid_u: Array, feats: dict
                ) -> tuple[Array, Array]:
    """Every grid point's start and cost for a block of l items sharing the geometry ``g``:
    (u (l, G, P), cost (l, G)). ``items``: y, sigma, weight (l, N, C), mask (l, N, C)."""
    loss = LOSSES[cfg.loss]

    def weights(y, sigma, weight, mask):
        return _grid_weights(cfg, _Data(g, y, sigma, cos_i, weight, mask))  # (C, N)

    wl = jax.vmap(weights)(items["y"], items["sigma"], items["weight"], items["mask"])
    W = wl * wl  # (l, C, N)
    y = jnp.swapaxes(items["y"], 1, 2)  # (l, C, N)
    Wy = W * y
    f0, B0 = feats["f0"], feats["B"]  # (G, C, N), (G, C, A, N)
    n_amp = B0.shape[2]
    # (l, G, C) per entry: products over the samples (a symmetric M: each pair once)
    M = [[None] * n_amp for _ in range(n_amp)]
    for i in range(n_amp):
        for j in range(i, n_amp):
            M[i][j] = M[j][i] = jnp.einsum("lcn,gcn->lgc", W, feats["BB"][:, :, i, j])
    v = [jnp.einsum("lcn,gcn->lgc", Wy, B0[:, :, i])
         - jnp.einsum("lcn,gcn->lgc", W, feats["Bf0"][:, :, i]) for i in range(n_amp)]
    u, x, half_obj = _block_amplitudes(cfg, grid_u, M, v, W.shape[:1] + grid_u.shape[:1])
    if _exact_quadratic(cfg):  # the loss is the linear problem: ½ (aᵀMa − 2vᵀa + tᵀt)
        tt = (jnp.sum(Wy * y, axis=(1, 2))[:, None] - 2.0 * jnp.einsum("lcn,gcn->lg", Wy, f0)
              + jnp.einsum("lcn,gcn->lg", W, feats["f0f0"]))
        return u, half_obj + 0.5 * tt
    # Otherwise the loss itself at the grid points' starts, samples on the last axis.
    sw = lambda a: jnp.swapaxes(a, 1, 2)[:, None]  # (l, N, C) → (l, 1, C, N)  # noqa: E731
    data = (y[:, None], sw(items["sigma"]), cos_i[None, None, None, :], sw(items["weight"]))
    keep = sw(items["mask"])
    fast = _SELECT_FREE.get(cfg.loss)
    if fast is None:  # every point, in float64
        return u, _grid_cost(lambda f, *a: jnp.where(keep, loss.residual(f, *a), 0.0),
                             f0[None], B0[None], x, data)
    # A select-free loss: every point ranked in float32 (half the bytes, ln twice as fast),
    # then the best few costed again in float64, lowest index first among them, so that the
    # pick is float64's lowest cost unless more than RECHECK points tie with the best
    # within float32 rounding.
    k = min(grid_u.shape[0], cfg.n_grid_starts + RECHECK)
    lo32 = lambda a: a.astype(jnp.float32)  # noqa: E731
    ranked = _grid_cost(lambda f, *a: fast(f, *a) * lo32(keep), lo32(f0)[None], lo32(B0)[None],
                        lo32(x), tuple(lo32(a) for a in data))
    ranked = jnp.where(jnp.isfinite(ranked), ranked, jnp.inf)
    cand = jnp.sort(_lowest(ranked, k), axis=1)  # (l, k) grid indices
    pick = lambda a: jnp.take_along_axis(a, cand.reshape(cand.shape + (1,) * (a.ndim - 2)),  # noqa: E731
                                         axis=1)
    cost = _grid_cost(lambda f, *a: fast(f, *a) * keep.astype(f.dtype), f0[cand],
                      B0[cand], pick(x), data)
    return pick(u), cost


def _grid_cost(residual, f0: Array, B0: Array, x: Array, data: tuple) -> Array:
    """½ Σ r² at every start (l, K): f = f0 + Σ_j x_j B_j (l, K, C, N) from the columns
    ``f0`` (·, K, C, N), ``B0`` (·, K, C, A, N) and the starts' amplitudes ``x``
    (l, K, C, A); ``residual(f, y, σ, cos θi, w)`` with the ``data`` broadcast to f."""
    f = f0
    for j in range(B0.shape[3]):
        f = f + x[..., j, None] * B0[:, :, :, j, :]
    r = residual(f, *data)
    return 0.5 * jnp.sum(r * r, axis=(2, 3))


def _log_max(x: Array) -> Array:
    """ln max(x, LOG_FLOOR): the log losses' guarded ln x (``_losses._safe_log``) for every
    x that is not NaN, without a select (in float32, whose smallest normal is above
    LOG_FLOOR, at that)."""
    return jnp.log(jnp.maximum(x, max(LOG_FLOOR, float(jnp.finfo(x.dtype).tiny))))


# The grid's cost of these losses, written without selects: XLA's CPU loops vectorise ln
# only when no select shares the loop, and a select there made the grid's costs ~3× slower
# (benchmarks/README.md, "Texel batches"). Equal to the losses' residuals wherever the model
# value is not NaN (tests/test_texels.py); masked values are multiplied by 0, not selected
# (their placeholders y = σ = w = 1 keep them finite).
_SELECT_FREE = {
    "log": lambda f, y, sigma, cos_i, w: jnp.sqrt(w) * (_log_max(f) - _log_max(y)),
    "log-floor": lambda f, y, eps, cos_i, w: jnp.sqrt(w) * (_log_max(f + eps)
                                                            - _log_max(y + eps)),
}


def _lowest(cost: Array, k: int) -> Array:
    """The indices of the ``k`` lowest of each row of ``cost`` (l, G), lowest first, the
    lower index first among equal costs: ``argsort(cost)[:, :k]`` (stable), by
    ``lax.top_k`` (equal elements lower index first), which on the CPU costs ~0.5 µs per
    row of 49 where a sort costs ~5.5 µs (benchmarks/README.md, "Texel batches")."""
    return jax.lax.top_k(-cost, k)[1]


def _batch_starts(cfg: _Config, g, cos_i: Array, batched: dict, grid_u: Array, extra_u,
                  feats: dict, block: int) -> Array:
    """Each item's solver starts (B, S, P), as :func:`.program._start_points` finds them
    for one item: the given starts ``extra_u`` (E, P), then the ``cfg.n_grid_starts`` best
    grid points by cost. Blocks of ``block`` items at a time (``lax.map``), so that the
    grid's values (block × G × C × N) stay small."""
    items = {k: batched[k] for k in ("y", "sigma", "weight", "mask")}

    def one_block(blk):
        u, cost = _block_grid(cfg, g, cos_i, blk, grid_u, feats)
        order = _lowest(jnp.where(jnp.isfinite(cost), cost, jnp.inf), cfg.n_grid_starts)
        best = jnp.take_along_axis(u, order[:, :, None], axis=1)
        if extra_u is None:
            return best
        given = jnp.broadcast_to(jnp.asarray(extra_u, best.dtype),
                                 (best.shape[0],) + jnp.shape(extra_u))
        return jnp.concatenate([given, best], axis=1)

    b = items["y"].shape[0]
    k = max(1, min(block, b))
    n, rest = divmod(b, k)
    outs = []
    if n:
        main = jax.tree_util.tree_map(lambda a: a[: n * k].reshape((n, k) + a.shape[1:]), items)
        out = jax.lax.map(one_block, main)
        outs.append(out.reshape((n * k,) + out.shape[2:]))
    if rest:
        outs.append(one_block(jax.tree_util.tree_map(lambda a: a[n * k:], items)))
    return outs[0] if len(outs) == 1 else jnp.concatenate(outs)
