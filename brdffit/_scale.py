"""A measurement's unknown overall scale: the :class:`ScaleFactor` a fit reports.

Relative instruments (the pab-opto pgII, an uncalibrated camera) record a signal
S(ωi, ωo) = s · f_r(ωi, ωo) with an unknown gain s. The data fix the *shape* of f_r, not
its level: every amplitude (kd, ks) is degenerate with s. brdffit fixes the level by a
stated convention (docs/physics.md P48): the fitted BRDF is normalised so that its
directional albedo at the reference incidence θref (the measured one; the median of the
measured cos θi when several) equals an assumed albedo ρ (default 1, "per unit albedo"):

    ρ(θref) = ∫_H f_r(ωref, ωo) cos θo dωo        (P13, P7 with ωi = ωref)
    s = A / ρ,   A = ∫_H g(ωref, ωo) cos θo dωo

where g is the model fitted to the signal (its amplitudes in signal units). The BRDF's
amplitudes are g's divided by s (the models are linear in their amplitudes), and the true
BRDF of a sample of known albedo ρ' is ρ'/ρ times the reported one.
"""

import dataclasses
from typing import Any

import numpy as np

DEFAULT_ALBEDO = 1.0  # the albedo the BRDF is normalised to when none is given


@dataclasses.dataclass(frozen=True, eq=False)
class ScaleFactor:
    """The fitted overall scale of a measurement in arbitrary units.

    Attributes:
      value: (C,) signal per unit of f_r: measured signal = value · f_r(ωi, ωo) (units
        ``units`` · sr).
      stderr: (C,) its 1-σ standard error (delta method through the fit's covariance).
      units: the measurement's signal units (e.g. ``"uA"``), ``""`` when not given.
      theta_ref_deg: the incidence at which the BRDF's albedo is ``albedo``.
      albedo: (C,) the directional albedo ρ(θref) the reported BRDF is normalised to.
    """

    value: np.ndarray
    stderr: np.ndarray
    units: str
    theta_ref_deg: float
    albedo: np.ndarray

    def describe(self) -> str:
        """One line for a summary: the scale ± error and the convention that fixes it."""
        unit = f" {self.units}·sr" if self.units else ""
        vals = ", ".join(f"{v:.6g} ± {e:.2g}" for v, e in zip(self.value, self.stderr,
                                                             strict=True))
        alb = ", ".join(f"{a:g}" for a in self.albedo)
        return (f"scale s = {vals}{unit} (signal = s · f_r; f_r normalised to albedo {alb} "
                f"at θi = {self.theta_ref_deg:.4g}°)")

    def brdf_of(self, measurement):
        """The measurement in f_r units: values (and σ) divided by the scale per channel;
        its metadata no longer says ``unknown_scale``."""
        s = np.broadcast_to(np.asarray(self.value, dtype=float), (measurement.n_channels,))
        meta = {**measurement.metadata, "unknown_scale": False,
                "units": "1/sr (normalised: " + self.describe() + ")"}
        return measurement._replace(
            values=measurement.values / s,
            sigma=None if measurement.sigma is None else measurement.sigma / s, metadata=meta)

    def to_dict(self) -> dict[str, Any]:
        return {"value": np.asarray(self.value).tolist(),
                "stderr": np.asarray(self.stderr).tolist(), "units": self.units,
                "theta_ref_deg": float(self.theta_ref_deg),
                "albedo": np.asarray(self.albedo).tolist()}

    @classmethod
    def from_dict(cls, d: Any) -> "ScaleFactor":
        keys = ("value", "stderr", "units", "theta_ref_deg", "albedo")
        if not isinstance(d, dict) or any(k not in d for k in keys):
            raise ValueError(f"fit result JSON: 'scale' must be an object with keys "
                             f"{', '.join(keys)}, got {d!r}")
        try:
            return cls(value=np.asarray(d["value"], dtype=float).ravel(),
                       stderr=np.asarray(d["stderr"], dtype=float).ravel(),
                       units=str(d["units"]), theta_ref_deg=float(d["theta_ref_deg"]),
                       albedo=np.asarray(d["albedo"], dtype=float).ravel())
        except (TypeError, ValueError) as e:
            raise ValueError(f"fit result JSON: 'scale' has a bad value: {e}") from None


def check_albedo(albedo: Any, n_channels: int) -> np.ndarray:
    """The assumed albedo as a (C,) array in (0, 1], or a ValueError naming it."""
    a = np.asarray(DEFAULT_ALBEDO if albedo is None else albedo, dtype=float)
    if a.ndim > 1 or (a.ndim == 1 and a.size not in (1, n_channels)):
        raise ValueError(f"albedo must be one value or one per channel ({n_channels}), "
                         f"got shape {a.shape}")
    if not np.all(np.isfinite(a)) or np.any(a <= 0.0) or np.any(a > 1.0):
        raise ValueError(f"albedo must lie in (0, 1] (a directional albedo), got {a.tolist()}")
    return np.broadcast_to(a, (n_channels,)).astype(float)
