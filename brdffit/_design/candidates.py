"""The candidate set: direction pairs the instrument can reach, and the arms' distance.

Candidates are drawn (reproducibly, from ``seed``) where the simulated gonioreflectometer
can measure with a margin: both polar angles below ``grazing_limit_deg`` less the larger
aperture and a degree, and ∠(ωi, ωo) above ``retro_blind_deg`` plus both apertures and half a
degree (so that jitter and the cones never reach the masked bands). Half are uniform in
solid angle for both arms; 35 % lie around the mirror direction of ωi and 15 % around the
retro direction, at offsets log-uniform between 0.1° and 40° — glossy and retroreflective
lobes are narrow, and a uniform set would hold few candidates inside them. For an isotropic
model every pair is rotated to φi = 0: information depends on (θi, θo, φo − φi) only, and
the light arm then moves in one plane.
"""

import numpy as np

from .._simulate.instrument import Gonioreflectometer
from .._simulate.plans import tangent_frame
from .._simulate.session import COS_MIN

DEFAULT_CANDIDATES = 10_000
GRAZING_MARGIN_DEG = 1.0  # beyond the larger aperture: candidates keep off the grazing band
RETRO_MARGIN_DEG = 0.5  # beyond the blind spot plus both apertures
SHARE_SPECULAR, SHARE_RETRO = 0.35, 0.15
OFFSET_RANGE_DEG = (0.1, 40.0)
ISOTROPY_RTOL = 1e-9


def limits(instrument: Gonioreflectometer) -> tuple[float, float]:
    """(largest polar angle, smallest ∠(ωi, ωo)) a candidate may have, degrees."""
    ap = max(instrument.source_aperture_deg, instrument.detector_aperture_deg)
    theta_max = instrument.grazing_limit_deg - ap - GRAZING_MARGIN_DEG
    sep = (
        instrument.retro_blind_deg
        + instrument.source_aperture_deg
        + instrument.detector_aperture_deg
        + RETRO_MARGIN_DEG
        if instrument.retro_blind_deg > 0
        else 0.0
    )
    return theta_max, sep


def reachable(instrument: Gonioreflectometer, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
    """Whether each pair lies where :func:`candidates` may put one (inside the margins)."""
    theta_max, sep = limits(instrument)
    c = np.cos(np.deg2rad(theta_max))
    return (wi[:, 2] >= c) & (wo[:, 2] >= c) & (angle_deg(wi, wo) >= sep)


def measurable(instrument: Gonioreflectometer, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
    """The simulator's own geometric mask: grazing band, retro blind spot, cos θi > 0."""
    c = np.cos(np.deg2rad(instrument.grazing_limit_deg))
    ok = (wi[:, 2] >= c) & (wo[:, 2] >= c) & (wi[:, 2] > COS_MIN)
    if instrument.retro_blind_deg > 0:
        ok &= np.sum(wi * wo, axis=1) < np.cos(np.deg2rad(instrument.retro_blind_deg))
    return ok


def angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle between unit vectors (degrees), atan2 form."""
    cross = np.linalg.norm(np.cross(a, b), axis=-1)
    return np.rad2deg(np.arctan2(cross, np.sum(a * b, axis=-1)))


def arm_distance(L: np.ndarray, D: np.ndarray, l0: np.ndarray, d0: np.ndarray) -> np.ndarray:
    """Degrees the arms travel between positions (both move at once: the larger angle)."""
    return np.maximum(angle_deg(L, l0), angle_deg(D, d0))


def _uniform(rng, n, cos_min):
    cos_t = 1.0 - rng.random(n) * (1.0 - cos_min)
    phi = 2 * np.pi * rng.random(n)
    s = np.sqrt(np.maximum(0.0, 1.0 - cos_t**2))
    return np.stack([s * np.cos(phi), s * np.sin(phi), cos_t], axis=-1)


def _offset(rng, centre, lo_deg, hi_deg):
    """Rotate unit vectors by a log-uniform angle in [lo, hi] degrees, random azimuth."""
    n = len(centre)
    b = np.deg2rad(np.exp(np.log(lo_deg) + rng.random(n) * (np.log(hi_deg) - np.log(lo_deg))))
    psi = 2 * np.pi * rng.random(n)
    t, bt = tangent_frame(centre)
    return (
        np.cos(b)[:, None] * centre
        + (np.sin(b) * np.cos(psi))[:, None] * t
        + (np.sin(b) * np.sin(psi))[:, None] * bt
    )


def _to_phi_zero(wi, wo):
    """Rotate each pair about z so that φi = 0 (isotropic models)."""
    phi = np.arctan2(wi[:, 1], wi[:, 0])
    c, s = np.cos(-phi), np.sin(-phi)

    def rot(w):
        return np.stack([c * w[:, 0] - s * w[:, 1], s * w[:, 0] + c * w[:, 1], w[:, 2]], axis=-1)

    a = rot(wi)
    a[:, 1] = 0.0  # exactly in the x–z plane
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    return a, rot(wo)


def candidates(
    instrument: Gonioreflectometer,
    n: int = DEFAULT_CANDIDATES,
    *,
    isotropic: bool = True,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """``n`` reachable pairs (ωi, ωo), (n, 3) each (see the module docstring)."""
    if n < 1:
        raise ValueError(f"design: the candidate set needs n ≥ 1 pairs, got {n}")
    theta_max, sep = limits(instrument)
    if theta_max <= 0:
        raise ValueError(
            f"design: the instrument's grazing limit ({instrument.grazing_limit_deg}°)"
            " leaves no reachable direction"
        )
    cos_min = np.cos(np.deg2rad(theta_max))
    rng = np.random.Generator(np.random.PCG64(seed))
    kept_i, kept_o, have = [], [], 0
    while have < n:
        m = 2 * (n - have) + 64
        wi = _uniform(rng, m, cos_min)
        kind = rng.random(m)
        wo = _uniform(rng, m, cos_min)
        spec = kind < SHARE_SPECULAR
        retro = (kind >= SHARE_SPECULAR) & (kind < SHARE_SPECULAR + SHARE_RETRO)
        mirror = wi * np.array([-1.0, -1.0, 1.0])
        wo[spec] = _offset(rng, mirror[spec], *OFFSET_RANGE_DEG)
        wo[retro] = _offset(rng, wi[retro], max(sep, OFFSET_RANGE_DEG[0]), OFFSET_RANGE_DEG[1])
        wo /= np.linalg.norm(wo, axis=1, keepdims=True)
        ok = reachable(instrument, wi, wo)
        kept_i.append(wi[ok])
        kept_o.append(wo[ok])
        have += int(ok.sum())
    wi, wo = np.concatenate(kept_i)[:n], np.concatenate(kept_o)[:n]
    if isotropic:
        wi, wo = _to_phi_zero(wi, wo)
    return wi, wo


def is_isotropic(model) -> bool:
    """Numerically: f_r unchanged when a few pairs are rotated about the normal."""
    rng = np.random.Generator(np.random.PCG64(1))
    wi, wo = _uniform(rng, 16, 0.2), _uniform(rng, 16, 0.2)
    base = np.asarray(model(wi, wo))
    for angle in (0.7, 2.3):
        c, s = np.cos(angle), np.sin(angle)
        R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        rot = np.asarray(model(wi @ R.T, wo @ R.T))
        if np.max(np.abs(rot - base) / np.maximum(np.abs(base), 1e-12)) > ISOTROPY_RTOL * 1e3:
            return False
    return True
