"""``acquire``: measure a batch, fit, update the prior, design the next batch, stop in time.

The loop (a sequential Bayesian design: Chaloner & Verdinelli 1995, §6; Atkinson, Donev &
Tobias 2007, §17.8 for nonlinear models): the first batch is designed from the prior; after
each batch every measurement so far is fitted, the fit's estimate θ̂ and covariance Σ̂ become
the prior (draws from N(θ̂, Σ̂), precision Σ̂⁻¹, which holds the information already
collected), and the next batch is designed to add most to it. It stops when every targeted
standard error is at or below its target, or when the next batch would overrun the time or
shutter budget, or after ``max_rounds``.

**The device protocol** (:class:`Device`) — what a lab's instrument driver implements:

* ``measure(plan) -> Measurement``: visit ``plan.arms()`` (light, detector) in the order
  given — rows of one pair repeated ``shots`` times follow each other — and return one row
  per arm position, with the *nominal* directions (``plan.local(*plan.arms())``), the values
  f_r (1/sr), their σ (needed for the χ² fit and its errors) and the mask;
* optionally ``metadata["budget"]`` (a :class:`~brdffit.Budget` dict: what the batch cost);
  without it the plan's own estimate (``plan.budget``) is counted.

:class:`SimulatedDevice` is the simulator behind this protocol: per batch a fresh noise
stream spawned from one seed (the whole loop is reproducible per seed), and one calibration
gain for the whole session (a real session calibrates once).
"""

import dataclasses
from collections.abc import Mapping
from typing import Any, Protocol, runtime_checkable

import numpy as np

from .._fit import fit
from .._measurement import Measurement
from .._models import AbstractBRDF
from .._result import FitResult
from .._simulate.instrument import Budget, Gonioreflectometer
from .._simulate.plans import AbstractPlan
from .._simulate.presets import Preset
from .._simulate.session import budget_of, simulate
from .plan import design
from .prior import DEFAULT_DRAWS, make_prior

DEFAULT_BATCH = 16
DEFAULT_MAX_ROUNDS = 12
FIT_PAD_MIN = 64


@runtime_checkable
class Device(Protocol):
    """An instrument driver :func:`acquire` can run (the module docstring's protocol)."""

    def measure(self, plan: AbstractPlan) -> Measurement: ...


@dataclasses.dataclass
class SimulatedDevice:
    """The simulated gonioreflectometer as a :class:`Device`: ``truth`` measured by
    ``instrument`` with noise from ``seed`` (batch r uses the r-th spawned stream)."""

    truth: AbstractBRDF | Preset | str
    instrument: Gonioreflectometer = dataclasses.field(default_factory=Gonioreflectometer)
    seed: int = 0

    def __post_init__(self):
        ss = np.random.SeedSequence(self.seed)
        self._streams = iter(ss.spawn(10_000))
        rng = np.random.Generator(np.random.PCG64(next(self._streams)))
        self._gain = 1.0 + self.instrument.calibration_error * rng.standard_normal()
        self._quiet = self.instrument.replace(calibration_error=0.0)

    def measure(self, plan: AbstractPlan) -> Measurement:
        seed = int(next(self._streams).generate_state(1)[0])
        m = simulate(self.truth, plan, self._quiet, seed=seed)
        md = dict(m.metadata)
        md["instrument"] = self.instrument.to_dict()
        return Measurement(
            wi=m.wi,
            wo=m.wo,
            values=m.values * self._gain,
            sigma=None if m.sigma is None else m.sigma * self._gain,
            channels=m.channels,
            mask=m.mask,
            metadata=md,
        )


@dataclasses.dataclass(frozen=True)
class Stop:
    """When :func:`acquire` stops: ``target_stderr`` {parameter: standard error, in its
    units} all reached, or the next batch would pass ``max_seconds`` of session time or
    ``max_shots`` shutter actuations, or ``max_rounds`` batches are done."""

    target_stderr: Mapping[str, float] | None = None
    max_seconds: float = np.inf
    max_shots: float = np.inf
    max_rounds: int = DEFAULT_MAX_ROUNDS

    def __post_init__(self):
        for k, v in (self.target_stderr or {}).items():
            if not (isinstance(v, (int, float)) and v > 0):
                raise ValueError(f"stop: target stderr for '{k}' must be > 0, got {v!r}")
        if self.max_rounds < 1:
            raise ValueError(f"stop: max_rounds must be ≥ 1, got {self.max_rounds}")


@dataclasses.dataclass
class Round:
    """One batch: its plan, the session so far (budget, samples) and the fit of all data."""

    index: int
    plan: AbstractPlan
    samples: int
    budget: Budget
    fit: FitResult

    def row(self) -> dict[str, Any]:
        return {
            "round": self.index,
            "pairs": len(self.plan.arms()[0]),
            "samples": self.samples,
            "session_time_s": self.budget.session_time_s,
            "shots": self.budget.shots,
            "params": dict(self.fit.params),
            "stderr": dict(self.fit.stderr),
        }


@dataclasses.dataclass
class AcquisitionResult:
    """What :func:`acquire` did: the rounds, the final fit, all data, why it stopped."""

    rounds: list[Round]
    measurement: Measurement
    reason: str

    @property
    def fit(self) -> FitResult:
        return self.rounds[-1].fit

    @property
    def budget(self) -> Budget:
        return self.rounds[-1].budget

    def table(self) -> str:
        """One line per round: samples, session time, shots, parameters ± errors."""
        out = []
        for r in self.rounds:
            ps = ", ".join(
                f"{k} {float(np.ravel(v)[0]):.4g} ± {float(np.ravel(r.fit.stderr[k])[0]):.2g}"
                for k, v in r.fit.params.items()
                if k not in r.fit.fixed
            )
            out.append(
                f"round {r.index:2d}: {r.samples:4d} samples, {r.budget.session_time_s:7.0f} s, "
                f"{r.budget.shots:5d} shots | {ps}"
            )
        out.append(f"stopped: {self.reason}")
        return "\n".join(out)


def combine_budgets(inst: Gonioreflectometer, parts: list[Budget], extra_move_s: float) -> Budget:
    """One session of several batches: calibration and dark frames once (the largest set of
    exposure times used), every batch's positions, exposures, moves, plus the moves between
    batches (``extra_move_s``)."""
    times = inst.exposures_s()
    cal_t = inst.calibration_shots * times[0]
    n_times = max((b.dark_frames // inst.dark_frames if inst.dark_frames else 0) for b in parts)
    sample_t = sum(
        b.exposure_time_s
        - cal_t
        - (
            inst.dark_frames
            * times[: (b.dark_frames // inst.dark_frames if inst.dark_frames else 0)].sum()
        )
        for b in parts
    )
    dark = inst.dark_frames * n_times
    exposures = sum(b.exposures for b in parts)
    shots = exposures + dark + inst.calibration_shots
    return Budget(
        positions=sum(b.positions for b in parts),
        exposures=exposures,
        dark_frames=dark,
        calibration_shots=inst.calibration_shots,
        shots=shots,
        shutter_life_shots=inst.shutter_life_shots,
        exposure_time_s=float(sample_t + inst.dark_frames * times[:n_times].sum() + cal_t),
        move_time_s=float(sum(b.move_time_s for b in parts) + extra_move_s),
        readout_time_s=float(shots * inst.readout_s),
        raw_bytes=int(shots * inst.raw_frame_bytes),
    )


def _concat(a: Measurement | None, b: Measurement) -> Measurement:
    if a is None:
        return b
    sig = None if a.sigma is None or b.sigma is None else np.concatenate([a.sigma, b.sigma])
    return Measurement(
        wi=np.concatenate([a.wi, b.wi]),
        wo=np.concatenate([a.wo, b.wo]),
        values=np.concatenate([a.values, b.values]),
        sigma=sig,
        channels=a.channels,
        mask=np.concatenate([a.mask, b.mask]),
        metadata={k: v for k, v in a.metadata.items() if k != "budget"},
    )


def acquire(
    instrument: Gonioreflectometer | None,
    truth_or_device: Any,
    model: str | type[AbstractBRDF],
    prior: Any,
    stop: Stop | None = None,
    *,
    batch: int = DEFAULT_BATCH,
    criterion: str | None = None,
    target: Any = None,
    fixed: Mapping[str, float] | None = None,
    n_candidates: int = 10_000,
    draws: int = DEFAULT_DRAWS,
    seed: int = 0,
    fit_options: Mapping[str, Any] | None = None,
    callback=None,
) -> AcquisitionResult:
    """Adaptive acquisition (the module docstring): batches of ``batch`` designed pairs.

    ``truth_or_device``: a :class:`Device`, or a truth model / preset (name) measured by a
    :class:`SimulatedDevice` with ``seed``. ``prior`` as :func:`brdffit.design`. ``stop``: a
    :class:`Stop` (default: 12 rounds). The fits are ``fit(all data, model, errors="classic",
    init=previous estimate, pad_to=a power of two)`` (``fit_options`` adds to them);
    ``callback(round)`` is called after each round (e.g. to print it).
    """
    inst = Gonioreflectometer() if instrument is None else instrument
    stop = Stop() if stop is None else stop
    if batch < 1:
        raise ValueError(f"acquire: batch must be ≥ 1, got {batch}")
    device = (
        truth_or_device
        if isinstance(truth_or_device, Device)
        else SimulatedDevice(truth_or_device, inst, seed)
    )
    pr = make_prior(model, prior, fixed=fixed, draws=draws, seed=seed)
    for k in stop.target_stderr or {}:
        if k not in pr.labels:
            raise ValueError(
                f"acquire: target '{k}' is not a free parameter of '{pr.model.NAME}'; "
                f"free: {', '.join(pr.labels)}"
            )
    data, parts, rounds, extra = None, [], [], 0.0
    last = None
    init = None
    reason = f"{stop.max_rounds} rounds done"
    for r in range(stop.max_rounds):
        try:
            plan = design(
                pr.model,
                pr,
                inst,
                n=batch,
                criterion=criterion,
                target=target,
                n_candidates=n_candidates,
                seed=seed + r,
                start=last,
            )
        except ValueError as e:
            if not rounds:
                raise
            reason = f"the next batch could not be designed ({e})"
            break
        est = plan.budget
        if parts:
            L0, D0 = plan.arms()
            hop = float(np.max([_deg(L0[0], last[0]), _deg(D0[0], last[1])]))
            move = hop / inst.arm_speed_deg_s + inst.settle_s
            trial = combine_budgets(inst, parts + [est], extra + move)
        else:
            move, trial = 0.0, est
        if trial.session_time_s > stop.max_seconds or trial.shots > stop.max_shots:
            reason = "the next batch would overrun the budget"
            if not rounds:
                raise ValueError(
                    f"acquire: the budget does not pay for one batch of {batch} "
                    f"pairs ({trial.session_time_s:.0f} s, {trial.shots} shots)"
                )
            break
        m = device.measure(plan)
        parts.append(budget_of(m) if "budget" in m.metadata else est)
        extra += move
        data = _concat(data, m)
        L, D = plan.arms()
        last = (L[-1], D[-1])
        # padded to a power of two: the growing data share a few compiled fit programs
        pad = max(FIT_PAD_MIN, 1 << (data.n_samples - 1).bit_length())
        opts = {"errors": "classic", "pad_to": pad, **(fit_options or {})}
        res = fit(data, pr.model.NAME, fixed=pr.fixed or None, init=init, **opts)
        budget = combine_budgets(inst, parts, extra)
        rounds.append(
            Round(index=r + 1, plan=plan, samples=int(data.n_valid), budget=budget, fit=res)
        )
        if callback is not None:
            callback(rounds[-1])
        if res.converged:
            init = {k: v for k, v in res.params.items() if k not in res.fixed}
        if (
            stop.target_stderr
            and res.converged
            and all(float(np.max(res.stderr[k])) <= v for k, v in stop.target_stderr.items())
        ):
            reason = "every target standard error reached"
            break
        try:
            pr = make_prior(pr.model, res, fixed=pr.fixed, draws=draws, seed=seed + r + 1)
        except ValueError:
            pass  # an undetermined parameter: keep the previous prior for the next batch
    return AcquisitionResult(rounds=rounds, measurement=data, reason=reason)


def _deg(a, b) -> float:
    return float(np.rad2deg(np.arctan2(np.linalg.norm(np.cross(a, b)), np.dot(a, b))))
