"""The simulated gonioreflectometer: its configuration, imperfections, and budget accounting.

A :class:`Gonioreflectometer` is a frozen, documented configuration. Every imperfection is
sized by a parameter with a realistic default and can be switched off by name
(:meth:`Gonioreflectometer.without`, :meth:`~Gonioreflectometer.only`,
:meth:`~Gonioreflectometer.noise_free`):

* ``apertures`` — ``source_aperture_deg``, ``detector_aperture_deg`` (0.5°, 0.5°): the
  value is f_r averaged over both cones (quadrature);
* ``jitter`` — ``encoder_jitter_mrad`` (1 mrad): the arms stand slightly off nominal;
* ``calibration`` — ``calibration_error`` (1 %): one gain error per channel and session
  (against a Spectralon reference);
* ``shot-noise`` — ``shot_noise``, ``photon_rate`` (on, 2·10⁵ e⁻/s): Poisson electrons;
* ``read-noise`` — ``read_noise_e`` (5 e⁻): Gaussian readout noise;
* ``dark`` — ``dark_current_e_s``, ``black_level_dn`` (20 e⁻/s, 64 DN): the dark signal's
  mean is subtracted, its noise stays;
* ``stray-light`` — ``stray_light`` (1e-4 1/sr): an additive floor, not subtracted;
* ``quantisation`` — ``adc_bits`` (12): ADC rounding, gain full_well/(2^bits − 1 − black);
* ``saturation`` — ``saturation``, ``full_well_e``, HDR bracket (on, 30 000 e⁻, up to 6
  exposures, each ÷4): clipping; exposures are shortened until no channel saturates;
* ``grazing`` — ``grazing_limit_deg`` (85°): θi or θo beyond it is unmeasurable;
* ``blind-spot`` — ``retro_blind_deg`` (3°): the detector shadows the source when
  ∠(ωi, ωo) < it.

Three defects are off by default (to test :func:`brdffit.inspect` against):

* ``outliers`` — ``outlier_fraction`` (0), ``outlier_factor`` (10): that share of the
  measured samples is corrupted (a bad shot), every channel multiplied by
  outlier_factor^u, u uniform in ±[½, 1] (×3.2–×10 up or down);
* ``reciprocity`` — ``grazing_gain`` (1), ``grazing_offset`` (0 1/sr) at θi ≥
  ``grazing_defect_deg`` (70°): the values there become gain·f + offset (clamped at 0),
  a break of reciprocity at grazing incidence (a beam spilling off the sample: a gain;
  a mis-subtracted background: an offset);
* ``print-quantum`` — ``print_quantum`` (0 1/sr): the values as a file printed with fixed
  decimals stores them, rounded to multiples of it (Cornell's tables: 1e-6).

Budget parameters (``arm_speed_deg_s``, ``settle_s``, ``readout_s``, ``raw_frame_bytes``,
``shutter_life_shots``, ``calibration_shots``, ``dark_frames``) only feed the
:class:`Budget`: a real session takes 10³–10⁴⁺ shots, a shutter lives 50–100 thousand,
and the raw frames run to hundreds of GB (docs/physics.md, "Gonioreflectometer").
"""

import dataclasses
import math
from typing import Any

import numpy as np

from .plans import tangent_frame
from .spectral import DEFAULT_CAMERA, DEFAULT_ILLUMINANT, resolve_channels

# name → the field values that switch the imperfection off
IMPERFECTIONS: dict[str, dict[str, Any]] = {
    "apertures": {"source_aperture_deg": 0.0, "detector_aperture_deg": 0.0},
    "jitter": {"encoder_jitter_mrad": 0.0},
    "calibration": {"calibration_error": 0.0},
    "shot-noise": {"shot_noise": False},
    "read-noise": {"read_noise_e": 0.0},
    "dark": {"dark_current_e_s": 0.0, "black_level_dn": 0.0},
    "stray-light": {"stray_light": 0.0},
    "quantisation": {"adc_bits": 0},
    "saturation": {"saturation": False},
    "grazing": {"grazing_limit_deg": 90.0},
    "blind-spot": {"retro_blind_deg": 0.0},
    "outliers": {"outlier_fraction": 0.0},
    "reciprocity": {"grazing_gain": 1.0, "grazing_offset": 0.0},
    "print-quantum": {"print_quantum": 0.0},
}
APERTURE_RULES = ("radon7", "fine")


@dataclasses.dataclass(frozen=True)
class Gonioreflectometer:
    """Configuration of a simulated gonioreflectometer (see the module docstring's table).

    Geometry: ``source_aperture_deg`` / ``detector_aperture_deg`` are the half-angles of
    the cones the source and detector subtend at the sample (0: a point); ``aperture_rule``
    the cone quadrature ("radon7": 7 points per cone, degree 5; "fine": 48 points).
    ``encoder_jitter_mrad`` is the RMS error of each arm axis. ``grazing_limit_deg`` and
    ``retro_blind_deg`` bound what can be measured.

    Photometry: a white Lambertian sample at normal incidence yields ``photon_rate``
    photo-electrons per second. An exposure of t seconds of a sample with BRDF f collects
    λ = photon_rate·π·t·(f cosθi + stray_light) + dark_current_e_s·t electrons (Poisson when
    ``shot_noise``), clipped at ``full_well_e`` when ``saturation``, plus Gaussian read
    noise, digitised with ``adc_bits`` above ``black_level_dn``. The HDR bracket starts at
    ``base_exposure_s`` and divides it by ``bracket_ratio`` until no channel saturates
    (at most ``hdr_brackets`` exposures). ``calibration_error`` is the RMS relative gain
    error of the session's Spectralon calibration.

    Channels: ``channels`` is None (from the truth model: 1 → "brdf", 3 → r, g, b),
    "mono", "rgb" or spectral bands ("450nm,550nm,650nm"); presets are projected through
    ``illuminant`` (CIE name) and, for RGB, the ``camera``'s measured sensitivities.
    """

    # geometry
    source_aperture_deg: float = 0.5
    detector_aperture_deg: float = 0.5
    aperture_rule: str = "radon7"
    encoder_jitter_mrad: float = 1.0
    grazing_limit_deg: float = 85.0
    retro_blind_deg: float = 3.0
    # photometry
    calibration_error: float = 0.01
    shot_noise: bool = True
    photon_rate: float = 2.0e5
    read_noise_e: float = 5.0
    dark_current_e_s: float = 20.0
    black_level_dn: float = 64.0
    stray_light: float = 1.0e-4
    adc_bits: int = 12
    saturation: bool = True
    full_well_e: float = 30000.0
    base_exposure_s: float = 0.1
    hdr_brackets: int = 6
    bracket_ratio: float = 4.0
    # defects (off by default)
    outlier_fraction: float = 0.0
    outlier_factor: float = 10.0
    grazing_defect_deg: float = 70.0
    grazing_gain: float = 1.0
    grazing_offset: float = 0.0
    print_quantum: float = 0.0
    # channels
    channels: str | tuple[str, ...] | None = None
    illuminant: str = DEFAULT_ILLUMINANT
    camera: str = DEFAULT_CAMERA
    # budget
    arm_speed_deg_s: float = 10.0
    settle_s: float = 1.0
    readout_s: float = 0.5
    raw_frame_bytes: int = 25_000_000
    shutter_life_shots: int = 100_000
    calibration_shots: int = 10
    dark_frames: int = 5

    def __post_init__(self):
        def need(ok: bool, name: str, expected: str):
            if not ok:
                raise ValueError(
                    f"Gonioreflectometer: {name} = {getattr(self, name)!r} is invalid; "
                    f"expected {expected}"
                )

        for name in ("source_aperture_deg", "detector_aperture_deg"):
            need(0.0 <= getattr(self, name) <= 20.0, name, "a cone half-angle in [0, 20] degrees")
        need(self.aperture_rule in APERTURE_RULES, "aperture_rule", f"one of {APERTURE_RULES}")
        need(0.0 <= self.encoder_jitter_mrad <= 100.0, "encoder_jitter_mrad", "[0, 100] mrad")
        need(0.0 < self.grazing_limit_deg <= 90.0, "grazing_limit_deg", "(0, 90] degrees")
        need(0.0 <= self.retro_blind_deg < 90.0, "retro_blind_deg", "[0, 90) degrees")
        need(0.0 <= self.calibration_error < 0.5, "calibration_error", "a relative RMS in [0, 0.5)")
        need(self.photon_rate > 0, "photon_rate", "> 0 electrons per second")
        for name in ("read_noise_e", "dark_current_e_s", "black_level_dn", "stray_light"):
            need(getattr(self, name) >= 0 and math.isfinite(getattr(self, name)), name, "≥ 0")
        need(self.adc_bits == 0 or 6 <= self.adc_bits <= 24, "adc_bits", "0 (ideal) or 6–24 bits")
        need(self.full_well_e > 0, "full_well_e", "> 0 electrons")
        if self.adc_bits:
            need(
                self.black_level_dn < 2**self.adc_bits - 1,
                "black_level_dn",
                "below the ADC's top code",
            )
        need(self.base_exposure_s > 0, "base_exposure_s", "> 0 seconds")
        need(1 <= self.hdr_brackets <= 20, "hdr_brackets", "1–20 exposures")
        need(self.bracket_ratio > 1, "bracket_ratio", "> 1")
        need(self.arm_speed_deg_s > 0, "arm_speed_deg_s", "> 0")
        for name in (
            "settle_s",
            "readout_s",
            "raw_frame_bytes",
            "calibration_shots",
            "dark_frames",
        ):
            need(getattr(self, name) >= 0, name, "≥ 0")
        need(self.shutter_life_shots > 0, "shutter_life_shots", "> 0")
        need(0.0 <= self.outlier_fraction <= 0.5, "outlier_fraction", "a share in [0, 0.5]")
        need(self.outlier_factor > 1.0, "outlier_factor", "> 1")
        need(0.0 < self.grazing_defect_deg <= 90.0, "grazing_defect_deg", "(0, 90] degrees")
        need(0.0 < self.grazing_gain < 100.0, "grazing_gain", "a gain in (0, 100)")
        need(math.isfinite(self.grazing_offset) and abs(self.grazing_offset) < 1.0,
             "grazing_offset", "an offset in (−1, 1) 1/sr")
        need(math.isfinite(self.print_quantum) and 0.0 <= self.print_quantum < 1.0,
             "print_quantum", "a step in [0, 1) 1/sr")
        if self.channels is not None:
            object.__setattr__(self, "channels", resolve_channels(self.channels))

    # -- switching imperfections ----------------------------------------------------------
    def replace(self, **changes) -> "Gonioreflectometer":
        """A copy with some fields changed."""
        return dataclasses.replace(self, **changes)

    def without(self, *names: str) -> "Gonioreflectometer":
        """A copy with the named imperfections switched off (see :data:`IMPERFECTIONS`)."""
        changes: dict[str, Any] = {}
        for name in names:
            key = name.strip().lower().replace("_", "-")
            if key not in IMPERFECTIONS:
                from .._models import suggest

                raise ValueError(
                    f"unknown imperfection '{name}'{suggest(key, IMPERFECTIONS)}; known: "
                    + ", ".join(IMPERFECTIONS)
                )
            changes.update(IMPERFECTIONS[key])
        return self.replace(**changes)

    def only(self, *names: str) -> "Gonioreflectometer":
        """A copy with every imperfection off except the named ones."""
        keep = {n.strip().lower().replace("_", "-") for n in names}
        self.without(*keep)  # validates the names
        return self.without(*(n for n in IMPERFECTIONS if n not in keep))

    @classmethod
    def noise_free(cls, **fields) -> "Gonioreflectometer":
        """An ideal instrument: every imperfection off, so it returns the truth exactly."""
        return cls(**fields).without(*IMPERFECTIONS)

    def active(self) -> list[str]:
        """Names of the imperfections that are on."""
        return [
            name
            for name, off in IMPERFECTIONS.items()
            if any(getattr(self, k) != v for k, v in off.items())
        ]

    @property
    def noisy(self) -> bool:
        """Whether any per-sample random noise is on (then samples carry σ)."""
        return self.shot_noise or self.read_noise_e > 0 or self.adc_bits > 0

    @property
    def photometric(self) -> bool:
        """Whether the detector chain (electrons, noise, ADC, clipping) is simulated at all."""
        return self.noisy or self.saturation or self.dark_current_e_s > 0 or self.stray_light > 0

    @property
    def adc_gain(self) -> float:
        """Electrons per digital number: the full well spans the codes above the black level."""
        return (
            self.full_well_e / (2**self.adc_bits - 1 - self.black_level_dn)
            if self.adc_bits
            else 1.0
        )

    def exposures_s(self) -> np.ndarray:
        """The HDR bracket's exposure times, longest first (one when saturation is off)."""
        n = self.hdr_brackets if self.saturation else 1
        return self.base_exposure_s * self.bracket_ratio ** -np.arange(n, dtype=float)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "Gonioreflectometer":
        """The configuration stored by :meth:`to_dict` (e.g. ``metadata["instrument"]``)."""
        fields = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - fields - {"active_imperfections"})
        if unknown:
            raise ValueError(f"Gonioreflectometer: unknown configuration keys {unknown}")
        kept = {k: (tuple(v) if isinstance(v, list) else v) for k, v in d.items() if k in fields}
        return cls(**kept)

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable configuration (stored in a measurement's metadata)."""
        d = dataclasses.asdict(self)
        d["channels"] = list(self.channels) if self.channels is not None else None
        d["active_imperfections"] = self.active()
        return d


Instrument = Gonioreflectometer


# -- aperture quadrature ------------------------------------------------------------------


def disc_rule(rule: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points (u = r², ψ) and weights of an area quadrature on the unit disc (weights sum 1).

    "radon7": Radon's 7-point rule of degree 5 (centre 1/4; six points at r² = 2/3, 1/8
    each; Stroud 1971, S2:5-1). "fine": 4 Gauss–Legendre nodes in u = r² × 12 azimuths
    (exact for polynomials of degree ≤ 7 in r² and ≤ 11 in the azimuth).
    """
    if rule == "radon7":
        u = np.concatenate([[0.0], np.full(6, 2.0 / 3.0)])
        psi = np.concatenate([[0.0], np.arange(6) * np.pi / 3.0])
        w = np.concatenate([[0.25], np.full(6, 0.125)])
        return u, psi, w
    if rule == "fine":
        x, wx = np.polynomial.legendre.leggauss(4)
        k = np.arange(12)
        u = np.repeat(0.5 * (x + 1.0), 12)
        psi = (k[None, :] + 0.5 * (np.arange(4)[:, None] % 2)) * (2 * np.pi / 12)
        w = np.repeat(0.5 * wx / 12.0, 12)
        return u, psi.ravel(), w
    raise ValueError(f"unknown aperture rule '{rule}'; expected one of {APERTURE_RULES}")


def cone_weights(half_angle: float, rule: str) -> np.ndarray:
    """The quadrature weights :func:`cone_directions` uses (one point for a zero cone)."""
    return np.ones(1) if half_angle == 0.0 else disc_rule(rule)[2]


def cone_directions(
    centre: np.ndarray, half_angle: float, rule: str
) -> tuple[np.ndarray, np.ndarray]:
    """Quadrature directions (N, Q, 3) and weights (Q,) over cones of ``half_angle`` (rad).

    The disc rule is mapped onto the spherical cap by the area-preserving map
    1 − cos β = u (1 − cos α), so equal disc weights are equal solid angles.
    """
    if half_angle == 0.0:
        return centre[:, None, :], cone_weights(half_angle, rule)
    u, psi, w = disc_rule(rule)
    cos_b = 1.0 - u * (1.0 - math.cos(half_angle))
    sin_b = np.sqrt(np.maximum(0.0, 1.0 - cos_b**2))
    t, b = tangent_frame(centre)
    d = (
        cos_b[None, :, None] * centre[:, None, :]
        + (sin_b * np.cos(psi))[None, :, None] * t[:, None, :]
        + (sin_b * np.sin(psi))[None, :, None] * b[:, None, :]
    )
    return d, w


def jitter_directions(w: np.ndarray, sigma_rad: float, rng: np.random.Generator) -> np.ndarray:
    """Rotate unit vectors by small random angles: σ per tangent axis (encoder errors)."""
    if sigma_rad == 0.0:
        return w
    t, b = tangent_frame(w)
    g = rng.standard_normal((len(w), 2))
    v = w + sigma_rad * (g[:, :1] * t + g[:, 1:] * b)
    return v / np.linalg.norm(v, axis=1, keepdims=True)


# -- budget --------------------------------------------------------------------------------


def _duration(seconds: float) -> str:
    s = int(round(seconds))
    d, s = divmod(s, 86400)
    h, s = divmod(s, 3600)
    m, s = divmod(s, 60)
    if d:
        return f"{d} d {h} h {m} min"
    if h:
        return f"{h} h {m} min"
    if m:
        return f"{m} min {s} s"
    return f"{seconds:.1f} s"


def _bytes(n: float) -> str:
    for unit in ("B", "kB", "MB", "GB", "TB"):
        if n < 1000 or unit == "TB":
            return f"{n:.1f} {unit}" if unit != "B" else f"{int(n)} B"
        n /= 1000.0
    return f"{n:.1f} TB"


@dataclasses.dataclass(frozen=True)
class Budget:
    """What a simulated session cost: shots, shutter life, days, gigabytes (docs/physics.md).

    ``exposures`` are the sample's HDR exposures; ``shots`` every shutter actuation
    (exposures + dark frames + Spectralon calibration shots).
    """

    positions: int
    exposures: int
    dark_frames: int
    calibration_shots: int
    shots: int
    shutter_life_shots: int
    exposure_time_s: float
    move_time_s: float
    readout_time_s: float
    raw_bytes: int

    @property
    def shutter_life_fraction(self) -> float:
        return self.shots / self.shutter_life_shots

    @property
    def session_time_s(self) -> float:
        return self.move_time_s + self.exposure_time_s + self.readout_time_s

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["shutter_life_fraction"] = self.shutter_life_fraction
        d["session_time_s"] = self.session_time_s
        return d

    def summary(self) -> str:
        """A few lines for people: what the session took."""
        return "\n".join(
            [
                f"arm positions      {self.positions:,}",
                f"shots              {self.shots:,}  ({self.exposures:,} sample exposures "
                "incl. HDR "
                f"brackets, {self.dark_frames} dark frames, {self.calibration_shots} calibration)",
                f"shutter life used  {100 * self.shutter_life_fraction:.2f} % of "
                f"{self.shutter_life_shots:,} shots",
                f"session time       {_duration(self.session_time_s)}  (arm moves "
                f"{_duration(self.move_time_s)}, exposures {_duration(self.exposure_time_s)}, "
                f"readout {_duration(self.readout_time_s)})",
                f"raw data           {_bytes(self.raw_bytes)}",
            ]
        )


def _angles_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle between unit vectors (degrees), atan2 form (accurate at 0 and 180°)."""
    cross = np.linalg.norm(np.cross(a, b), axis=-1)
    return np.rad2deg(np.arctan2(cross, np.sum(a * b, axis=-1)))


def account(
    config: Gonioreflectometer,
    light: np.ndarray,
    detector: np.ndarray,
    shots_per_position: np.ndarray,
    exposure_times: np.ndarray,
) -> Budget:
    """Budget of visiting the arm positions with ``shots_per_position[p]`` exposures each.

    Positions with zero shots are skipped. Arms move concurrently at ``arm_speed_deg_s``
    along great circles, then settle; every shot is read out; dark frames are taken per
    exposure time used, and ``calibration_shots`` on the Spectralon reference.
    """
    visited = shots_per_position > 0
    L, D = light[visited], detector[visited]
    if len(L) > 1:
        move = np.maximum(_angles_deg(L[1:], L[:-1]), _angles_deg(D[1:], D[:-1]))
        move_time = float(
            np.sum(move / config.arm_speed_deg_s + np.where(move > 0, config.settle_s, 0.0))
        )
    else:
        move_time = 0.0
    n = shots_per_position[visited].astype(int)
    exposures = int(n.sum())
    cum = np.cumsum(exposure_times)  # a position with k shots exposes the first k brackets
    used_times = exposure_times[: int(n.max())] if exposures else exposure_times[:0]
    dark = config.dark_frames * len(used_times)
    calib = config.calibration_shots
    shots = exposures + dark + calib
    exposure_time = float(
        (cum[n - 1].sum() if exposures else 0.0)
        + config.dark_frames * used_times.sum()
        + calib * exposure_times[0]
    )
    return Budget(
        positions=int(visited.sum()),
        exposures=exposures,
        dark_frames=int(dark),
        calibration_shots=int(calib),
        shots=int(shots),
        shutter_life_shots=int(config.shutter_life_shots),
        exposure_time_s=exposure_time,
        move_time_s=move_time,
        readout_time_s=float(shots * config.readout_s),
        raw_bytes=int(shots * config.raw_frame_bytes),
    )
