"""The compiled bodies of a fit: starts → solves on the subsample → refinement on all
data → the outputs and their statistics; a single fit's programs (:class:`_SinglePrograms`)."""

import dataclasses

import jax
import jax.numpy as jnp
from jaxtyping import Array

from .._losses import LOSSES
from .._models import AbstractBRDF
from .defaults import (
    ALL_DATA_START_RTOL,
    COST_TIE_RTOL,
    REUSE_MIN_SLOPE,
    START_ATOL,
    START_RTOL,
)
from .problem import (
    _Config,
    _cost,
    _Data,
    _model_from_u,
    _model_from_x,
    _model_values,
    _residual,
    _u_to_x,
)
from .robust import _robust_sums
from .solver import _solve
from .start import (
    _grid_starts,
    _grid_starts_shared,
)
from .statistics import _h_direct, _lobe_sample_count, _with_statistics


def _program_body(cfg: _Config, base: AbstractBRDF, d: _Data, grid_u, extra_u, columns=None,
                  sub_rows=None, host_fallback: bool = False, loose_starts: bool = False,
                  labels=None):
    """Starts → batch of solves on the subsample → refinement on all data → final Jacobian
    (:func:`_starts_body`, then :func:`_solves_body`).

    ``columns``: the start grid's model columns (:func:`_grid_columns`), when a batch
    sharing one geometry has computed them once for all items (no subsampling then).
    ``sub_rows``: the start-finding subsample's rows (:func:`_subsample_rows`), required
    when ``cfg.n_sub < cfg.n_total``. ``host_fallback``: see :func:`_finish`;
    ``loose_starts``, ``labels``: see :func:`_solves_body`.
    """
    u0 = _starts_body(cfg, base, d, grid_u, extra_u, sub_rows, columns)
    return _solves_body(cfg, base, d, u0, sub_rows, host_fallback, loose_starts, labels)


def _start_data(cfg: _Config, d: _Data, sub_rows) -> _Data:
    """The data the starts are found on: all of ``d``, or its subsample rows (chosen on the
    host, :func:`_subsample_rows`)."""
    if cfg.n_sub >= cfg.n_total:
        return d
    return jax.tree_util.tree_map(lambda a: a[sub_rows], d)


def _starts_body(cfg: _Config, base: AbstractBRDF, d: _Data, grid_u, extra_u, sub_rows=None,
                 columns=None) -> Array:
    """The program's first part: the solver's starts (S, P) (:func:`_start_points`), the
    grid ranked on the subsample rows (or, starts on all data, the grid rows
    ``cfg.n_grid_rows`` that ``sub_rows`` then holds)."""
    if cfg.n_grid_rows and cfg.n_sub >= cfg.n_total and columns is None:
        grid_d = jax.tree_util.tree_map(lambda a: a[sub_rows], d)
        return _start_points(cfg, base, grid_d, grid_u, extra_u, None)
    return _start_points(cfg, base, _start_data(cfg, d, sub_rows), grid_u, extra_u, columns)


def _solves_body(cfg: _Config, base: AbstractBRDF, d: _Data, u0, sub_rows=None,
                 host_fallback: bool = False, loose_starts: bool = False, labels=None
                 ) -> dict:
    """The program's second part: the solves from the starts ``u0`` (on the subsample),
    the best one refined on all data, the outputs (:func:`_finish`) and "cost_start", the
    winning start's cost as its solve found it when the starts ran on all data (inf
    otherwise). ``loose_starts`` (a single fit's programs): several LM starts on all data
    are solved loosely and the best refined (:func:`_loose_starts_then_refine`); a batch
    solves each to full tolerance, as its pool of lanes does. ``labels`` (N,) with
    ``cfg.robust_segments``: the samples' clusters; the outputs then hold "robust", the
    robust covariances' sums at the solution (:func:`.robust._robust_sums`), whose JᵀJ also
    stands in for the solver's where that is not usable (no separate program then).
    """


    one_stage = cfg.n_sub >= cfg.n_total
    sub = _start_data(cfg, d, sub_rows)
    # The starts are solved one after another (one solve, traced and compiled once, run for
    # each start by lax.map; each stops at its own step count), not side by side in one
    # vectorised loop that runs every start until the slowest stops: about as fast (faster
    # at small N) and quicker to compile (benchmarks/README.md, "Fit engine measurements").
    # Starts on a subsample only need their basin: its optimum differs from the full data's
    # by sampling noise far above RTOL, so they stop at the looser START_RTOL
    # (benchmarks/README.md, "Fit engine constants" #start-rtol).
    keep_jtj = cfg.solver == "lm" and cfg.n_free > 0  # the LM descent holds JᵀJ (reused below)
    if loose_starts and one_stage and keep_jtj and u0.shape[0] > 1 and cfg.max_steps > 0:
        u_f, res_f, steps_f, H_u, steps_start, steps_all = _loose_starts_then_refine(
            cfg, base, d, u0)
        ok_f = jnp.all(jnp.isfinite(u_f))
        # the refinement accepts only steps that lower the cost: nothing to check (inf)
        return _outputs(cfg, base, d, u_f, ok_f, H_u, res_f, steps_f, steps_start,
                        steps_all, jnp.array(jnp.inf, u_f.dtype), labels, host_fallback)
    cfg_s = cfg if one_stage else dataclasses.replace(
        cfg, rtol=max(cfg.rtol, START_RTOL), atol=max(cfg.atol, START_ATOL))
    out_s = jax.lax.map(lambda u: _solve(cfg_s, base, sub, u, with_jtj=one_stage and keep_jtj,
                                         with_cost=True), u0)
    u_s, res_s, steps_s = out_s[:3]
    u_b, best, ok_b = _best_start(cfg, base, sub, u0, u_s, out_s[-1])
    if not one_stage:
        out_f = _solve(cfg, base, d, u_b, with_jtj=keep_jtj)
        u_f, res_f, steps_f = out_f[:3]
        H_u = out_f[3] if keep_jtj else None
        ok_f = jnp.all(jnp.isfinite(u_f))
        u_f = jnp.where(ok_f, u_f, u_b)
        steps_start = steps_s[best]
        # The refinement starts from u_b on all data and accepts only steps that lower the
        # cost, so its cost cannot end above its start's: nothing to check (inf), and no
        # extra pass over all data.
        cost_start = jnp.array(jnp.inf, u_b.dtype)
    else:  # the starts ran on all data: the winner is the result, its JᵀJ the final one
        u_f, res_f, steps_f, ok_f = u_b, res_s[best], steps_s[best], ok_b
        H_u = out_s[3][best] if keep_jtj else None
        steps_start = jnp.zeros_like(steps_f)  # no separate start-finding stage
        cost_start = out_s[-1][best]  # the winning solve's cost as the solver found it
    return _outputs(cfg, base, d, u_f, ok_f, H_u, res_f, steps_f, steps_start,
                    jnp.sum(steps_s), cost_start, labels, host_fallback)


def _outputs(cfg: _Config, base: AbstractBRDF, d: _Data, u_f, ok_f, H_u, res_f, steps_f,
             steps_start, steps_all, cost_start, labels, host_fallback: bool) -> dict:
    """:func:`_finish` at the solution, with the robust sums when the config asks for them
    (their JᵀJ standing in where the solver's is not usable) and "cost_start"."""
    robust = _robust_at(cfg, base, d, u_f, labels)
    out = _finish(cfg, base, d, u_f, ok_f, H_u, res_f, steps_f, steps_start, steps_all,
                  host_fallback=host_fallback, h_direct=_robust_h(robust))
    return out | robust | {"cost_start": cost_start}


def _robust_at(cfg: _Config, base: AbstractBRDF, d: _Data, u, labels) -> dict:
    """{"robust": the robust covariances' sums at ``u``} when the config asks for them."""
    if not cfg.robust_segments or labels is None or cfg.n_free == 0:
        return {}
    return {"robust": _robust_sums(cfg, base, d, None, None, _u_to_x(cfg, u), labels,
                                   cfg.robust_segments, cfg.robust_per_cluster)}


def _robust_h(robust: dict):
    """JᵀJ w.r.t. the physical parameters from the robust sums (None without them)."""
    return robust["robust"]["A"] if robust else None


def _loose_starts_then_refine(cfg: _Config, base: AbstractBRDF, d: _Data, u0):
    """Several LM starts on all data: each solved to the looser ALL_DATA_START_RTOL (its
    basin and nearly its optimum), then the best of them refined to the config's
    tolerances — (u, result code, steps, JᵀJ w.r.t. u of the refinement, the winning
    start's steps, every solve's steps).

    Solving every start to full tolerance spends most of its steps on the last digits of
    optima that all but one start then discard (a 31-channel Cook–Torrance fit of a Cornell
    paint: 221 steps against 78; benchmarks/README.md, "Fit engine constants"
    #all-data-start-rtol). The S + 1 solves
    run one after another through one traced solve (``lax.scan``, the tolerances and the
    start being data of the step), so the program holds one copy of the model, as before.
    The pick: the first start whose cost is lower than every earlier one's by more than
    COST_TIE_RTOL (a NaN solve counts as infinitely costly and falls back to its start).
    """
    n = u0.shape[0]
    loose = (jnp.asarray(max(cfg.rtol, ALL_DATA_START_RTOL), u0.dtype),
             jnp.asarray(cfg.atol, u0.dtype))
    tight = (jnp.asarray(cfg.rtol, u0.dtype), jnp.asarray(cfg.atol, u0.dtype))

    def one(carry, i):
        best_u, best_cost, best_steps, total = carry
        refine = i == n
        start = jnp.where(refine, best_u, u0[jnp.minimum(i, n - 1)])
        tol = tuple(jnp.where(refine, t, lo) for t, lo in zip(tight, loose, strict=True))
        u, res, steps, jtj, cost = _solve(cfg, base, d, start, with_jtj=True,
                                          with_cost=True, tol=tol)
        ok = jnp.all(jnp.isfinite(u))
        u = jnp.where(ok, u, start)
        cost = jnp.where(ok & jnp.isfinite(cost), cost, jnp.inf)
        better = ~refine & ((i == 0) | (cost < best_cost - COST_TIE_RTOL * jnp.abs(best_cost)))
        carry = (jnp.where(better, u, best_u), jnp.where(better, cost, best_cost),
                 jnp.where(better, steps, best_steps), total + steps)
        return carry, (u, res, steps, jtj)

    carry0 = (u0[0], jnp.array(jnp.inf, u0.dtype), jnp.zeros((), jnp.int32),
              jnp.zeros((), jnp.int32))
    carry, outs = jax.lax.scan(one, carry0, jnp.arange(n + 1))
    u_f, res_f, steps_f, H_u = (o[n] for o in outs)
    return u_f, res_f, steps_f, H_u, carry[2], carry[3]


def _start_points(cfg: _Config, base: AbstractBRDF, sub: _Data, grid_u, extra_u, columns,
                  feats=None):
    """The solver's starts (S, P): given ones (``extra_u``) and the best grid points
    (``feats``: the shared grid's products, :func:`_grid_starts_shared`)."""
    starts = [] if extra_u is None else [extra_u]
    if cfg.n_grid_starts:
        if feats is not None:
            u_grid, c_grid = _grid_starts_shared(cfg, sub, grid_u, feats)
        else:
            u_grid, c_grid = _grid_starts(cfg, base, sub, grid_u, columns)
        order = jnp.argsort(jnp.where(jnp.isfinite(c_grid), c_grid, jnp.inf))
        starts.append(u_grid[order[: cfg.n_grid_starts]])
    return jnp.concatenate(starts, axis=0)


def _best_start(cfg: _Config, base: AbstractBRDF, sub: _Data, u0, u_s, solved_cost=None):
    """The best of the solved starts ``u_s`` (S, P) by cost (a NaN solve falls back to its
    start): (u, its index, whether its solve was finite).

    ``solved_cost`` (S,): each solve's cost at its point as the solver evaluated it
    (:func:`_solve` ``with_cost``), used instead of evaluating the costs here: one pass
    over the starts' data less, and no second copy of the model in the program to compile.
    A solve that ended in NaN then counts as infinitely costly (the first start, the best
    grid point or the first given start, is taken when every solve did). With ``max_steps``
    0 (no solver step, so no solver costs) the costs are evaluated here. Timings:
    benchmarks/README.md, "Fit engine measurements"."""
    ok_s = jnp.all(jnp.isfinite(u_s), axis=1)
    u_s = jnp.where(ok_s[:, None], u_s, u0)  # never hand on a NaN: fall back to the start
    if u_s.shape[0] == 1:  # one start: nothing to compare (fit_many's default)
        return u_s[0], jnp.array(0), ok_s[0]
    if solved_cost is None or cfg.max_steps == 0 or cfg.n_free == 0:
        cost_s = jax.vmap(
            lambda u: _cost(LOSSES[cfg.loss], _model_from_u(cfg, base, u), sub))(u_s)
    else:
        cost_s = jnp.where(ok_s, solved_cost, jnp.inf)
    cost_s = jnp.where(jnp.isfinite(cost_s), cost_s, jnp.inf)
    # The first start whose cost ties the lowest within rounding (starts that reach the same
    # optimum): the pick does not then depend on the last bits of vectorised arithmetic.
    low = jnp.min(cost_s)
    best = jnp.argmax(cost_s <= low + COST_TIE_RTOL * jnp.abs(low))
    return u_s[best], best, ok_s[best]


def _finish(cfg: _Config, base: AbstractBRDF, d: _Data, u_f, ok_f, H_u, res_f, steps_f,
            steps_start, steps_all, direct: bool = True, host_fallback: bool = False,
            h_direct=None) -> dict:
    """The program's outputs at the solution ``u_f``: values, residuals, cost, lobe
    samples and the parameters' statistics (:func:`_with_statistics`) from JᵀJ w.r.t. the
    physical parameters (from the solver's ``H_u``).

    Where ``H_u`` is not usable (a parameter at its bound, a failed solve), JᵀJ is
    evaluated directly instead (:func:`_h_direct`): here, in a ``lax.cond`` branch; or with
    ``host_fallback`` (a single fit's programs) by the host after the program, "h_usable"
    saying when (:func:`_with_direct_statistics`: a program of its own, compiled only when a
    fit needs it, rather than a branch holding a third copy of the model and its tangents
    that every compile pays for; benchmarks/README.md, "Fit engine measurements"); or with
    ``direct=False`` (a batch deciding for a whole chunk, ``finish_chunk`` in
    :func:`_program_many`) for the chunks holding such an item, JᵀJ then returned as "H"
    instead of the statistics. ``h_direct``: JᵀJ w.r.t. x at the solution, already
    formed (the robust sums, :func:`_robust_at`): it stands in where ``H_u`` is not usable.
    """
    loss = LOSSES[cfg.loss]
    x = _u_to_x(cfg, u_f)
    model = _model_from_x(cfg, base, x)
    f = _model_values(model, d)
    r = _residual(loss, model, d)
    extra = {}
    if cfg.n_free and H_u is not None:
        # Reuse the solver's JᵀJ (w.r.t. u, at u_f): J_x = J_u diag(du/dx) since each x_i
        # depends on u_i alone, so H_x = H_u / (dx/du)(dx/du)ᵀ — no extra full-data pass.
        # Where a map is (nearly) flat — a parameter at its bound — or the solve failed,
        # the Jacobian w.r.t. x is evaluated directly instead.
        _, dxdu = jax.jvp(lambda u: _u_to_x(cfg, u), (u_f,), (jnp.ones_like(u_f),))
        usable = ok_f & jnp.all(jnp.abs(dxdu) > REUSE_MIN_SLOPE * (1.0 + jnp.abs(x)))
        usable &= jnp.all(jnp.isfinite(H_u))
        H = H_u / jnp.outer(dxdu, dxdu)
        if h_direct is not None:
            H = jnp.where(usable, H, h_direct)
        elif direct and not host_fallback:
            H = jax.lax.cond(usable, lambda: H, lambda: _h_direct(cfg, base, d, x))
        else:
            extra = {"h_usable": usable}
    elif cfg.n_free:
        H = _h_direct(cfg, base, d, x)
    else:
        H = jnp.zeros((0, 0))
    out = extra | {
        "x": x, "result": res_f, "steps": steps_f, "steps_start": steps_start,
        "steps_starts_all": steps_all,  # every start's steps (diagnostics: benchmarks' floor)
        "f": f, "r": r, "H": H, "cost": 0.5 * jnp.sum(r * r),
        "n_fitted": jnp.sum(d.mask), "lobe_samples": _lobe_sample_count(model, d),
    }
    out["finite"] = jnp.all(jnp.isfinite(x)) & jnp.isfinite(out["cost"])
    return _with_statistics(cfg, out) if direct else out


