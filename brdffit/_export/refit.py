"""Model-to-model least squares: a renderer material fitted to a fitted BRDF, and how close
it came (the export's fidelity).

Directions: a deterministic set of pairs over the hemisphere (:func:`direction_set`) — half
of the ωo uniform over the hemisphere, half reflected about half vectors drawn from a GGX
distribution of the narrowest fitted lobe's width, so a narrow highlight is sampled as
densely as its width needs. Residuals: √w (ln(f_target + ε) − ln(f_source + ε)) with
w = cosθi cosθo, as a render weighs a direction pair — the light arrives weighted by cosθi,
and a surface seen from ωo covers image area in proportion to cosθo — and
ε = 10⁻³ · the median source value per channel (as the ``log-floor`` loss), so the refit
matches every decade of the BRDF without chasing values that no render shows. The
parameters are moved in an unbounded form (x = lo + (hi − lo)·sigmoid(u), or lo + eᵘ for
an open upper end; the blend weights by a softmax) by optimistix's Levenberg–Marquardt.

Fidelity (:func:`fidelity`): the same weighted RMS log difference on an independent
direction set, and the CIEDE2000 ΔE of sphere renders under a point light and the sky
environment (``brdffit._render``), both materials rendered by brdffit.
"""

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from .._geometry import geometry
from .._render.colour import channels_to_rgb
from .material import RendererMaterial

N_PAIRS = 6144  # direction pairs of the refit (and, with another seed, of the fidelity)
# residuals per refit at most (pairs × channels): a 31-band pbrt refit (≈ 95 parameters) took
# 788 s with 6 144 pairs; spectral fits get fewer pairs (benchmarks/README.md, "Export")
MAX_RESIDUALS = 3 * N_PAIRS
MIN_PAIRS = 1024
REFIT_STEPS = 200  # Levenberg–Marquardt steps at most
# Its stopping tolerances (optimistix's meaning): tighter ones leave the cost unchanged in
# its 8th digit (benchmarks/README.md, "Export").
REFIT_RTOL, REFIT_ATOL = 1e-6, 1e-8
U_LIMIT = 14.0  # |u| cap: sigmoid(14) = 1 − 8e-7 of the range, e^14 ≈ 1.2e6
EXACT_RMS = 1e-6  # an RMS log difference below this: the mapping is exact (no refit)
RENDER_RESOLUTION = 64  # sphere renders for the ΔE fidelity
# the sky environment with a 256-direction quadrature: the same lattice for both renders, so
# their ΔE compares the BRDFs (benchmarks/README.md, "Export": 1 024 directions, 4× the
# time, moved the brown vinyl's mean ΔE by 0.01)
ENV_SAMPLES = 256


@dataclasses.dataclass(frozen=True)
class Fidelity:
    """How close an exported material is to the fitted BRDF.

    ``rms_log``: weighted RMS of ln(f_target + ε) − ln(f_source + ε) over an independent
    direction set; ``max_log``: its largest |difference|; ``delta_e_point`` /
    ``delta_e_environment``: mean and 95th-percentile CIEDE2000 ΔE of sphere renders;
    ``exact``: the mapping reproduces the fitted BRDF to rounding (no refit was needed)."""

    rms_log: float
    max_log: float
    delta_e_point: tuple[float, float]
    delta_e_environment: tuple[float, float]
    exact: bool
    refit_steps: int = 0

    def to_dict(self) -> dict:
        return {"rms_log_difference": self.rms_log, "max_log_difference": self.max_log,
                "delta_e_point_light": {"mean": self.delta_e_point[0],
                                        "p95": self.delta_e_point[1]},
                "delta_e_environment": {"mean": self.delta_e_environment[0],
                                        "p95": self.delta_e_environment[1]},
                "exact": self.exact, "refit_steps": self.refit_steps}

    def summary(self) -> str:
        how = "exact mapping" if self.exact else f"refit ({self.refit_steps} steps)"
        return (f"{how}: RMS log difference {self.rms_log:.2e} (max {self.max_log:.2e}); "
                f"ΔE2000 point light mean {self.delta_e_point[0]:.2f} "
                f"(p95 {self.delta_e_point[1]:.2f}), environment mean "
                f"{self.delta_e_environment[0]:.2f} (p95 {self.delta_e_environment[1]:.2f})")


def pairs_for(n_channels: int) -> int:
    """Direction pairs of a refit with ``n_channels`` channels (see MAX_RESIDUALS)."""
    return int(max(MIN_PAIRS, min(N_PAIRS, MAX_RESIDUALS // max(n_channels, 1))))


def _hemisphere(rng, n):
    u1, u2 = rng.random(n), rng.random(n)
    z = 1.0 - u1 * 0.9999  # uniform in solid angle, z ∈ (1e-4, 1]
    r = np.sqrt(1.0 - z * z)
    return np.stack([r * np.cos(2 * np.pi * u2), r * np.sin(2 * np.pi * u2), z], axis=-1)


def direction_set(alpha: float, seed: int, n: int = N_PAIRS) -> tuple[np.ndarray, np.ndarray]:
    """(wi, wo) (n, 3): ωi uniform in cosθi·dω; half the ωo uniform over the hemisphere, half
    ωo = reflect(ωi, h) with h from GGX(α) (see the module docstring). Pairs with ωo below
    the horizon are replaced by uniform ones."""
    rng = np.random.default_rng(seed)
    u1, u2 = rng.random(n), rng.random(n)
    r = np.sqrt(u1)
    wi = np.stack([r * np.cos(2 * np.pi * u2), r * np.sin(2 * np.pi * u2),
                   np.sqrt(np.maximum(1.0 - u1, 1e-8))], axis=-1)
    wo = _hemisphere(rng, n)
    half = n // 2
    a = max(alpha, 1e-3)
    v1, v2 = rng.random(half), rng.random(half)
    tan2 = a * a * v1 / np.maximum(1.0 - v1, 1e-12)
    cz = 1.0 / np.sqrt(1.0 + tan2)
    sz = np.sqrt(1.0 - cz * cz)
    h = np.stack([sz * np.cos(2 * np.pi * v2), sz * np.sin(2 * np.pi * v2), cz], axis=-1)
    refl = 2.0 * np.sum(wi[:half] * h, axis=-1, keepdims=True) * h - wi[:half]
    ok = refl[:, 2] > 1e-4
    wo[:half][ok] = refl[ok]
    wo /= np.linalg.norm(wo, axis=-1, keepdims=True)
    return wi, wo


def pair_weights(wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
    """w = cosθi cosθo of each pair (see the module docstring)."""
    return np.clip(wi[:, 2], 0.0, None) * np.clip(wo[:, 2], 0.0, None)


def source_values(result, wi, wo, channels) -> np.ndarray:
    """(n, C') the fitted BRDF at the pairs, in the material's channels (linear sRGB of the
    fitted channels when the target is RGB-only and the fit is not)."""
    f = np.asarray(result.model(jnp.asarray(wi), jnp.asarray(wo)), dtype=float)
    f = f.reshape(f.shape[0], -1)
    if tuple(channels) == tuple(result.channels):
        return f
    return channels_to_rgb(f, result.channels)


class _Transform:
    """Flat unbounded vector u ↔ the material's parameter dict (slots only): a bounded slot
    through a sigmoid (lo + eᵘ for an open upper end), the blend weights through a softmax
    so that they stay positive and sum to 1."""

    def __init__(self, material: RendererMaterial, start: dict):
        self.fixed = {k: jnp.asarray(v, dtype=float) for k, v in start.items()}
        self.slots = [s for s in material.slots if not s.simplex]
        self.simplex = [s.name for s in material.slots if s.simplex]
        n_c = len(material.channels)
        self.sizes = [n_c if s.per_channel else 1 for s in self.slots]

    def to_u(self, values: dict) -> jnp.ndarray:
        parts = []
        for s, size in zip(self.slots, self.sizes, strict=True):
            x = np.broadcast_to(np.asarray(values[s.name], dtype=float).reshape(-1), (size,))
            if math.isinf(s.upper):
                u = np.log(np.maximum(x - s.lower, 1e-12))
            else:
                # a start at a bound would sit where the sigmoid is flat: move it inside
                t = np.clip((x - s.lower) / (s.upper - s.lower), 1e-4, 1 - 1e-4)
                u = np.log(t / (1.0 - t))
            parts.append(u)
        if len(self.simplex) > 1:
            w = np.array([float(values[k]) for k in self.simplex])
            parts.append(np.log(np.maximum(w, 1e-4)))
        return jnp.asarray(np.concatenate(parts) if parts else np.zeros(0))

    def to_values(self, u) -> dict:
        out = dict(self.fixed)
        i = 0
        for s, size in zip(self.slots, self.sizes, strict=True):
            # a parameter running to a bound would keep the solver stepping u → ±∞ (its
            # step test is on u): clipped, its gradient vanishes there and the solve ends
            ui = jnp.clip(u[i:i + size], -U_LIMIT, U_LIMIT)
            i += size
            x = (s.lower + jnp.exp(ui) if math.isinf(s.upper)
                 else s.lower + (s.upper - s.lower) * jax.nn.sigmoid(ui))
            out[s.name] = x if s.per_channel else x[0]
        if len(self.simplex) > 1:
            w = jax.nn.softmax(jnp.clip(u[i:], -U_LIMIT, U_LIMIT))
            out.update({k: w[n] for n, k in enumerate(self.simplex)})
        return out


@functools.lru_cache(maxsize=32)
def _residual_fn(material: RendererMaterial, start_keys: tuple[str, ...]):
    """The refit's residual for one material structure (cached: one compilation each)."""
    def residual(u, args):
        start, g, target_log, eps, w_sqrt = args
        tr = _Transform(material, dict(zip(start_keys, start, strict=True)))
        f = material.evaluate(tr.to_values(u), g)
        return w_sqrt[:, None] * (jnp.log(f + eps) - target_log)
    return residual


def _floor(f: np.ndarray) -> np.ndarray:
    med = np.median(np.where(f > 0, f, np.nan), axis=0)
    return 1e-3 * np.where(np.isfinite(med) & (med > 0), med, 1.0)


def _log_difference(material, values, result, wi, wo) -> tuple[float, float]:
    f_s = source_values(result, wi, wo, material.channels)
    f_t = material_function(material, values)(wi, wo)
    eps = _floor(f_s)
    d = np.log(f_t + eps) - np.log(f_s + eps)
    w = pair_weights(wi, wo)[:, None] * np.ones_like(d)
    ok = np.isfinite(d)
    rms = float(np.sqrt(np.sum(w[ok] * d[ok] ** 2) / np.sum(w[ok])))
    return rms, float(np.max(np.abs(d[ok]))) if ok.any() else math.nan


def refit(material: RendererMaterial, start: dict, result, alpha: float
          ) -> tuple[dict, int]:
    """(values, steps): the material's slots fitted to the fitted BRDF of ``result`` by
    least squares from ``start`` (see the module docstring)."""
    import lineax as lx
    import optimistix as optx

    if not material.slots:
        return dict(start), 0
    wi, wo = direction_set(alpha, seed=0, n=pairs_for(len(material.channels)))
    f_s = source_values(result, wi, wo, material.channels)
    eps = _floor(f_s)
    g = geometry(jnp.asarray(wi), jnp.asarray(wo))
    keys = tuple(sorted(start))
    tr = _Transform(material, start)
    args = (tuple(jnp.asarray(start[k], dtype=float) for k in keys), g,
            jnp.asarray(np.log(f_s + eps)), jnp.asarray(eps),
            jnp.asarray(np.sqrt(pair_weights(wi, wo))))
    # normal equations by Cholesky: the Jacobian is tall (n·C × ≤ 20) and well scaled
    solver = optx.LevenbergMarquardt(rtol=REFIT_RTOL, atol=REFIT_ATOL,
                                     linear_solver=lx.Normal(lx.Cholesky()))
    sol = optx.least_squares(_residual_fn(material, keys), solver, tr.to_u(start), args=args,
                             max_steps=REFIT_STEPS, throw=False)
    values = {k: np.asarray(v) for k, v in tr.to_values(sol.value).items()}
    return values, int(sol.stats["num_steps"])


def fidelity(material: RendererMaterial, values: dict, result, alpha: float,
             refit_steps: int = 0, exact: bool | None = None,
             renders: bool = True) -> Fidelity:
    """:class:`Fidelity` of ``values`` against the fitted BRDF (independent directions)."""
    wi, wo = direction_set(alpha, seed=1, n=pairs_for(len(material.channels)))
    rms, mx = _log_difference(material, values, result, wi, wo)
    nan2 = (math.nan, math.nan)
    de_p, de_e = (_delta_e(material, values, result, light) for light in
                  ("point", ENVIRONMENT)) if renders else (nan2, nan2)
    return Fidelity(rms, mx, de_p, de_e, rms < EXACT_RMS if exact is None else exact,
                    refit_steps)


@functools.lru_cache(maxsize=32)
def _evaluator(material: RendererMaterial):
    return jax.jit(lambda values, wi, wo: material.evaluate(values, geometry(wi, wo)))


def material_function(material: RendererMaterial, values: dict):
    """``f(wi, wo) → (M, C)`` numpy of the material (for renders and checks; one
    compilation per material structure and input size)."""
    vals = {k: jnp.asarray(v, dtype=float) for k, v in values.items()}
    ev = _evaluator(material)
    return lambda wi, wo: np.asarray(ev(vals, jnp.asarray(wi), jnp.asarray(wo)))


ENVIRONMENT = None  # set below (the lighting module is imported lazily)


def _delta_e(material, values, result, lighting) -> tuple[float, float]:
    from .._render.delta_e import delta_e_2000
    from .._render.lighting import SkyEnvironment
    from .._render.sphere import render_sphere

    if lighting is None:
        lighting = SkyEnvironment(samples=ENV_SAMPLES)
    chans = material.channels
    src = render_sphere(result.model, lighting, RENDER_RESOLUTION, channels=result.channels)
    tgt = render_sphere(material_function(material, values), lighting, RENDER_RESOLUTION,
                        channels=chans)
    de = delta_e_2000(src, tgt)
    return de.mean, de.p95
