"""Fitting a BRDF model to a measurement: nonlinear least squares with optimistix.

The problem (seed §5.5.1, "approximation of measured data"): find the parameters p of a
model f_r(ωi → ωo; p) minimising ½ Σ r(f_model, f_meas)² for a residual r chosen from
:data:`brdffit.LOSSES`. How it is solved:

1. **Geometry once.** Cosines and half vectors of every sample are computed once per
   measurement (:func:`brdffit.geometry`), only the fields the model reads
   (:func:`_geometry_fields`); each solver step only evaluates ``model.evaluate(geometry)``.
2. **Flat, unconstrained parameters.** The free parameters form one flat vector u ∈ ℝ^P;
   each is mapped into its physical range by its :class:`~brdffit.Param` bijection
   (exp for [lo, ∞), sigmoid for [lo, hi]), so no solution can leave its range.
3. **Starts without a guess** (variable projection for the start only). The amplitude
   parameters (kd, ks: the per-channel ones) enter every registered model linearly, so for
   each point of a grid over the *shape* parameters (n, m, σ, η) the best amplitudes follow
   from a small weighted linear least-squares problem (bounded by active-set enumeration);
   over two shape parameters whose lobe factorises (``lobe_factors``), these problems come
   from matrix products of per-parameter tables (``_fit_start._separable_grid_starts``).
   The grid is evaluated on all values up to ``SUBSAMPLE`` (4 096), else on a strided
   subsample of N/8 of them (at least 1 024, at most 4 096: ``_start_subsample_size``); the
   ``N_STARTS`` best grid points are refined as one vectorised batch (``vmap`` inside the
   same program) by the solver on the subsample, and the best of them is refined on the
   full data.
4. **Solver.** Levenberg–Marquardt composed from optimistix parts (its Gauss–Newton
   framework, ``ClassicalTrustRegion(high_cutoff=0.5)`` — less conservative than the
   default, measured to save steps — and a descent of our own): the damped normal equations
   (JᵀJ + λsI)δ = −Jᵀr (s = trace(JᵀJ)/P) are formed as P×P matrices with the residuals
   of each trial point (one model evaluation per step) and solved by Cholesky for every
   trial λ; a solve stops as soon as the Gauss–Newton step from an accepted point is
   below the tolerance (besides optimistix's Cauchy test on the last step, on u and on the
   residual norm ‖r‖). JᵀJ, Jᵀr and rᵀr are exact (forward-mode JAX) and assembled from
   one tangent per parameter *slot* (kd, ks, m, η — not per channel) and the loss's
   elementwise slope, streamed over blocks of samples, so the N×P Jacobian is never stored
   and the loop state holds nothing per sample (``_fit_solver._solver_fn``). Gauss–Newton
   and Dogleg (stock optimistix) are selectable. The solver's ``init``/``step``/
   ``terminate`` run in one ``lax.while_loop`` of brdffit's (``_fit_solver._solve``), as
   optimistix's ``iterative_solve`` runs them, without ``least_squares``'s differentiable
   wrapper; a fit's starts are solved one after another (``lax.map`` of that one solve:
   traced and compiled once).
5. **Compiled once** per (model, data shape, options): a single fit is one jitted
   program of the flat array leaves (``_SinglePrograms.whole``); with a cache dir (the CLI)
   it is stored and loaded as two, its starts and then its solves, refinement and final
   Jacobian (smaller programs, which a CLI run compiles side by side in two threads,
   ``_exported_calls``). :func:`fit_many` compiles one
   program for a whole batch, not a Python loop of compiles nor a ``vmap`` of whole
   while-loops (which would run every fit as long as the slowest): small items (starts on
   all samples) are solved in a *pool* of vectorised lanes, each lane taking the next
   waiting solve when its own stops (``_fit_solver._solve_pool``, optimistix's
   ``init``/``step``/``terminate`` vmapped over lanes); larger ones run through
   ``lax.map``.

The parts live in small modules: ``_fit_problem`` (the static description and the flat
parameter vector), ``_fit_start`` (item 3), ``_fit_normal`` (JᵀJ and Jᵀr of item 4),
``_fit_solver`` (the optimistix solver of item 4, imported only where a program is traced),
``_fit_cache`` (the serialised programs of item 5) and ``_xla`` (the compiler options every
program is compiled with); this module assembles the program, prepares problems from
measurements, turns outputs into results and holds the public API.

Uncertainties: with J the Jacobian of the residuals with respect to the *physical* free
parameters at the optimum, Cov = s² (JᵀJ)⁻¹ with s² = 1 for the noise-normalised ``chi2``
loss and s² = Σr²/(n − P) otherwise (Press et al., *Numerical Recipes* §15.5–15.6). Model
selection criteria treat the residuals as Gaussian: AIC = Σr² + 2P and BIC = Σr² + P ln n
when they are in units of σ; otherwise (unknown variance, profiled out)
AIC = n ln(Σr²/n) + 2P and BIC = n ln(Σr²/n) + P ln n (Burnham & Anderson 2002, §2.2).
"""

import dataclasses
import functools
import math
import time
from collections.abc import Mapping, Sequence
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from ._constraints import Param
from ._fit_cache import _EXPORTED, _export_dir, _export_key, _load_or_export
from ._fit_cache import EXPORT_SUBDIR as EXPORT_SUBDIR  # re-exported (tests)
from ._fit_normal import _normal_equations
from ._fit_problem import (
    _Config,
    _cost,
    _Data,
    _model_from_u,
    _model_from_x,
    _model_values,
    _residual,
    _set,
    _Slot,
    _u_to_x,
)
from ._fit_start import (
    _exact_quadratic,
    _grid_columns,
    _grid_features,
    _grid_starts,
    _grid_starts_shared,
    _grid_values,
    _product_grid,
    _subsample_rows,
)
from ._geometry import Geometry, geometry, reflect, spherical_to_direction
from ._host import aligned, aligned_copy, aligned_ones, aligned_where
from ._losses import LOSSES, Loss, get_loss
from ._measurement import Measurement
from ._models import AbstractBRDF, make_model, model_class, suggest
from ._models.base import AbstractLobeBRDF
from ._result import ComparisonResult, Deferred, FitResult
from ._xla import compiler_options, filter_jit, jit

# --- solver configuration (named once) ----------------------------------------------------
SOLVERS = ("lm", "gauss-newton", "dogleg")
RTOL = 1e-8  # relative tolerance on parameter (and residual) changes, see _fit_solver
ATOL = 1e-8  # absolute tolerance of the same test: the unconstrained parameters u are O(1)
# and dimensionless, so a floor equal to RTOL (not 1e-10) keeps a parameter near u = 0 (kd =
# 0.5 is u = 0) from needing one more step than the others; measured on 24 Cook–Torrance
# fits of 10³ samples: 9.1 → 8.3 steps, parameters changed by ≤ 2e-10 (relative)
MAX_STEPS = 256  # solver steps per solve (rejected steps included)
REUSE_MIN_SLOPE = 1e-6  # |dx/du| below this (relative): recompute the final Jacobian
# Tolerance of the start solves on a subsample (see _solves_body). 3e-2, not 1e-3 (nor
# 1e-5 before it): on benchmarks/start_stage.py's corpus (48 fits: 36 of 20 simulated
# sessions, 8 000–22 050 samples, whose starts run on a subsample; 12 of 6 real and
# synthetic files, 1 439–4 096 samples, whose starts run on all of them, where START_RTOL
# does not apply) the same optimum to |Δcost|/cost ≤ 8.8e-15 and parameters within 1.6e-8
# (relative; 1e-5 → 1e-3: 1.4e-15, 2.2e-9), the best starts' steps 260 → 239 in all, the
# full-data steps 228 → 229. N = 10⁴: every start's steps 20 → 16 (1e-2: 18), whole program
# 2.63 → 2.45 ms (1e-2: 2.61; one process, interleaved, medians of 81).
# ``python benchmarks/start_stage.py --start-rtol 1e-3`` repeats the comparison (~8 min).
START_RTOL = 3e-2
START_ATOL = 1e-8
SUBSAMPLE = 4096  # up to this many values, the starts are found on all of them
# Larger data find their starts on a strided subsample of n / START_FRACTION values, at
# least START_SUBSAMPLE_MIN and at most ``subsample`` (SUBSAMPLE): the 4 start solves then
# cost about half the full-data solve instead of ~2.5× it at N = 10⁴ (4 × 4 096 values per
# step against 10⁴). Measured on benchmarks/start_stage.py's 36 simulated sessions of
# 8 000–22 050 samples (CT m 0.03–0.5, TS, Phong fitted by CT/TS): the default reaches the
# optimum of starts on 4 096 values in every case (cost within 1.1e-13: ``start_stage.py
# --subsample``; 1 024, 1 536 and 2 048 values too, within 2.1e-13); N = 10⁴ program
# 9.5 → 5.2 ms.
START_FRACTION = 8
START_SUBSAMPLE_MIN = 1024
GRID_POINTS = 48  # points of the grid over the shape parameters (all dimensions together)
N_STARTS = 4  # solver starts taken from the best grid points
COST_TIE_RTOL = 1e-12  # starts whose costs differ by less (relative) reached the same optimum
POOL_LANES = 64  # fit_many: solves stepped together in the pool of lanes (_solve_pool)
MAX_WORKERS = 2  # fit_many: threads solving parts of a pool batch at once (_run_many)
CHUNK_SIZE = 1  # fit_many without the pool (two-stage items, lanes=0): fits vectorised
# together inside its lax.map (1: a plain scan).
# Every fit of a chunk runs as many steps as its slowest. Measured on 2 CPU cores, 1024 clean
# Cook–Torrance fits of 10³ samples: chunks of 64 were ~1.4× faster (128: 1.1–1.4×, 256:
# slower), but one hard item then holds up 63 others; a plain scan stays the default.
BATCH_STARTS = 1  # fit_many's default number of starts (the best grid point): 2.3× the
# throughput of fit's N_STARTS on 256 × 10³ Cook–Torrance fits, with the same optima
RCOND = 1e-13  # eigenvalues of the scaled JᵀJ below this × the largest: not identifiable
AT_BOUND = 1e-6  # relative distance to a bound reported as "at its bound"
LOBE_MIN_SAMPLES = 5  # fewer samples inside the fitted lobe: lobe narrower than sampling
GRAZING_DEG = 60.0  # a sample is grazing when θi or θo exceeds this
GRAZING_MIN = 10  # fewer grazing samples than this: the Fresnel term is poorly constrained

FAILURE_HINTS = (
    "For BRDF fits this is usually caused by a specular lobe narrower than the angular "
    "sampling (too few samples near the mirror direction), too few grazing samples to "
    "constrain the Fresnel term (eta), or a parameter running to a bound (e.g. ks → 0 on a "
    "matte surface). Try init=..., more starts=, fixed={...} for the parameter at its "
    "bound, a simpler model, or a larger max_steps."
)


# --- the compiled program ------------------------------------------------------------------
def _program_body(cfg: _Config, base: AbstractBRDF, d: _Data, grid_u, extra_u, columns=None,
                  sub_rows=None, host_fallback: bool = False):
    """Starts → batch of solves on the subsample → refinement on all data → final Jacobian
    (:func:`_starts_body`, then :func:`_solves_body`).

    ``columns``: the start grid's model columns (:func:`_grid_columns`), when a batch
    sharing one geometry has computed them once for all items (no subsampling then).
    ``sub_rows``: the start-finding subsample's rows (:func:`_subsample_rows`), required
    when ``cfg.n_sub < cfg.n_total``. ``host_fallback``: see :func:`_finish`.
    """
    u0 = _starts_body(cfg, base, d, grid_u, extra_u, sub_rows, columns)
    return _solves_body(cfg, base, d, u0, sub_rows, host_fallback)


def _start_data(cfg: _Config, d: _Data, sub_rows) -> _Data:
    """The data the starts are found on: all of ``d``, or its subsample rows (chosen on the
    host, :func:`_subsample_rows`)."""
    if cfg.n_sub >= cfg.n_total:
        return d
    return jax.tree_util.tree_map(lambda a: a[sub_rows], d)


def _starts_body(cfg: _Config, base: AbstractBRDF, d: _Data, grid_u, extra_u, sub_rows=None,
                 columns=None) -> Array:
    """The program's first part: the solver's starts (S, P) (:func:`_start_points`)."""
    return _start_points(cfg, base, _start_data(cfg, d, sub_rows), grid_u, extra_u, columns)


def _solves_body(cfg: _Config, base: AbstractBRDF, d: _Data, u0, sub_rows=None,
                 host_fallback: bool = False) -> dict:
    """The program's second part: the solves from the starts ``u0`` (on the subsample),
    the best one refined on all data, the outputs (:func:`_finish`)."""
    from ._fit_solver import _solve  # optimistix: imported where a program is traced

    one_stage = cfg.n_sub >= cfg.n_total
    sub = _start_data(cfg, d, sub_rows)
    # The starts are solved one after another (one solve, traced and compiled once, run for
    # each start by lax.map; each stops at its own step count). Measured against solving
    # them side by side (the ninth pass's _solve_lanes: one while-loop whose vectorised
    # steps served every start until the slowest stopped), one process, the two programs
    # interleaved, medians of
    # 21: N = 10³ 1.72 → 1.47 ms, 4 000: 5.19 → 4.71, 10⁴ (starts on all): 10.6 → 10.6,
    # 16 384 (all): 15.7 → 15.1, 10⁵: 15.5 → 16.0, 1.458·10⁶: 182 → 181 ms; the first fit
    # (trace + compile) 2.24 → 1.99 s at 16 384 and 3.56 → 2.92 s at 1.458·10⁶.
    # Starts on a subsample only need their basin: its optimum differs from the full data's
    # by sampling noise far above RTOL, so they stop at the looser START_RTOL.
    keep_jtj = cfg.solver == "lm" and cfg.n_free > 0  # the LM descent holds JᵀJ (reused below)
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
    else:  # the starts ran on all data: the winner is the result, its JᵀJ the final one
        u_f, res_f, steps_f, ok_f = u_b, res_s[best], steps_s[best], ok_b
        H_u = out_s[3][best] if keep_jtj else None
        steps_start = jnp.zeros_like(steps_f)  # no separate start-finding stage
    return _finish(cfg, base, d, u_f, ok_f, H_u, res_f, steps_f, steps_start,
                   jnp.sum(steps_s), host_fallback=host_fallback)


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
    over the starts' data less (measured, N = 10⁴, starts on 1 250 samples: ~50–90 µs of a
    3–4 ms fit). A solve that ended in NaN then counts as infinitely costly (the first
    start, the best grid point or the first given start, is taken when every solve did),
    where its start's cost was evaluated before: that evaluation, a second copy of the
    model in the program, cost ~0.15 s of compiling the CLI's solves' program (1.35 →
    1.16 s, medians of 6). With ``max_steps`` 0 (no solver step, so no solver costs) the
    costs are evaluated here."""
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


def _h_direct(cfg: _Config, base: AbstractBRDF, d: _Data, x: Array) -> Array:
    """JᵀJ w.r.t. the physical parameters at ``x``, by a pass over the data."""
    return _normal_equations(cfg, base, d, x, jnp.ones_like(x))[0]


def _finish(cfg: _Config, base: AbstractBRDF, d: _Data, u_f, ok_f, H_u, res_f, steps_f,
            steps_start, steps_all, direct: bool = True, host_fallback: bool = False
            ) -> dict:
    """The program's outputs at the solution ``u_f``: values, residuals, cost, lobe
    samples and the parameters' statistics (:func:`_with_statistics`) from JᵀJ w.r.t. the
    physical parameters (from the solver's ``H_u``).

    Where ``H_u`` is not usable (a parameter at its bound, a failed solve), JᵀJ is
    evaluated directly instead (:func:`_h_direct`): here, in a ``lax.cond`` branch; or with
    ``host_fallback`` (a single fit's programs) by the host after the program, "h_usable"
    saying when (:func:`_with_direct_statistics`: a program of its own, compiled only when a
    fit needs it; as a branch, a third copy of the model and its tangents, it took ~0.1 s of
    compiling the CLI's solves' program, 1.16 → 1.06 s, medians of 6); or with
    ``direct=False`` (a batch deciding for a whole chunk, ``finish_chunk`` in
    :func:`_program_many`) for the chunks holding such an item, JᵀJ then returned as "H"
    instead of the statistics.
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
        if direct and not host_fallback:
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


def _direct_statistics(cfg: _Config, base: AbstractBRDF, d: _Data, wi, wo, x, cost,
                       n_fitted) -> dict:
    """:func:`_statistics` from JᵀJ evaluated directly at ``x`` (:func:`_h_direct`)."""
    H = _h_direct(cfg, base, _with_geometry(d, wi, wo), x)
    return _statistics(cfg, {"H": H, "cost": cost, "n_fitted": n_fitted, "x": x})


_direct_statistics_jit = filter_jit(_direct_statistics)


def _with_direct_statistics(prob: "_Problem", out: dict) -> dict:
    """A single fit's outputs ``out`` (its program run), with the statistics from JᵀJ
    evaluated directly when the solver's was not usable ("h_usable", :func:`_finish`)."""
    usable = out.pop("h_usable", None)
    if usable is None or bool(usable):
        return out
    return out | _direct_statistics_jit(prob.cfg, prob.base, prob.data, prob.wi, prob.wo,
                                        out["x"], out["cost"], out["n_fitted"])


def _with_statistics(cfg: _Config, out: dict) -> dict:
    """``out`` with :func:`_statistics` added and JᵀJ ("H") taken out (it is not a result)."""
    out = out | _statistics(cfg, out)
    del out["H"]
    return out


def _statistics(cfg: _Config, out: dict) -> dict:
    """The fitted parameters' covariance, correlation, identifiable flags, standard errors
    and bound flags from the program's outputs ``out`` (H, cost, number of fitted values,
    x; leading batch axes allowed): :func:`_covariance` with s² = 1 for a noise-normalised
    loss, else Σr²/(n − P), and :func:`_bound_flags`. Computed in the program, next to H:
    as numpy on the host they were ~70 calls per fit, measured 0.5–0.7 ms of a 10⁴-sample
    fit's 1.2–1.4 ms of Python after its program had run (cold caches)."""
    p = cfg.n_free
    if LOSSES[cfg.loss].noise_normalised:
        s2 = jnp.ones_like(out["cost"])
    else:
        s2 = 2.0 * out["cost"] / jnp.maximum(out["n_fitted"] - p, 1)
    cov, corr, ident, se = _covariance(out["H"], s2)
    at_lo, at_hi = _bound_flags(cfg, out["x"])
    return {"cov": cov, "corr": corr, "ident": ident, "se": se, "at_lo": at_lo,
            "at_hi": at_hi}


def _with_geometry(d: _Data, wi, wo) -> _Data:
    """``d`` with its geometry, computed here from the directions when deferred (``d.g``
    None: inside the program, where XLA computes only the fields the model reads)."""
    return d if d.g is not None else d._replace(g=geometry(wi, wo))


def _single_starts(cfg: _Config, base, d: _Data, grid_u, extra_u, wi, wo, sub_rows):
    """A single fit's first program: its starts (:func:`_starts_body`)."""
    return _starts_body(cfg, base, _with_geometry(d, wi, wo), grid_u, extra_u, sub_rows)


def _single_solves(cfg: _Config, base, d: _Data, u0, wi, wo, sub_rows):
    """A single fit's second program: its solves and outputs (:func:`_solves_body`)."""
    return _solves_body(cfg, base, _with_geometry(d, wi, wo), u0, sub_rows,
                        host_fallback=True)


def _single_whole(cfg: _Config, base, d: _Data, grid_u, extra_u, wi, wo, sub_rows):
    """A single fit as one program: its starts, then its solves (:func:`_program_body`)."""
    return _program_body(cfg, base, _with_geometry(d, wi, wo), grid_u, extra_u,
                         sub_rows=sub_rows, host_fallback=True)


class _SinglePrograms:
    """A single fit's compiled programs, as functions of the flat array leaves of
    (model, data, grid, given starts, wi, wo, subsample rows): ``treedef`` and ``static``
    (the non-array parts; None when every leaf is an array, as for brdffit's models: no
    ``eqx.partition`` per fit, ~0.2 ms of Python at N = 10⁴ after a program run) are fixed
    per instance, one per distinct problem structure.

    ``whole`` (:func:`_single_whole`) is the fit as one program, what a fit runs without a
    cache dir: one call, the data transferred and a deferred geometry computed once.
    Measured, one process, interleaved, medians of 101: N = 10⁴ 5.69 → 5.57 ms, 3·10⁴ 9.19
    → 8.64 ms against the two programs below; the results are the same to the bit
    (tests/test_fit_export.py compares them). ``flat_starts`` (:func:`_single_starts`) and
    ``flat_solves`` (:func:`_single_solves`) are the same fit as two smaller programs, which
    a CLI run with a cache dir exports and compiles side by side (:func:`_exported_calls`).
    Measured, N = 10⁴ (the CLI's program, one stage), export + compile + run in a fresh
    process, five each: one program 2.45–2.83 s (median 2.57), two compiled side by side
    2.21–2.51 s (2.33). Flat leaves and ``jax.jit``, not
    ``eqx.filter_jit``: the latter's per-call Python work measured ~450 µs (N = 10⁴: a
    starts' program call 1.08 ms against 0.64 ms), paid by every steady-state fit.
    """

    def __init__(self, cfg: _Config, static, treedef):
        self.cfg, self.static, self.treedef = cfg, static, treedef
        self.whole = jit(self.flat_whole)
        self._keys: dict = {}  # leaf shapes/dtypes → their _export_key

    def export_key(self, leaves) -> str:
        """:func:`_export_key` of these programs at these leaves, hashed once per leaf
        signature (it hashes the config's and the model's reprs: ~330 µs per fit at
        N = 10⁴, for every fit with a cache dir before it was kept)."""
        sig = tuple((a.shape, a.dtype) for a in leaves)
        key = self._keys.get(sig)
        if key is None:
            key = self._keys[sig] = _export_key(self.cfg, self.static, self.treedef, leaves)
        return key

    def _args(self, xs):
        tree = jax.tree_util.tree_unflatten(self.treedef, xs)
        return tree if self.static is None else eqx.combine(tree, self.static)

    def flat_starts(self, *xs):
        return _single_starts(self.cfg, *self._args(xs))

    def flat_solves(self, *xs):  # the leaves, then the starts u0
        b, d, gu, eu, wi, wo, rows = self._args(xs[:-1])
        return _single_solves(self.cfg, b, d, xs[-1], wi, wo, rows)

    def flat_whole(self, *xs):
        return _single_whole(self.cfg, *self._args(xs))


_SINGLE: dict = {}  # (cfg, static, treedef) → its _SinglePrograms


def _single_programs(cfg: _Config, static, treedef) -> _SinglePrograms:
    key = (cfg, static, treedef)
    progs = _SINGLE.get(key)
    if progs is None:
        progs = _SINGLE[key] = _SinglePrograms(cfg, static, treedef)
    return progs


# --- the single-fit programs, serialised (jax.export) next to the compilation cache --------
# A one-off fit (the CLI, one file) of at most this many samples finds its starts on all
# samples: one solver stage to trace and compile instead of two. Measured, N = 10⁴, empty
# cache: export 1.07 → 0.85 s, compile 1.92 → 1.41 s; the fit itself ~15 ms slower.
ONE_OFF_SINGLE_STAGE_N = 16384
# Up to this many samples the geometry is computed inside the fit programs (one compiled
# program less: what matters for small one-off fits); above it by its own jitted call, which
# measured faster in steady state (N = 10⁵: 26 + 2 ms instead of 34–38 ms; equal at MERL size).
DEFER_GEOMETRY_N = 32768
def _run_program(prob: "_Problem") -> dict:
    """A single fit's program (:class:`_SinglePrograms`: the whole fit), or with a cache
    dir its serialised copies as two programs, starts then solves (skips tracing them).

    A process that fits one file (the CLI) spends much of its time tracing and compiling the
    programs; with jax's persistent compilation cache on, ``jax.export`` stores each traced
    program (StableHLO, geometry included) once under the cache dir, keyed by
    :func:`_export_key`, and a later process deserialises them (their compiled code then
    comes from jax's cache), compiled side by side (:func:`_exported_calls`).
    Without a cache dir, for models defined outside brdffit (their sources are not in the
    key), or on any failure, the programs are traced as usual.
    """
    cfg, grid_u, extra_u = prob.cfg, prob.grid_u, prob.extra_u
    tree = (prob.base, prob.data, grid_u, extra_u, prob.wi, prob.wo, prob.sub_rows)
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    static = None  # every leaf an array (brdffit's models): nothing to partition out
    if not all(eqx.is_array(a) for a in leaves):
        dyn, static = eqx.partition(tree, eqx.is_array)
        leaves, treedef = jax.tree_util.tree_flatten(dyn)
    progs = _single_programs(cfg, static, treedef)

    def traced() -> dict:
        return progs.whole(*leaves)

    folder = _export_dir()
    if folder is None or not cfg.cls.__module__.startswith("brdffit."):
        return traced()
    try:
        key = progs.export_key(leaves)
        calls = _EXPORTED.get(key)
        if calls is None:
            calls = _EXPORTED[key] = _exported_calls(
                progs, leaves, folder, key, None if extra_u is None else extra_u.shape[0],
                np.result_type(*[a for a in (grid_u, extra_u) if a is not None]))
        starts, solves = calls
        return solves(*leaves, starts(*leaves))
    except Exception:  # noqa: BLE001 — a cache problem must never fail a fit
        return traced()


def _exported_calls(progs: _SinglePrograms, leaves, folder: str, key: str,
                    extra_u_rows: int | None, dtype):
    """The compiled calls of a single fit's two programs, deserialised from ``folder`` (or
    traced and stored there, :func:`_load_or_export`), compiled side by side: the solves'
    program (the larger, ~2/3 of the time) in a worker thread while this one traces and
    compiles the starts' program (XLA compiles without holding the GIL)."""
    import os
    from concurrent.futures import ThreadPoolExecutor

    # The same compiler options as the traced programs: the same numbers with and without
    # the cache. (XLA's backend optimisation level 0, which earlier passes used here for
    # small data, compiled ~0.6–1 s faster, but with the CPU loop emitters it computed
    # something else: the Phong fit of data/synthetic/phong-plastic-in-plane-noisy.csv,
    # padded as the golden fits are, ended at cost 80.5, above each of its starts
    # (24.9–37.8), not at 24.86.)
    def lowered(exp, xs):
        return jax.jit(exp.call, compiler_options=compiler_options()).lower(*xs)

    cfg = progs.cfg
    n_starts = (0 if extra_u_rows is None else extra_u_rows) + cfg.n_grid_starts
    u0 = jax.ShapeDtypeStruct((n_starts, cfg.n_free), dtype)
    exp_solves = _load_or_export(os.path.join(folder, key + "-solves.jaxexport"),
                                 progs.flat_solves, [*leaves, u0])
    # Lowered here: it is Python (and the first one initialises jax's LAPACK, importing
    # scipy); only the compile runs in the worker.
    low_solves = lowered(exp_solves, [*leaves, u0])
    with ThreadPoolExecutor(1) as pool:
        solves = pool.submit(low_solves.compile)
        exp_starts = _load_or_export(os.path.join(folder, key + "-starts.jaxexport"),
                                     progs.flat_starts, leaves)
        out = exp_starts.out_avals[0]
        if (out.shape, out.dtype) != (u0.shape, u0.dtype):
            raise ValueError(f"starts {out} do not match the solves' program's {u0}")
        starts = lowered(exp_starts, leaves).compile()
        return starts, solves.result()


# once per measurement, compiled (eager ops are slow), only the fields the model reads
_geometry_jit = jit(geometry, static_argnames="fields")
_GEOMETRY_FIELDS: dict = {}  # model pytree structure → the Geometry fields it reads


def _geometry_fields(model: AbstractBRDF) -> tuple[str, ...]:
    """The :class:`Geometry` fields the fit reads for ``model`` (its ``evaluate`` and, for
    a lobe model, ``lobe_partials`` and ``lobe_factors``), found by tracing them once per
    model structure: a field no equation of the traced functions takes is not needed.
    Measured, N = 10⁵, Cook–Torrance: the geometry 3.3 → 0.7 ms (θh's atan2 and cos α
    skipped). On any tracing problem, all fields."""
    key = jax.tree_util.tree_structure(model)
    if key in _GEOMETRY_FIELDS:
        return _GEOMETRY_FIELDS[key]
    names = Geometry._fields

    def consumers(*leaves):
        g = Geometry(*leaves)
        outs = [model.evaluate(g)]
        if isinstance(model, AbstractLobeBRDF):
            outs.append(model.lobe_partials(g))
            factors = model.lobe_factors(g)
            if factors is not None:
                outs += [factors[0]] + [fn(getattr(model, p)) for p, fn in factors[1].items()]
        return outs

    try:
        probe = jax.ShapeDtypeStruct((2,), jnp.result_type(float))
        jaxpr = jax.make_jaxpr(consumers)(*[probe] * len(names)).jaxpr
        used = {id(v) for e in jaxpr.eqns for v in e.invars} | {id(v) for v in jaxpr.outvars}
        fields = tuple(n for n, v in zip(names, jaxpr.invars, strict=True) if id(v) in used)
    except Exception:  # noqa: BLE001 — fall back to computing every field
        fields = names
    _GEOMETRY_FIELDS[key] = fields
    return fields



def _pooled(cfg: _Config, lanes: int) -> bool:
    """Whether fit_many solves a batch in the pool of lanes: one-stage items (starts on all
    samples) with a free parameter, and lanes > 0."""
    return lanes > 0 and cfg.n_sub >= cfg.n_total and cfg.n_free > 0


@filter_jit
def _program_many(cfg: _Config, base, shared, batched, grid_u, extra_u, chunk: int,
                  lanes: int = 0):
    """The same program over a batch.

    One-stage problems (starts on all samples) with free parameters and ``lanes`` > 0:
    every item's starts, then all items' solves in one pool of ``lanes`` vectorised lanes
    (:func:`_solve_pool`), then every item's best start and final quantities. Otherwise
    ``lax.map`` over chunks of ``chunk`` vectorised fits of :func:`_program_body`.
    """
    columns = None
    if cfg.shared_geometry and cfg.n_grid_starts and cfg.n_sub >= cfg.n_total:
        # The start grid's model columns depend on the geometry only: once for the batch.
        columns = _grid_columns(cfg, base, shared["g"], grid_u, batched["y"].shape[1:])

    def item_data(item):
        g = shared["g"] if cfg.shared_geometry else item["g"]
        cos_i = shared["cos_i"] if cfg.shared_geometry else item["cos_i"]
        return _Data(g, item["y"], item["sigma"], cos_i, item["weight"], item["mask"])

    if not _pooled(cfg, lanes):
        def one(item):
            return _program_body(cfg, base, item_data(item), grid_u, extra_u, columns,
                                 item.get("rows"))

        # batch_size=None: a plain scan, one fit after another (each stops at its own step
        # count); chunk > 1 vectorises chunks (faster per fit on wide hardware).
        return jax.lax.map(one, batched, batch_size=None if chunk <= 1 else chunk)

    b = batched["y"].shape[0]
    # Shared geometry and a loss the grid's linear problem matches: its normal equations by
    # matrix products (measured, 1 024 items × 10³ samples, 49 points: the whole batch program
    # 623 → 456 ms).
    feats = _grid_features(columns) if columns is not None and _exact_quadratic(cfg) else None
    u0 = jax.lax.map(lambda item: _start_points(cfg, base, item_data(item), grid_u, extra_u,
                                                columns, feats), batched, batch_size=lanes)
    n_st, p = u0.shape[1:]
    pool = _Data(shared["g"] if cfg.shared_geometry else batched["g"], batched["y"],
                 batched["sigma"], shared["cos_i"] if cfg.shared_geometry else batched["cos_i"],
                 batched["weight"], batched["mask"])
    from ._fit_solver import _solve_pool  # optimistix: imported where a program is traced

    u, res, steps, jtj = _solve_pool(cfg, base, pool, u0.reshape(b * n_st, p), lanes,
                                     per_item_geometry=not cfg.shared_geometry, group=n_st)
    keep_jtj = cfg.solver == "lm"  # the pool has a free parameter (_pooled)

    def finish(a):
        item, u0_i, u_i, res_i, steps_i, jtj_i = a
        d = item_data(item)
        u_b, best, ok_b = _best_start(cfg, base, d, u0_i, u_i)
        return _finish(cfg, base, d, u_b, ok_b, jtj_i[best] if keep_jtj else None,
                       res_i[best], steps_i[best], jnp.zeros_like(steps_i[best]),
                       jnp.sum(steps_i), direct=not keep_jtj)

    def finish_chunk(a):
        # vmapped, a lax.cond per item would run both branches for every item (a
        # select): the direct JᵀJ pass (~25 µs per 10³-sample item) runs only for chunks
        # holding an item that needs it. Measured, 1 024 items × 10³ samples: the finish
        # 80 → ~15 ms, the batch program 414 → 282–293 ms.
        out = jax.vmap(finish)(a)
        if not keep_jtj:
            return out
        usable = out.pop("h_usable")

        def fill():
            h_d = jax.vmap(lambda item, x: _h_direct(cfg, base, item_data(item), x))(
                a[0], out["x"])
            return jnp.where(usable[:, None, None], out["H"], h_d)

        out["H"] = jax.lax.cond(jnp.all(usable), lambda: out["H"], fill)
        return _with_statistics(cfg, out)  # of the final H

    sols = (u.reshape(b, n_st, p), res.reshape(b, n_st), steps.reshape(b, n_st),
            jtj.reshape(b, n_st, p, p))
    return _map_chunks(finish_chunk, (batched, u0) + sols, lanes)


def _map_chunks(fn, xs, size: int):
    """``fn`` (taking and returning pytrees with a leading batch axis) over chunks of
    ``size`` items of ``xs`` in a scan, the remainder as one smaller chunk: as
    ``lax.map(..., batch_size=size)``, but ``fn`` sees the whole chunk (it can branch on
    all of it, :func:`_program_many`'s finish)."""
    b = jax.tree_util.tree_leaves(xs)[0].shape[0]
    n, rest = divmod(b, size)
    outs = []
    if n:
        main = jax.tree_util.tree_map(
            lambda a: a[: n * size].reshape((n, size) + a.shape[1:]), xs)
        out = jax.lax.map(fn, main)
        outs.append(jax.tree_util.tree_map(lambda a: a.reshape((n * size,) + a.shape[2:]), out))
    if rest:
        outs.append(fn(jax.tree_util.tree_map(lambda a: a[n * size:], xs)))
    return outs[0] if len(outs) == 1 else jax.tree_util.tree_map(
        lambda *a: jnp.concatenate(a), *outs)


# --- preparing a problem (boundary: validation and clear errors) ---------------------------
@dataclasses.dataclass
class _Problem:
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


# Base models by (class, parameter values): fits with the same fixed / initial values (the
# defaults, most often) share one. Building one (field converters to device arrays and the
# parameter checks) measured 1.7 ms on a 2-core EPYC VM — a fifth of a 10⁴-sample fit.
_BASE_MODELS: dict = {}
BASE_MODELS_KEPT = 64


def _base_model(cls: type, vals: dict) -> tuple[AbstractBRDF, dict]:
    """(``cls(**vals)``, its ``params()``) for host values ``vals`` (floats, or numpy arrays
    per channel, already checked by :func:`_channel_value`), shared between fits."""
    key = (cls, tuple((k, v) if isinstance(v, float) else (k, v.shape, v.tobytes())
                      for k, v in vals.items()))
    hit = _BASE_MODELS.get(key)
    if hit is None:
        if len(_BASE_MODELS) >= BASE_MODELS_KEPT:
            _BASE_MODELS.pop(next(iter(_BASE_MODELS)))  # the oldest
        base = cls(**vals)
        hit = _BASE_MODELS[key] = (base, base.params())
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
    known = {p.name for p in cls.PARAMS}
    for k in values:
        if k not in known:
            raise ValueError(
                f"{what}: model '{cls.NAME}' has no parameter '{k}'{suggest(k, known)}; "
                f"its parameters are: {', '.join(p.name for p in cls.PARAMS)}"
            )
    return dict(values)


def _channel_value(p: Param, value, c: int, model: str) -> np.ndarray | float:
    """A parameter value shaped for a C-channel fit (per-channel ones broadcast to (C,))."""
    if type(value) is float and not (p.per_channel and c > 1):  # a plain scalar, as given
        p.check(value, model)
        return value
    v = np.asarray(value, dtype=float)
    p.check(v, model)
    if p.per_channel and c > 1:
        if v.ndim == 1 and v.shape[0] != c:
            raise ValueError(
                f"parameter '{p.name}' has {v.shape[0]} values, but the measurement has {c} "
                "channels"
            )
        return np.broadcast_to(v, (c,)).copy()
    if v.ndim == 1:
        if v.shape[0] != 1:
            raise ValueError(f"parameter '{p.name}' must be a scalar for a 1-channel fit")
        v = v[0]
    return float(v)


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


def _start_subsample_size(n: int, subsample: int) -> int:
    """Values the starts are found on: all ``n`` up to ``subsample``, else n / START_FRACTION
    within [START_SUBSAMPLE_MIN, subsample]."""
    if n <= subsample:
        return n
    return min(subsample, max(START_SUBSAMPLE_MIN, n // START_FRACTION))


def _prepare(
    measurement: Measurement, model, *, loss, fixed, init, starts, max_theta, weights,
    solver, rtol, atol, max_steps, subsample, pad_to=None, defer_geometry=False,
) -> _Problem:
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
    w = aligned_ones(y.shape)  # shared, read-only
    if weights is None and loss_obj.name == "ngan" and "solid_angle" in measurement.metadata:
        weights = measurement.metadata["solid_angle"]
    if weights is not None:
        w = np.asarray(weights, dtype=float)
        w = w[:, None] if w.ndim == 1 else w
        if w.shape[0] == n_orig < n:
            w = np.concatenate([w, np.ones((n - n_orig,) + w.shape[1:])])
        if w.shape[0] != n:
            raise ValueError(f"weights must have {n_orig} rows (one per sample), got {w.shape}")
        w = aligned_copy(np.broadcast_to(w, y.shape))
        if np.any(~np.isfinite(w[mask])) or np.any(w[mask] < 0):
            raise ValueError("weights must be finite and ≥ 0")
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
        vals[p.name] = _channel_value(p, v, c, cls.NAME)
    base, base_params = _base_model(cls, vals)
    # Starts: explicit ones (init, a list of starts) and/or the best points of the grid.
    extra = []
    if init is not None or instance is not None:
        extra.append(init_d)
    n_grid = N_STARTS if not extra else 0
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
                v = _channel_value(s.param, e.get(s.name, vals[s.name]), c, cls.NAME)
                row.append(np.asarray(s.param.to_unconstrained(np.atleast_1d(v)), dtype=float))
            rows.append(np.concatenate(row) if row else np.zeros(0))
        extra_u = np.stack(rows)
    grid_u = None
    if n_grid > 0:
        grid_u = _start_grid(cls, tuple(s.name for s in slots if not s.amplitude))
        n_grid = min(n_grid, len(grid_u))
    n_sub = _start_subsample_size(n, int(subsample))
    cfg = _Config(
        cls=cls, slots=tuple(slots), n_channels=c, loss=loss_obj.name, solver=solver,
        rtol=float(rtol), atol=float(atol), max_steps=int(max_steps), n_sub=n_sub,
        n_total=n, n_grid_starts=max(n_grid, 0),
    )
    sigma = measurement.sigma
    all_valid = n_valid == mask.size  # the common case: no copies with 1.0 filled in
    rows = aligned(_subsample_rows(mask, n_sub, all_valid)) if n_sub < n else None
    cos_i = aligned_copy(measurement.wi[:, 2])  # a copy (a column of wi), made once
    # Host (numpy) arrays, aligned so that the compiled programs read them in place (no
    # copy per call, see _host) — no jax.device_put (measured, N = 10⁴, these 8 arrays:
    # device_put 0.71 ms + call 0.27 ms against 0.41 ms for the call given numpy arrays,
    # before they were aligned).
    wi, wo, y_d, sigma_d, cos_i_d, w_d, mask_d, rows_d = (
        aligned(measurement.wi), aligned(measurement.wo),
        aligned(y) if all_valid else aligned_where(mask, y, 1.0),
        aligned_ones(y.shape) if sigma is None
        else aligned(sigma) if all_valid else aligned_where(mask, sigma, 1.0),
        cos_i, w, mask, rows)
    # Deferred: the fit program computes it (one compiled program less; small data only).
    if defer_geometry is None:
        defer_geometry = n <= DEFER_GEOMETRY_N
    g = None if defer_geometry else _geometry_jit(wi, wo, fields=_geometry_fields(base))
    data = _Data(g=g, y=y_d, sigma=sigma_d, cos_i=cos_i_d, weight=w_d, mask=mask_d)
    return _Problem(
        cfg=cfg, base=base, data=data, mask=mask, y=y, sigma=sigma, grid_u=grid_u,
        extra_u=extra_u, fixed={k: vals[k] for k in fixed_d}, channels=measurement.channels,
        base_params=base_params,
        labels=labels, loss=loss_obj, n_starts=len(extra) + max(n_grid, 0),
        cos_i=cos_i, cos_o=np.ascontiguousarray(measurement.wo[:, 2]), n_orig=n_orig,
        wi=wi if defer_geometry else None, wo=wo if defer_geometry else None,
        sub_rows=rows_d,
    )


# --- the parameters' statistics (computed in the program) ---------------------------------
def _covariance(H: Array, s2: Array) -> tuple[Array, Array, Array, Array]:
    """Cov = s² (JᵀJ)⁻¹ via a column-scaled eigendecomposition; undetermined → inf.

    ``H`` (..., P, P) and ``s2`` (...) may carry leading batch axes (one per fit).
    Returns (covariance, correlation, identifiable mask, standard errors).
    """
    p = H.shape[-1]
    lead = H.shape[:-2]
    if p == 0:
        z = jnp.zeros(lead + (0, 0))
        return z, z, jnp.zeros(lead + (0,), bool), jnp.zeros(lead + (0,))
    diag = jnp.diagonal(H, axis1=-2, axis2=-1)
    ok_col = diag > 0
    ds = jnp.sqrt(jnp.where(ok_col, diag, 1.0))
    outer = ds[..., :, None] * ds[..., None, :]
    evals, V = jnp.linalg.eigh(H / outer)  # a non-finite H gives NaNs, not an exception
    good = evals > RCOND * jnp.maximum(jnp.max(evals, axis=-1, keepdims=True), 0.0)
    inv_e = jnp.where(good, 1.0 / jnp.where(good, evals, 1.0), 0.0)
    inv = jnp.einsum("...ik,...k,...jk->...ij", V, inv_e, V)
    cov = s2[..., None, None] * inv / outer
    # Parameters touched by a (near-)null direction are not determined by the data.
    ident = ok_col & ~jnp.any((jnp.abs(V) > 1e-3) & ~good[..., None, :], axis=-1)
    se = jnp.sqrt(jnp.maximum(jnp.diagonal(cov, axis1=-2, axis2=-1), 0.0))
    bad = ~ident
    cov = jnp.where(bad[..., :, None] | bad[..., None, :], jnp.inf, cov)
    se = jnp.where(ident, se, jnp.inf)
    known = ident & (se > 0)
    both = known[..., :, None] & known[..., None, :]
    denom = jnp.where(both, se[..., :, None] * se[..., None, :], 1.0)  # > 0 where used
    corr = jnp.clip(jnp.where(both, cov / denom, jnp.eye(p)), -1.0, 1.0)
    return cov, corr, ident, se


def _lobe_sample_count(model: AbstractBRDF, d: _Data) -> Array:
    """Fitted values inside the specular lobe's half maximum (−1: the model has no lobe).

    The peak is the lobe at the mirror configuration for 30° incidence.
    """
    if not isinstance(model, AbstractLobeBRDF):
        return jnp.array(-1)
    wi = spherical_to_direction(jnp.deg2rad(30.0), 0.0)
    peak = jnp.max(model.lobe(geometry(wi, reflect(wi))))
    inside = (model.lobe(d.g) > 0.5 * peak) & jnp.any(d.mask, axis=1)
    return jnp.where(jnp.isfinite(peak) & (peak > 0), jnp.sum(inside), -1)


def _bound_flags(cfg: _Config, x: Array) -> tuple[Array, Array]:
    """(at lower bound, at upper bound), each (..., P), for the fitted x (..., P): within
    AT_BOUND of the range's span (unbounded above: of max(1, |x|) over the slot)."""
    lo = []
    hi = []
    for s in cfg.slots:
        p = s.param
        v = x[..., s.start : s.start + s.size]
        if p.bounded_above:
            tol = AT_BOUND * (p.upper - p.lower)
        else:
            tol = AT_BOUND * jnp.maximum(1.0, jnp.max(jnp.abs(v), axis=-1, keepdims=True))
        at_lo = v - p.lower <= tol
        lo.append(at_lo)
        hi.append(~at_lo & (p.upper - v <= tol) if p.bounded_above else jnp.zeros_like(at_lo))
    if not lo:
        return jnp.zeros(x.shape, bool), jnp.zeros(x.shape, bool)
    return jnp.concatenate(lo, axis=-1), jnp.concatenate(hi, axis=-1)


# --- turning the program's output into a FitResult ----------------------------------------
def _diagnose(prob: _Problem, x: np.ndarray, ident: np.ndarray, se: np.ndarray,
              lobe_samples: np.ndarray, n_grazing: np.ndarray, at_lo: np.ndarray,
              at_hi: np.ndarray) -> list[list[str]]:
    """Notes on each fit of a batch: parameters at a bound, undetermined parameters, a lobe
    narrower than the sampling, a poorly constrained Fresnel term (``n_grazing`` fitted
    samples beyond GRAZING_DEG). All arrays have a leading batch axis (B); ``at_lo``,
    ``at_hi`` are :func:`_bound_flags`. The conditions are tested for the whole batch at
    once and text is built only for the fits they hold for (most have none; with the lists
    in :func:`_results_from`, 1 024 results measured 77–85 → 27 ms)."""
    b = x.shape[0]
    undetermined = ~ident
    ks_slot = next((s for s in prob.cfg.slots if s.name == "ks"), None)
    ks_on = (np.ones(b, bool) if ks_slot is None
             else (x[:, ks_slot.start : ks_slot.start + ks_slot.size] > 1e-6).all(axis=1))
    narrow = ks_on & (lobe_samples >= 0) & (lobe_samples < LOBE_MIN_SAMPLES)
    eta_slot = next((s for s in prob.cfg.slots if s.name == "eta"), None)
    if eta_slot is not None:
        e = eta_slot.start
        with np.errstate(invalid="ignore", divide="ignore"):
            rel = se[:, e] / np.maximum(x[:, e] - 1.0, 1e-12)
        fresnel = (n_grazing < GRAZING_MIN) & ((rel > 0.5) | ~np.isfinite(rel))
    else:
        fresnel = np.zeros(b, bool)
    any_note = (at_lo | at_hi | undetermined).any(axis=1) | narrow | fresnel
    out: list[list[str]] = [[] for _ in range(b)]
    if not any_note.any():
        return out
    params = [s.param for s in prob.cfg.slots for _ in range(s.size)]
    for i in np.flatnonzero(any_note):
        notes = out[i]
        for lbl, p, lo, hi in zip(prob.labels, params, at_lo[i], at_hi[i], strict=True):
            if lo:
                notes.append(f"{lbl} is at its lower bound {p.lower:g}")
            elif hi:
                notes.append(f"{lbl} is at its upper bound {p.upper:g}")
        bad = [lbl for lbl, u in zip(prob.labels, undetermined[i], strict=True) if u]
        if bad:
            notes.append(
                "the data do not determine " + ", ".join(bad) + " (their standard errors are "
                "infinite; fix them with fixed={...} or use a simpler model)"
            )
        if narrow[i]:
            notes.append(
                f"only {lobe_samples[i]} samples lie inside the fitted specular lobe: the lobe "
                "is narrower than the angular sampling, so its width and height are poorly "
                "constrained (sample more densely near the mirror direction)"
            )
        if fresnel[i]:
            notes.append(
                f"only {n_grazing[i]} samples beyond {GRAZING_DEG:g}° constrain the Fresnel "
                "term: eta is poorly determined (add grazing samples or fix eta)"
            )
    return out


def _solver_message(code: int) -> str:
    """The first line of optimistix's message for a solver result code (imported here, not
    at module level: a process running a stored program need not import optimistix)."""
    import optimistix as optx

    return optx.RESULTS._index_to_message[code].split("\n")[0]


def _fitted_model(base: AbstractBRDF, cfg: _Config, x: np.ndarray) -> AbstractBRDF:
    """The model with the fitted flat parameters ``x`` (host values) set."""
    return _set(base, [s.name for s in cfg.slots], [
        jnp.asarray(x[s.start : s.start + s.size] if s.channelled else x[s.start])
        for s in cfg.slots
    ])


def _data_facts(prob: _Problem, masks, cos_i, cos_o) -> dict:
    """What the results of B fits need from their data alone (``masks`` (B, N, C),
    ``cos_i``, ``cos_o`` (B, N)) and from the problem: computed by a single fit while its
    program runs (dispatched asynchronously), so off the critical path."""
    c_grazing = math.cos(math.radians(GRAZING_DEG))
    fitted = masks[..., 0] if masks.shape[2] == 1 else masks.any(axis=2)
    # fixed parameters included; slots replaced per result (arrays copied: results own theirs)
    base_params = {k: (v.copy() if isinstance(v, np.ndarray) else v)
                   for k, v in (prob.base_params or prob.base.params()).items()}
    return {
        "n_grazing": np.count_nonzero(((cos_i < c_grazing) | (cos_o < c_grazing)) & fitted,
                                      axis=1),
        "base_params": base_params,
        "zero_se": {k: (np.zeros_like(v) if np.ndim(v) else 0.0) for k, v in base_params.items()},
    }


def _single_facts(prob: _Problem) -> dict:
    """:func:`_data_facts` of a single fit."""
    return _data_facts(prob, prob.mask[None], prob.cos_i[None], prob.cos_o[None])


def _result_from(prob: _Problem, out: dict, wall: float, facts: dict | None = None
                 ) -> FitResult:
    """The FitResult of one fit (``out``: the program's outputs, numpy or jax arrays;
    ``facts``: its :func:`_single_facts`, when already computed)."""
    batch = {k: np.asarray(v)[None] for k, v in out.items()}
    return _results_from(prob, batch, wall, prob.mask[None], prob.y[None],
                         None if prob.sigma is None else prob.sigma[None],
                         prob.cos_i[None], prob.cos_o[None],
                         facts if facts is not None else _single_facts(prob))[0]


def _results_from(prob: _Problem, out: dict, wall: float, masks, ys, sigmas, cos_i,
                  cos_o, facts: dict | None = None) -> list[FitResult]:
    """FitResults of a batch of B fits of one configuration: ``out`` holds the program's
    outputs with a leading batch axis; ``masks``, ``ys``, ``sigmas`` (B, N, C), ``cos_i``,
    ``cos_o`` (B, N) the items' data (``facts``: their :func:`_data_facts`, when already
    computed). The covariances, standard errors and bound flags come from the program
    (:func:`_statistics`); the rest is computed for the whole batch at once; each result's
    model is built on first use (:class:`Deferred`)."""
    cfg = prob.cfg
    b = masks.shape[0]
    if facts is None:
        facts = _data_facts(prob, masks, cos_i, cos_o)
    x = np.asarray(out["x"], dtype=float).reshape(b, -1)
    r = np.asarray(out["r"], dtype=float)
    f = np.asarray(out["f"], dtype=float)
    cost = np.asarray(out["cost"], dtype=float).reshape(b)
    n = np.asarray(out["n_fitted"]).reshape(b)
    p = cfg.n_free
    ss = 2.0 * cost
    dof = np.maximum(n - p, 1)
    # copies: the results own writable arrays (the program's outputs are read-only views)
    cov, corr = (np.array(out[k], dtype=float).reshape(b, p, p) for k in ("cov", "corr"))
    ident = np.asarray(out["ident"]).reshape(b, p)
    se = np.array(out["se"], dtype=float).reshape(b, p)
    chi2 = None
    if sigmas is not None:
        with np.errstate(invalid="ignore", divide="ignore"):
            z = np.where(masks, (f - ys) / sigmas, 0.0)
        chi2 = np.sum(z * z, axis=(1, 2))
    if prob.loss.noise_normalised:
        nll2 = ss
    else:
        nll2 = n * np.log(np.maximum(ss / n, 1e-300))
    aic = nll2 + 2.0 * p
    bic = nll2 + p * np.log(n)
    codes = np.asarray(out["result"]).reshape(b)
    steps = np.asarray(out["steps"]).reshape(b)
    steps_start = np.asarray(out["steps_start"]).reshape(b)
    lobe = np.asarray(out["lobe_samples"]).reshape(b)
    finite = np.asarray(out["finite"]).reshape(b)
    n_grazing, base_params, zero_se = (facts[k] for k in ("n_grazing", "base_params",
                                                          "zero_se"))
    residuals = np.where(masks, r, np.nan)[:, : prob.n_orig]
    at_lo, at_hi = (np.asarray(out[k]).reshape(b, p) for k in ("at_lo", "at_hi"))
    names = [s.name for s in cfg.slots]
    notes_all = _diagnose(prob, x, ident, se, lobe, n_grazing, at_lo, at_hi)
    # Per-item scalars as Python lists, read once (numpy scalar indexing inside the loop
    # measured half of the results' time for 10³ fits)
    x_l, se_l, cost_l, ss_l, n_l, aic_l, bic_l, dof_l = (
        a.tolist() for a in (x, se, cost, ss, n, aic, bic, dof))
    chi2_l = None if chi2 is None else chi2.tolist()
    steps_l, start_l, codes_l = steps.tolist(), steps_start.tolist(), codes.tolist()
    ok_l = (finite & (codes == 0)).tolist()
    scalar_slots = [(s.name, s.start) for s in cfg.slots if not s.channelled]
    array_slots = [(s.name, slice(s.start, s.start + s.size)) for s in cfg.slots
                   if s.channelled]
    converged_msg = f"steps (parameter changes below rtol={cfg.rtol:g})"
    results = []
    for i in range(b):
        params = dict(base_params)
        stderr = dict(zero_se)
        for name, k in scalar_slots:
            params[name] = x_l[i][k]
            stderr[name] = se_l[i][k]
        for name, seg in array_slots:
            params[name] = x[i, seg].copy()
            stderr[name] = se[i, seg].copy()
        converged = ok_l[i]
        if converged:
            msg = f"converged after {steps_l[i]} {converged_msg}"
        else:
            code = codes_l[i]
            why = _solver_message(code) if code else "non-finite cost"
            msg = f"did not converge after {steps_l[i]} steps: {why} {FAILURE_HINTS}"
        if notes_all[i]:
            msg += "; note: " + "; ".join(notes_all[i])
        c2 = None if chi2_l is None else chi2_l[i]
        results.append(FitResult(
            model=Deferred(functools.partial(_fitted_model, prob.base, cfg, x[i])) if names
            else prob.base,
            model_name=cfg.cls.NAME, params=params, stderr=stderr, covariance=cov[i],
            correlation=corr[i], param_labels=list(prob.labels), cost=cost_l[i],
            rmse=math.sqrt(ss_l[i] / n_l[i]), chi2=c2,
            reduced_chi2=None if c2 is None else c2 / dof_l[i],
            aic=aic_l[i], bic=bic_l[i], n_samples=n_l[i], n_params=p,
            converged=converged, message=msg, n_steps=steps_l[i], wall_time_s=wall,
            residuals=residuals[i], loss=prob.loss.name, channels=prob.channels,
            fixed=dict(prob.fixed), n_steps_start=start_l[i], solver=cfg.solver,
            n_starts=prob.n_starts,
        ))
    return results


# --- per-channel independent fits -----------------------------------------------------------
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


def _combine_channels(results: list[FitResult], channels: tuple[str, ...]) -> FitResult:
    p = sum(r.n_params for r in results)
    cov = np.zeros((p, p))
    corr = np.zeros((p, p))
    labels = []
    k = 0
    for r, ch in zip(results, channels, strict=True):
        q = r.n_params
        cov[k : k + q, k : k + q] = r.covariance
        corr[k : k + q, k : k + q] = r.correlation
        labels += [f"{lbl}[{ch}]" for lbl in r.param_labels]
        k += q
    names = list(results[0].params)
    chi = None if results[0].chi2 is None else sum(r.chi2 for r in results)
    n = sum(r.n_samples for r in results)
    conv = all(r.converged for r in results)
    if conv:
        msg = "converged in every channel: " + "; ".join(
            f"{ch}: {r.message}" for r, ch in zip(results, channels, strict=True)
        )
    else:
        msg = "did not converge in channel(s) " + ", ".join(
            ch for r, ch in zip(results, channels, strict=True) if not r.converged
        ) + ": " + "; ".join(f"{ch}: {r.message}" for r, ch in zip(results, channels, strict=True)
                             if not r.converged)
    return FitResult(
        model=ChannelStack(tuple(r.model for r in results)), model_name=results[0].model_name,
        params={k: np.array([float(r.params[k]) for r in results]) for k in names},
        stderr={k: np.array([float(r.stderr[k]) for r in results]) for k in names},
        covariance=cov, correlation=corr, param_labels=labels,
        cost=sum(r.cost for r in results), rmse=math.sqrt(sum(r.rmse**2 * r.n_samples
                                                              for r in results) / n),
        chi2=chi, reduced_chi2=None if chi is None else chi / max(n - p, 1),
        aic=sum(r.aic for r in results), bic=sum(r.bic for r in results), n_samples=n,
        n_params=p, converged=conv, message=msg, n_steps=max(r.n_steps for r in results),
        wall_time_s=sum(r.wall_time_s for r in results),
        residuals=np.concatenate([r.residuals for r in results], axis=1), loss=results[0].loss,
        channels=channels,
        fixed={k: np.array([float(np.asarray(r.fixed[k])) for r in results])
               for k in results[0].fixed},
        n_steps_start=max(r.n_steps_start for r in results), solver=results[0].solver,
        n_starts=results[0].n_starts, per_channel=True,
    )


# --- public API ------------------------------------------------------------------------------
def fit(
    measurement: Measurement,
    model: str | AbstractBRDF = "cook-torrance",
    *,
    loss: str | None = None,
    fixed: Mapping[str, Any] | None = None,
    init: Mapping[str, Any] | AbstractBRDF | None = None,
    starts: int | Sequence[Mapping[str, Any]] | None = None,
    max_theta: float | None = None,
    per_channel: bool = False,
    weights: np.ndarray | None = None,
    solver: str = "lm",
    rtol: float = RTOL,
    atol: float = ATOL,
    max_steps: int = MAX_STEPS,
    subsample: int = SUBSAMPLE,
    pad_to: int | None = None,
) -> FitResult:
    """Fit a BRDF model to a measurement by nonlinear least squares.

    Arguments:
      measurement: a :class:`brdffit.Measurement`; only its valid (masked-in) values are fitted.
      model: a registry name (``"cook-torrance"``, see ``brdffit.MODELS``), or a model
        instance, which is then the starting point.
      loss: a name from :data:`brdffit.LOSSES` (default ``"chi2"`` when the measurement has σ,
        else ``"relative"``).
      fixed: parameters held at given values, e.g. ``{"eta": 1.5}``.
      init: starting parameters (dict or model); replaces the default multi-start.
      starts: number of solver starts taken from the grid (default 4), or a list of
        parameter dicts to start from.
      max_theta: drop samples with θi or θo beyond this polar angle (degrees).
      per_channel: independent fits per channel (default: shape parameters shared by all
        channels, amplitudes kd, ks per channel).
      weights: optional per-sample (N,) or (N, C) weights w (residuals scaled by √w).
      solver: ``"lm"`` (Levenberg–Marquardt), ``"gauss-newton"`` or ``"dogleg"``.
      rtol, atol, max_steps: solver tolerances and step limit.
      subsample: up to this many values, the starts are found on all of them; larger data
        find them on a strided subsample of N/8 values, at least 1 024 and at most this.
      pad_to: pad the measurement with masked rows to this many samples, so that files of
        different sizes share one compiled program (results are unchanged).

    Returns a :class:`brdffit.FitResult`. Bad input raises ``ValueError``; a fit that does
    not converge is a result with ``converged=False`` and a ``message`` saying why.
    """
    t0 = time.perf_counter()
    if per_channel and measurement.n_channels > 1:
        results = [
            fit(measurement.select_channels(i), model, loss=loss, fixed=_channel_slice(fixed, i),
                init=_channel_slice(init, i), starts=starts, max_theta=max_theta,
                weights=None if weights is None else _weights_slice(weights, i),
                solver=solver, rtol=rtol, atol=atol, max_steps=max_steps, subsample=subsample,
                pad_to=pad_to)
            for i in range(measurement.n_channels)
        ]
        res = _combine_channels(results, measurement.channels)
        res.wall_time_s = time.perf_counter() - t0
        return res
    prob = _prepare(
        measurement, model, loss=loss, fixed=fixed, init=init, starts=starts,
        max_theta=max_theta, weights=weights, solver=solver, rtol=rtol, atol=atol,
        max_steps=max_steps, subsample=subsample, pad_to=pad_to,
        defer_geometry=None,
    )
    out = _run_program(prob)  # dispatched: it runs while the host gathers the data's facts
    facts = _single_facts(prob)
    # (made numpy arrays once, by _result_from)
    out = _with_direct_statistics(prob, jax.block_until_ready(out))
    return _result_from(prob, out, time.perf_counter() - t0, facts)


def _channel_slice(values, i):
    if values is None or isinstance(values, (AbstractBRDF, FitResult)):
        if values is None:
            return None
        values = values.params() if isinstance(values, AbstractBRDF) else dict(values.params)
    return {k: (np.asarray(v)[i] if np.ndim(v) else v) for k, v in values.items()}


def _weights_slice(w, i):
    w = np.asarray(w, dtype=float)
    return w[:, i] if w.ndim == 2 else w


def fit_many(
    measurements: Sequence[Measurement] | Measurement,
    model: str | AbstractBRDF = "cook-torrance",
    *,
    values: np.ndarray | None = None,
    sigma: np.ndarray | None = None,
    chunk_size: int = CHUNK_SIZE,
    lanes: int = POOL_LANES,
    workers: int | None = None,
    **options,
) -> list[FitResult]:
    """Fit one model to many measurements at once: one compiled program, not a Python loop.

    Either a sequence of measurements (grouped by shape; one compile per shape), or one
    measurement giving the geometry (and mask) shared by a stacked batch ``values`` of shape
    (B, N, C) — the per-texel case — with optional ``sigma`` of the same shape.
    ``options`` are those of :func:`fit` (except ``per_channel``); ``starts`` defaults to
    ``BATCH_STARTS`` (1: the best point of the start grid) rather than fit's 4, for
    throughput — pass ``starts=4`` for fit's behaviour.

    Items whose starts run on all their samples (at most ``subsample`` values, the
    per-texel case) are solved in a pool of ``lanes`` vectorised solves: a lane that
    finishes takes the next waiting solve, so the batch costs about its total number of
    steps / ``lanes`` vectorised steps and a hard item holds up no other. Larger items (or
    ``lanes=0``) run one after another through ``lax.map``, in vectorised chunks of
    ``chunk_size``. A pool batch of at least ``workers`` × ``lanes`` items is split into
    ``workers`` parts solved by as many threads at once (default: ``MAX_WORKERS`` or the
    number of CPUs, whichever is fewer; the results do not depend on it). Returns one
    FitResult per item, in order; ``wall_time_s`` of each is the batch's time divided by
    its size.
    """
    if workers is None:
        import os

        workers = max(1, min(MAX_WORKERS, os.cpu_count() or 1))
    for name, value, least in (("lanes", lanes, 0), ("chunk_size", chunk_size, 1),
                               ("workers", workers, 1)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < least:
            raise ValueError(f"{name} must be a whole number ≥ {least}, got {value!r}")
    if options.get("per_channel"):
        raise ValueError("fit_many does not take per_channel=True; split channels first")
    options.pop("per_channel", None)
    if options.get("starts") is None and options.get("init") is None:
        options["starts"] = BATCH_STARTS
    if isinstance(measurements, Measurement):
        if values is None:
            return [fit(measurements, model, **options)]
        vals = np.asarray(values, dtype=float)
        if vals.ndim == 2:
            vals = vals[..., None]
        m = measurements
        if vals.ndim != 3 or vals.shape[1:] != m.values.shape:
            raise ValueError(
                f"values must have shape (B, {m.n_samples}, {m.n_channels}) to share this "
                f"measurement's geometry, got {np.shape(values)}"
            )
        sig = None if sigma is None else np.broadcast_to(np.asarray(sigma, float), vals.shape)
        return _fit_batch(m, vals, sig, model, True, chunk_size, lanes, options,
                          workers=workers)
    ms = list(measurements)
    if not ms:
        return []
    for i, m in enumerate(ms):
        if not isinstance(m, Measurement):
            raise ValueError(f"measurements[{i}] is a {type(m).__name__}, not a Measurement")
    groups: dict[tuple, list[int]] = {}
    for i, m in enumerate(ms):
        key = (m.n_samples, m.n_channels, m.sigma is not None, m.channels)
        groups.setdefault(key, []).append(i)
    out: list[FitResult | None] = [None] * len(ms)
    for idx in groups.values():
        group = [ms[i] for i in idx]
        first = group[0]
        same_geo = all(
            np.array_equal(g.wi, first.wi) and np.array_equal(g.wo, first.wo) for g in group
        )
        vals = np.stack([g.values for g in group])
        sig = None if first.sigma is None else np.stack([g.sigma for g in group])
        masks = np.stack([g.mask for g in group])
        res = _fit_batch(group, vals, sig, model, same_geo, chunk_size, lanes, options,
                         masks=masks, workers=workers)
        for i, r in zip(idx, res, strict=True):
            out[i] = r
    return out  # type: ignore[return-value]


def _run_many(cfg: _Config, prob: _Problem, shared_d: dict, batched: dict, chunk: int,
              lanes: int, workers: int) -> dict:
    """:func:`_program_many` over the batch, its outputs as numpy arrays.

    A pool batch of at least ``workers`` × ``lanes`` items is cut into ``workers`` equal
    parts (the last padded by repeating its final item: one compiled program for all), run
    by that many threads at once. XLA runs one program's small loops on one core most of
    the time, so two programs keep both cores of a 2-core machine busy: measured, 1 024
    items × 10³ samples, two halves in two threads 351–375 ms against 400–412 ms as one
    program and 456–525 ms for the halves one after the other. jax compiles the program
    once for concurrent first calls.
    """
    b = batched["y"].shape[0]
    parts = min(workers, b // lanes) if _pooled(cfg, lanes) else 1

    def run(part: dict) -> dict:
        out = _program_many(cfg, prob.base, shared_d, part, prob.grid_u, prob.extra_u,
                            chunk, lanes)
        return jax.tree_util.tree_map(np.asarray, out)

    if parts <= 1:
        return run(batched)
    size = -(-b // parts)
    pad = size * parts - b
    if pad:
        batched = jax.tree_util.tree_map(
            lambda a: jnp.concatenate([a, jnp.repeat(a[-1:], pad, axis=0)]), batched)
    pieces = [jax.tree_util.tree_map(lambda a, i=i: a[i * size:(i + 1) * size], batched)
              for i in range(parts)]
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max_workers=parts) as ex:
        outs = list(ex.map(run, pieces))
    return jax.tree_util.tree_map(lambda *a: np.concatenate(a)[:b], *outs)


def _fit_batch(ms, vals, sig, model, shared, chunk, lanes, options,
               masks=None, workers=1) -> list[FitResult]:
    t0 = time.perf_counter()
    first = ms if isinstance(ms, Measurement) else ms[0]
    b = vals.shape[0]
    if masks is None:
        masks = np.broadcast_to(first.mask, vals.shape)
    masks = masks & np.isfinite(vals)
    # One problem built from the first item fixes the static configuration.
    proto = Measurement(
        wi=first.wi, wo=first.wo, values=np.where(masks[0], vals[0], 0.0),
        sigma=None if sig is None else np.where(masks[0], sig[0], 1.0),
        channels=first.channels, mask=masks[0], metadata=first.metadata,
    )
    prob_max_theta = options.pop("max_theta", None)
    prob = _prepare(
        proto, model, loss=options.pop("loss", None), fixed=options.pop("fixed", None),
        init=options.pop("init", None), starts=options.pop("starts", None),
        max_theta=prob_max_theta, weights=options.pop("weights", None),
        solver=options.pop("solver", "lm"), rtol=options.pop("rtol", RTOL),
        atol=options.pop("atol", ATOL), max_steps=options.pop("max_steps", MAX_STEPS),
        subsample=options.pop("subsample", SUBSAMPLE),
    )
    if options:
        k = next(iter(options))
        raise ValueError(f"unknown fit option '{k}'")
    cfg = dataclasses.replace(prob.cfg, shared_geometry=shared)
    # Per-item masks, built as _prepare built the prototype's (max_theta, positive data).
    item_masks = masks.copy()
    max_theta = prob_max_theta
    if max_theta is not None:
        c_max = math.cos(math.radians(float(max_theta))) - 1e-12
        for i in range(b):
            m = first if shared else ms[i]
            keep = (m.wi[:, 2] >= c_max) & (m.wo[:, 2] >= c_max)
            item_masks[i] &= keep[:, None]
    if prob.loss.positive_data:
        item_masks &= vals > 0
    n_items = item_masks.reshape(b, -1).sum(axis=1)
    if np.any(n_items <= cfg.n_free):
        i = int(np.argmax(n_items <= cfg.n_free))
        raise ValueError(f"batch item {i} has only {n_items[i]} valid values to fit")
    batched = {
        "y": jnp.asarray(np.where(item_masks, vals, 1.0)),
        "sigma": jnp.asarray(np.where(item_masks, sig, 1.0) if sig is not None
                             else np.ones_like(vals)),
        "weight": jnp.broadcast_to(prob.data.weight, vals.shape),
        "mask": jnp.asarray(item_masks),
    }
    if cfg.n_sub < cfg.n_total:  # each item's start-finding rows, as fit chooses them
        batched["rows"] = jnp.asarray(np.stack([_subsample_rows(m, cfg.n_sub)
                                                for m in item_masks]))
    shared_d = {}
    if shared:
        shared_d = {"g": prob.data.g, "cos_i": prob.data.cos_i}
    else:
        fields = _geometry_fields(prob.base)
        geos = [_geometry_jit(jnp.asarray(m.wi), jnp.asarray(m.wo), fields=fields) for m in ms]
        batched["g"] = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *geos)
        batched["cos_i"] = jnp.stack([jnp.asarray(m.wi[:, 2]) for m in ms])
    out = _run_many(cfg, prob, shared_d, batched, int(max(1, min(chunk, b))),
                    int(min(lanes, b)), workers)
    wall = (time.perf_counter() - t0) / b
    if shared:
        cos_i = np.broadcast_to(first.wi[:, 2], item_masks.shape[:2])
        cos_o = np.broadcast_to(first.wo[:, 2], item_masks.shape[:2])
    else:
        cos_i = np.stack([m.wi[:, 2] for m in ms])
        cos_o = np.stack([m.wo[:, 2] for m in ms])
    return _results_from(dataclasses.replace(prob, cfg=cfg), out, wall, item_masks, vals, sig,
                         cos_i, cos_o)


def compare(
    measurement: Measurement,
    models: Sequence[str | AbstractBRDF] | None = None,
    **options,
) -> ComparisonResult:
    """Fit several models to one measurement and rank them by AIC (BIC shown beside it).

    ``models`` defaults to every registered model; ``options`` are those of :func:`fit`
    (the same loss is used for all, so the criteria are comparable). Converged fits rank
    before non-converged ones.
    """
    from ._models import MODELS

    models = list(MODELS) if models is None else list(models)
    if not models:
        raise ValueError("compare needs at least one model")
    results = [fit(measurement, m, **options) for m in models]
    results.sort(key=lambda r: (not r.converged, r.aic))
    return ComparisonResult(results=results, criterion="aic")
