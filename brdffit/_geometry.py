"""Geometry of light at a surface: frames, spherical angles, half vectors, reflection, refraction.

Conventions (the only place they are computed; docs/physics.md, "BRDF definition"):

* Local shading frame with ``z`` = surface normal ``n``.
* Directions are unit 3-vectors pointing **away** from the surface: ``wi`` toward the
  light, ``wo`` toward the detector. ``theta`` is the polar angle from ``n``, ``phi`` the
  azimuth from ``+x`` toward ``+y``.
* Radians everywhere inside the library.

Every function is jit/vmap/grad-safe: square roots and inverse trigonometric functions
are never evaluated at the edges of their domains (the double-``where`` pattern keeps
both values and gradients finite).
"""

import math
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

# Numerical guards, named once.
EPS_NORM = 1e-30  # |v|^2 below this is treated as a zero vector.
EPS_COS = 1e-9  # smallest cosine used as a divisor (grazing: cos theta -> 0).

NORMAL = (0.0, 0.0, 1.0)


def safe_sqrt(x: ArrayLike) -> Array:
    """sqrt(max(x, 0)) with a finite (zero) gradient at and below 0."""
    x = jnp.asarray(x)
    positive = x > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, x, 1.0)), 0.0)


def dot(a: ArrayLike, b: ArrayLike) -> Array:
    """Dot product over the last axis."""
    return jnp.sum(jnp.asarray(a) * jnp.asarray(b), axis=-1)


def normalize(v: ArrayLike) -> Array:
    """v / |v| over the last axis; a zero vector maps to the normal (0, 0, 1)."""
    v = jnp.asarray(v)
    n2 = jnp.sum(v * v, axis=-1, keepdims=True)
    ok = n2 > EPS_NORM
    inv = jnp.where(ok, 1.0 / jnp.sqrt(jnp.where(ok, n2, 1.0)), 0.0)
    return jnp.where(ok, v * inv, jnp.asarray(NORMAL, dtype=v.dtype))


def spherical_to_direction(theta: ArrayLike, phi: ArrayLike) -> Float[Array, "*batch 3"]:
    """Unit vector (sinθ cosφ, sinθ sinφ, cosθ) for polar angle θ and azimuth φ (radians)."""
    theta = jnp.asarray(theta)
    phi = jnp.asarray(phi)
    s = jnp.sin(theta)
    return jnp.stack([s * jnp.cos(phi), s * jnp.sin(phi), jnp.cos(theta)], axis=-1)


def _atan2_safe(y: Array, x: Array) -> Array:
    """atan2 with a zero (not NaN) gradient at the origin."""
    at_origin = (x == 0) & (y == 0)
    return jnp.where(at_origin, 0.0, jnp.arctan2(y, jnp.where(at_origin, 1.0, x)))


def direction_to_spherical(w: ArrayLike) -> tuple[Array, Array]:
    """(θ, φ) of a direction; θ = atan2(|w_xy|, w_z) (no arccos), φ ∈ (−π, π].

    At the pole (w = ±z) φ is 0 and the gradients are finite.
    """
    w = jnp.asarray(w)
    rho = safe_sqrt(w[..., 0] ** 2 + w[..., 1] ** 2)
    theta = _atan2_safe(rho, w[..., 2])
    phi = _atan2_safe(w[..., 1], w[..., 0])
    return theta, phi


def half_vector(wi: ArrayLike, wo: ArrayLike) -> Array:
    """h = normalize(ωi + ωo), the microfacet normal that mirrors ωi into ωo."""
    return normalize(jnp.asarray(wi) + jnp.asarray(wo))


def reflect(w: ArrayLike, n: ArrayLike = NORMAL) -> Array:
    """Mirror direction ωr = 2(ω·n)n − ω; θr = θ, φr = φ ± π (docs/physics.md (P19)–(P20))."""
    w = jnp.asarray(w)
    n = jnp.asarray(n, dtype=w.dtype)
    return 2.0 * dot(w, n)[..., None] * n - w


def refract(w: ArrayLike, eta: ArrayLike, n: ArrayLike = NORMAL) -> tuple[Array, Array]:
    """Refracted direction through an interface, and whether it exists.

    ``eta`` = η_t/η_i, the index of the medium *below* the surface relative to the one
    above (Snell's law η_i sinθ_i = η_t sinθ_t, docs/physics.md (P23)). ``w`` points away from
    the surface on the incident side; the returned ``wt`` points away from the surface into
    the other half-space:

        wt = −(1/η) ω + ((1/η) cosθ_i − cosθ_t) n,  cosθ_t = sqrt(1 − (1/η)²(1 − cos²θ_i)).

    (This corrects a sign slip of the source lecture, docs/physics.md (P24).) If ``w`` is below
    the surface (ω·n < 0) the roles of the media swap (η → 1/η, n → −n), as in pbrt-v4.
    ``ok`` is False under total internal reflection; ``wt`` is then the mirror direction.
    """
    w = jnp.asarray(w)
    eta = jnp.asarray(eta, dtype=w.dtype)
    n = jnp.broadcast_to(jnp.asarray(n, dtype=w.dtype), w.shape)
    cos_i = dot(w, n)
    inside = cos_i < 0
    eta = jnp.where(inside, 1.0 / eta, eta)
    n = jnp.where(inside[..., None], -n, n)
    cos_i = jnp.abs(cos_i)
    inv_eta = 1.0 / eta
    sin2_t = inv_eta**2 * jnp.maximum(0.0, 1.0 - cos_i**2)
    ok = sin2_t < 1.0
    cos_t = safe_sqrt(1.0 - sin2_t)
    wt = -inv_eta[..., None] * w + (inv_eta * cos_i - cos_t)[..., None] * n
    wr = 2.0 * cos_i[..., None] * n - w
    return jnp.where(ok[..., None], wt, wr), ok


def critical_angle(eta: ArrayLike) -> Array:
    """Critical angle θ_c = arcsin(1/η) for light inside a medium of relative index η > 1.

    ``eta`` = η_dense/η_rare. Beyond θ_c light is totally internally reflected (docs/physics.md
    (P25)).
    Returns π/2 (no TIR) when η ≤ 1.
    """
    eta = jnp.asarray(eta)
    dense = eta > 1.0
    return jnp.where(dense, jnp.arcsin(1.0 / jnp.where(dense, eta, 2.0)), jnp.pi / 2)


def brewster_angle(eta: ArrayLike) -> Array:
    """Brewster's angle θ_B = arctan(η), where R_p = 0 (η = η_t/η_i)."""
    return jnp.arctan(jnp.asarray(eta))


def rotate_z(w: ArrayLike, angle: ArrayLike) -> Array:
    """Rotate directions about the normal by ``angle`` (radians)."""
    w = jnp.asarray(w)
    c, s = jnp.cos(angle), jnp.sin(angle)
    return jnp.stack([c * w[..., 0] - s * w[..., 1], s * w[..., 0] + c * w[..., 1], w[..., 2]], -1)


def _rotate_y(w: Array, angle: Array) -> Array:
    c, s = jnp.cos(angle), jnp.sin(angle)
    return jnp.stack([c * w[..., 0] + s * w[..., 2], w[..., 1], -s * w[..., 0] + c * w[..., 2]], -1)


def to_half_diff(wi: ArrayLike, wo: ArrayLike) -> tuple[Array, Array, Array]:
    """Rusinkiewicz (1998) half/difference angles (θh, θd, φd) of a direction pair.

    h = normalize(ωi + ωo) has spherical angles (θh, φh); the difference vector
    d = R_y(−θh) R_z(−φh) ωi has angles (θd, φd). For isotropic BRDFs (θh, θd, φd) are
    the three coordinates (MERL's parametrisation); φh is dropped.
    """
    wi = jnp.asarray(wi)
    h = half_vector(wi, wo)
    theta_h, phi_h = direction_to_spherical(h)
    d = _rotate_y(rotate_z(wi, -phi_h), -theta_h)
    theta_d, phi_d = direction_to_spherical(d)
    return theta_h, theta_d, phi_d


def from_half_diff(
    theta_h: ArrayLike, theta_d: ArrayLike, phi_d: ArrayLike, phi_h: ArrayLike = 0.0
) -> tuple[Array, Array]:
    """Inverse of :func:`to_half_diff`: (ωi, ωo) from (θh, θd, φd[, φh]).

    ωi = R_z(φh) R_y(θh) d(θd, φd) and ωo = 2(ωi·h)h − ωi.
    """
    theta_h = jnp.asarray(theta_h)
    d = spherical_to_direction(theta_d, phi_d)
    wi = rotate_z(_rotate_y(d, theta_h), phi_h)
    h = spherical_to_direction(theta_h, phi_h)
    wo = 2.0 * dot(wi, h)[..., None] * h - wi
    return wi, wo


class Geometry(NamedTuple):
    """Everything a BRDF needs about a direction pair, computed once (not per fit step).

    Fields (each shaped like the leading axes of ωi, ωo):
      cos_theta_i, cos_theta_o: ωi·n, ωo·n (may be ≤ 0 below the horizon)
      cos_theta_h: h·n
      cos_theta_d: ωi·h = ωo·h
      cos_alpha: max(0, ωr·ωo), ωr = reflect(ωi) — the Phong lobe's cosine
      theta_h: polar angle of h, via atan2 (finite gradient at h = n)
      h_x, h_y: the unit half vector's tangent-plane components (anisotropic lobes)
      wi_x, wi_y, wo_x, wo_y: the directions' tangent-plane components (anisotropic
        masking, azimuth differences: wi_x wo_x + wi_y wo_y = sinθi sinθo cos(φi − φo))

    A compiled fit computes only the fields its model reads (``brdffit._fit.fields``).
    """

    cos_theta_i: Array
    cos_theta_o: Array
    cos_theta_h: Array
    cos_theta_d: Array
    cos_alpha: Array
    theta_h: Array
    h_x: Array = None
    h_y: Array = None
    wi_x: Array = None
    wi_y: Array = None
    wo_x: Array = None
    wo_y: Array = None


def geometry(wi: ArrayLike, wo: ArrayLike, fields: tuple[str, ...] | None = None) -> Geometry:
    """Compute the :class:`Geometry` of direction pairs ``wi``, ``wo`` (shape (..., 3)).

    ``fields``: only these fields (the others None), for a compiled call whose consumer
    reads only those — XLA then skips the rest (θh's atan2 is most of the cost)."""
    g = _geometry_all(wi, wo)
    if fields is None:
        return g
    return g._replace(**{f: None for f in Geometry._fields if f not in fields})


def _geometry_all(wi: ArrayLike, wo: ArrayLike) -> Geometry:
    # Per component (half_vector's, reflect's and dot's formulas, in their order of
    # operations): XLA fuses elementwise loops, not reductions over a trailing axis of 3.
    wi = jnp.asarray(wi)
    wo = jnp.asarray(wo)
    xi, yi, zi = wi[..., 0], wi[..., 1], wi[..., 2]
    xo, yo, zo = wo[..., 0], wo[..., 1], wo[..., 2]
    hx, hy, hz = xi + xo, yi + yo, zi + zo
    n2 = hx * hx + hy * hy + hz * hz
    ok = n2 > EPS_NORM
    inv = jnp.where(ok, 1.0 / jnp.sqrt(jnp.where(ok, n2, 1.0)), 0.0)
    hx = jnp.where(ok, hx * inv, NORMAL[0])
    hy = jnp.where(ok, hy * inv, NORMAL[1])
    hz = jnp.where(ok, hz * inv, NORMAL[2])
    theta_h = _atan2_safe(safe_sqrt(hx**2 + hy**2), hz)
    # ωr = reflect(ωi) = 2 zi n − ωi = (−xi, −yi, 2zi − zi)
    rx, ry, rz = 0.0 - xi, 0.0 - yi, 2.0 * zi - zi
    return Geometry(
        cos_theta_i=zi,
        cos_theta_o=zo,
        cos_theta_h=hz,
        cos_theta_d=jnp.clip(xi * hx + yi * hy + zi * hz, -1.0, 1.0),
        cos_alpha=jnp.clip(rx * xo + ry * yo + rz * zo, 0.0, 1.0),
        theta_h=theta_h,
        h_x=hx,
        h_y=hy,
        wi_x=xi,
        wi_y=yi,
        wo_x=xo,
        wo_y=yo,
    )


# -- numpy twins ---------------------------------------------------------------------------
# The same formulas without JAX dispatch, for file readers/writers and figures that handle
# millions of rows once (no gradients needed). Tests check them against the JAX versions.


def spherical_to_direction_np(theta, phi) -> np.ndarray:
    """numpy :func:`spherical_to_direction` (radians)."""
    theta = np.asarray(theta, dtype=np.float64)
    phi = np.asarray(phi, dtype=np.float64)
    s = np.sin(theta)
    return np.stack([s * np.cos(phi), s * np.sin(phi), np.cos(theta)], axis=-1)


def direction_to_spherical_np(w) -> tuple[np.ndarray, np.ndarray]:
    """numpy :func:`direction_to_spherical`: (θ, φ) in radians, θ via atan2."""
    w = np.asarray(w, dtype=np.float64)
    return np.arctan2(np.hypot(w[..., 0], w[..., 1]), w[..., 2]), np.arctan2(w[..., 1], w[..., 0])


# The C library's atan2 and Python's hypot, element by element (``math``): numpy's
# vectorised versions use CPU-specific (AVX-512) code whose last bit can differ by machine.
_ATAN2 = np.frompyfunc(math.atan2, 2, 1)
_HYPOT = np.frompyfunc(math.hypot, 2, 1)


def direction_to_spherical_portable(w) -> tuple[np.ndarray, np.ndarray]:
    """:func:`direction_to_spherical_np` computed with ``math.atan2`` (the C library's) and
    ``math.hypot`` (Python's own), element by element: no CPU-specific vector code, for files
    that must regenerate bit for bit (the writers; ~0.2 µs per value, so not used where speed
    matters)."""
    w = np.asarray(w, dtype=np.float64)
    x, y, z = w[..., 0], w[..., 1], w[..., 2]
    # np.asarray: frompyfunc gives object arrays (a Python float for a single direction)
    return (np.asarray(_ATAN2(_HYPOT(x, y), z), dtype=np.float64),
            np.asarray(_ATAN2(y, x), dtype=np.float64))


def to_half_diff_np(wi, wo) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """numpy :func:`to_half_diff`: Rusinkiewicz (θh, θd, φd) of direction pairs."""
    wi = np.asarray(wi, dtype=np.float64)
    wo = np.asarray(wo, dtype=np.float64)
    h = wi + wo
    norm = np.linalg.norm(h, axis=-1, keepdims=True)
    # ωi = −ωo: h undefined; use the normal, as normalize() does.
    ok = norm > np.sqrt(EPS_NORM)
    h = np.where(ok, h / np.where(ok, norm, 1.0), np.asarray(NORMAL))
    theta_h, phi_h = direction_to_spherical_np(h)
    c, s = np.cos(-phi_h), np.sin(-phi_h)
    x = c * wi[..., 0] - s * wi[..., 1]
    y = s * wi[..., 0] + c * wi[..., 1]
    z = wi[..., 2]
    c, s = np.cos(-theta_h), np.sin(-theta_h)
    dx, dz = c * x + s * z, -s * x + c * z
    theta_d = np.arctan2(np.hypot(dx, y), dz)
    phi_d = np.arctan2(y, dx)
    return theta_h, theta_d, phi_d
