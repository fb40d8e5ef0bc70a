"""Acquisition plans: which direction pairs a simulated session measures, and in what order.

A plan knows the **arm positions** of the instrument — the light direction and the detector
direction for each shot, in the frame of the set-up — and how every arm position maps to
samples in the local frame of the surface (z = normal):

* goniometer plans (:func:`in_plane`, :func:`hemispherical`, :func:`random_pairs`,
  :func:`merl_grid`, :func:`pairs`): one arm position per sample, the sample's normal is the
  set-up's z axis, so ωi and ωo *are* the arm directions;
* :func:`image_based`: a sphere photographed by a camera under a far point light; one arm
  position (light position) gives one image, and every pixel on the sphere is a sample with
  its own normal, so ωi, ωo are the light and view directions in that pixel's frame.

The split lets the instrument jitter the *arms* (encoder errors) and the plan turn the
jittered arms into per-sample directions. Rows a plan cannot measure (off the sphere, in an
attached shadow, below the horizon of a half/difference grid) are kept, so that grids keep
their shape, with ``valid`` False and placeholder directions ωi = ωo = (0, 0, 1).

All angles in the constructors are degrees (the command line's unit); arrays are radians.
"""

import abc
import dataclasses
from typing import Any

import numpy as np

from .._geometry import from_half_diff, spherical_to_direction
from .._xla import jit

_from_half_diff = jit(from_half_diff)  # one compile per grid size, not one per jnp op

PLACEHOLDER = np.array([0.0, 0.0, 1.0])  # ωi = ωo of a row that holds no sample
EPS_TANGENT = 1e-12  # |t|² below this: the reference axis is parallel to the normal


def _sph(theta_deg, phi_deg) -> np.ndarray:
    return np.asarray(spherical_to_direction(np.deg2rad(theta_deg), np.deg2rad(phi_deg)))


def tangent_frame(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Orthonormal tangent t and bitangent b = n × t for unit vectors ``n`` (…, 3).

    t is the world x axis projected onto the plane ⟂ n (so for n = z it is x: the local
    frame of a flat sample); where x ∥ n the y axis is used instead.
    """
    n = np.asarray(n, dtype=float)

    def project(axis):
        a = np.broadcast_to(np.asarray(axis, float), n.shape)
        return a - np.sum(a * n, axis=-1, keepdims=True) * n

    t = project([1.0, 0.0, 0.0])
    t2 = np.sum(t * t, axis=-1, keepdims=True)
    t = np.where(t2 > EPS_TANGENT, t, project([0.0, 1.0, 0.0]))
    t = t / np.linalg.norm(t, axis=-1, keepdims=True)
    return t, np.cross(n, t)


@dataclasses.dataclass(frozen=True)
class PlanSamples:
    """Per-sample nominal geometry of a plan.

    Attributes:
      wi, wo: (N, 3) local directions (placeholders (0, 0, 1) where ``valid`` is False).
      valid: (N,) the sample exists geometrically (on the sphere, lit, above the horizon).
      position: (N,) index of the arm position whose shot(s) record this sample.
    """

    wi: np.ndarray
    wo: np.ndarray
    valid: np.ndarray
    position: np.ndarray


class AbstractPlan(abc.ABC):
    """An acquisition plan: arm positions, and the samples each position records."""

    kind: str

    @abc.abstractmethod
    def arms(self) -> tuple[np.ndarray, np.ndarray]:
        """(light, detector): (P, 3) unit arm directions in the set-up frame, in visiting order."""

    @abc.abstractmethod
    def local(self, light: np.ndarray, detector: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per-sample local (ωi, ωo), (N, 3) each, for the given (possibly jittered) arms."""

    @abc.abstractmethod
    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable description (stored in the measurement's metadata)."""

    def positions(self) -> np.ndarray:
        """(N,) arm-position index of every sample (default: one position per sample)."""
        return np.arange(len(self.arms()[0]))

    def valid(self) -> np.ndarray:
        """(N,) whether each row holds a sample (default: all)."""
        return np.ones(len(self.positions()), dtype=bool)

    def samples(self) -> PlanSamples:
        """The nominal geometry: local directions, validity and arm position of every row."""
        light, detector = self.arms()
        wi, wo = self.local(light, detector)
        valid = self.valid()
        wi = np.where(valid[:, None], wi, PLACEHOLDER)
        wo = np.where(valid[:, None], wo, PLACEHOLDER)
        return PlanSamples(wi=wi, wo=wo, valid=valid, position=self.positions())

    @property
    def n_samples(self) -> int:
        return len(self.positions())

    def metadata(self) -> dict[str, Any]:
        """Extra measurement metadata this plan defines (e.g. an image shape)."""
        return {}


class _GonioPlan(AbstractPlan):
    """A goniometer plan: flat sample, normal = set-up z, one sample per arm position."""

    def local(self, light, detector):
        return np.asarray(light, float), np.asarray(detector, float)


@dataclasses.dataclass(frozen=True, eq=False)
class PairsPlan(_GonioPlan):
    """Explicit direction pairs (N, 3) in the sample frame, measured in the order given."""

    wi: np.ndarray
    wo: np.ndarray
    kind: str = dataclasses.field(default="pairs", init=False)

    def __post_init__(self):
        wi = np.atleast_2d(np.asarray(self.wi, dtype=float))
        wo = np.atleast_2d(np.asarray(self.wo, dtype=float))
        if wi.ndim != 2 or wi.shape[1] != 3 or wi.shape != wo.shape or len(wi) == 0:
            raise ValueError(
                f"pairs(): wi and wo must both have shape (N, 3) with N ≥ 1, got {wi.shape} "
                f"and {wo.shape}"
            )
        for name, w in (("wi", wi), ("wo", wo)):
            norm = np.linalg.norm(w, axis=1)
            bad = ~np.isfinite(norm) | (np.abs(norm - 1.0) > 1e-6) | (w[:, 2] < 0)
            if bad.any():
                i = int(np.argmax(bad))
                raise ValueError(
                    f"pairs(): {name}[{i}] = {w[i]} is not a unit vector in the upper hemisphere"
                )
        object.__setattr__(self, "wi", wi)
        object.__setattr__(self, "wo", wo)

    def arms(self):
        return self.wi, self.wo

    def to_dict(self):
        return {"kind": self.kind, "n": int(len(self.wi))}


@dataclasses.dataclass(frozen=True)
class InPlanePlan(_GonioPlan):
    """In-plane scans: for each θi the detector sweeps the plane of incidence.

    θo is signed: θo > 0 lies on the specular side (φo = φi + π, the mirror direction at
    θo = θi), θo < 0 on the back-scatter side (φo = φi, the retro direction at θo = −θi).
    """

    theta_i_deg: tuple[float, ...]
    theta_o_deg: tuple[float, ...]
    phi_i_deg: float = 0.0
    kind: str = dataclasses.field(default="in-plane", init=False)

    def arms(self):
        ti, to = (a.ravel() for a in np.meshgrid(self.theta_i_deg, self.theta_o_deg, indexing="ij"))
        light = _sph(ti, np.full_like(ti, self.phi_i_deg))
        detector = _sph(np.abs(to), np.where(to >= 0, self.phi_i_deg + 180.0, self.phi_i_deg))
        return light, detector

    def to_dict(self):
        return {
            "kind": self.kind,
            "theta_i_deg": [float(t) for t in self.theta_i_deg],
            "theta_o_deg": [float(t) for t in self.theta_o_deg],
            "phi_i_deg": float(self.phi_i_deg),
        }


@dataclasses.dataclass(frozen=True)
class HemisphericalPlan(_GonioPlan):
    """Full hemispherical grid: every incident direction × every outgoing grid direction.

    Polar angles 0, Δθ, …, θmax for both arms; the detector's azimuths 0, Δφ, … < 360°
    (θo = 0 once); the light's azimuths ``incident_phi_deg`` (one is enough for an
    isotropic surface).
    """

    theta_step_deg: float = 10.0
    phi_step_deg: float = 15.0
    theta_max_deg: float = 80.0
    incident_phi_deg: tuple[float, ...] = (0.0,)
    kind: str = dataclasses.field(default="hemispherical", init=False)

    def __post_init__(self):
        if not (0 < self.theta_step_deg <= 90 and 0 < self.phi_step_deg <= 360):
            raise ValueError(
                "hemispherical(): theta_step_deg must be in (0, 90] and phi_step_deg in "
                f"(0, 360], got {self.theta_step_deg} and {self.phi_step_deg}"
            )
        if not 0 <= self.theta_max_deg <= 90:
            raise ValueError(
                f"hemispherical(): theta_max_deg must be in [0, 90], got {self.theta_max_deg}"
            )

    def _thetas(self) -> np.ndarray:
        n = int(np.floor(self.theta_max_deg / self.theta_step_deg + 1e-9))
        return self.theta_step_deg * np.arange(n + 1)

    def arms(self):
        thetas = self._thetas()
        phis = self.phi_step_deg * np.arange(int(np.ceil(360.0 / self.phi_step_deg - 1e-9)))
        to = np.concatenate([[0.0], np.repeat(thetas[1:], len(phis))])
        po = np.concatenate([[0.0], np.tile(phis, len(thetas) - 1)])
        ti, pi = (a.ravel() for a in np.meshgrid(thetas, self.incident_phi_deg, indexing="ij"))
        light = np.repeat(_sph(ti, pi), len(to), axis=0)
        detector = np.tile(_sph(to, po), (len(ti), 1))
        return light, detector

    def to_dict(self):
        return {
            "kind": self.kind,
            "theta_step_deg": float(self.theta_step_deg),
            "phi_step_deg": float(self.phi_step_deg),
            "theta_max_deg": float(self.theta_max_deg),
            "incident_phi_deg": [float(p) for p in self.incident_phi_deg],
        }


@dataclasses.dataclass(frozen=True)
class RandomPairsPlan(_GonioPlan):
    """``n`` random direction pairs, each direction drawn independently on the hemisphere.

    ``distribution``: ``"uniform"`` in solid angle (cos θ uniform) or ``"cosine"``-weighted
    (cos²θ uniform, density ∝ cos θ), restricted to θ ≤ ``theta_max_deg``. The plan has its
    own ``seed`` so that one geometry can be measured with different noise seeds.
    """

    n: int = 1000
    distribution: str = "uniform"
    theta_max_deg: float = 90.0
    seed: int = 0
    kind: str = dataclasses.field(default="random", init=False)

    def __post_init__(self):
        if self.distribution not in ("uniform", "cosine"):
            raise ValueError(
                "random_pairs(): distribution must be 'uniform' or 'cosine', "
                f"got '{self.distribution}'"
            )
        if int(self.n) < 1:
            raise ValueError(f"random_pairs(): n must be ≥ 1, got {self.n}")
        if not 0 < self.theta_max_deg <= 90:
            raise ValueError(
                f"random_pairs(): theta_max_deg must be in (0, 90], got {self.theta_max_deg}"
            )

    def arms(self):
        rng = np.random.Generator(np.random.PCG64(self.seed))
        u = rng.random((2, int(self.n)))
        phi = 2.0 * np.pi * rng.random((2, int(self.n)))
        c_min = np.cos(np.deg2rad(self.theta_max_deg))
        if self.distribution == "uniform":
            cos_t = 1.0 - u * (1.0 - c_min)
        else:
            cos_t = np.sqrt(1.0 - u * (1.0 - c_min**2))
        sin_t = np.sqrt(np.maximum(0.0, 1.0 - cos_t**2))
        w = np.stack([sin_t * np.cos(phi), sin_t * np.sin(phi), cos_t], axis=-1)
        return w[0], w[1]

    def to_dict(self):
        return {
            "kind": self.kind,
            "n": int(self.n),
            "distribution": self.distribution,
            "theta_max_deg": float(self.theta_max_deg),
            "seed": int(self.seed),
        }


@dataclasses.dataclass(frozen=True)
class MerlGridPlan(_GonioPlan):
    """A MERL-like Rusinkiewicz half/difference grid (Matusik et al. 2003), rows in C order.

    Bin centres: θh = ((i + ½)/n_θh)² · π/2 (MERL's square-root spacing, dense near the
    specular peak), θd = (j + ½)/n_θd · π/2, φd = (k + ½)/n_φd · π (φd ∈ [0, π) by
    reciprocity), φh = 0. MERL's own grid is 90 × 90 × 180 (1 458 000 rows, a 35 MB
    binary); coarser grids keep the same layout. Bins whose ωi or ωo lies below the horizon
    are rows without a sample.
    """

    n_theta_h: int = 90
    n_theta_d: int = 90
    n_phi_d: int = 180
    kind: str = dataclasses.field(default="merl-grid", init=False)

    def __post_init__(self):
        if min(self.n_theta_h, self.n_theta_d, self.n_phi_d) < 1:
            raise ValueError("merl_grid(): every grid size must be ≥ 1")

    def _directions(self):
        i = (np.arange(self.n_theta_h) + 0.5) / self.n_theta_h
        th = i**2 * (np.pi / 2)
        td = (np.arange(self.n_theta_d) + 0.5) / self.n_theta_d * (np.pi / 2)
        pd = (np.arange(self.n_phi_d) + 0.5) / self.n_phi_d * np.pi
        TH, TD, PD = (a.ravel() for a in np.meshgrid(th, td, pd, indexing="ij"))
        wi, wo = _from_half_diff(TH, TD, PD)
        return np.asarray(wi), np.asarray(wo)

    def arms(self):
        wi, wo = self._directions()
        ok = self.valid()[:, None]
        return np.where(ok, wi, PLACEHOLDER), np.where(ok, wo, PLACEHOLDER)

    def valid(self):
        wi, wo = self._directions()
        return (wi[:, 2] > 0) & (wo[:, 2] > 0)

    def to_dict(self):
        return {
            "kind": self.kind,
            "n_theta_h": int(self.n_theta_h),
            "n_theta_d": int(self.n_theta_d),
            "n_phi_d": int(self.n_phi_d),
            "theta_h": "((i + 0.5)/n_theta_h)^2 * 90 deg",
            "theta_d": "(j + 0.5)/n_theta_d * 90 deg",
            "phi_d": "(k + 0.5)/n_phi_d * 180 deg",
            "order": "C (theta_h, theta_d, phi_d)",
        }


@dataclasses.dataclass(frozen=True)
class ImageBasedPlan(AbstractPlan):
    """A sphere photographed by a far (orthographic) camera under a far point light.

    The sphere fills an H × W image; the camera looks along −v with v = R_x(tilt)·(0, 0, 1)
    (set-up frame). Pixel (y, x) has the camera-frame normal (u, w, √(1 − u² − w²)),
    u = −1 + (x + ½)·2/W, w = 1 − (y + ½)·2/H, rotated like the camera. Each pixel's local
    frame has z = its normal and x = the set-up x axis projected onto its tangent plane;
    ωi, ωo are the light and view directions in that frame. Rows are in C order
    (light, y, x) — ``metadata["image_shape"] = [n_lights, H, W]``; pixels off the sphere
    or in the attached shadow (n·l ≤ 0) are placeholder rows. One light position is one arm
    position: its exposures record every pixel at once.
    """

    height: int = 48
    width: int = 48
    lights_deg: tuple[tuple[float, float], ...] = ((20.0, 0.0), (45.0, 90.0), (65.0, 210.0))
    camera_tilt_deg: float = 0.0
    kind: str = dataclasses.field(default="image-based", init=False)

    def __post_init__(self):
        if self.height < 1 or self.width < 1:
            raise ValueError(
                f"image_based(): image size must be ≥ 1 × 1, got {self.height} × {self.width}"
            )
        if len(self.lights_deg) == 0:
            raise ValueError("image_based(): give at least one light position (θ, φ) in degrees")

    def _camera(self) -> np.ndarray:
        t = np.deg2rad(self.camera_tilt_deg)
        return np.array(
            [[1.0, 0.0, 0.0], [0.0, np.cos(t), -np.sin(t)], [0.0, np.sin(t), np.cos(t)]]
        )

    def _normals(self) -> tuple[np.ndarray, np.ndarray]:
        """World normals (H·W, 3) of the pixels and whether each pixel sees the sphere."""
        u = -1.0 + (np.arange(self.width) + 0.5) * 2.0 / self.width
        w = 1.0 - (np.arange(self.height) + 0.5) * 2.0 / self.height
        U, W = np.meshgrid(u, w)  # (H, W), rows = y
        r2 = (U**2 + W**2).ravel()
        on = r2 < 1.0
        nz = np.sqrt(np.where(on, 1.0 - r2, 1.0))
        n_cam = np.stack([np.where(on, U.ravel(), 0.0), np.where(on, W.ravel(), 0.0), nz], -1)
        return n_cam @ self._camera().T, on

    def arms(self):
        th, ph = np.asarray(self.lights_deg, float).T
        light = _sph(th, ph)
        view = self._camera() @ np.array([0.0, 0.0, 1.0])
        return light, np.tile(view, (len(light), 1))

    def positions(self):
        return np.repeat(np.arange(len(self.lights_deg)), self.height * self.width)

    def local(self, light, detector):
        n, _ = self._normals()
        t, b = tangent_frame(n)
        frame = np.stack([t, b, n], axis=1)  # (H·W, 3, 3): rows are the local axes
        wi = np.einsum("pij,lj->lpi", frame, light).reshape(-1, 3)
        wo = np.einsum("pij,lj->lpi", frame, detector).reshape(-1, 3)
        return wi, wo

    def valid(self):
        light, detector = self.arms()
        n, on = self._normals()
        lit = (light @ n.T > 0) & (detector @ n.T > 0) & on[None, :]
        return lit.ravel()

    def metadata(self):
        return {"image_shape": [len(self.lights_deg), int(self.height), int(self.width)]}

    def to_dict(self):
        return {
            "kind": self.kind,
            "height": int(self.height),
            "width": int(self.width),
            "lights_deg": [[float(a), float(b)] for a, b in self.lights_deg],
            "camera_tilt_deg": float(self.camera_tilt_deg),
            "camera": "orthographic, sphere of radius 1 filling the image",
        }


# -- constructors (what users and the command line call) -----------------------------------


def pairs(wi, wo) -> PairsPlan:
    """Measure explicit direction pairs ``wi``, ``wo`` (N, 3), in the sample frame."""
    return PairsPlan(wi=wi, wo=wo)


def in_plane(
    theta_i_deg=(0.0, 20.0, 40.0, 60.0),
    theta_o_step_deg: float = 2.0,
    theta_o_max_deg: float = 88.0,
    phi_i_deg: float = 0.0,
) -> InPlanePlan:
    """In-plane scans: θo from −θmax to +θmax in steps (signed; + is the specular side)."""
    if not (0 < theta_o_step_deg and 0 <= theta_o_max_deg <= 90):
        raise ValueError(
            f"in_plane(): need theta_o_step_deg > 0 and theta_o_max_deg in [0, 90], got "
            f"{theta_o_step_deg} and {theta_o_max_deg}"
        )
    theta_i = tuple(float(t) for t in np.atleast_1d(theta_i_deg))
    if any(not 0 <= t <= 90 for t in theta_i):
        raise ValueError(f"in_plane(): every θi must be in [0, 90] degrees, got {theta_i}")
    k = int(np.floor(theta_o_max_deg / theta_o_step_deg + 1e-9))
    theta_o = tuple(float(v) for v in theta_o_step_deg * np.arange(-k, k + 1))
    return InPlanePlan(theta_i_deg=theta_i, theta_o_deg=theta_o, phi_i_deg=float(phi_i_deg))


def hemispherical(
    theta_step_deg: float = 10.0,
    phi_step_deg: float = 15.0,
    theta_max_deg: float = 80.0,
    incident_phi_deg=(0.0,),
) -> HemisphericalPlan:
    """Full hemispherical grid (θ/φ steps in degrees)."""
    return HemisphericalPlan(
        theta_step_deg=float(theta_step_deg),
        phi_step_deg=float(phi_step_deg),
        theta_max_deg=float(theta_max_deg),
        incident_phi_deg=tuple(float(p) for p in np.atleast_1d(incident_phi_deg)),
    )


def random_pairs(
    n: int = 1000, distribution: str = "uniform", theta_max_deg: float = 90.0, seed: int = 0
) -> RandomPairsPlan:
    """``n`` random pairs, uniform in solid angle or cosine-weighted (own ``seed``)."""
    return RandomPairsPlan(
        n=int(n), distribution=distribution, theta_max_deg=float(theta_max_deg), seed=int(seed)
    )


def merl_grid(n_theta_h: int = 90, n_theta_d: int = 90, n_phi_d: int = 180) -> MerlGridPlan:
    """MERL-like half/difference grid (default: MERL's full 90 × 90 × 180)."""
    return MerlGridPlan(n_theta_h=int(n_theta_h), n_theta_d=int(n_theta_d), n_phi_d=int(n_phi_d))


def image_based(
    height: int = 48,
    width: int | None = None,
    lights_deg=((20.0, 0.0), (45.0, 90.0), (65.0, 210.0)),
    camera_tilt_deg: float = 0.0,
) -> ImageBasedPlan:
    """Sphere photographed under point lights at ``lights_deg`` = ((θ, φ), …) in degrees."""
    lights = tuple((float(t), float(p)) for t, p in np.atleast_2d(np.asarray(lights_deg, float)))
    return ImageBasedPlan(
        height=int(height),
        width=int(width if width is not None else height),
        lights_deg=lights,
        camera_tilt_deg=float(camera_tilt_deg),
    )


PLANS = {
    "in-plane": in_plane,
    "hemispherical": hemispherical,
    "random": random_pairs,
    "merl-grid": merl_grid,
    "image-based": image_based,
}
"""Plan constructors by name (the command line's ``--plan``), each with its defaults."""


def plan(name: str, **options) -> AbstractPlan:
    """A plan by name with keyword options, e.g. ``plan("hemispherical", theta_step_deg=5)``."""
    from .._models import suggest

    key = name.strip().lower().replace("_", "-")
    if key not in PLANS:
        raise ValueError(
            f"unknown plan '{name}'{suggest(key, PLANS)}; known plans: {', '.join(PLANS)}"
        )
    return PLANS[key](**options)
