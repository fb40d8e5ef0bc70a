"""The least-squares solver of a fit: brdffit's own Levenberg–Marquardt loop.

The damped normal equations (JᵀJ + λ s I) δ = −Jᵀr, s = trace(JᵀJ)/P, are formed by
:mod:`.normal` (one forward-mode tangent per parameter slot, streamed over blocks of samples:
the N×P Jacobian is never stored) and solved by a small Cholesky (:mod:`.linalg`). A classical
trust region (ratio of actual to predicted reduction; Nocedal & Wright, *Numerical
Optimization*, 2nd ed., Alg. 4.1) sets λ = 1/(trust size). The state is a tuple of arrays, so a
solve is one ``lax.while_loop`` and a pool of solves is a ``vmap`` of its step.

The loop is the one optimistix's ``AbstractGaussNewton`` runs with a ``ClassicalTrustRegion``
(optimistix 0.1), written out so that brdffit reads no private solver state:
``tests/test_fit_solver.py`` checks it bit for bit against that composition. Termination:
optimistix's Cauchy test on the accepted step (|Δu| ≤ atol + rtol|u| and the same on ‖r‖, i.e. a
relative change of the cost), plus an undamped Gauss–Newton step from an accepted point that
passes the same test on u (MINPACK's x-tolerance, applied before the step is taken).

"gauss-newton" and "dogleg" are optimistix's stock solvers, driven through their public
``init``/``step``/``terminate`` methods; their result values are mapped to brdffit's codes
(:data:`RESULT_MESSAGES`) by public comparisons.
"""

import functools
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array

from .._losses import LOSSES
from .._models import AbstractBRDF
from .defaults import (
    NORMAL_RIDGE,
    NULL_STEP_RTOL,
    TAIL_NARROWING,
    TRUST_HIGH_CONSTANT,
    TRUST_HIGH_CUTOFF,
    TRUST_INITIAL_SIZE,
    TRUST_LOW_CONSTANT,
    TRUST_LOW_CUTOFF,
)
from .linalg import block_arrow_solve, spd_solve
from .normal import _block_layout, _NormalEquations
from .problem import _Config, _cost, _Data, _model_from_u, _residual

# --- result codes (brdffit's own: carried out of compiled programs as int32) -----------------
SUCCESSFUL = 0
MAX_STEPS_REACHED = 1
NONFINITE = 2
SINGULAR = 3
SOLVER_FAILED = 4  # any other result of an optimistix solver
RESULT_MESSAGES = {
    SUCCESSFUL: "",
    MAX_STEPS_REACHED: "the maximum number of steps was reached (max_steps).",
    NONFINITE: "non-finite values (NaN or inf) appeared in the solve.",
    SINGULAR: "the damped normal equations could not be solved (a singular or non-finite "
              "JᵀJ).",
    SOLVER_FAILED: "the optimistix solver reported a failure.",
}


def result_message(code: int) -> str:
    """The sentence for a result code of :func:`_solve`."""
    return RESULT_MESSAGES.get(int(code), f"unknown solver result {int(code)}")


def _stock_code(result) -> Array:
    """An optimistix ``RESULTS`` value as one of brdffit's codes (public ``==`` only)."""
    import optimistix as optx

    R = optx.RESULTS
    return jnp.select(
        [result == R.successful, result == R.nonlinear_max_steps_reached,
         result == R.nonfinite, result == R.singular],
        [jnp.int32(c) for c in (SUCCESSFUL, MAX_STEPS_REACHED, NONFINITE, SINGULAR)],
        jnp.int32(SOLVER_FAILED))


# --- the Levenberg–Marquardt loop ----------------------------------------------------------
def _mean_curvature(jtj: Array) -> Array:
    """s = trace(JᵀJ)/P: the scale of the LM damping and of the ridge (NORMAL_RIDGE · s)."""
    return jnp.trace(jtj) / jtj.shape[0]


def _max_norm(x: Array) -> Array:
    return jnp.max(jnp.abs(x))


class _LMState(NamedTuple):
    """One LM solve between steps (arrays only: vmappable as it is)."""

    first_step: Array  # () bool: no point evaluated yet
    u_eval: Array  # (P,) the trial point the next step evaluates
    step_size: Array  # () trust-region size; λ = s / step_size
    rnorm: Array  # (1,) ‖r‖ at the last accepted point
    jtj: Array  # (P, P) JᵀJ there
    jtr: Array  # (P,) Jᵀr there
    terminate: Array  # () bool
    result: Array  # () int32 code of the last step
    steps_since_acceptance: Array  # () int


def _lm_init(u: Array) -> _LMState:
    p = u.shape[0]
    return _LMState(
        first_step=jnp.array(True), u_eval=u, step_size=jnp.array(TRUST_INITIAL_SIZE),
        rnorm=jnp.zeros((1,), u.dtype), jtj=jnp.zeros((p, p), u.dtype),
        jtr=jnp.zeros((p,), u.dtype), terminate=jnp.array(False),
        result=jnp.array(SUCCESSFUL, jnp.int32), steps_since_acceptance=jnp.array(0))


def _lm_damped_step(step_size: Array, jtj: Array, jtr: Array, solve=spd_solve
                    ) -> tuple[Array, Array]:
    """δ = −(JᵀJ + (λ + ridge) s I)⁻¹ Jᵀr with λ = 1/step_size, and its result code
    (``solve``: the SPD solve, :func:`_spd_solver`)."""
    tiny = jnp.finfo(step_size.dtype).eps
    pred = step_size > tiny
    p = jtr.shape[0]
    scale = _mean_curvature(jtj)
    lm = jnp.where(pred, scale / jnp.where(pred, step_size, 1.0), jnp.finfo(step_size.dtype).max)
    A = jtj + (lm + NORMAL_RIDGE * scale + tiny * tiny) * jnp.eye(p)
    delta = solve(A, jtr)  # NaN where A is not positive definite
    ok = jnp.all(jnp.isfinite(delta))
    return -jnp.where(ok, delta, 0.0), jnp.where(ok, SUCCESSFUL, SINGULAR).astype(jnp.int32)


def _spd_solver(cfg: _Config):
    """The SPD solve of a problem's damped normal equations: the block-arrow elimination
    (:func:`.linalg.block_arrow_solve`) for a multi-channel fit with per-channel amplitudes
    too large for the unrolled Cholesky, :func:`.linalg.spd_solve` otherwise."""
    layout = _block_layout(cfg)
    if layout is None:
        return spd_solve
    return functools.partial(block_arrow_solve, *layout)


def _lm_step(fn, u: Array, s: _LMState, rtol: float, atol: float, solve=spd_solve
             ) -> tuple[Array, _LMState]:
    """One LM step from the accepted point ``u``: evaluate the trial point, accept or reject
    it by the trust-region ratio, test termination, propose the next trial point
    (``solve``: the SPD solve of the normal equations, :func:`_spd_solver`).

    ``fn(u) -> (‖r‖ as a (1,) vector, (JᵀJ, Jᵀr))``, all from one model evaluation.
    """
    r_eval, (jtj_e, jtr_e) = fn(s.u_eval)
    # Trust region: predicted reduction δᵀJᵀr + ½ δᵀJᵀJδ from the last accepted point's normal
    # equations (the quadratic model ½‖Jδ + r‖² − ½‖r‖², without a pass over the data).
    diff = s.u_eval - u
    predicted = diff @ s.jtr + 0.5 * (diff @ (s.jtj @ diff))
    f_min = 0.5 * jnp.sum(s.rnorm * s.rnorm)
    f_min_eval = 0.5 * jnp.sum(r_eval * r_eval)
    actual = f_min_eval - f_min  # negative when the cost decreased
    accept = actual <= TRUST_LOW_CUTOFF * predicted
    good = (actual < TRUST_HIGH_CUTOFF * predicted) & (predicted < 0) & ~s.first_step
    accept = accept | s.first_step
    mul = jnp.where(good, TRUST_HIGH_CONSTANT, 1.0)
    mul = jnp.where(accept, mul, TRUST_LOW_CONSTANT)
    step_size = mul * s.step_size
    # A step that changes the cost only within rounding is accepted (so that the termination
    # test runs on it); its trust size still shrinks as after a rejection.
    accept = accept | (jnp.abs(actual) <= NULL_STEP_RTOL * jnp.abs(f_min))
    # Cauchy test on the accepted step: small in u and in ‖r‖.
    cauchy = ((_max_norm(jnp.abs(diff) / (atol + rtol * jnp.abs(s.u_eval))) < 1)
              & (_max_norm(jnp.abs(r_eval - s.rnorm) / (atol + rtol * jnp.abs(r_eval))) < 1))
    u_new = jnp.where(accept, s.u_eval, u)
    rnorm = jnp.where(accept, r_eval, s.rnorm)
    jtj = jnp.where(accept, jtj_e, s.jtj)
    jtr = jnp.where(accept, jtr_e, s.jtr)
    terminate = accept & cauchy
    delta, result = _lm_damped_step(step_size, jtj, jtr, solve)
    # Gauss–Newton test at a freshly accepted point: the undamped step −(JᵀJ)⁻¹Jᵀr would move u
    # less than the tolerance (NaN when JᵀJ is not positive definite: no stop).
    ridge = NORMAL_RIDGE * _mean_curvature(jtj) * jnp.eye(jtr.shape[0])
    gn = solve(jtj + ridge, jtr)
    small = _max_norm(jnp.abs(gn) / (atol + rtol * jnp.abs(u_new))) < 1
    terminate = terminate | (accept & small)
    state = _LMState(
        first_step=jnp.array(False), u_eval=u_new + delta, step_size=step_size, rnorm=rnorm,
        jtj=jtj, jtr=jtr, terminate=terminate, result=result,
        steps_since_acceptance=jnp.where(accept, 0, s.steps_since_acceptance + 1))
    return u_new, state


# --- the function a solver minimises --------------------------------------------------------
def _solver_residual(cfg: _Config, base: AbstractBRDF, d: _Data):
    """u ↦ the residual vector (N·C,) as the stock solvers see it, rematerialised
    (``jax.checkpoint``: a linearisation of it stores u, not the model's intermediates)."""
    loss = LOSSES[cfg.loss]

    def residual(u):
        return _residual(loss, _model_from_u(cfg, base, u), d).reshape(-1)

    return jax.checkpoint(residual)


def _solver_fn(cfg: _Config, base: AbstractBRDF, d: _Data):
    """u ↦ what the solver evaluates at a point.

    LM: (‖r‖ as a one-element vector, (JᵀJ, Jᵀr)), all from one model evaluation streamed over
    blocks of samples (:class:`.normal._NormalEquations`): the loop state holds nothing per
    sample, and the Cauchy test on ‖r‖ is a relative change of the cost (MINPACK's ftol).
    Stock solvers: the rematerialised residual vector (N·C,) (:func:`_solver_residual`).
    """
    if cfg.solver == "lm":
        normal = _NormalEquations(cfg, base, d)

        def fused(u):
            h, g, ss = normal(u, with_cost=True)
            return jnp.sqrt(ss)[None], (h, g)

        return fused
    return _solver_residual(cfg, base, d)


def _stock_solver(cfg: _Config):
    import optimistix as optx

    if cfg.solver == "gauss-newton":
        return optx.GaussNewton(rtol=cfg.rtol, atol=cfg.atol)
    return optx.Dogleg(rtol=cfg.rtol, atol=cfg.atol)


class _SolverOps(eqx.Module):
    """One solve's ``init`` / ``step`` (with its termination test) / ``jtj`` / ``cost``, with
    the data ``d`` as an argument so that callers map them over starts or over items.

    LM is :func:`_lm_step`; the stock solvers are optimistix's public ``init``/``step``/
    ``terminate``, as its ``iterative_solve`` calls them."""

    cfg: _Config = eqx.field(static=True)
    base: AbstractBRDF
    n_res: int = eqx.field(static=True)  # residuals per problem (N·C) of a stock solver

    def init(self, u: Array, d: _Data):
        if self.cfg.solver == "lm":
            return _lm_init(u)
        f_struct = jax.ShapeDtypeStruct((self.n_res,), u.dtype)
        return _stock_solver(self.cfg).init(self._stock_fn, u, d, {}, f_struct, None,
                                            frozenset())

    def _stock_fn(self, u, d):
        return _solver_fn(self.cfg, self.base, d)(u), None

    def step(self, u: Array, state, d: _Data, tol=None):
        """(u', state', stop, result code): one solver step and its termination test.
        ``tol``: (rtol, atol) as arrays, for an LM solve whose tolerances are data of the
        program (:func:`_solve`); None: the config's."""
        if self.cfg.solver == "lm":
            rtol, atol = (self.cfg.rtol, self.cfg.atol) if tol is None else tol
            u_new, state = _lm_step(_solver_fn(self.cfg, self.base, d), u, state, rtol, atol,
                                    _spd_solver(self.cfg))
            term, code = state.terminate, state.result
        else:
            solver = _stock_solver(self.cfg)
            u_new, state, _ = solver.step(self._stock_fn, u, d, {}, state, frozenset())
            term, res = solver.terminate(self._stock_fn, u, d, {}, state, frozenset())
            code = _stock_code(res)
        # As optimistix's iterative_solve: the point the step started from must be finite.
        code = jnp.where(jnp.all(jnp.isfinite(u)), code, NONFINITE).astype(jnp.int32)
        return u_new, state, term, code

    def jtj(self, state) -> Array:
        """JᵀJ (w.r.t. u) at the last accepted point (LM only)."""
        return state.jtj

    def cost(self, state) -> Array:
        """½‖r‖² at the last accepted point, as the LM solver evaluated it."""
        return 0.5 * jnp.sum(state.rnorm ** 2)


def _solve(cfg: _Config, base: AbstractBRDF, d: _Data, u0: Array, with_jtj: bool = False,
           with_cost: bool = False, tol=None):
    """One least-squares solve from ``u0`` (P,): (u, result code, steps), and with
    ``with_jtj`` (LM only) JᵀJ of the residuals w.r.t. u at the returned point, with
    ``with_cost`` then the cost ½‖r‖² there (LM: as the solver evaluated it; inf when it took
    no step; stock solvers: evaluated at u). ``tol`` (LM only): (rtol, atol) as traced
    scalars instead of the config's, so that one traced solve serves loose and tight solves.

    The solver's ``init``/``step`` in one ``lax.while_loop``, without ``optx.least_squares``'s
    differentiable wrapper (implicit adjoint, closure conversion), of no use to a fit nothing
    differentiates through; for the stock solvers the results are bit-identical to
    ``least_squares`` (tests/test_fit_solver.py).
    """
    if cfg.n_free == 0:
        out = u0, jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32)
        return out + ((jnp.array(jnp.inf, u0.dtype),) if with_cost else ())
    lm = cfg.solver == "lm"
    assert not with_jtj or lm
    assert tol is None or lm
    ops = _SolverOps(cfg, base, d.y.size)
    state0 = ops.init(u0, d)
    code0 = jnp.where(jnp.all(jnp.isfinite(u0)), SUCCESSFUL, NONFINITE).astype(jnp.int32)
    dyn0, static = eqx.partition(state0, eqx.is_array)  # a stock state also holds a jaxpr

    def running(c):
        _, steps, _, term, res = c
        return ~term & (res == SUCCESSFUL) & (steps < cfg.max_steps)

    def body(c):
        u, steps, dyn, _, _ = c
        u_n, state_n, term_n, res_n = ops.step(u, eqx.combine(dyn, static), d, tol)
        return (u_n, steps + 1, eqx.partition(state_n, eqx.is_array)[0], term_n, res_n)

    c0 = (u0, jnp.zeros((), jnp.int32), dyn0, jnp.array(False), code0)
    u, steps, dyn, term, res = jax.lax.while_loop(running, body, c0)
    res = jnp.where((res == SUCCESSFUL) & ~term, MAX_STEPS_REACHED, res).astype(jnp.int32)
    state = eqx.combine(dyn, static)
    out = (u, res, steps) + ((ops.jtj(state),) if with_jtj else ())
    if with_cost:
        if lm:
            out += (jnp.where(steps > 0, ops.cost(state), jnp.inf),)
        else:
            out += (_cost(LOSSES[cfg.loss], _model_from_u(cfg, base, u), d),)
    return out


# --- many independent solves: a pool of vectorised lanes ------------------------------------
def _solve_pool(cfg: _Config, base: AbstractBRDF, batch: _Data, u0: Array, lanes: int,
                per_item_geometry: bool, group: int = 1):
    """Independent solves of B problems from ``u0`` (B, P), ``lanes`` of them at a time.

    ``batch``: the data with a leading item axis on y, σ, weight, mask (and on the
    geometry and cos θi when ``per_item_geometry``); problem q fits item q // ``group``
    (``group`` starts per item). Returns, per problem, what :func:`_solve`
    returns with ``with_jtj`` (u, result code, steps, JᵀJ; JᵀJ zero for solvers other than
    LM). Needs at least one free parameter (``_solve`` handles P = 0).

    A ``vmap`` of whole solves runs every lane until the slowest one stops; here one
    while-loop steps all lanes together (optimistix's own ``init``/``step``/``terminate`` of
    the solver, vmapped over lanes, exactly as its ``iterative_solve`` calls them for one
    problem), and a lane whose solve has stopped writes its result out and takes the next
    waiting problem (its solver state re-initialised, which evaluates nothing). Lanes stay
    busy, so the batch costs about (Σ steps)/lanes vectorised steps, not B/lanes × the
    slowest's, and one hard problem holds up only its own lane.
    """
    b, p = u0.shape
    k = max(1, min(lanes, b))

    def lane_data(idx):
        item = idx // group
        take = lambda a: jnp.take(a, item, axis=0, mode="clip")  # noqa: E731
        if per_item_geometry:
            return _Data(jax.tree_util.tree_map(take, batch.g), take(batch.y),
                         take(batch.sigma), take(batch.cos_i), take(batch.weight),
                         take(batch.mask))
        return _Data(batch.g, take(batch.y), take(batch.sigma), batch.cos_i,
                     take(batch.weight), take(batch.mask))

    ops = _SolverOps(cfg, base, batch.y.shape[1] * batch.y.shape[2])

    def init_lane(d, u):
        return ops.init(u, d)

    def step_lane(d, u, state):
        return ops.step(u, state, d)

    def jtj_of(state):
        if cfg.solver == "lm":
            return ops.jtj(state)
        return jnp.zeros((p, p), u0.dtype)

    geo_axis = 0 if per_item_geometry else None  # a shared geometry has no lane axis
    d_axes = _Data(geo_axis, 0, 0, geo_axis, 0, 0)
    # filter_vmap: a stock solver's state also holds non-array parts (a jaxpr)
    init_lanes = eqx.filter_vmap(init_lane, in_axes=(d_axes, 0))
    step_lanes = eqx.filter_vmap(step_lane, in_axes=(d_axes, 0, eqx.if_array(0)))
    idx0 = jnp.arange(k)
    state0 = init_lanes(lane_data(idx0), u0[:k])
    dyn0, static = eqx.partition(state0, eqx.is_array)
    carry0 = (idx0, u0[:k], dyn0, jnp.zeros(k, jnp.int32), jnp.array(k),
              jnp.zeros_like(u0), jnp.zeros(b, jnp.int32), jnp.zeros(b, jnp.int32),
              jnp.zeros((b, p, p), u0.dtype))

    def body(carry):
        idx, u, dyn, steps, nxt, out_u, out_res, out_steps, out_jtj = carry
        d = lane_data(idx)
        state = eqx.combine(dyn, static)
        u_new, state_new, term, res = step_lanes(d, u, state)
        steps = steps + 1
        active = idx < b
        ok = res == SUCCESSFUL
        done = active & (term | ~ok | (steps >= cfg.max_steps))
        res = jnp.where(ok & ~term, MAX_STEPS_REACHED, res).astype(jnp.int32)
        to = jnp.where(done, idx, b)  # finished lanes write their item; others write nothing
        out_u = out_u.at[to].set(u_new, mode="drop")
        out_res = out_res.at[to].set(res, mode="drop")
        out_steps = out_steps.at[to].set(steps, mode="drop")
        out_jtj = out_jtj.at[to].set(jtj_of(state_new), mode="drop")
        # Finished lanes take the next waiting items (none left: the lane idles at b).
        new_idx = jnp.where(done, nxt + jnp.cumsum(done) - 1, idx)
        new_idx = jnp.where(done & (new_idx >= b), b, new_idx)
        nxt = nxt + jnp.sum(done)
        u_fill = jnp.take(u0, new_idx, axis=0, mode="clip")
        fill = init_lanes(lane_data(new_idx), u_fill)
        pick = lambda new, old: jnp.where(  # noqa: E731
            done.reshape(done.shape + (1,) * (jnp.ndim(old) - 1)), new, old)
        dyn_new = jax.tree_util.tree_map(pick, eqx.partition(fill, eqx.is_array)[0],
                                         eqx.partition(state_new, eqx.is_array)[0])
        return (new_idx, pick(u_fill, u_new), dyn_new, jnp.where(done, 0, steps), nxt, out_u,
                out_res, out_steps, out_jtj)

    # Phases of narrowing width: once no solve waits and at most the next width's lanes
    # still run, the running ones move to fewer lanes (a long last solve — a hard item
    # running to max_steps — then costs a narrow step, not a full-width one).
    widths = [k] + ([max(1, k // TAIL_NARROWING)] if k > TAIL_NARROWING else [])
    carry = carry0
    for i in range(len(widths)):
        last = i == len(widths) - 1
        nxt_w = 0 if last else widths[i + 1]

        def cond(c, nxt_w=nxt_w):
            active = c[0] < b
            handover = (c[4] >= b) & (jnp.sum(active) <= nxt_w)
            return jnp.any(active) & ~handover

        carry = jax.lax.while_loop(cond, body, carry)
        if not last:
            keep = jnp.argsort(carry[0] >= b)[:nxt_w]  # running lanes first (stable sort)
            carry = (carry[0][keep], carry[1][keep],
                     jax.tree_util.tree_map(lambda a, keep=keep: a[keep], carry[2]),
                     carry[3][keep]) + carry[4:]
    return carry[5], carry[6], carry[7], carry[8]
