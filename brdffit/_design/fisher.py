"""Fisher information of one measurement of f_r, from the model's Jacobian and the
instrument's noise model (docs/physics.md, "Experimental design", (P58)–(P60)).

A shot at the pair (ωi, ωo) measures y = f(ωi, ωo; θ) + ε with Var ε = σ²(f), so its Fisher
information about θ is the rank-one matrix

    F(θ) = n · ∇_θ f ∇_θ fᵀ / σ²(f),                                        (P58)

for n repeated shots (Atkinson, Donev & Tobias, "Optimum Experimental Designs, with SAS",
2007, §9.2, eq. 9.5 for a nonlinear model with known variance). We return the scaled rows
x = ∇_θ f / σ (so F = n x xᵀ) for every pair and every prior draw, computed by one
jit-compiled, vmapped program per (model class, number of pairs, number of draws).

σ² follows the simulator's detector chain (:mod:`brdffit._simulate.session`): the longest
HDR exposure t that does not saturate, λ = R t (f cosθi + s) + d t electrons with
R = π·photon_rate, s the stray light and d the dark current; the electron variance
λ + r² + g²/12 (shot, read, quantisation) in f units, plus the encoder jitter's
σ_j² |∇_ω (f cosθi)|²/cos²θi (the arms stand off nominal by σ_j per tangent axis):

    σ²(f) = (λ + r² + g²/12)/(R t cosθi)² + σ_j² (|Π_i ∇_ωi h|² + |Π_o ∇_ωo h|²)/cos²θi,  (P59)

with h = f cosθi and Π the projection onto the tangent plane of each direction. The
calibration gain error (one per session) is not in σ: it cannot be reduced by where one
measures, and :func:`predicted_covariance` adds it as a common scale error.
"""

import jax
import jax.numpy as jnp
import numpy as np

from .._simulate.instrument import Gonioreflectometer, cone_directions, cone_weights
from .._simulate.session import evaluate_truth
from .._xla import jit
from .prior import Prior

SATURATION_MARGIN = 4.0  # a pair is unsaturated if λ + 4√λ stays below the full well
PAD_MIN = 64  # pairs are padded to a power of two ≥ this (few shapes, few compiles)
MIN_SIGMA_REL = 1e-6  # σ floor relative to |f|, so a noiseless pair cannot be infinite


def _sample_terms(cls, labels, fixed, theta, wi, wo):
    """f, ∂f/∂θ (P,) and ∇_{ωi, ωo}(f cosθi) (6,) at one pair for one draw θ."""

    def h(th, a, b):
        model = cls(**fixed, **{k: th[j] for j, k in enumerate(labels)})
        return model(a, b)

    f, g_theta = jax.value_and_grad(h, argnums=0)(theta, wi, wo)
    g_i, g_o = jax.grad(lambda a, b: h(theta, a, b) * a[2], argnums=(0, 1))(wi, wo)
    return f, g_theta, jnp.concatenate([g_i, g_o])


def _program(cls, labels, fixed_names):
    """One compiled program per model class and set of free parameters."""

    def terms(theta_s, fixed_vals, wi, wo):
        fixed = dict(zip(fixed_names, fixed_vals, strict=True))
        per_pair = jax.vmap(
            lambda th, a, b: _sample_terms(cls, labels, fixed, th, a, b), in_axes=(None, 0, 0)
        )
        return jax.vmap(per_pair, in_axes=(0, None, None))(theta_s, wi, wo)

    return jit(terms)


_PROGRAMS: dict = {}


def model_terms(prior: Prior, wi: np.ndarray, wo: np.ndarray):
    """f (S, N), ∂f/∂θ (S, N, P) and the direction gradients (S, N, 6) for every draw."""
    fixed_names = tuple(sorted(prior.fixed))
    key = (prior.model, prior.labels, fixed_names)
    if key not in _PROGRAMS:
        _PROGRAMS[key] = _program(prior.model, prior.labels, fixed_names)
    fixed_vals = tuple(float(prior.fixed[k]) for k in fixed_names)
    n = len(wi)
    size = max(PAD_MIN, 1 << (n - 1).bit_length())  # padded: one compile per power of two
    pad = np.tile([0.0, 0.0, 1.0], (size - n, 1))
    f, j, g = _PROGRAMS[key](
        jnp.asarray(prior.draws, dtype=float),
        fixed_vals,
        jnp.asarray(np.concatenate([wi, pad]), dtype=float),
        jnp.asarray(np.concatenate([wo, pad]), dtype=float),
    )
    return np.asarray(f)[:, :n], np.asarray(j)[:, :n], np.asarray(g)[:, :n]


def exposure(instrument: Gonioreflectometer, f: np.ndarray, cos_i: np.ndarray):
    """The HDR bracket the simulator ends on: (exposure time t, number of exposures taken).

    Exposures t_k = base/ratio^k are tried longest first until λ + 4√λ < full well."""
    times = instrument.exposures_s()
    rate = np.pi * instrument.photon_rate
    lam = (
        rate * times[:, None] * (np.maximum(f, 0.0) * cos_i + instrument.stray_light)
        + instrument.dark_current_e_s * times[:, None]
    )
    ok = lam + SATURATION_MARGIN * np.sqrt(lam) < instrument.full_well_e
    if not instrument.saturation:
        ok[:] = True
    ok[-1] = True  # the shortest exposure is kept even when it clips
    k = np.argmax(ok, axis=0)
    return times[k], k + 1


def noise_variance(
    instrument: Gonioreflectometer,
    f: np.ndarray,
    cos_i: np.ndarray,
    grad_dirs: np.ndarray,
    wi: np.ndarray,
    wo: np.ndarray,
) -> np.ndarray:
    """σ² of one shot in (1/sr)² by (P59); f (…, N), grad_dirs (…, N, 6)."""
    t, _ = exposure(instrument, f.reshape(-1, f.shape[-1]).max(axis=0), cos_i)
    rate = np.pi * instrument.photon_rate
    lam = (
        rate * t * (np.maximum(f, 0.0) * cos_i + instrument.stray_light)
        + instrument.dark_current_e_s * t
    )
    var_e = instrument.read_noise_e**2 + (
        instrument.adc_gain**2 / 12.0 if instrument.adc_bits else 0.0
    )
    if instrument.shot_noise:
        var_e = var_e + lam
    var = var_e / (rate * t * cos_i) ** 2
    sj = instrument.encoder_jitter_mrad * 1e-3
    if sj > 0:
        gi, go = grad_dirs[..., :3], grad_dirs[..., 3:]
        gi = gi - np.sum(gi * wi, axis=-1, keepdims=True) * wi  # tangential parts only
        go = go - np.sum(go * wo, axis=-1, keepdims=True) * wo
        var = var + sj**2 * (np.sum(gi**2, -1) + np.sum(go**2, -1)) / cos_i**2
    return np.maximum(var, (MIN_SIGMA_REL * np.abs(f)) ** 2 + 1e-300)


def fisher_rows(
    prior: Prior,
    instrument: Gonioreflectometer,
    wi: np.ndarray,
    wo: np.ndarray,
    systematic: bool = False,
):
    """Scaled rows x = ∇_θ f/σ (S, N, P), f (S, N), σ (S, N) and the exposures per shot (N,).

    The brackets are those of the prior's largest f at each pair (the conservative count).
    With ``systematic``, σ² also holds the square of the aperture bias b (:func:`aperture_bias`)
    — for choosing pairs only: a bias is the same in every session, so it is no scatter,
    but a pair whose value the cones distort misleads the fit."""
    if not instrument.noisy:
        raise ValueError(
            "design needs the instrument's noise model: this instrument has no shot, read or "
            "quantisation noise (use Gonioreflectometer() or switch a noise source on)"
        )
    f, j, g = model_terms(prior, wi, wo)
    cos_i = np.maximum(wi[:, 2], 1e-6)
    var = noise_variance(instrument, f, cos_i, g, wi, wo)
    if systematic:
        var = var + aperture_bias(prior, instrument, wi, wo)[None, :] ** 2
    x = j / np.sqrt(var)[..., None]
    _, brackets = exposure(instrument, f.max(axis=0), cos_i)
    return x, f, np.sqrt(var), brackets


def aperture_bias(
    prior: Prior, instrument: Gonioreflectometer, wi: np.ndarray, wo: np.ndarray
) -> np.ndarray:
    """b = ⟨f⟩_cones − f at the prior's centre (N,): what the source and detector apertures
    change in the value (the simulator's cone quadrature, brdffit._simulate.session)."""
    a_s = np.deg2rad(instrument.source_aperture_deg)
    a_d = np.deg2rad(instrument.detector_aperture_deg)
    if a_s == 0.0 and a_d == 0.0:
        return np.zeros(len(wi))
    model = prior.model(**prior.values(prior.mean))
    rule = instrument.aperture_rule
    ws, wd = cone_weights(a_s, rule), cone_weights(a_d, rule)
    src, _ = cone_directions(wi, a_s, rule)
    det, _ = cone_directions(wo, a_d, rule)
    n, qs, qd = len(wi), len(ws), len(wd)
    a = np.broadcast_to(src[:, :, None, :], (n, qs, qd, 3)).reshape(-1, 3)
    b = np.broadcast_to(det[:, None, :, :], (n, qs, qd, 3)).reshape(-1, 3)
    f_cone = evaluate_truth(model, a, b, 1).reshape(n, qs * qd)
    mean = f_cone @ np.outer(ws, wd).reshape(-1)
    return mean - evaluate_truth(model, wi, wo, 1)[:, 0]


def target_matrix(prior: Prior, target) -> np.ndarray:
    """C_s (S, P, T): the gradients of the targeted quantities for every draw.

    ``target``: None (A-optimal: every parameter, relative variances, C = diag(1/θ)), a
    list of parameter names (their relative variances), or a callable g(params dict) →
    scalar differentiable in JAX (its variance: C = ∇_θ g, the c-criterion)."""
    S, P = prior.draws.shape
    if target is None or isinstance(target, (list, tuple)):
        names = list(prior.labels) if target is None else list(target)
        for k in names:
            if k not in prior.labels:
                raise ValueError(
                    f"design: target '{k}' is not a free parameter; free: {', '.join(prior.labels)}"
                )
        C = np.zeros((S, P, len(names)))
        for t, k in enumerate(names):
            j = prior.labels.index(k)
            C[:, j, t] = 1.0 / np.maximum(np.abs(prior.draws[:, j]), 1e-12)
        return C
    if callable(target):

        def g(th):
            return target(prior.fixed | {k: th[j] for j, k in enumerate(prior.labels)})

        grads = np.asarray(jax.vmap(jax.grad(g))(jnp.asarray(prior.draws)))
        if not np.all(np.isfinite(grads)):
            raise ValueError("design: the target's gradient is not finite at the prior draws")
        return grads[:, :, None]
    raise ValueError(f"design: target must be None, parameter names or a callable, got {target!r}")


def predicted_covariance(
    prior: Prior,
    instrument: Gonioreflectometer,
    x_rows: np.ndarray,
    shots: np.ndarray,
    j_rows: np.ndarray | None = None,
    include_prior: bool = False,
) -> np.ndarray:
    """(S, P, P) covariance of the least-squares estimate, per prior draw (P60):

        Σ = M⁻¹ + c² δ δᵀ,  M = Σ_k n_k x_k x_kᵀ (+ R),  δ = M⁻¹ Σ_k n_k x_k (f_k/σ_k),

    the second term the session's common calibration error c (a gain 1 + c·z scales every
    value: the estimate shifts by δ·c·z to first order). ``j_rows`` (S, K) holds f/σ."""
    M = np.einsum("skp,k,skq->spq", x_rows, shots, x_rows)
    if include_prior:
        M = M + prior.precision
    Minv = np.linalg.pinv(M)
    c = instrument.calibration_error
    if c > 0 and j_rows is not None:
        delta = np.einsum("spq,skq,k,sk->sp", Minv, x_rows, shots, j_rows)
        Minv = Minv + c**2 * delta[:, :, None] * delta[:, None, :]
    return Minv
