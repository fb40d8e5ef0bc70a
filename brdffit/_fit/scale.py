"""Fitting a measurement of unknown scale: the scale profiled out of the amplitudes.

The fit runs on the signal divided by a data-derived level s0 (so that the amplitudes
stay well inside their bounds whatever the signal's units), then the amplitudes are
normalised to the albedo convention of :mod:`brdffit._scale` and the scale
s = s0 · A / ρ is reported with its error. Both come from the fitted parameters by a smooth
map y = φ(x); their covariance is J C Jᵀ with J = ∂φ/∂x (delta method), so the amplitudes'
errors keep their correlation with the shape parameters'.
"""

import dataclasses
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._measurement import Measurement
from .._models import AbstractBRDF, model_class
from .._properties import hemisphere_rule
from .._result import FitResult
from .._scale import ScaleFactor, check_albedo
from .problem import _set

ALBEDO_ORDER = 8  # Gauss–Legendre order per graded panel of the albedo quadrature
LEVEL_FACTOR = 2.0 * math.pi  # s0 = this × median signal: a diffuse kd near 1/2


def wants_free_scale(measurement: Measurement, scale: str | None) -> bool:
    """Whether a fit should profile out an overall scale: ``scale="free"``, or the default
    (``None``/``"auto"``) on a measurement whose metadata says its units are unknown."""
    if scale not in (None, "auto", "free", "known"):
        raise ValueError(f"scale must be 'auto', 'free' or 'known', got {scale!r}")
    if not isinstance(measurement, Measurement):
        return False  # prepare says what it needs
    if scale in (None, "auto"):
        return bool(measurement.metadata.get("unknown_scale", False))
    return scale == "free"


def free_scale_for(measurement: Measurement, scale, albedo, model, fixed) -> bool:
    """Whether ``measurement`` is fitted with a free scale; checks ``albedo`` (which needs
    one) and ``fixed`` (a free scale is degenerate with every amplitude: none may be held
    fixed), raising ValueError naming the option."""
    free = wants_free_scale(measurement, scale)
    if albedo is not None and not free:
        raise ValueError("albedo normalises a measurement of unknown scale: it needs "
                         "scale='free' (or a measurement whose metadata says unknown_scale)")
    if not free:
        return False
    check_albedo(albedo, measurement.n_channels)
    cls = type(model) if isinstance(model, AbstractBRDF) else model_class(model)
    held = [p.name for p in cls.PARAMS if p.per_channel and p.name in (fixed or {})]
    if held:
        raise ValueError(
            f"fixed: {', '.join(held)} cannot be held fixed when the overall scale is free "
            "(the measurement's units are unknown, so every amplitude carries the scale); "
            "pass scale='known' (CLI --scale known) to treat the values as f_r in 1/sr")
    return True


def signal_level(measurement: Measurement) -> np.ndarray:
    """s0 per channel: LEVEL_FACTOR × the median positive valid value (1 where none)."""
    v = np.where(measurement.mask & (measurement.values > 0), measurement.values, np.nan)
    with np.errstate(all="ignore"):
        med = np.nanmedian(v, axis=0) if np.isfinite(v).any() else np.ones(v.shape[1])
    med = np.where(np.isfinite(med) & (med > 0), med, 1.0)
    return LEVEL_FACTOR * med


def rescaled(measurement: Measurement, s0: np.ndarray) -> Measurement:
    """The measurement divided by s0 per channel (σ too)."""
    return measurement._replace(
        values=measurement.values / s0,
        sigma=None if measurement.sigma is None else measurement.sigma / s0)


def reference_theta(measurement: Measurement) -> float:
    """θref (radians): the incidence of the valid samples, the median cos θi when several."""
    cos_i = measurement.wi[measurement.mask.any(axis=1), 2]
    return float(np.arccos(np.clip(np.median(cos_i), -1.0, 1.0))) if cos_i.size else 0.0


def _albedo_rule(theta_ref: float):
    """Directions ωo and weights w (with sin θ cos θ) of ∫_H · cos θo dωo at ωref (the rule
    of ``directional_albedo``, at ALBEDO_ORDER), flat, with ωref broadcast to them."""
    wi = np.array([math.sin(theta_ref), 0.0, math.cos(theta_ref)])
    v, W = hemisphere_rule(wi, ALBEDO_ORDER)
    wo = np.asarray(v).reshape(-1, 3)
    return np.broadcast_to(wi, wo.shape), wo, W.ravel()


def _layout(result: FitResult):
    """(name, size, is_amplitude) per free parameter, in the covariance's order."""
    n_c = len(result.channels)
    out = []
    for p in type(result.model).PARAMS:
        if p.name in result.fixed:
            continue
        size = n_c if (p.per_channel and np.ndim(result.params[p.name])) else 1
        out.append((p.name, size, p.per_channel))
    if sum(s for _, s, _ in out) != len(result.param_labels):
        raise AssertionError("free-parameter layout does not match the covariance")
    return out


def _split(x, layout):
    """The flat free vector as one value (or (C,) array) per parameter of ``layout``."""
    vals, k = [], 0
    for _, size, _ in layout:
        vals.append(x[k : k + size] if size > 1 else x[k])
        k += size
    return vals


@eqx.filter_jit
def _normalisation(base, layout, x, wi, wo, w, rho, s0):
    """φ(x) = (normalised free parameters, scale per channel) and its Jacobian ∂φ/∂x;
    compiled once per model class and channel count."""
    names = [n for n, _, _ in layout]
    n_c = rho.shape[0]

    def phi(x):
        f = _set(base, names, _split(x, layout))(wi, wo)
        a = jnp.reshape(jnp.tensordot(w, f, axes=(0, 0)), (n_c,))  # albedo of the fit
        ratio = rho / a  # amplitudes × this = the albedo-ρ BRDF's
        parts = [(v * (ratio if size > 1 else ratio[0]) if amp else v)
                 for v, (_, size, amp) in zip(_split(x, layout), layout, strict=True)]
        y = jnp.concatenate([jnp.ravel(v) for v in parts]) if parts else jnp.zeros(0)
        return jnp.concatenate([y, s0 * a / rho])

    return phi(x), jax.jacfwd(phi)(x)


def with_free_scale(result: FitResult, measurement: Measurement, s0: np.ndarray,
                    albedo=None) -> FitResult:
    """``result`` (a fit of ``measurement`` / s0) with its amplitudes normalised to the
    albedo convention and the scale reported (:class:`brdffit.ScaleFactor`)."""
    n_c = len(result.channels)
    rho = check_albedo(albedo, n_c)
    theta_ref = reference_theta(measurement)
    wi, wo, w = _albedo_rule(theta_ref)
    layout = _layout(result)
    names = [n for n, _, _ in layout]
    x0 = np.concatenate([np.ravel(result.params[n]) for n in names]) if names else np.zeros(0)
    base = result.model
    s0 = np.asarray(s0, dtype=float)

    out, jac = _normalisation(base, tuple(layout), jnp.asarray(x0), jnp.asarray(wi),
                              jnp.asarray(wo), jnp.asarray(w), jnp.asarray(rho),
                              jnp.asarray(s0))
    out, jac = np.asarray(out), np.asarray(jac)
    with np.errstate(invalid="ignore", over="ignore"):  # undetermined parameters: inf
        cov_full = jac @ result.covariance @ jac.T
    bad = ~np.isfinite(np.diag(cov_full))
    cov_full[bad, :] = np.inf
    cov_full[:, bad] = np.inf
    p = x0.size
    cov = cov_full[:p, :p]
    se = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = np.where(np.outer(se, se) > 0, cov / np.outer(se, se), 0.0)
    undetermined = bad[:p] | ~np.isfinite(se)
    corr[undetermined, :] = 0.0  # as the engine reports a parameter the data do not fix
    corr[:, undetermined] = 0.0
    np.fill_diagonal(corr, np.where(se > 0, 1.0, 0.0))
    params, stderr = dict(result.params), dict(result.stderr)
    k = 0
    for name, size, _ in layout:
        vals, errs = out[k : k + size], se[k : k + size]
        params[name] = vals.copy() if size > 1 else float(vals[0])
        stderr[name] = errs.copy() if size > 1 else float(errs[0])
        k += size
    model = _set(base, names, [jnp.asarray(v) for v in _split(out[:p], layout)])
    scale = ScaleFactor(value=out[p:], stderr=np.sqrt(np.clip(np.diag(cov_full)[p:], 0, None)),
                        units=str(measurement.metadata.get("signal_units", "")),
                        theta_ref_deg=math.degrees(theta_ref), albedo=rho)
    return dataclasses.replace(result, model=model, params=params, stderr=stderr,
                               covariance=cov, correlation=corr, scale=scale)
