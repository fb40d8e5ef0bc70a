"""The public fit functions: :func:`fit` and :func:`compare`."""

import time
from collections.abc import Mapping, Sequence
from typing import Any

import jax
import numpy as np

from .._measurement import Measurement
from .._models import AbstractBRDF
from .._result import ComparisonResult, FitResult
from .defaults import (
    ATOL,
    MAX_STEPS,
    RTOL,
    SUBSAMPLE,
)
from .errors import check_error_options, estimate, with_robust_sums
from .preparation import bucket_rows, prepare
from .results import _combine_channels, _result_from, _single_facts
from .scale import free_scale_for, rescaled, signal_level, with_free_scale
from .selection import check_criterion, cross_validate, make_folds, rank
from .single import _run_program, _with_direct_statistics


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
    scale: str | None = "auto",
    albedo: float | Sequence[float] | None = None,
    errors: str | None = None,
    groups: np.ndarray | Sequence | None = None,
    resamples: int | None = None,
    seed: int | None = None,
) -> FitResult:
    """Fit a BRDF model to a measurement by nonlinear least squares.

    Arguments:
      measurement: a :class:`brdffit.Measurement`; only its valid (masked-in) values are fitted.
      model: a registry name (``"cook-torrance"``, see ``brdffit.MODELS``), or a model
        instance, which is then the starting point.
      loss: a name from :data:`brdffit.LOSSES` (default ``"chi2"`` when the measurement has σ,
        else ``"log"``: log residuals weigh every decade of the BRDF alike).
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
        different sizes share one compiled program (results are unchanged). Default: the
        size bucket, 256 · 16^k samples up to 131 072 (larger data: their own size);
        0: no padding.
      scale: ``"free"``: the values are a signal in arbitrary units, s · f_r, with an
        unknown overall scale s per channel, profiled out of the amplitudes and reported
        with its error as ``result.scale``; ``"known"``: the values are f_r in 1/sr;
        ``"auto"`` (default): free when ``measurement.metadata["unknown_scale"]`` (the
        pab-opto reader sets it). With a free scale, no amplitude (kd, ks) may be fixed.
      albedo: with a free scale, the directional albedo ρ(θref) ∈ (0, 1] that the reported
        BRDF is normalised to at the measured incidence θref (default 1: per unit albedo;
        give the sample's known reflectance to get f_r in 1/sr), one value or one per
        channel (docs/physics.md P48).
      errors: the estimator of the standard errors and covariance (docs/physics.md
        P53–P57; ``result.errors`` names it, ``result.errors_detail`` says how):
        ``"classic"`` s² (JᵀJ)⁻¹; ``"sandwich"`` the heteroscedasticity-robust (JᵀJ)⁻¹
        Jᵀdiag(r²)J (JᵀJ)⁻¹ (HC1); ``"cluster"`` its cluster-robust form over ``groups``
        (CR1 correction G/(G−1)·(n−1)/(n−P)); ``"jackknife"`` leave-one-cluster-out refits;
        ``"bootstrap"`` refits to ``resamples`` cluster resamples drawn with ``seed``.
        Default (None): ``"classic"`` when the measurement has σ, the loss is ``chi2``, χ²
        is consistent with n − P degrees of freedom and no systematic residuals are
        warned; otherwise ``"cluster"`` (``"sandwich"`` with fewer than 5 clusters): real
        residuals are correlated within an incidence direction, and classic errors then
        understate the spread of the parameters by factors of several.
      groups: one cluster label per sample (N,) (e.g. the file a sample came from); default:
        the samples' incidence directions.
      resamples, seed: the bootstrap's number of refits (default 200) and random seed
        (default 0; the same seed gives the same errors to the bit).

    Returns a :class:`brdffit.FitResult`. Bad input raises ``ValueError``; a fit that does
    not converge is a result with ``converged=False`` and a ``message`` saying why.
    """
    t0 = time.perf_counter()
    free_scale = free_scale_for(measurement, scale, albedo, model, fixed)
    err = check_error_options(errors, groups, resamples, seed, measurement.n_samples
                              if isinstance(measurement, Measurement) else 0)
    if per_channel and measurement.n_channels > 1:
        if isinstance(model, AbstractBRDF):  # a model instance is a start: sliced per channel
            model, init = type(model), model if init is None else init
        results = [
            fit(measurement.select_channels(i), model, loss=loss, fixed=_channel_slice(fixed, i),
                init=_channel_slice(init, i), starts=starts, max_theta=max_theta,
                weights=None if weights is None else _weights_slice(weights, i),
                solver=solver, rtol=rtol, atol=atol, max_steps=max_steps, subsample=subsample,
                pad_to=pad_to, scale="free" if free_scale else "known",
                albedo=None if albedo is None else _albedo_slice(albedo, i),
                errors=errors, groups=groups, resamples=resamples, seed=seed)
            for i in range(measurement.n_channels)
        ]
        res = _combine_channels(results, measurement.channels)
        res.wall_time_s = time.perf_counter() - t0
        return res
    if pad_to is None and isinstance(measurement, Measurement):  # the size bucket: one
        # compiled program for every size in it
        pad_to = bucket_rows(measurement.n_samples)
    s0 = signal_level(measurement) if free_scale else None  # the fit runs on signal / s0
    seen = rescaled(measurement, s0) if free_scale else measurement
    prob = prepare(
        seen, model, loss=loss,
        fixed=fixed, init=init, starts=starts,
        max_theta=max_theta, weights=weights, solver=solver, rtol=rtol, atol=atol,
        max_steps=max_steps, subsample=subsample, pad_to=pad_to,
        defer_geometry=None,
    )
    prob = with_robust_sums(seen, prob, err)
    out = _run_program(prob)  # dispatched: it runs while the host gathers the data's facts
    facts = _single_facts(prob)
    # (made numpy arrays once, by _result_from)
    out = _with_direct_statistics(prob, jax.block_until_ready(out))
    sums = out.pop("robust", None)
    result = _result_from(prob, out, time.perf_counter() - t0, facts)
    # the errors on the data as the fit saw them (a free scale's delta method follows)
    result = estimate(seen, prob, result, {
        "loss": prob.loss.name, "fixed": fixed, "max_theta": max_theta, "weights": weights,
        "solver": solver, "rtol": rtol, "atol": atol, "max_steps": max_steps,
        "subsample": subsample, "pad_to": pad_to}, err, sums)
    if free_scale:
        result = with_free_scale(result, measurement, s0, albedo)
    result.wall_time_s = time.perf_counter() - t0
    return result


def _channel_slice(values, i):
    if values is None or isinstance(values, (AbstractBRDF, FitResult)):
        if values is None:
            return None
        values = values.params() if isinstance(values, AbstractBRDF) else dict(values.params)
    return {k: (np.asarray(v)[i] if np.ndim(v) else v) for k, v in values.items()}


def _weights_slice(w, i):
    w = np.asarray(w, dtype=float)
    return w[:, i] if w.ndim == 2 else w


def _albedo_slice(albedo, i):
    a = np.ravel(np.asarray(albedo, dtype=float))
    return float(a[i] if a.size > 1 else a[0])


def compare(
    measurement: Measurement,
    models: Sequence[str | AbstractBRDF] | None = None,
    *,
    criterion: str | None = None,
    folds: Any = None,
    **options,
) -> ComparisonResult:
    """Fit several models to one measurement and rank them by a model-selection criterion.

    ``models`` defaults to every registered model; ``options`` are those of :func:`fit`
    (the same loss is used for all, so the criteria are comparable; ``errors`` applies to
    each model's fit, the cross-validation folds' fits keep classic errors).

    ``criterion``: ``"aic"``, ``"bic"`` or ``"cv"`` (cross-validation: each model's
    held-out cost, ½ Σ r² of the loss over every fitted value predicted by a fit to the
    other folds; see :mod:`brdffit._fit.selection`). Default: ``"aic"`` when the residuals
    are in units of σ (a measurement with σ, loss ``chi2``), else ``"cv"``: without σ the
    information criteria rest on i.i.d. Gaussian residuals of the loss, which BRDF data do
    not have. ``folds`` (cv only): as :func:`brdffit._fit.selection.make_folds` — default
    one fold per incidence angle when the measurement has at least three, else five blocks
    of directions by θi. AIC and BIC are reported whatever the criterion; the held-out
    costs only when it is ``"cv"``.

    Ranked lowest first, converged fits before non-converged ones (for ``"cv"``, models
    with a complete held-out cost before those with a failed fold).
    """
    from .._models import MODELS

    models = list(MODELS) if models is None else list(models)
    if not models:
        raise ValueError("compare needs at least one model")
    criterion = check_criterion(criterion, measurement, options.get("loss"))
    fold_set = None
    if criterion == "cv":
        fold_set = make_folds(measurement, options.get("loss"), options.get("max_theta"), folds)
    elif folds is not None:
        raise ValueError(f"folds are for criterion='cv', not '{criterion}'")
    results = [fit(measurement, m, **options) for m in models]
    held = None
    if fold_set is not None:
        # the folds' fits need no error estimate (only their held-out costs are used)
        cv_options = options | {"errors": "classic"}
        held = [cross_validate(fit, measurement, m, fold_set, **cv_options) for m in models]
    results, held = rank(results, held, criterion)
    return ComparisonResult(results=results, criterion=criterion,
                            held_out=None if fold_set is None else held, folds=fold_set)
