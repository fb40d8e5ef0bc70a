"""Fitting a BRDF model to a measurement: nonlinear least squares with optimistix.

The problem (seed §5.5.1, "approximation of measured data"): find the parameters p of a
model f_r(ωi → ωo; p) minimising ½ Σ r(f_model, f_meas)² for a residual r chosen from
:data:`brdffit.LOSSES`. How it is solved:

1. **Geometry once.** Cosines and half vectors of every sample are computed once per
   measurement (:func:`brdffit.geometry`); each solver step only evaluates
   ``model.evaluate(geometry)``.
2. **Flat, unconstrained parameters.** The free parameters form one flat vector u ∈ ℝ^P;
   each is mapped into its physical range by its :class:`~brdffit.Param` bijection
   (exp for [lo, ∞), sigmoid for [lo, hi]), so no solution can leave its range.
3. **Starts without a guess** (variable projection for the start only). The amplitude
   parameters (kd, ks: the per-channel ones) enter every registered model linearly, so for
   each point of a grid over the *shape* parameters (n, m, σ, η) the best amplitudes follow
   from a small weighted linear least-squares problem (bounded by active-set enumeration).
   The grid is evaluated on a strided subsample of at most ``SUBSAMPLE`` values; the
   ``N_STARTS`` best grid points are refined as one batch (``lax.map`` inside the same
   program) by the solver on the subsample, and the best of them is refined on the full data.
4. **Solver.** Levenberg–Marquardt composed from optimistix parts (its Gauss–Newton
   framework, ``ClassicalTrustRegion(high_cutoff=0.5)`` — less conservative than the
   default, measured to save steps — and a descent of our own): the damped normal equations
   (JᵀJ + λI)δ = −Jᵀr are formed as P×P matrices once per *accepted* point and solved by
   Cholesky for every trial λ, so a rejected step costs one residual evaluation. JᵀJ and
   Jᵀr are exact (forward-mode JAX) and assembled from one tangent per parameter *slot*
   (kd, ks, m, η — not per channel) and the loss's elementwise slope, streamed over blocks
   of samples, so the N×P Jacobian is never stored; the residual optimistix linearises is
   rematerialised (``jax.checkpoint``), so its loop state holds no model intermediates.
   Gauss–Newton and Dogleg (stock optimistix) are selectable.
5. **One compile** per (model, data shape, options): starts, batch of solves, refinement and
   the final Jacobian are one ``eqx.filter_jit`` program; :func:`fit_many` runs that same
   program over a batch with ``lax.map`` (chunks of ``chunk_size`` vectorised), not a
   Python loop of compiles nor a ``vmap`` of whole while-loops.

Uncertainties: with J the Jacobian of the residuals with respect to the *physical* free
parameters at the optimum, Cov = s² (JᵀJ)⁻¹ with s² = 1 for the noise-normalised ``chi2``
loss and s² = Σr²/(n − P) otherwise (Press et al., *Numerical Recipes* §15.5–15.6). Model
selection criteria treat the residuals as Gaussian: AIC = Σr² + 2P and BIC = Σr² + P ln n
when they are in units of σ; otherwise (unknown variance, profiled out)
AIC = n ln(Σr²/n) + 2P and BIC = n ln(Σr²/n) + P ln n (Burnham & Anderson 2002, §2.2).
"""

import contextlib
import dataclasses
import itertools
import math
import time
from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array

from ._constraints import Param
from ._geometry import Geometry, geometry, reflect, spherical_to_direction
from ._losses import LOSSES, Loss, get_loss
from ._measurement import Measurement
from ._models import AbstractBRDF, make_model, model_class, suggest
from ._models.base import AbstractLobeBRDF
from ._result import ComparisonResult, FitResult

# --- solver configuration (named once) ----------------------------------------------------
SOLVERS = ("lm", "gauss-newton", "dogleg")
RTOL = 1e-8  # relative tolerance on parameter and residual changes (Cauchy test)
ATOL = 1e-10  # absolute tolerance of the same test
MAX_STEPS = 256  # solver steps per solve (rejected steps included)
TRUST_HIGH_CUTOFF = 0.5  # grow the LM trust region when ratio > this (optimistix: 0.99)
NULL_STEP_RTOL = 1e-13  # a step changing the cost by less (relative) is a null step
NORMAL_BLOCK = 65536  # rows per block of the streamed JᵀJ (MERL: 67 ms; 4k–32k rows: 80–110)
REUSE_MIN_SLOPE = 1e-6  # |dx/du| below this (relative): recompute the final Jacobian
NORMAL_RIDGE = 1e-13  # relative ridge keeping JᵀJ + λI positive definite (rank-deficient J)
START_RTOL = 1e-5  # tolerance of the start solves on a subsample (see _program_body)
START_ATOL = 1e-8
SUBSAMPLE = 4096  # values used for the grid and the multi-start batch
GRID_POINTS = 48  # points of the grid over the shape parameters (all dimensions together)
N_STARTS = 4  # solver starts taken from the best grid points
CHUNK_SIZE = 1  # fits vectorised together inside fit_many's lax.map (1: a plain scan;
# measured on 2 CPU cores: chunks of 16/64 were 1.5–2× slower, every fit of a chunk runs
# as many steps as its slowest)
BATCH_STARTS = 1  # fit_many's default number of starts (the best grid point): 2.3× the
# throughput of fit's N_STARTS on 256 × 10³ Cook–Torrance fits, with the same optima
# Grid of unbounded shape parameters (e.g. the Phong exponent): decades around the default.
UNBOUNDED_DECADES = (-2.0, 3.0)
# Start amplitudes are kept this far inside their range (the exp/sigmoid maps are flat at
# a bound, where a solver could not move them again).
AMP_MARGIN = 1e-3  # fraction of the range, bounded amplitudes
AMP_FLOOR = 1e-4  # above the lower bound, unbounded amplitudes
RIDGE = 1e-12  # relative ridge on the start's linear normal equations (empty lobes)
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

    @property
    def n_free(self) -> int:
        return sum(s.size for s in self.slots)


class _Data(NamedTuple):
    """Device arrays of one measurement; every leaf has the sample axis first."""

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


def _model_values(model: AbstractBRDF, d: _Data) -> Array:
    f = model.evaluate(d.g)
    if f.ndim == 1:
        f = f[:, None]
    return jnp.broadcast_to(f, d.y.shape)


def _residual(loss: Loss, model: AbstractBRDF, d: _Data) -> Array:
    """(N, C) residuals of the loss, 0 where a value is not fitted."""
    f = _model_values(model, d)
    r = loss.residual(f, d.y, d.sigma, d.cos_i[:, None], d.weight)
    return jnp.where(d.mask, r, 0.0)


def _cost(loss: Loss, model: AbstractBRDF, d: _Data) -> Array:
    r = _residual(loss, model, d)
    return 0.5 * jnp.sum(r * r)


# --- the Jacobian, reduced to the normal equations -----------------------------------------
def _slot_tangents(cfg: _Config, model: AbstractBRDF, d: _Data):
    """Model values f (N, C) and their derivatives along every slot, T (K, N, C).

    One tangent per *slot*, not per free parameter: a per-channel parameter's tangent is
    all-ones over its channels, and since channel c of every registered model depends only
    on the channel-c amplitudes (f_c = f_c(kd_c, ks_c, shape)), T[k][:, c] is exactly
    ∂f_c/∂a_c. A 3-channel Cook–Torrance fit thus needs 4 tangents, not 8. The amplitude
    tangents are taken one by one (the lobe's shape computation gets no tangent from kd,
    ks: they enter linearly at its end), the shape tangents together (one vmapped jvp).
    """
    names = [s.name for s in cfg.slots]
    vals = {n: getattr(model, n) for n in names}

    def values_of(keys):
        def values(vs):
            return _model_values(_set(model, keys, vs), d)
        return values

    T: list = [None] * len(names)
    f = None
    for i, n in enumerate(names):
        v = vals[n]
        f, T[i] = jax.jvp(values_of([n]), ([v],), ([jnp.ones_like(v)],))
    if f is None:
        f = _model_values(model, d)
    return f, T


def _normal_block(cfg: _Config, base: AbstractBRDF, d: _Data, x: Array, dxdv: Array):
    """JᵀJ (P, P) and Jᵀr (P,) of one block of samples, J with respect to v where x = x(v)
    elementwise with slope ``dxdv`` (u-space in the solver, x-space for the covariance).

    J is assembled from the slot tangents and the loss's elementwise slope ρ'(f):
    J[(n,c), p] = ρ'(f_nc) · ∂f_nc/∂x_p · dx_p/dv_p, zero where a value is not fitted.
    """
    loss = LOSSES[cfg.loss]
    f, T = _slot_tangents(cfg, _model_from_x(cfg, base, x), d)
    r, w = jax.jvp(lambda f: loss.residual(f, d.y, d.sigma, d.cos_i[:, None], d.weight),
                   (f,), (jnp.ones_like(f),))
    ok = d.mask & jnp.isfinite(r)
    w = jnp.where(ok, w, 0.0)
    r = jnp.where(ok, r, 0.0)
    c = cfg.n_channels
    rows = []  # rows of Jᵀ, each (N, C)
    for k, s in enumerate(cfg.slots):
        t = w * T[k]
        for j in range(s.size):
            col = t if not s.channelled else jnp.where(jnp.arange(c) == j, t, 0.0)
            rows.append(col * dxdv[s.start + j])
    Jt = jnp.stack(rows).reshape(len(rows), -1)  # (P, N·C)
    Jt = jnp.where(jnp.isfinite(Jt), Jt, 0.0)
    Jr = Jt.T  # (N·C, P) row layout: measured 640 vs 740 ms per MERL-size fit
    return Jr.T @ Jr, Jr.T @ r.reshape(-1)


def _normal_equations(cfg: _Config, base: AbstractBRDF, d: _Data, x: Array, dxdv: Array):
    """JᵀJ and Jᵀr over all samples. Large data: blocks of NORMAL_BLOCK rows summed in a
    scan (plus one block for the remainder), so the N×P Jacobian is never stored."""
    n = d.y.shape[0]
    nb = n // NORMAL_BLOCK
    if nb < 2:
        return _normal_block(cfg, base, d, x, dxdv)
    m = nb * NORMAL_BLOCK

    def add(acc, i):
        # each block sliced inside the loop (slicing all blocks up front copies the data)
        db = jax.tree_util.tree_map(
            lambda a: jax.lax.dynamic_slice_in_dim(a, i * NORMAL_BLOCK, NORMAL_BLOCK), d)
        h, g = _normal_block(cfg, base, db, x, dxdv)
        return (acc[0] + h, acc[1] + g), None

    p = cfg.n_free
    zero = (jnp.zeros((p, p), x.dtype), jnp.zeros((p,), x.dtype))
    h, g = jax.lax.scan(add, zero, jnp.arange(nb))[0]
    if m < n:
        ht, gt = _normal_block(cfg, base, jax.tree_util.tree_map(lambda a: a[m:], d), x, dxdv)
        h, g = h + ht, g + gt
    return h, g


class _NormalEquations(eqx.Module):
    """u ↦ (JᵀJ, Jᵀr) of one problem in the solver's unconstrained coordinates."""

    cfg: _Config = eqx.field(static=True)
    base: AbstractBRDF
    d: _Data

    def __call__(self, u: Array):
        x, dxdu = jax.jvp(lambda u: _u_to_x(self.cfg, u), (u,), (jnp.ones_like(u),))
        return _normal_equations(self.cfg, self.base, self.d, x, dxdu)


# --- optimistix solver --------------------------------------------------------------------
class _NormalState(eqx.Module):
    jtj: Array  # (P, P) JᵀJ at the last accepted point
    jtr: Array  # (P,) Jᵀr there


class _NormalDampedNewtonDescent(optx.AbstractDescent):
    """Levenberg–Marquardt step from the P×P normal equations, formed on accepted steps only.

    optimistix's ``DampedNewtonDescent`` materialises the N×P Jacobian from the
    linearisation for every trust-region trial (accepted or rejected) and solves the
    (N+P)×P augmented system. Here ``query`` (accepted points only) evaluates JᵀJ and Jᵀr
    directly (:func:`_normal_equations`: streamed over blocks, J never stored) and every
    trial step — also after a rejection — is the P×P Cholesky solve

        (JᵀJ + λ I) δ = −Jᵀr,   λ = 1/step_size   (the same λ as optimistix's LM),

    so a rejected step costs one residual evaluation. For P ≪ N this is the
    normal-equations route (Nocedal & Wright, *Numerical Optimization* §10.3).
    """

    normal: _NormalEquations

    def init(self, y, f_info_struct):
        p = y.shape[0]
        return _NormalState(jnp.zeros((p, p), y.dtype), jnp.zeros((p,), y.dtype))

    def query(self, y, f_info, state):
        del f_info
        return _NormalState(*self.normal(y))

    def step(self, step_size, state):
        tiny = jnp.finfo(step_size.dtype).eps
        pred = step_size > tiny
        lm = jnp.where(pred, 1.0 / jnp.where(pred, step_size, 1.0), jnp.finfo(step_size.dtype).max)
        p = state.jtr.shape[0]
        scale = jnp.trace(state.jtj) / p
        A = state.jtj + (lm + NORMAL_RIDGE * scale + tiny * tiny) * jnp.eye(p)
        chol = jnp.linalg.cholesky(A)
        delta = jax.scipy.linalg.cho_solve((chol, True), state.jtr)
        ok = jnp.all(jnp.isfinite(delta))
        return -jnp.where(ok, delta, 0.0), optx.RESULTS.where(
            ok, optx.RESULTS.successful, optx.RESULTS.singular
        )


class _TrustRegion(optx.ClassicalTrustRegion):
    """optimistix's classical trust region (ratio of actual to predicted reduction), with
    two changes for the normal-equation LM:

    - the predicted reduction of a step δ from the last accepted point is the quadratic
      model δᵀJᵀr + ½ δᵀJᵀJδ from that point's normal equations (``jtj``, ``jtr``: the LM
      descent's state), exactly optimistix's ½(‖Jδ + r‖² − ‖r‖²) but without a pass over
      the data (optimistix evaluates J·δ, a Jacobian-vector product at N samples);
    - a step whose change of the cost is within rounding (|Δcost| ≤ NULL_STEP_RTOL · cost)
      is accepted, so that the Cauchy termination test runs on it; its trust radius still
      shrinks as after a rejection. Measured (Cook–Torrance, 1.46 M samples): at the
      optimum further steps change the cost by 0 (all 16 digits) while the predicted
      reduction is ~1e-20, and the plain search rejected 7 steps in a row (each a full
      residual pass) before giving up.
    """

    jtj: Array | None = None
    jtr: Array | None = None

    def predict_reduction(self, y_diff, f_info):
        if self.jtj is None:
            return super().predict_reduction(y_diff, f_info)
        return y_diff @ self.jtr + 0.5 * (y_diff @ (self.jtj @ y_diff))

    def step(self, first_step, y, y_eval, f_info, f_eval_info, state):
        size, accept, result, new_state = super().step(
            first_step, y, y_eval, f_info, f_eval_info, state)
        f_min = f_info.as_min()
        null = jnp.abs(f_eval_info.as_min() - f_min) <= NULL_STEP_RTOL * jnp.abs(f_min)
        return size, accept | null, result, new_state


def _quiet(**kwargs) -> None:
    """optimistix's verbose hook: print nothing."""


class _NormalLevenbergMarquardt(optx.AbstractGaussNewton):
    """optimistix's Gauss–Newton framework with the normal-equation LM descent above and a
    less conservative trust region (grows when the predicted reduction is reasonably met)."""

    rtol: float
    atol: float
    descent: _NormalDampedNewtonDescent
    norm: Any = optx.max_norm
    search: Any = _TrustRegion(high_cutoff=TRUST_HIGH_CUTOFF)
    verbose: Any = _quiet

    def step(self, fn, y, args, options, state, tags):
        # optimistix's Gauss–Newton step, with the trust region given the normal equations
        # of the last accepted point (the descent state) for its predicted reduction.
        ds = state.descent_state
        search = _TrustRegion(high_cutoff=self.search.high_cutoff, jtj=ds.jtj, jtr=ds.jtr)
        bound = _NormalLevenbergMarquardt(rtol=self.rtol, atol=self.atol, descent=self.descent,
                                          norm=self.norm, search=search, verbose=self.verbose)
        return super(_NormalLevenbergMarquardt, bound).step(fn, y, args, options, state, tags)


def _make_solver(cfg: _Config, base: AbstractBRDF, d: _Data):
    if cfg.solver == "lm":
        descent = _NormalDampedNewtonDescent(_NormalEquations(cfg, base, d))
        return _NormalLevenbergMarquardt(rtol=cfg.rtol, atol=cfg.atol, descent=descent)
    if cfg.solver == "gauss-newton":
        return optx.GaussNewton(rtol=cfg.rtol, atol=cfg.atol)
    return optx.Dogleg(rtol=cfg.rtol, atol=cfg.atol)


def _solve(cfg: _Config, base: AbstractBRDF, d: _Data, u0: Array, with_jtj: bool = False):
    """One least-squares solve from ``u0``: (u, result code, steps), and with ``with_jtj``
    (LM only) JᵀJ of the residuals w.r.t. u at the returned point (the solver's last
    accepted point, whose normal matrix the LM descent keeps).

    The residual handed to optimistix is rematerialised (``jax.checkpoint``): the
    linearisation optimistix takes at every trial point then stores only u, not every
    intermediate of the model (its products J·δ, used by the trust region's predicted
    reduction, recompute the model), which keeps the loop state small at large N. The LM
    descent gets JᵀJ from :func:`_normal_equations` instead of from that linearisation.
    """
    loss = LOSSES[cfg.loss]

    def residual(u):
        return _residual(loss, _model_from_u(cfg, base, u), d).reshape(-1)

    residual = jax.checkpoint(residual)  # the linearisation stores u, not intermediates

    if cfg.n_free == 0:
        return u0, jnp.array(0, dtype=jnp.int32), jnp.array(0)
    assert not with_jtj or cfg.solver == "lm"

    def fn(u, args):
        return residual(u)

    sol = optx.least_squares(fn, _make_solver(cfg, base, d), u0, max_steps=cfg.max_steps,
                             throw=False)
    out = sol.value, jnp.asarray(sol.result._value, dtype=jnp.int32), sol.stats["num_steps"]
    if with_jtj:
        return (*out, sol.state.descent_state.jtj)
    return out


# --- starting points -----------------------------------------------------------------------
def _grid_columns(cfg: _Config, base: AbstractBRDF, g: Geometry, grid_u: Array, shape):
    """Model values at every grid point of the shape parameters, split by amplitude.

    Every amplitude (kd, ks) enters the model linearly, so at grid point k
    f = f0[k] + Σ_j a_j · B[k, j] exactly, with f0 the model at zero amplitudes and B[k, j]
    the change from amplitude j = 1. Depends on the geometry only (not on the measured
    values), so a batch sharing one geometry computes it once. Returns f0 (G, N, C) and
    B (G, A, N, C).
    """
    amp = [s for s in cfg.slots if s.amplitude]
    shp = [s for s in cfg.slots if not s.amplitude]
    zeros = [_slot_value(s, jnp.zeros(s.size)) for s in amp]

    def values(m):
        f = m.evaluate(g)
        return jnp.broadcast_to(f[:, None] if f.ndim == 1 else f, shape)

    def one(us):
        shape_vals = [
            _slot_value(s, s.param.to_physical(jnp.full((s.size,), us[i])))
            for i, s in enumerate(shp)
        ]
        m0 = _set(_set(base, [s.name for s in shp], shape_vals), [s.name for s in amp], zeros)
        f0 = values(m0)
        cols = []
        for j, s in enumerate(amp):
            unit = list(zeros)
            unit[j] = _slot_value(s, jnp.ones(s.size))
            cols.append(values(_set(m0, [t.name for t in amp], unit)) - f0)
        B = jnp.stack(cols) if cols else jnp.zeros((0,) + shape, f0.dtype)
        return f0, B

    return jax.vmap(one)(grid_u)


def _grid_starts(cfg: _Config, base: AbstractBRDF, d: _Data, grid_u: Array, columns=None):
    """For every grid point of the shape parameters: best amplitudes → (u (G, P), cost (G,)).

    ``columns``: :func:`_grid_columns` of ``d``'s geometry, when already computed.
    """
    loss = LOSSES[cfg.loss]
    amp = [s for s in cfg.slots if s.amplitude]
    n_amp = len(amp)
    if columns is None:
        columns = _grid_columns(cfg, base, d.g, grid_u, d.y.shape)
    f0_all, B_all = columns
    # Local weight of each value: |∂r/∂f_model| at f_model = f_meas (1/σ for chi2, 1/f for
    # relative/log, cos θi for ngan, …), so the linear problem approximates the loss.
    ones = jnp.ones_like(d.y)

    def res_of_f(f):
        r = loss.residual(f, d.y, d.sigma, d.cos_i[:, None], d.weight)
        return jnp.where(d.mask, r, 0.0)

    _, wl = jax.jvp(
        lambda f: loss.residual(f, d.y, d.sigma, d.cos_i[:, None], d.weight), (d.y,), (ones,)
    )
    wl = jnp.where(d.mask & jnp.isfinite(wl), jnp.abs(wl), 0.0)
    c = cfg.n_channels
    lo = jnp.array([[_amp_lo(s.param)] for s in amp]).reshape(n_amp)
    hi = jnp.array([[_amp_hi(s.param)] for s in amp]).reshape(n_amp)
    # All subsets of amplitudes allowed to move off their lower bound (active sets).
    subsets = jnp.array(list(itertools.product([False, True], repeat=n_amp)), dtype=bool)

    def one(us, f0, B0):
        if n_amp:
            B = B0 * wl[None]  # (A, N, C)
            t = wl * (d.y - f0)
            M = jnp.einsum("anc,bnc->cab", B, B)  # (C, A, A)
            v = jnp.einsum("anc,nc->ca", B, t)  # (C, A)
            ridge = RIDGE * jnp.trace(M, axis1=1, axis2=2)[:, None, None] + 1e-300
            eye = jnp.eye(n_amp)

            def solve_subset(sub):
                outer = sub[:, None] & sub[None, :]
                Ms = jnp.where(outer, M, 0.0) + eye * (ridge + jnp.where(sub, 0.0, 1.0))
                vs = jnp.where(sub, v, 0.0)
                a = jnp.linalg.solve(Ms, vs[..., None])[..., 0]
                a = jnp.where(jnp.isfinite(a), a, lo)
                a = jnp.clip(jnp.where(sub, a, lo), lo, hi)
                obj = jnp.einsum("ca,cab,cb->c", a, M, a) - 2.0 * jnp.einsum("ca,ca->c", v, a)
                return a, obj

            a_all, obj_all = jax.vmap(solve_subset)(subsets)  # (S, C, A), (S, C)
            best = jnp.argmin(jnp.where(jnp.isfinite(obj_all), obj_all, jnp.inf), axis=0)
            a = a_all[best, jnp.arange(c)]  # (C, A)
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
        # The model at the start, exactly (linear in the amplitudes as they enter u).
        f = f0
        for j, s in enumerate(amp):
            x = s.param.to_physical(u[s.start : s.start + s.size])
            f = f + (x if s.channelled else x[0]) * B0[j]
        r = res_of_f(f)
        return u, 0.5 * jnp.sum(r * r)

    return jax.vmap(one)(grid_u, f0_all, B_all)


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


def _subsample_rows(mask: np.ndarray, n_sub: int) -> np.ndarray:
    """Rows of ``n_sub`` fitted samples, evenly strided over the valid ones (host side: the
    same rows as :func:`_subsample`, without a nonzero pass over the data in the program —
    measured 38 ms at 1.46 M samples)."""
    rows = np.flatnonzero(mask.any(axis=1))
    if rows.size == 0:
        rows = np.zeros(1, dtype=np.int64)
    pos = np.floor(np.arange(n_sub) * ((rows.size - 1) / max(n_sub - 1, 1))).astype(np.int64)
    return rows[pos].astype(np.int32)


def _subsample(d: _Data, n_sub: int) -> _Data:
    """``n_sub`` fitted samples, evenly strided over the valid ones (static size)."""
    n = d.y.shape[0]
    row_ok = jnp.any(d.mask, axis=1)
    n_ok = jnp.maximum(jnp.sum(row_ok), 1)
    rows = jnp.nonzero(row_ok, size=n, fill_value=0)[0]
    pos = jnp.floor(jnp.arange(n_sub) * ((n_ok - 1) / max(n_sub - 1, 1))).astype(jnp.int32)
    idx = rows[pos]
    return jax.tree_util.tree_map(lambda a: a[idx], d)


# --- the compiled program ------------------------------------------------------------------
def _program_body(cfg: _Config, base: AbstractBRDF, d: _Data, grid_u, extra_u, columns=None,
                  sub_rows=None):
    """Starts → batch of solves on the subsample → refinement on all data → final Jacobian.

    ``columns``: the start grid's model columns (:func:`_grid_columns`), when a batch
    sharing one geometry has computed them once for all items (no subsampling then).
    """
    loss = LOSSES[cfg.loss]
    if cfg.n_sub >= cfg.n_total:
        sub = d
    elif sub_rows is not None:  # rows chosen on the host (_subsample_rows)
        sub = jax.tree_util.tree_map(lambda a: a[sub_rows], d)
    else:
        sub = _subsample(d, cfg.n_sub)
    starts = [] if extra_u is None else [extra_u]
    if cfg.n_grid_starts:
        u_grid, c_grid = _grid_starts(cfg, base, sub, grid_u, columns)
        order = jnp.argsort(jnp.where(jnp.isfinite(c_grid), c_grid, jnp.inf))
        starts.append(u_grid[order[: cfg.n_grid_starts]])
    u0 = jnp.concatenate(starts, axis=0)
    # The starts run as one batch inside this program; lax.map (not vmap) so that each
    # start stops at its own step count and the while-loop is compiled once.
    # Starts on a subsample only need their basin: its optimum differs from the full data's
    # by sampling noise far above RTOL, so they stop at the looser START_RTOL.
    cfg_s = cfg if cfg.n_sub >= cfg.n_total else dataclasses.replace(
        cfg, rtol=max(cfg.rtol, START_RTOL), atol=max(cfg.atol, START_ATOL))
    u_s, res_s, steps_s = jax.lax.map(lambda u: _solve(cfg_s, base, sub, u), u0)
    steps_all = jnp.sum(steps_s)
    ok_s = jnp.all(jnp.isfinite(u_s), axis=1)
    u_s = jnp.where(ok_s[:, None], u_s, u0)  # never hand on a NaN: fall back to the start
    cost_s = jax.vmap(lambda u: _cost(loss, _model_from_u(cfg, base, u), sub))(u_s)
    best = jnp.argmin(jnp.where(jnp.isfinite(cost_s), cost_s, jnp.inf))
    u_b = u_s[best]
    H_u = None
    if cfg.n_sub < cfg.n_total:
        if cfg.solver == "lm" and cfg.n_free:
            u_f, res_f, steps_f, H_u = _solve(cfg, base, d, u_b, with_jtj=True)
        else:
            u_f, res_f, steps_f = _solve(cfg, base, d, u_b)
        ok_f = jnp.all(jnp.isfinite(u_f))
        u_f = jnp.where(ok_f, u_f, u_b)
    else:
        u_f, res_f, steps_f = u_b, res_s[best], steps_s[best]
        steps_s = jnp.zeros_like(steps_s)  # no separate start-finding stage
    x = _u_to_x(cfg, u_f)

    model = _model_from_x(cfg, base, x)
    f = _model_values(model, d)
    r = _residual(loss, model, d)
    def h_direct():
        return _normal_equations(cfg, base, d, x, jnp.ones_like(x))[0]

    if cfg.n_free and H_u is not None:
        # Reuse the solver's JᵀJ (w.r.t. u, at u_f): J_x = J_u diag(du/dx) since each x_i
        # depends on u_i alone, so H_x = H_u / (dx/du)(dx/du)ᵀ — no extra full-data pass.
        # Where a map is (nearly) flat — a parameter at its bound — or the solve failed,
        # the Jacobian w.r.t. x is evaluated directly instead.
        _, dxdu = jax.jvp(lambda u: _u_to_x(cfg, u), (u_f,), (jnp.ones_like(u_f),))
        usable = ok_f & jnp.all(jnp.abs(dxdu) > REUSE_MIN_SLOPE * (1.0 + jnp.abs(x)))
        usable &= jnp.all(jnp.isfinite(H_u))
        H = jax.lax.cond(usable, lambda: H_u / jnp.outer(dxdu, dxdu), h_direct)
    elif cfg.n_free:
        H = h_direct()
    else:
        H = jnp.zeros((0, 0))
    return {
        "u": u_f, "x": x, "result": res_f, "steps": steps_f, "steps_start": steps_s[best],
        "steps_starts_all": steps_all,  # every start's steps (diagnostics: benchmarks' floor)
        "f": f, "r": r, "H": H, "cost": 0.5 * jnp.sum(r * r),
        "lobe_samples": _lobe_sample_count(model, d),
    }


_program = eqx.filter_jit(_program_body)

# --- the single-fit program, serialised (jax.export) next to the compilation cache ---------
EXPORT_SUBDIR = "brdffit-programs"  # under jax's compilation cache dir
# A one-off fit (the CLI, one file) of at most this many samples finds its starts on all
# samples: one solver stage to trace and compile instead of two. Measured, N = 10⁴, empty
# cache: export 1.07 → 0.85 s, compile 1.92 → 1.41 s; the fit itself ~15 ms slower.
ONE_OFF_SINGLE_STAGE_N = 16384
# Up to this many samples the geometry is computed inside the fit program (one compiled
# program less: what matters for small one-off fits); above it by its own jitted call, which
# measured faster in steady state (N = 10⁵: 26 + 2 ms instead of 34–38 ms; equal at MERL size).
DEFER_GEOMETRY_N = 32768
FAST_COMPILE_N = 32768  # up to this many samples, the cached program compiles fast
_EXPORTED: dict[str, Any] = {}  # key -> jitted call of the deserialised program (per process)
_SOURCES_DIGEST: list[str] = []  # hash of brdffit's sources, computed once per process


def _export_dir() -> str | None:
    """Where serialised fit programs live: a subfolder of jax's persistent cache (when on)."""
    import os

    root = jax.config.jax_compilation_cache_dir
    if not root:
        return None
    return os.path.join(root, EXPORT_SUBDIR)


def _sources_digest() -> str:
    """sha256 of every brdffit source file: any change of the code gives new keys."""
    if not _SOURCES_DIGEST:
        import hashlib
        import pathlib

        h = hashlib.sha256()
        for f in sorted(pathlib.Path(__file__).parent.rglob("*.py")):
            h.update(f.as_posix().encode())
            h.update(f.read_bytes())
        _SOURCES_DIGEST.append(h.hexdigest())
    return _SOURCES_DIGEST[0]


def _export_key(cfg: _Config, static, treedef, leaves) -> str:
    """Hash of everything the traced program depends on: config, static model fields, the
    pytree structure, leaf shapes/dtypes, brdffit's sources and the jax version/backend."""
    import hashlib

    h = hashlib.sha256()
    for part in (repr(cfg), repr(static), repr(treedef), jax.__version__,
                 jax.default_backend(), str(jax.config.jax_enable_x64), _sources_digest()):
        h.update(part.encode())
        h.update(b"\0")
    for a in leaves:
        h.update(f"{a.shape}{a.dtype};".encode())
    return h.hexdigest()[:32]


def _load_or_export(path: str, flat, leaves):
    """The exported program at ``path``, else export it (trace once) and store it there."""
    import os

    if os.path.exists(path):
        try:
            with open(path, "rb") as fh:
                return jax.export.deserialize(bytearray(fh.read()))
        except Exception:  # noqa: BLE001 — unreadable or stale: export it again
            pass
    exp = jax.export.export(jax.jit(flat))(*leaves)
    tmp = f"{path}.{os.getpid()}.tmp"
    try:
        os.makedirs(os.path.dirname(path), exist_ok=True)
        with open(tmp, "wb") as fh:
            fh.write(exp.serialize())
        os.replace(tmp, path)  # atomic: concurrent processes never read half a file
    except Exception:  # noqa: BLE001 — a read-only cache (or no flatbuffers): run it unsaved
        with contextlib.suppress(OSError):
            os.remove(tmp)
    return exp


def _run_program(prob: "_Problem") -> dict:
    """:func:`_program`, or its serialised copy from the cache dir (skips tracing it).

    A process that fits one file (the CLI) spends much of its time tracing the program;
    with jax's persistent compilation cache on, ``jax.export`` stores the traced program
    (StableHLO, geometry included) once under the cache dir, keyed by :func:`_export_key`,
    and a later process deserialises it (its compiled code then comes from jax's cache).
    Without a cache dir, for models defined outside brdffit (their sources are not in the
    key), or on any failure, the program is traced as usual.
    """
    import os

    cfg, base, data, grid_u, extra_u = (prob.cfg, prob.base, prob.data, prob.grid_u,
                                        prob.extra_u)

    def traced() -> dict:
        if data.g is None:
            return _program_geometry(cfg, base, data, grid_u, extra_u, prob.wi, prob.wo,
                                     prob.sub_rows)
        return _program(cfg, base, data, grid_u, extra_u, sub_rows=prob.sub_rows)

    folder = _export_dir()
    if folder is None or not cfg.cls.__module__.startswith("brdffit."):
        return traced()
    try:
        dyn, static = eqx.partition((base, data, grid_u, extra_u, prob.wi, prob.wo, prob.sub_rows),
                                    eqx.is_array)
        leaves, treedef = jax.tree_util.tree_flatten(dyn)
        key = _export_key(cfg, static, treedef, leaves)
        call = _EXPORTED.get(key)
        if call is None:
            def flat(*xs):
                b, d, gu, eu, wi, wo, rows = eqx.combine(jax.tree_util.tree_unflatten(treedef, xs),
                                                   static)
                if d.g is None:
                    d = d._replace(g=geometry(wi, wo))
                return _program_body(cfg, b, d, gu, eu, sub_rows=rows)

            exp = _load_or_export(os.path.join(folder, key + ".jaxexport"), flat, leaves)
            # Small data: compiling dominates a one-off fit; XLA's backend optimisation level
            # 0 compiles it faster (measured, N = 10⁴: 2.8 → 2.1 s) for ~30 ms more per fit.
            # Large data keep the default (the fit itself dominates there).
            small = cfg.n_total <= FAST_COMPILE_N
            opts = {"xla_backend_optimization_level": 0} if small else None
            call = _EXPORTED[key] = jax.jit(exp.call, compiler_options=opts)
        return call(*leaves)
    except Exception:  # noqa: BLE001 — a cache problem must never fail a fit
        return traced()


_geometry_jit = jax.jit(geometry)  # once per measurement, compiled (eager ops are slow)



@eqx.filter_jit
def _program_geometry(cfg: _Config, base, d: _Data, grid_u, extra_u, wi, wo, sub_rows=None):
    """:func:`_program_body` with the geometry computed inside the program (``d.g`` None):
    one compiled program less, and XLA computes only the fields the model uses."""
    return _program_body(cfg, base, d._replace(g=geometry(wi, wo)), grid_u, extra_u,
                         sub_rows=sub_rows)


@eqx.filter_jit
def _program_many(cfg: _Config, base, shared, batched, grid_u, extra_u, chunk: int):
    """The same program over a batch: ``lax.map`` over chunks of ``chunk`` vectorised fits."""

    columns = None
    if cfg.shared_geometry and cfg.n_grid_starts and cfg.n_sub >= cfg.n_total:
        # The start grid's model columns depend on the geometry only: once for the batch.
        columns = _grid_columns(cfg, base, shared["g"], grid_u, batched["y"].shape[1:])

    def one(item):
        g = shared["g"] if cfg.shared_geometry else item["g"]
        cos_i = shared["cos_i"] if cfg.shared_geometry else item["cos_i"]
        d = _Data(g, item["y"], item["sigma"], cos_i, item["weight"], item["mask"])
        return _program_body(cfg, base, d, grid_u, extra_u, columns)

    # batch_size=None: a plain scan, one fit after another (each stops at its own step
    # count); chunk > 1 vectorises chunks (faster per fit on wide hardware, slower to compile).
    return jax.lax.map(one, batched, batch_size=None if chunk <= 1 else chunk)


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
    wi: Any = None  # (N, 3) device directions when the geometry is deferred (data.g None)
    wo: Any = None
    sub_rows: Any = None  # (n_sub,) rows of the start-finding subsample (None: all rows)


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
    mask = measurement.mask.copy()
    y = measurement.values
    if loss_obj.positive_data:
        mask &= y > 0
    w = np.ones_like(y)
    if weights is None and loss_obj.name == "ngan" and "solid_angle" in measurement.metadata:
        weights = measurement.metadata["solid_angle"]
    if weights is not None:
        w = np.asarray(weights, dtype=float)
        w = w[:, None] if w.ndim == 1 else w
        if w.shape[0] == n_orig < n:
            w = np.concatenate([w, np.ones((n - n_orig,) + w.shape[1:])])
        if w.shape[0] != n:
            raise ValueError(f"weights must have {n_orig} rows (one per sample), got {w.shape}")
        w = np.broadcast_to(w, y.shape).copy()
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
    n_valid = int(mask.sum())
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
    base = cls(**vals)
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
        extra_u = jnp.asarray(np.stack(rows))
    grid_u = None
    if n_grid > 0:
        shape_slots = [s for s in slots if not s.amplitude]
        per_dim = max(2, round(GRID_POINTS ** (1.0 / len(shape_slots)))) if shape_slots else 1
        axes = [
            np.asarray(s.param.to_unconstrained(_grid_values(s.param, per_dim)), dtype=float)
            for s in shape_slots
        ]
        if shape_slots:
            pts = np.array(list(itertools.product(*axes)), dtype=float)
        else:
            pts = np.zeros((1, 0))  # amplitudes only: the linear start is the whole grid
        n_grid = min(n_grid, len(pts))
        grid_u = jnp.asarray(pts)
    n_sub = min(n, int(subsample))
    cfg = _Config(
        cls=cls, slots=tuple(slots), n_channels=c, loss=loss_obj.name, solver=solver,
        rtol=float(rtol), atol=float(atol), max_steps=int(max_steps), n_sub=n_sub,
        n_total=n, n_grid_starts=max(n_grid, 0),
    )
    sigma = measurement.sigma
    rows = _subsample_rows(mask, n_sub) if n_sub < n else None
    # One transfer for all arrays (measured at 10⁵ samples: 1.3 ms instead of 4.1 ms).
    wi, wo, y_d, sigma_d, cos_i_d, w_d, mask_d, rows_d = jax.device_put((
        measurement.wi, measurement.wo, np.where(mask, y, 1.0),
        np.where(mask, sigma, 1.0) if sigma is not None else np.ones_like(y),
        measurement.wi[:, 2].copy(), w, mask, rows))
    # Deferred: the fit program computes it (one compiled program less; small data only).
    if defer_geometry is None:
        defer_geometry = n <= DEFER_GEOMETRY_N
    g = None if defer_geometry else _geometry_jit(wi, wo)
    data = _Data(g=g, y=y_d, sigma=sigma_d, cos_i=cos_i_d, weight=w_d, mask=mask_d)
    return _Problem(
        cfg=cfg, base=base, data=data, mask=mask, y=y, sigma=sigma, grid_u=grid_u,
        extra_u=extra_u, fixed={k: vals[k] for k in fixed_d}, channels=measurement.channels,
        labels=labels, loss=loss_obj, n_starts=len(extra) + max(n_grid, 0),
        cos_i=measurement.wi[:, 2].copy(), cos_o=measurement.wo[:, 2].copy(), n_orig=n_orig,
        wi=wi if defer_geometry else None, wo=wo if defer_geometry else None,
        sub_rows=rows_d,
    )


# --- turning the program's output into a FitResult ----------------------------------------
def _covariance(H: np.ndarray, s2: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cov = s² (JᵀJ)⁻¹ via a column-scaled eigendecomposition; undetermined → inf.

    Returns (covariance, correlation, identifiable mask).
    """
    p = H.shape[0]
    if p == 0:
        return np.zeros((0, 0)), np.zeros((0, 0)), np.zeros(0, bool)
    dscale = np.sqrt(np.clip(np.diag(H), 0.0, None))
    ok_col = dscale > 0
    ds = np.where(ok_col, dscale, 1.0)
    Hn = H / np.outer(ds, ds)
    evals, V = np.linalg.eigh(Hn)
    good = evals > RCOND * max(evals.max(), 0.0)
    inv = (V[:, good] / evals[good]) @ V[:, good].T
    cov = s2 * inv / np.outer(ds, ds)
    # Parameters touched by a (near-)null direction are not determined by the data.
    ident = ok_col & ~np.any(np.abs(V[:, ~good]) > 1e-3, axis=1)
    se = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    cov[~ident, :] = np.inf
    cov[:, ~ident] = np.inf
    se = np.where(ident, se, np.inf)
    corr = np.eye(p)
    both = np.outer(ident & (se > 0), ident & (se > 0))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = np.where(both, cov / np.outer(se, se), np.where(np.eye(p, dtype=bool), 1.0, 0.0))
    return cov, np.clip(corr, -1.0, 1.0), ident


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


def _diagnose(prob: _Problem, x: np.ndarray, ident: np.ndarray, se: np.ndarray,
              lobe_samples: int) -> list:
    notes = []
    for s in prob.cfg.slots:
        p = s.param
        v = x[s.start : s.start + s.size]
        span = (p.upper - p.lower) if p.bounded_above else max(1.0, float(np.max(np.abs(v))))
        lab = prob.labels[s.start : s.start + s.size]
        for lbl, vi in zip(lab, v, strict=True):
            if vi - p.lower <= AT_BOUND * span:
                notes.append(f"{lbl} is at its lower bound {p.lower:g}")
            elif p.bounded_above and p.upper - vi <= AT_BOUND * span:
                notes.append(f"{lbl} is at its upper bound {p.upper:g}")
    bad = [lbl for lbl, ok in zip(prob.labels, ident, strict=True) if not ok]
    if bad:
        notes.append(
            "the data do not determine " + ", ".join(bad) + " (their standard errors are "
            "infinite; fix them with fixed={...} or use a simpler model)"
        )
    row_ok = prob.mask.any(axis=1)
    ks_slot = next((s for s in prob.cfg.slots if s.name == "ks"), None)
    ks_on = ks_slot is None or np.all(x[ks_slot.start : ks_slot.start + ks_slot.size] > 1e-6)
    if ks_on:
        k = lobe_samples
        if 0 <= k < LOBE_MIN_SAMPLES:
            notes.append(
                f"only {k} samples lie inside the fitted specular lobe: the lobe is narrower "
                "than the angular sampling, so its width and height are poorly constrained "
                "(sample more densely near the mirror direction)"
            )
    eta_slot = next((s for s in prob.cfg.slots if s.name == "eta"), None)
    if eta_slot is not None:
        c_grazing = math.cos(math.radians(GRAZING_DEG))
        grazing = (prob.cos_i < c_grazing) | (prob.cos_o < c_grazing)
        n_graz = int(np.sum(grazing & row_ok))
        rel = se[eta_slot.start] / max(x[eta_slot.start] - 1.0, 1e-12)
        if n_graz < GRAZING_MIN and (rel > 0.5 or not np.isfinite(rel)):
            notes.append(
                f"only {n_graz} samples beyond {GRAZING_DEG:g}° constrain the Fresnel term: "
                "eta is poorly determined (add grazing samples or fix eta)"
            )
    return notes


def _result_from(prob: _Problem, out: dict, wall: float) -> FitResult:
    cfg = prob.cfg
    x = np.asarray(out["x"], dtype=float)
    r = np.asarray(out["r"], dtype=float)
    f = np.asarray(out["f"], dtype=float)
    cost = float(out["cost"])
    n = int(prob.mask.sum())
    p = cfg.n_free
    ss = 2.0 * cost
    dof = max(n - p, 1)
    s2 = 1.0 if prob.loss.noise_normalised else ss / dof
    cov, corr, ident = _covariance(np.asarray(out["H"], dtype=float), s2)
    se_flat = np.sqrt(np.clip(np.diag(cov), 0.0, None)) if p else np.zeros(0)
    model = _set(prob.base, [s.name for s in cfg.slots], [
        jnp.asarray(x[s.start : s.start + s.size] if s.channelled else x[s.start])
        for s in cfg.slots
    ])
    params = model.params()
    stderr = {k: (np.zeros_like(v) if np.ndim(v) else 0.0) for k, v in params.items()}
    for s in cfg.slots:
        seg = se_flat[s.start : s.start + s.size]
        stderr[s.name] = seg.copy() if s.channelled else float(seg[0])
    chi2 = red = None
    if prob.sigma is not None:
        chi2 = float(np.sum(((f - prob.y) / prob.sigma)[prob.mask] ** 2))
        red = chi2 / dof
    if prob.loss.noise_normalised:
        nll2 = ss
    else:
        nll2 = n * math.log(max(ss / n, 1e-300))
    aic = nll2 + 2.0 * p
    bic = nll2 + p * math.log(n)
    code = int(out["result"])
    finite = np.all(np.isfinite(x)) and math.isfinite(cost)
    converged = bool(code == 0 and finite)
    steps = int(out["steps"])
    notes = _diagnose(prob, x, ident, se_flat, int(out["lobe_samples"]))
    if converged:
        msg = (f"converged after {steps} steps (changes in parameters and residuals below "
               f"rtol={cfg.rtol:g})")
    else:
        why = optx.RESULTS._index_to_message[code].split("\n")[0] if code else "non-finite cost"
        msg = f"did not converge after {steps} steps: {why} {FAILURE_HINTS}"
    if notes:
        msg += "; note: " + "; ".join(notes)
    residuals = np.where(prob.mask, r, np.nan)[: prob.n_orig]
    return FitResult(
        model=model, model_name=cfg.cls.NAME, params=params, stderr=stderr, covariance=cov,
        correlation=corr, param_labels=list(prob.labels), cost=cost,
        rmse=math.sqrt(ss / n), chi2=chi2, reduced_chi2=red, aic=aic, bic=bic, n_samples=n,
        n_params=p, converged=converged, message=msg, n_steps=steps, wall_time_s=wall,
        residuals=residuals, loss=prob.loss.name, channels=prob.channels,
        fixed=dict(prob.fixed), n_steps_start=int(out["steps_start"]), solver=cfg.solver,
        n_starts=prob.n_starts,
    )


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
      subsample: values used to find the starts (larger data: a strided subsample).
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
    out = _run_program(prob)
    out = jax.tree_util.tree_map(np.asarray, out)
    return _result_from(prob, out, time.perf_counter() - t0)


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
    **options,
) -> list[FitResult]:
    """Fit one model to many measurements at once: one compiled program, not a Python loop.

    Either a sequence of measurements (grouped by shape; one compile per shape), or one
    measurement giving the geometry (and mask) shared by a stacked batch ``values`` of shape
    (B, N, C) — the per-texel case — with optional ``sigma`` of the same shape.
    ``options`` are those of :func:`fit` (except ``per_channel``); ``starts`` defaults to
    ``BATCH_STARTS`` (1: the best point of the start grid) rather than fit's 4, for
    throughput — pass ``starts=4`` for fit's behaviour. Fits run through ``lax.map`` in
    vectorised chunks of ``chunk_size``. Returns one FitResult per item, in
    order; ``wall_time_s`` of each is the batch's time divided by its size.
    """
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
        return _fit_batch(m, vals, sig, model, True, chunk_size, options)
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
        res = _fit_batch(group, vals, sig, model, same_geo, chunk_size, options, masks=masks)
        for i, r in zip(idx, res, strict=True):
            out[i] = r
    return out  # type: ignore[return-value]


def _fit_batch(ms, vals, sig, model, shared, chunk, options, masks=None) -> list[FitResult]:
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
    shared_d = {}
    if shared:
        shared_d = {"g": prob.data.g, "cos_i": prob.data.cos_i}
    else:
        geos = [_geometry_jit(jnp.asarray(m.wi), jnp.asarray(m.wo)) for m in ms]
        batched["g"] = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *geos)
        batched["cos_i"] = jnp.stack([jnp.asarray(m.wi[:, 2]) for m in ms])
    out = _program_many(cfg, prob.base, shared_d, batched, prob.grid_u, prob.extra_u,
                        int(max(1, min(chunk, b))))
    out = jax.tree_util.tree_map(np.asarray, out)
    wall = (time.perf_counter() - t0) / b
    results = []
    for i in range(b):
        item = {k: v[i] for k, v in out.items()}
        m_i = first if shared else ms[i]
        p_i = dataclasses.replace(
            prob, cfg=cfg, mask=item_masks[i], y=vals[i],
            sigma=None if sig is None else sig[i],
            cos_i=m_i.wi[:, 2], cos_o=m_i.wo[:, 2],
        )
        results.append(_result_from(p_i, item, wall))
    return results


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
