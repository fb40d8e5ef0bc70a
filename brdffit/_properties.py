"""BRDF properties as checks: reciprocity, energy conservation, isotropy, albedo.

The physics: docs/physics.md, "Reciprocity" to "Albedo", (P5)–(P14).

Each check evaluates the model on a deterministic set of directions and returns a
:class:`CheckResult` with ``passed``, the worst value found and where it occurred.
"""

import dataclasses
import math

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from ._geometry import rotate_z, spherical_to_direction
from ._xla import jit

RECIPROCITY_RTOL = 1e-6  # |f(i,o) − f(o,i)| / max(|f|) allowed for a reciprocal model
ISOTROPY_RTOL = 1e-6
ALBEDO_TOL = 1e-4  # quadrature accuracy of directional_albedo
_F_FLOOR = 1e-12  # relative errors are taken against max(|f|, this)


@dataclasses.dataclass(frozen=True)
class CheckResult:
    """Outcome of one property check."""

    name: str
    passed: bool
    worst: float  # worst violation (relative error, or max albedo for energy)
    where: str  # the configuration (degrees) where the worst value occurred
    tolerance: float

    def __str__(self) -> str:
        status = "pass" if self.passed else "FAIL"
        return (
            f"{self.name}: {status} (worst {self.worst:.3g} at {self.where}; "
            f"tol {self.tolerance:g})"
        )


def _graded_nodes(
    centre: float, lo: float, hi: float, order: int = 12
) -> tuple[np.ndarray, np.ndarray]:
    """Composite Gauss–Legendre nodes/weights on [lo, hi], panels graded toward ``centre``.

    Breakpoints at centre ± {1e-3, 3e-3, 0.01, 0.03, 0.1, 0.3, 1} rad resolve lobes from a
    near-mirror (width ~1e-2) to diffuse with a fixed, deterministic rule.
    """
    offsets = np.array([1e-3, 3e-3, 0.01, 0.02, 0.04, 0.07, 0.12, 0.2, 0.35, 0.6, 1.0, 2.0, 4.0])
    pts = np.concatenate([[lo, hi, centre], centre - offsets, centre + offsets])
    pts = np.unique(np.clip(pts, lo, hi))
    x, w = np.polynomial.legendre.leggauss(order)
    a, b = pts[:-1], pts[1:]
    half = 0.5 * (b - a)
    nodes = (half[:, None] * x[None, :] + 0.5 * (a + b)[:, None]).ravel()
    weights = (half[:, None] * w[None, :]).ravel()
    return nodes, weights


def hemisphere_rule(w: np.ndarray, order: int = 12) -> tuple[Array, np.ndarray]:
    """Directions v (T, P, 3) and weights W (T, P) of ∫_H g(v) cosθv dωv for a fixed
    direction ``w``: composite Gauss–Legendre in (θ, φ), panels graded toward w's mirror
    direction (:func:`_graded_nodes`), the cosine and dω = sinθ dθ dφ in W."""
    theta_f = math.atan2(math.hypot(w[0], w[1]), w[2])
    phi_f = math.atan2(w[1], w[0])
    t_nodes, t_w = _graded_nodes(theta_f, 0.0, math.pi / 2, order)
    # φ measured from the specular azimuth φ + π, graded toward 0 (the lobe's centre).
    p_nodes, p_w = _graded_nodes(0.0, -math.pi, math.pi, order)
    T, P = np.meshgrid(t_nodes, p_nodes + phi_f + math.pi, indexing="ij")
    W = np.outer(t_w, p_w) * np.sin(T) * np.cos(T)  # dω = sinθ dθ dφ, times the cosine
    return spherical_to_direction(jnp.asarray(T), jnp.asarray(P)), W


def directional_albedo(model, wo, order: int = 12, *, fixed: str = "wo") -> np.ndarray:
    """Directional-hemispherical reflectance ρ(ωo) = ∫_H f_r(ωi, ωo) cosθi dωi (P13).

    With ``fixed="wi"`` the given direction is the *incident* one and the integral runs over
    the outgoing hemisphere instead, ∫_H f_r(ωi, ωo) cosθo dωo: the fraction of the light
    arriving from ωi that is reflected (P7). The two agree for reciprocal BRDFs;
    energy conservation needs the second form when reciprocity may fail (phong-classic).

    Deterministic composite Gauss–Legendre quadrature in (θ, φ), with panels graded toward
    the mirror direction of the fixed one so that narrow lobes are resolved; accurate to
    ~1e-4 for the registry's lobes (Phong n ≤ 10⁴, roughness ≥ 0.01). Returns one value per
    channel (a float array of shape () or (C,)).
    """
    if fixed not in ("wo", "wi"):
        raise ValueError(f"fixed must be 'wo' or 'wi', got {fixed!r}")
    w = np.asarray(wo, dtype=float)
    v, W = hemisphere_rule(w, order)
    w_b = jnp.broadcast_to(jnp.asarray(w), v.shape)
    f = _eval(model, v, w_b) if fixed == "wo" else _eval(model, w_b, v)
    if f.ndim == 3:
        return np.einsum("ij,ijc->c", W, f)
    return np.asarray(np.sum(W * f))


@jit
def _eval(model, wi, wo):
    return model(wi, wo)


def _pair_grid() -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Deterministic direction pairs covering the hemisphere (θ up to 85°, several azimuths)."""
    th = np.deg2rad([0.0, 10.0, 25.0, 40.0, 55.0, 70.0, 85.0])
    ph = np.deg2rad([0.0, 45.0, 120.0, 180.0, 250.0, 330.0])
    ti, pi, to, po = (a.ravel() for a in np.meshgrid(th, [0.3], th, ph, indexing="ij"))
    wi = np.asarray(spherical_to_direction(ti, pi))
    wo = np.asarray(spherical_to_direction(to, po))
    labels = [
        f"θi={a:.0f}°, φi={b:.0f}°, θo={c:.0f}°, φo={d:.0f}°"
        for a, b, c, d in np.rad2deg(np.stack([ti, pi, to, po], axis=1))
    ]
    return wi, wo, labels


def _relative_gap(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    a = a.reshape(a.shape[0], -1)
    b = b.reshape(b.shape[0], -1)
    scale = np.maximum(np.maximum(np.abs(a), np.abs(b)), _F_FLOOR)
    return np.max(np.abs(a - b) / scale, axis=1)


def check_reciprocity(model, rtol: float = RECIPROCITY_RTOL) -> CheckResult:
    """Helmholtz reciprocity f_r(ωi → ωo) = f_r(ωo → ωi) (P5) on a direction grid."""
    wi, wo, labels = _pair_grid()
    gap = _relative_gap(np.asarray(_eval(model, wi, wo)), np.asarray(_eval(model, wo, wi)))
    k = int(np.argmax(gap))
    return CheckResult("reciprocity", bool(gap[k] <= rtol), float(gap[k]), labels[k], rtol)


def check_isotropy(model, rtol: float = ISOTROPY_RTOL) -> CheckResult:
    """Isotropy f_r(θi, φi + φ; θo, φo + φ) = f_r(θi, φi; θo, φo) (P8)."""
    wi, wo, labels = _pair_grid()
    base = np.asarray(_eval(model, wi, wo))
    worst, where = 0.0, labels[0]
    for angle in (0.37, 1.9, 4.4):
        rot = np.asarray(
            _eval(model, rotate_z(jnp.asarray(wi), angle), rotate_z(jnp.asarray(wo), angle))
        )
        gap = _relative_gap(base, rot)
        k = int(np.argmax(gap))
        if gap[k] > worst:
            worst, where = float(gap[k]), f"{labels[k]}, rotated by {np.rad2deg(angle):.1f}°"
    return CheckResult("isotropy", worst <= rtol, worst, where, rtol)


def check_energy_conservation(model, thetas_deg=None, tol: float = ALBEDO_TOL) -> CheckResult:
    """Energy conservation: reflected / incident flux ≤ 1 for light from every ωi (P6)–(P7).

    For each incidence θi = 0°, 10°, …, 80°, 85°, 89° (isotropic models need no azimuths)
    the reflected fraction ∫_H f_r(ωi, ωo) cosθo dωo is integrated over the outgoing
    hemisphere (:func:`directional_albedo` with ``fixed="wi"``; for a reciprocal BRDF it is
    the albedo (P13)). ``worst`` is the largest fraction found (over channels); passes
    when it is ≤ 1 + tol.
    """
    if thetas_deg is None:
        thetas_deg = [0, 10, 20, 30, 40, 50, 60, 70, 80, 85, 89]
    worst, where = -np.inf, ""
    for t in thetas_deg:
        wi = np.asarray(spherical_to_direction(np.deg2rad(t), 0.0))
        rho = float(np.max(directional_albedo(model, wi, fixed="wi")))
        if rho > worst:
            worst, where = rho, f"θi={t:g}°"
    return CheckResult("energy conservation", bool(worst <= 1.0 + tol), worst, where, tol)


def albedo_curve(model, thetas_deg) -> np.ndarray:
    """Directional albedo ρ(θo) at the given polar angles (degrees); shape (T,) or (T, C)."""
    return np.stack(
        [
            directional_albedo(model, np.asarray(spherical_to_direction(np.deg2rad(t), 0.0)))
            for t in thetas_deg
        ]
    )
