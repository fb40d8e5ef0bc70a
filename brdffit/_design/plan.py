"""``design``: the direction pairs (and shots) that pin a model's parameters down.

The designed plan is an ordinary acquisition plan (``simulate(truth, plan)`` measures it):
its pairs in visiting order, each repeated ``shots`` times in a row (repeats need no move).
"""

import dataclasses
import time
from collections.abc import Mapping
from typing import Any

import jax.numpy as jnp
import numpy as np

from .._models import AbstractBRDF
from .._simulate.instrument import Budget, Gonioreflectometer, account
from .._simulate.plans import AbstractPlan
from .candidates import DEFAULT_CANDIDATES, candidates, is_isotropic, measurable
from .fisher import exposure, fisher_rows, predicted_covariance, target_matrix
from .greedy import CRITERIA, select, select_budget
from .prior import DEFAULT_DRAWS, Prior, make_prior
from .tour import tour

DEFAULT_MIN_SEP_DEG = 1.0  # two chosen pairs' arms differ by at least this much
DARK_TIMES_RESERVED = 3  # exposure times whose dark frames a budget reserves (then checked)
ALBEDO_NODES = 24  # per axis of the normal-incidence albedo quadrature (targeted design)


@dataclasses.dataclass(frozen=True, eq=False)
class DesignedPlan(AbstractPlan):
    """Direction pairs in visiting order, ``shots[k]`` exposures-in-a-row at pair k.

    Attributes beyond the pairs (filled by :func:`design`; None for a plan read from a
    file): ``labels``, ``predicted`` (P, P) covariance the design predicts at the prior's
    centre (its calibration term included), ``criterion``, ``budget`` (the simulator's
    :class:`~brdffit.Budget` estimate), ``info`` (candidates, passes, swaps, seconds).
    """

    wi: np.ndarray
    wo: np.ndarray
    shots: np.ndarray
    labels: tuple[str, ...] | None = None
    predicted: np.ndarray | None = None
    criterion: str | None = None
    budget: Budget | None = None
    info: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    kind: str = dataclasses.field(default="designed", init=False)

    def __post_init__(self):
        wi = np.atleast_2d(np.asarray(self.wi, float))
        wo = np.atleast_2d(np.asarray(self.wo, float))
        shots = np.atleast_1d(np.asarray(self.shots))
        if wi.shape != wo.shape or wi.ndim != 2 or wi.shape[1] != 3 or len(wi) == 0:
            raise ValueError(
                f"designed plan: wi and wo must be (K, 3) with K ≥ 1, got {wi.shape} and {wo.shape}"
            )
        if shots.shape != (len(wi),) or np.any(shots < 1) or np.any(shots != np.round(shots)):
            raise ValueError(f"designed plan: shots must be {len(wi)} integers ≥ 1")
        object.__setattr__(self, "wi", wi)
        object.__setattr__(self, "wo", wo)
        object.__setattr__(self, "shots", shots.astype(int))

    @property
    def n_pairs(self) -> int:
        return len(self.wi)

    def arms(self):
        return np.repeat(self.wi, self.shots, axis=0), np.repeat(self.wo, self.shots, axis=0)

    def local(self, light, detector):
        return np.asarray(light, float), np.asarray(detector, float)

    def predicted_stderr(self) -> dict[str, float]:
        """The standard error of each parameter the design predicts (√ diag of ``predicted``)."""
        if self.predicted is None or self.labels is None:
            raise ValueError("this plan carries no prediction (it was not made by design())")
        return dict(zip(self.labels, np.sqrt(np.diag(self.predicted)).tolist(), strict=True))

    def to_dict(self):
        d: dict[str, Any] = {
            "kind": self.kind,
            "n_pairs": self.n_pairs,
            "shots": int(self.shots.sum()),
        }
        if self.criterion is not None:
            d["criterion"] = self.criterion
        if self.labels is not None and self.predicted is not None:
            d["predicted_stderr"] = self.predicted_stderr()
        return d

    def summary(self) -> str:
        """A few lines: pairs, shots, the predicted errors, and the budget."""
        lines = [
            f"designed plan: {self.n_pairs} pairs, {int(self.shots.sum())} shots"
            + (f", criterion {self.criterion}" if self.criterion else "")
        ]
        if self.predicted is not None:
            lines.append(
                "predicted stderr   "
                + ", ".join(f"{k} {v:.3g}" for k, v in self.predicted_stderr().items())
            )
        if self.budget is not None:
            lines.append(self.budget.summary())
        return "\n".join(lines)


def _albedo_target(cls):
    """ρ(θi = 0) = ∫ f_r(z, ωo) cosθo dωo by a quadrature graded toward the mirror (z)."""
    t, w = np.polynomial.legendre.leggauss(ALBEDO_NODES)
    t, w = 0.5 * (t + 1), 0.5 * w
    theta = 0.5 * np.pi * t**2  # θ = (π/2) t²: nodes crowd toward the normal
    dtheta = np.pi * t * w
    phi = (np.arange(ALBEDO_NODES) + 0.5) * 2 * np.pi / ALBEDO_NODES
    TH, PH = np.meshgrid(theta, phi, indexing="ij")
    wo = np.stack([np.sin(TH) * np.cos(PH), np.sin(TH) * np.sin(PH), np.cos(TH)], -1).reshape(-1, 3)
    weight = (dtheta[:, None] * np.sin(TH) * np.cos(TH) * 2 * np.pi / ALBEDO_NODES).reshape(-1)
    wi = np.tile([0.0, 0.0, 1.0], (len(wo), 1))

    def albedo(params):
        return jnp.sum(cls(**params)(wi, wo) * weight)

    return albedo


def _costs(inst: Gonioreflectometer, f_max: np.ndarray, cos_i: np.ndarray):
    t, brackets = exposure(inst, f_max, cos_i)
    # seconds of the exposures the bracket takes (longest first) and their readouts
    expose = np.cumsum(inst.exposures_s())[brackets - 1]
    repeat = expose + brackets * inst.readout_s
    return repeat + inst.settle_s, repeat, brackets


def _as_budget(budget) -> tuple[float, float]:
    if isinstance(budget, (int, float)):
        return float(budget), np.inf
    if isinstance(budget, Mapping):
        unknown = set(budget) - {"seconds", "hours", "shots"}
        if unknown:
            raise ValueError(
                f"design: budget keys are seconds, hours, shots; got {sorted(unknown)}"
            )
        sec = float(budget.get("seconds", np.inf))
        if "hours" in budget:
            sec = min(sec, 3600.0 * float(budget["hours"]))
        return sec, float(budget.get("shots", np.inf))
    raise ValueError(
        f"design: budget must be seconds or a dict(seconds=, hours=, shots=), got {budget!r}"
    )


def design(
    model: str | type[AbstractBRDF] | AbstractBRDF,
    prior: Any,
    instrument: Gonioreflectometer | None = None,
    *,
    n: int | None = None,
    budget: float | Mapping[str, float] | None = None,
    shots: int = 1,
    criterion: str | None = None,
    target: Any = None,
    fixed: Mapping[str, float] | None = None,
    n_candidates: int = DEFAULT_CANDIDATES,
    draws: int = DEFAULT_DRAWS,
    min_sep_deg: float = DEFAULT_MIN_SEP_DEG,
    exchange: bool = True,
    start: tuple[np.ndarray, np.ndarray] | None = None,
    seed: int = 0,
) -> DesignedPlan:
    """Choose the pairs (and shots) that maximise the information about ``model``'s parameters.

    Arguments:
      model: a registry name, class or instance; prior: a preset (name), values, a box
        ``{name: (lo, hi)}``, a :class:`~brdffit.FitResult` or a :class:`Prior`
        (:func:`brdffit._design.prior.make_prior`; ``draws``, ``fixed`` apply).
      instrument: the gonioreflectometer (default ``Gonioreflectometer()``): what it can
        reach, its noise model (σ by (P59)), its motion and exposure times.
      n: the number of distinct pairs, each measured ``shots`` times; or
      budget: seconds, or ``dict(seconds=…, hours=…, shots=…)``: the cost-aware greedy adds
        new pairs or repeat shots until the session's time or shutter actuations are spent.
      criterion: ``"d"`` (Bayesian D-optimal, the default), ``"a"`` (sum of relative
        variances), ``"targeted"`` (with ``target``: parameter names, ``"albedo"`` — the
        directional albedo at normal incidence — or a callable params → scalar).
      n_candidates: reachable pairs to choose from; min_sep_deg: least arm travel between
        two chosen pairs; exchange: run the Fedorov exchange passes after the greedy start.
      start: the arms' current (light, detector) position (the tour begins nearest to it).
      seed: the candidates' and prior draws' seed (the same seed gives the same plan).

    Returns a :class:`DesignedPlan` in visiting order (a 2-opt tour), with the predicted
    covariance at the prior's centre and the session budget estimate.
    """
    t0 = time.perf_counter()
    inst = Gonioreflectometer() if instrument is None else instrument
    if not isinstance(inst, Gonioreflectometer):
        raise ValueError(
            f"design: instrument must be a Gonioreflectometer, got {type(inst).__name__}"
        )
    if (n is None) == (budget is None):
        raise ValueError("design: give exactly one of n (number of pairs) or budget")
    if n is not None and (isinstance(n, bool) or int(n) != n or n < 1):
        raise ValueError(f"design: n must be an integer ≥ 1, got {n!r}")
    if isinstance(shots, bool) or int(shots) != shots or shots < 1:
        raise ValueError(f"design: shots must be an integer ≥ 1, got {shots!r}")
    crit = criterion or ("targeted" if target is not None else "d")
    if crit not in CRITERIA:
        raise ValueError(
            f"design: unknown criterion '{crit}'; expected one of {', '.join(CRITERIA)}"
        )
    if crit == "targeted" and target is None:
        raise ValueError(
            "design: criterion 'targeted' needs target= (parameter names, 'albedo' or a callable)"
        )
    pr = make_prior(model, prior, fixed=fixed, draws=draws, seed=seed)
    centre = pr.model(**pr.values(pr.mean))
    wi, wo = candidates(inst, n_candidates, isotropic=is_isotropic(centre), seed=seed)
    X, f, sigma, brackets = fisher_rows(pr, inst, wi, wo, systematic=True)
    W = None
    if crit != "d":
        tgt = _albedo_target(pr.model) if target == "albedo" else target
        C = target_matrix(pr, tgt if crit == "targeted" else None)
        W = np.einsum("spt,sqt->spq", C, C)
    if n is not None:
        idx, _, passes, swaps = select(
            X,
            pr.precision,
            wi,
            wo,
            int(n),
            W=W,
            shots=np.full(int(n), shots),
            min_sep_deg=min_sep_deg,
            exchange=exchange,
        )
        k_shots = np.full(len(idx), int(shots))
    else:
        seconds, max_shots = _as_budget(budget)
        fixed_cost = (
            inst.calibration_shots * inst.exposures_s()[0]
            + (inst.calibration_shots + inst.dark_frames) * inst.readout_s
        )
        c_new, c_rep, _ = _costs(inst, f.max(axis=0), np.maximum(wi[:, 2], 1e-6))
        idx, k_shots, _ = select_budget(
            X,
            pr.precision,
            wi,
            wo,
            c_new,
            c_rep,
            brackets.astype(float),
            seconds=seconds - fixed_cost,
            W=W,
            min_sep_deg=min_sep_deg,
            shots=max_shots - inst.calibration_shots - inst.dark_frames * DARK_TIMES_RESERVED,
            speed_deg_s=inst.arm_speed_deg_s,
        )
        if len(idx) == 0:
            raise ValueError(
                f"design: the budget {budget!r} does not pay for one measurement "
                "after calibration and dark frames"
            )
        passes = swaps = 0
    while True:
        order = tour(wi[idx], wo[idx], inst.arm_speed_deg_s, inst.settle_s, start=start)
        plan = plan_for(pr, inst, wi[idx[order]], wo[idx[order]], k_shots[order], crit)
        if (
            budget is None
            or len(idx) == 1
            or (plan.budget.session_time_s <= seconds and plan.budget.shots <= max_shots)
        ):
            break
        # the tour's moves exceed the greedy's nearest-neighbour estimate: drop the last pair
        idx, k_shots = idx[:-1], k_shots[:-1]
    info = {
        "candidates": len(wi),
        "draws": pr.n_draws,
        "passes": passes,
        "swaps": swaps,
        "prior": pr.source,
        "seconds": time.perf_counter() - t0,
    }
    return dataclasses.replace(plan, info=info)


def plan_for(pr: Prior, inst: Gonioreflectometer, wi, wo, shots, criterion=None) -> DesignedPlan:
    """A :class:`DesignedPlan` of given pairs, with the prediction at the prior's centre."""
    centre = make_prior(pr.model, pr.values(pr.mean), fixed=pr.fixed, draws=1)
    cov, brackets = predict(centre, inst, wi, wo, shots)
    L, D = np.repeat(wi, shots, axis=0), np.repeat(wo, shots, axis=0)
    budget = account(inst, L, D, np.repeat(brackets, shots), inst.exposures_s())
    return DesignedPlan(
        wi=wi,
        wo=wo,
        shots=shots,
        labels=pr.labels,
        predicted=cov,
        criterion=criterion,
        budget=budget,
    )


def predict(pr: Prior, inst: Gonioreflectometer, wi, wo, shots):
    """Predicted covariance (P, P) (mean over the prior's draws) and brackets per pair."""
    X, f, sigma, brackets = fisher_rows(pr, inst, wi, wo)
    cov = predicted_covariance(pr, inst, X, np.asarray(shots, float), f / sigma)
    return cov.mean(axis=0), brackets


def predict_stderr(
    plan: AbstractPlan,
    truth: AbstractBRDF,
    instrument: Gonioreflectometer | None = None,
    *,
    fixed: Mapping[str, float] | None = None,
) -> dict[str, float]:
    """Standard errors a least-squares fit of ``truth``'s model class would have on data of
    ``plan`` measured by ``instrument``, by (P60) at the true parameters (the pairs the
    instrument masks are left out)."""
    inst = Gonioreflectometer() if instrument is None else instrument
    pr = make_prior(type(truth), truth.params(), fixed=fixed, draws=1)
    light, detector = plan.arms()
    wi, wo = plan.local(light, detector)
    ok = measurable(inst, wi, wo) & plan.valid()
    cov, _ = predict(pr, inst, wi[ok], wo[ok], np.ones(int(ok.sum())))
    return dict(zip(pr.labels, np.sqrt(np.diag(cov)).tolist(), strict=True))


def fisher_information(
    truth: AbstractBRDF,
    wi: np.ndarray,
    wo: np.ndarray,
    instrument: Gonioreflectometer | None = None,
    *,
    fixed: Mapping[str, float] | None = None,
) -> tuple[np.ndarray, tuple[str, ...]]:
    """Per-pair Fisher information (N, P, P) of one shot about ``truth``'s free parameters,
    F = ∇_θ f ∇_θ fᵀ/σ² by (P58)–(P59), and the parameter labels: where on the hemisphere
    each parameter's information lives (its diagonal, e.g. relative: F_jj θ_j²)."""
    inst = Gonioreflectometer() if instrument is None else instrument
    pr = make_prior(type(truth), truth.params(), fixed=fixed, draws=1)
    X, *_ = fisher_rows(pr, inst, np.asarray(wi, float), np.asarray(wo, float))
    return np.einsum("np,nq->npq", X[0], X[0]), pr.labels
