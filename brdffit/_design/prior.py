"""What is known about the parameters before a design: a :class:`Prior`.

A prior holds the model class, the free parameters (in ``labels`` order), a set of draws
θ_s (S, P) over which a Bayesian criterion is averaged, and a precision matrix R (P, P)
that enters every information matrix as M(ξ, θ) = Σ_k F_k(θ) + R (Chaloner & Verdinelli,
"Bayesian experimental design: a review", Statistical Science 10, 1995, §2.1: the
normal-linear Bayesian D-criterion is log det(M + R), with R the prior precision).

Three sources (:func:`make_prior`):

* a preset (name or :class:`~brdffit.Preset`) or a parameter dict: log-normal draws with a
  relative spread ``spread`` (default 30 %) around the values — so that the design does
  not know the truth exactly — and R = diag(1/(spread·θ)²);
* a parameter box ``{name: (lo, hi)}``: draws uniform in the box (a scrambled Halton
  sequence, reproducible), R = diag(12/(hi − lo)²) (the uniform's variance);
* a previous :class:`~brdffit.FitResult`: draws from N(θ̂, Σ̂) clipped into the ranges,
  R = Σ̂⁻¹ — the update of the adaptive loop.
"""

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from .._models import AbstractBRDF, model_class
from .._result import FitResult
from .._simulate.presets import Preset
from .._simulate.presets import preset as preset_by_name

DEFAULT_DRAWS = 8  # prior draws the Bayesian criteria average over
DEFAULT_SPREAD = 0.3  # relative spread of a preset or point prior (log-normal σ)
INSIDE = 1e-6  # draws are kept this far (relative to the range) inside a parameter's range


@dataclasses.dataclass(frozen=True, eq=False)
class Prior:
    """Draws and precision of the free parameters of ``model`` (see the module docstring).

    Attributes:
      model: the model class; labels: the P free parameter names;
      mean: (P,) the central values; draws: (S, P) physical values;
      precision: (P, P) the prior precision R; fixed: held parameters (name → value);
      source: a few words saying where the prior came from.
    """

    model: type[AbstractBRDF]
    labels: tuple[str, ...]
    mean: np.ndarray
    draws: np.ndarray
    precision: np.ndarray
    fixed: dict[str, float]
    source: str

    @property
    def n_draws(self) -> int:
        return len(self.draws)

    def values(self, theta: np.ndarray) -> dict[str, float]:
        """Full parameter dict (free + fixed) for one draw ``theta`` (P,)."""
        return {**self.fixed, **{k: float(v) for k, v in zip(self.labels, theta, strict=True)}}

    def covariance(self) -> np.ndarray:
        return np.linalg.inv(self.precision)


def _inside(p, x: np.ndarray) -> np.ndarray:
    """Clip ``x`` into parameter ``p``'s range, a little inside open or infinite ends."""
    hi = p.upper if math.isfinite(p.upper) else np.inf
    span = (hi - p.lower) if math.isfinite(hi) else max(abs(p.lower), 1.0)
    return np.clip(x, p.lower + INSIDE * span, hi - INSIDE * span if math.isfinite(hi) else hi)


def _halton(n: int, d: int, seed: int) -> np.ndarray:
    """n points of a Halton sequence in [0, 1)^d with a random shift (Cranley–Patterson)."""
    primes = [2, 3, 5, 7, 11, 13, 17, 19, 23, 29, 31, 37][:d]
    out = np.empty((n, d))
    for j, b in enumerate(primes):
        for i in range(n):
            f, r, k = 1.0, 0.0, i + 1
            while k:
                f /= b
                r += f * (k % b)
                k //= b
            out[i, j] = r
    shift = np.random.Generator(np.random.PCG64(seed)).random(d)
    return (out + shift) % 1.0


def _model_and_values(model, source) -> tuple[type[AbstractBRDF], dict[str, Any]]:
    cls = (
        model_class(model)
        if isinstance(model, str)
        else (type(model) if isinstance(model, AbstractBRDF) else model)
    )
    if isinstance(source, str):
        source = preset_by_name(source)
    if isinstance(source, Preset):
        truth = source.truth("mono")
        if type(truth).NAME != cls.NAME:
            raise ValueError(
                f"prior: preset '{source.name}' is a '{source.model}' material, but the design "
                f"is for model '{cls.NAME}'; give a parameter box or values for '{cls.NAME}'"
            )
        return cls, truth.params()
    return cls, dict(source)


def make_prior(
    model: str | type[AbstractBRDF] | AbstractBRDF,
    prior: "str | Preset | Mapping[str, Any] | FitResult | Prior",
    *,
    fixed: Mapping[str, float] | None = None,
    draws: int = DEFAULT_DRAWS,
    spread: float = DEFAULT_SPREAD,
    seed: int = 0,
) -> Prior:
    """A :class:`Prior` for ``model`` from a preset, values, a box, or a :class:`FitResult`.

    ``prior`` may be a preset name or :class:`~brdffit.Preset`, ``{name: value}`` (a point
    with relative ``spread``), ``{name: (lo, hi)}`` (a box; names not given are held at
    their defaults), a :class:`~brdffit.FitResult` of the same model, or a ready
    :class:`Prior`. ``fixed`` holds parameters out of the design (e.g. ``{"eta": 1.5}``).
    """
    if isinstance(prior, Prior):
        return prior
    if draws < 1:
        raise ValueError(f"prior: draws must be ≥ 1, got {draws}")
    if not 0 < spread < 5:
        raise ValueError(f"prior: spread must be a relative spread in (0, 5), got {spread}")
    rng = np.random.Generator(np.random.PCG64(seed))
    if isinstance(prior, FitResult):
        return _from_fit(model, prior, fixed, draws, rng)
    cls, given = _model_and_values(model, prior)
    names = [p.name for p in cls.PARAMS]
    for k in list(given) + list(fixed or {}):
        if k not in names:
            raise ValueError(
                f"prior: model '{cls.NAME}' has no parameter '{k}'; its parameters are: "
                + ", ".join(names)
            )
    held = {k: float(v) for k, v in (fixed or {}).items()}
    params = [p for p in cls.PARAMS if p.name not in held]
    box = {k: v for k, v in given.items() if np.ndim(v) == 1 and len(v) == 2}
    if box:
        for p in cls.PARAMS:  # a box names the parameters it frees; the others are held
            if p.name not in box and p.name not in held:
                held[p.name] = float(given.get(p.name, p.default))
        params = [p for p in params if p.name in box]
    if not params:
        raise ValueError(f"prior: every parameter of '{cls.NAME}' is fixed; nothing to design")
    labels = tuple(p.name for p in params)
    P = len(params)
    if box:
        lo = np.array([float(box[k][0]) for k in labels])
        hi = np.array([float(box[k][1]) for k in labels])
        for p, a, b in zip(params, lo, hi, strict=True):
            if not (b > a and p.contains(a) and p.contains(b)):
                raise ValueError(
                    f"prior: box for '{p.name}' = ({a:g}, {b:g}) must be an interval inside "
                    f"its range {p.range_text()}"
                )
        u = _halton(draws, P, seed) if draws > 1 else np.full((1, P), 0.5)
        th = lo + (hi - lo) * u
        mean = 0.5 * (lo + hi)
        prec = np.diag(12.0 / (hi - lo) ** 2)
        source = "box " + ", ".join(
            f"{k} ∈ [{a:g}, {b:g}]" for k, a, b in zip(labels, lo, hi, strict=True)
        )
    else:
        mean = np.array([float(given.get(p.name, p.default)) for p in params])
        for p, v in zip(params, mean, strict=True):
            p.check(v, cls.NAME)
        # spread in (θ − lower): η ∈ (1, 4) spreads its excess over 1, a slope its value
        base = np.array(
            [
                max(v - p.lower, 1e-3) if p.lower > 0 else max(v, 1e-6)
                for p, v in zip(params, mean, strict=True)
            ]
        )
        offset = mean - base
        z = rng.standard_normal((draws, P)) if draws > 1 else np.zeros((1, P))
        th = offset + base * np.exp(spread * z)
        prec = np.diag(1.0 / (spread * base) ** 2)
        source = (
            f"preset '{prior.name if isinstance(prior, Preset) else prior}'"
            if isinstance(prior, (str, Preset))
            else "values"
        ) + f" ± {spread:.0%}"
    th = np.stack([_inside(p, th[:, j]) for j, p in enumerate(params)], axis=1)
    return Prior(
        model=cls, labels=labels, mean=mean, draws=th, precision=prec, fixed=held, source=source
    )


def _from_fit(model, result: FitResult, fixed, draws: int, rng) -> Prior:
    cls = model_class(result.model_name) if model is None else _model_and_values(model, {})[0]
    if cls.NAME != result.model_name:
        raise ValueError(
            f"prior: the fit result is of model '{result.model_name}', the design of '{cls.NAME}'"
        )
    labels = tuple(result.param_labels)
    if any("[" in k for k in labels):
        raise ValueError("prior: a per-channel fit result cannot be a design prior (one channel)")
    held = {k: float(v) for k, v in result.fixed.items()} | dict(fixed or {})
    labels = tuple(k for k in labels if k not in held)
    idx = [list(result.param_labels).index(k) for k in labels]
    cov = np.asarray(result.covariance, dtype=float)[np.ix_(idx, idx)]
    mean = np.array([float(result.params[k]) for k in labels])
    if not np.all(np.isfinite(cov)):
        raise ValueError(
            "prior: the fit result's covariance is not finite (a parameter is not "
            "determined); use a parameter box instead"
        )
    # a tiny ridge keeps a near-singular covariance invertible
    cov = 0.5 * (cov + cov.T) + np.diag(1e-12 * np.maximum(np.abs(mean), 1e-6) ** 2)
    try:
        L = np.linalg.cholesky(cov)
    except np.linalg.LinAlgError:
        raise ValueError(
            "prior: the fit result's covariance is not positive definite; use a parameter box"
        ) from None
    z = rng.standard_normal((draws, len(labels))) if draws > 1 else np.zeros((1, len(labels)))
    th = mean + z @ L.T
    params = {p.name: p for p in cls.PARAMS}
    th = np.stack([_inside(params[k], th[:, j]) for j, k in enumerate(labels)], axis=1)
    return Prior(
        model=cls,
        labels=labels,
        mean=mean,
        draws=th,
        precision=np.linalg.inv(cov),
        fixed=held,
        source="fit result (estimate and covariance)",
    )
