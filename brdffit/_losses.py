"""Residual definitions for fitting a BRDF model to measured values (least squares).

Every loss maps model values f (1/sr) to a residual vector r, and the fit minimises
cost = ½ Σ r². Inputs are arrays of one shape, (N, C):

    f_model  model BRDF values            f_meas  measured BRDF values
    sigma    standard deviations of f_meas (only ``chi2`` needs them)
    cos_i    cos θi of each sample        weight  per-sample weights w ≥ 0 (residual × √w)

| name | residual r | source |
|---|---|---|
| ``relative`` | f_model/f_meas − 1 | relative error; samples with f_meas ≤ 0 are masked |
| ``absolute`` | f_model − f_meas | plain L2 in 1/sr (dominated by the specular peak) |
| ``chi2`` | (f_model − f_meas)/σ | weighted least squares: −2 ln L of Gaussian noise |
| ``log`` | ln f_model − ln f_meas | log-space L2, unweighted; f_meas ≤ 0 masked |
| ``log-floor`` | ln(f_model + ε) − ln(f_meas + ε), ε = 10⁻³ median f_meas | log with a floor |
| ``ngan`` | √w (f_model − f_meas) cos θi | [Ngan] cosine-weighted L2 |
| ``low-log`` | ln(1 + f_model cos θi) − ln(1 + f_meas cos θi) | [Löw] |
| ``cube-root`` | (f_model cos θi)^(1/3) − (f_meas cos θi)^(1/3) | [cube root] |
| ``huber`` | s·ψ_H(e/s), e = ln f_model − ln f_meas, ½ψ_H² = Huber's ρ (k = 1.345) | [Huber] |
| ``cauchy`` | s·ψ_C(e/s), ½ψ_C² = (c²/2) ln(1 + (u/c)²) (c = 2.385), Lorentzian | [Cauchy] |

[Ngan] A. Ngan, F. Durand, W. Matusik, "Experimental analysis of BRDF models", EGSR 2005,
  §4: L2 of the cosine-weighted BRDF, each sample weighted by its solid angle w (give it as
  ``weights=`` or ``metadata["solid_angle"]``; default w = 1).
[Löw] J. Löw, J. Kronander, A. Ynnerman, J. Unger, "BRDF models for accurate and efficient
  rendering of glossy surfaces", ACM TOG 31(1), 2012: the log-compressed cosine-weighted
  metric ln(1 + f cos θi).
[Huber] P. J. Huber, "Robust estimation of a location parameter", Ann. Math. Statist.
  35(1), 1964: ρ(u) = u²/2 for |u| ≤ k, k|u| − k²/2 beyond; k = 1.345 gives 95 % efficiency
  at the normal law. [Cauchy] the Cauchy (Lorentzian) ρ(u) = (c²/2) ln(1 + (u/c)²), c =
  2.385 for 95 % efficiency (Holland & Welsch 1977, "Robust regression using iteratively
  reweighted least-squares", Comm. Statist. A6(9), Table 1). Both act on log residuals
  e = ln f_model − ln f_meas in units of the data's scale s per channel: s = 1.4826 ×
  the median |e_local| of each value against the robust local model of its neighbours
  (the MAD scaled to σ at the normal law; brdffit._inspect.local), carried in the σ slot
  as ``log-floor``'s ε is. Residuals beyond k·s (outliers, and model misfit larger than
  the data's scatter) count linearly (Huber) or logarithmically (Cauchy) in the cost, so a
  few corrupted values cannot pull the fit; docs/physics.md, "Robust losses".
[cube root] cube-root compression of the cosine-weighted BRDF, a lightness-like perceptual
  metric (cf. CIE L* ∝ Y^(1/3)).

``relative``, ``absolute``, ``chi2`` and ``ngan`` are *affine* in f_model (r = w·(f_model −
f_meas), w independent of f_model; ``Loss.affine``): for them the fitter's start grid gets
each point's exact cost from its linear amplitude problem.

The default is ``chi2`` when the measurement has σ, else ``log`` (:func:`get_loss`). Measured on
the Cornell paints with ``cook-torrance``: the median of f_model/f_meas far from the mirror
direction (θh > 40°) per wavelength 420–680 nm is 0.001–0.68 with ``relative`` (the diffuse
level far too dark), 0.57–1.47 with ``log`` (cayman), 5–541 with ``low-log`` and 3.5–77 with
``cube-root`` (both weight the specular peak and leave the diffuse level free); see
``tests/test_fit_real.py``.

Only ``chi2`` residuals are normalised by the noise, so only there is the covariance
(JᵀJ)⁻¹ used as is; for every other loss the fitter scales it by the residual variance.
Bias under multiplicative noise f_meas = f·(1 + ε), ε ~ N(0, σ_rel²), to second order in
σ_rel: the amplitude a minimising Σ (a/f_meas − 1)² (``relative``) is
a = f·E[1/(1+ε)]/E[1/(1+ε)²] ≈ f·(1 + σ_rel²)/(1 + 3σ_rel²) ≈ f·(1 − 2σ_rel²); ``log`` gives
a = f·exp(E[ln(1 + ε)]) ≈ f·(1 − σ_rel²/2), a quarter of that bias.
"""

import dataclasses
import warnings
from collections.abc import Callable

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

# Numerical guards.
LOG_FLOOR = 1e-300  # ln(f) of a model value ≤ 0 is taken at this floor (finite gradient 0)
FLOOR_FRACTION = 1e-3  # log-floor's ε per channel: this × the median positive value
CBRT_FLOOR = 1e-30  # (f cos θi)^(1/3) is linearised below this (d/dx x^(1/3) → ∞ at 0)


def _safe_log(x: Array) -> Array:
    """ln x, with x ≤ LOG_FLOOR clamped (double-where keeps the gradient finite)."""
    ok = x > LOG_FLOOR
    return jnp.where(ok, jnp.log(jnp.where(ok, x, 1.0)), jnp.log(LOG_FLOOR))


def _safe_cbrt(x: Array) -> Array:
    """x^(1/3) for x ≥ 0, linear below CBRT_FLOOR (finite gradient at 0)."""
    ok = x > CBRT_FLOOR
    slope = CBRT_FLOOR ** (-2.0 / 3.0) / 3.0
    return jnp.where(ok, jnp.cbrt(jnp.where(ok, x, 1.0)), x * slope)


@dataclasses.dataclass(frozen=True, kw_only=True)
class Loss:
    """One residual definition (see the module table), declared by keyword."""

    name: str
    residual: Callable[..., Array]  # (f_model, f_meas, sigma, cos_i, weight) -> r
    description: str
    needs_sigma: bool = False  # requires measured standard deviations
    positive_data: bool = False  # samples with f_meas ≤ 0 are masked (division or log of f_meas)
    noise_normalised: bool = False  # residuals are in units of σ (covariance needs no rescaling)
    affine: bool = False  # r = w·(f_model − f_meas) with w independent of f_model
    # The residual's sigma argument carries the noise floor ε per channel (floor_of), not σ.
    floored: bool = False
    # ... and for the robust losses that value is the data's MAD scale (floor_of).
    scaled: bool = False


def _relative(f, y, sigma, cos_i, w):
    del sigma, cos_i
    y_safe = jnp.where(y > 0, y, 1.0)  # masked samples: f_meas ≤ 0
    return jnp.sqrt(w) * (f / y_safe - 1.0)


def _absolute(f, y, sigma, cos_i, w):
    del sigma, cos_i
    return jnp.sqrt(w) * (f - y)


def _chi2(f, y, sigma, cos_i, w):
    del cos_i
    return jnp.sqrt(w) * (f - y) / sigma


def _log(f, y, sigma, cos_i, w):
    del sigma, cos_i
    return jnp.sqrt(w) * (_safe_log(f) - _safe_log(y))


def _log_floor(f, y, eps, cos_i, w):
    del cos_i
    return jnp.sqrt(w) * (_safe_log(f + eps) - _safe_log(y + eps))


HUBER_K = 1.345  # Huber's constant: 95 % efficiency at the normal law (Huber 1964)
CAUCHY_C = 2.385  # the Cauchy constant of 95 % efficiency (Holland & Welsch 1977)
ROBUST_SMALL = 1e-4  # |u/c| below this: the Cauchy factor by its series (0/0 at u = 0)


def _huber(f, y, s, cos_i, w):
    """s·sign(u)·√(2ρ(u)), u = e/s: ½ r² = s² ρ_Huber(u) (Huber 1964)."""
    del cos_i
    u = (_safe_log(f) - _safe_log(y)) / s
    out = jnp.abs(u) > HUBER_K
    tail = jnp.sqrt(jnp.where(out, 2.0 * HUBER_K * jnp.abs(u) - HUBER_K**2, 1.0))
    return jnp.sqrt(w) * s * jnp.where(out, jnp.sign(u) * tail, u)


def _cauchy(f, y, s, cos_i, w):
    """s·u·√(ln(1 + t²))/|t|, t = u/c: ½ r² = s² (c²/2) ln(1 + (u/c)²) (Cauchy/Lorentzian)."""
    del cos_i
    u = (_safe_log(f) - _safe_log(y)) / s
    t = u / CAUCHY_C
    big = jnp.abs(t) > ROBUST_SMALL
    t_safe = jnp.where(big, t, 1.0)  # double where: finite gradient at t = 0
    factor = jnp.where(big, jnp.sqrt(jnp.log1p(t_safe * t_safe)) / jnp.abs(t_safe),
                       1.0 - t * t / 4.0)
    return jnp.sqrt(w) * s * u * factor


def floor_of(values: np.ndarray, mask: np.ndarray, loss: "Loss | None" = None,
             wi: np.ndarray | None = None, wo: np.ndarray | None = None) -> np.ndarray:
    """What a floored loss carries in the σ slot, per channel (C,): for ``log-floor`` (and
    by default) ε = FLOOR_FRACTION × the median of the positive fitted values (1 where a
    channel has none); for the robust losses (``huber``, ``cauchy``: ``loss.scaled``) the
    data's MAD scale in log space, from the directions ``wi``, ``wo``."""
    if loss is not None and loss.scaled:
        if wi is None or wo is None:
            raise ValueError(f"loss '{loss.name}' needs the directions for its scale")
        from ._inspect.local import robust_log_scale

        return robust_log_scale(wi, wo, values, mask)
    v = np.where(mask & (values > 0), values, np.nan)
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # an all-NaN channel
        med = np.nanmedian(v, axis=0)
    return FLOOR_FRACTION * np.where(np.isfinite(med), med, 1.0)


def _ngan(f, y, sigma, cos_i, w):
    del sigma
    return jnp.sqrt(w) * (f - y) * cos_i


def _low_log(f, y, sigma, cos_i, w):
    del sigma
    return jnp.sqrt(w) * (jnp.log1p(jnp.maximum(f * cos_i, 0.0)) - jnp.log1p(y * cos_i))


def _cube_root(f, y, sigma, cos_i, w):
    del sigma
    return jnp.sqrt(w) * (_safe_cbrt(jnp.maximum(f * cos_i, 0.0)) - _safe_cbrt(y * cos_i))


LOSSES: dict[str, Loss] = {
    loss.name: loss
    for loss in (
        Loss(name="relative", residual=_relative, positive_data=True, affine=True,
             description="f_model/f_meas − 1"),
        Loss(name="absolute", residual=_absolute, affine=True,
             description="f_model − f_meas (1/sr)"),
        Loss(name="chi2", residual=_chi2, needs_sigma=True, noise_normalised=True, affine=True,
             description="(f_model − f_meas)/σ"),
        Loss(name="log", residual=_log, positive_data=True,
             description="ln f_model − ln f_meas"),
        Loss(name="log-floor", residual=_log_floor, positive_data=True, floored=True,
             description="ln(f_model + ε) − ln(f_meas + ε), ε = 10⁻³ × median f_meas per "
                         "channel: log residuals that do not chase values near zero"),
        Loss(name="ngan", residual=_ngan, affine=True,
             description="√w (f_model − f_meas) cos θi (Ngan et al. 2005)"),
        Loss(name="low-log", residual=_low_log,
             description="ln(1 + f_model cos θi) − ln(1 + f_meas cos θi) (Löw et al. 2012)"),
        Loss(name="cube-root", residual=_cube_root,
             description="(f_model cos θi)^(1/3) − (f_meas cos θi)^(1/3)"),
        Loss(name="huber", residual=_huber, positive_data=True, floored=True, scaled=True,
             description="Huber's robust loss on log residuals, scale = the data's MAD per "
                         "channel (Huber 1964): outliers count linearly"),
        Loss(name="cauchy", residual=_cauchy, positive_data=True, floored=True, scaled=True,
             description="Cauchy (Lorentzian) robust loss on log residuals, scale = the "
                         "data's MAD per channel: outliers count logarithmically"),
    )
}


# The default loss: χ² when the measurement has σ (the Gaussian likelihood); otherwise log
# residuals, which treat every decade of a BRDF alike (real data span four to five decades from
# the diffuse floor to the specular peak). Relative residuals f/y − 1 are bounded below by −1 and
# unbounded above, so on such data their optimum undershoots the diffuse level by 10–1 000×.
DEFAULT_LOSS_WITH_SIGMA = "chi2"
DEFAULT_LOSS_WITHOUT_SIGMA = "log"


def get_loss(name: str, has_sigma: bool) -> Loss:
    """The loss called ``name``; ``None`` → :data:`DEFAULT_LOSS_WITH_SIGMA` (``chi2``) when σ
    is known, else :data:`DEFAULT_LOSS_WITHOUT_SIGMA` (``log``)."""
    from ._models import suggest

    if name is None:
        name = DEFAULT_LOSS_WITH_SIGMA if has_sigma else DEFAULT_LOSS_WITHOUT_SIGMA
    key = str(name).strip().lower().replace("_", "-")
    if key not in LOSSES:
        raise ValueError(
            f"unknown loss '{name}'{suggest(key, LOSSES)}; known losses: {', '.join(LOSSES)}"
        )
    loss = LOSSES[key]
    if loss.needs_sigma and not has_sigma:
        raise ValueError(
            "loss 'chi2' needs measurement uncertainties (sigma), but this measurement has "
            "none; use loss='relative' or 'log', or give the measurement a sigma"
        )
    return loss
