"""The in-memory measurement: direction pairs, BRDF values, uncertainties, mask, metadata.

A :class:`Measurement` is what every reader returns, what the simulator produces and what
the fitter consumes. Arrays are numpy float64 (files and fits both want float64); it is
validated eagerly when built, so a bad file fails when it is read, naming file and row.
"""

import dataclasses
import re
from typing import Any

import numpy as np

from ._geometry import (
    direction_to_spherical_np,
    from_half_diff,
    spherical_to_direction,
    to_half_diff_np,
)
from ._host import aligned_copy, aligned_full

UNIT_TOL = 1e-6  # |‖ω‖ − 1| allowed for a direction (files store rounded angles/vectors)
HORIZON_TOL = 1e-9  # ω_z ≥ −this counts as the upper hemisphere

_SPECTRAL = re.compile(r"^\s*(\d+(?:\.\d+)?)\s*nm\s*$", re.IGNORECASE)


def _where(source: str | None, lines: np.ndarray | None, i: int) -> str:
    src = f"{source}: " if source else ""
    if lines is not None:
        return f"{src}line {int(lines[i])} (sample {i})"
    return f"{src}sample {i}"


@dataclasses.dataclass(eq=False)
class Measurement:
    """Gonioreflectometer samples of one material.

    Attributes:
      wi, wo: (N, 3) unit directions in the local frame (z = normal), pointing away from the
        surface: ωi toward the light, ωo toward the detector.
      values: (N, C) BRDF values f_r in 1/sr (no cosine factor).
      sigma: (N, C) standard deviations of ``values`` (1/sr), or None when unknown.
      channels: C channel names, e.g. ``("brdf",)``, ``("r", "g", "b")``, ``("400nm", …)``.
      mask: (N, C) bool, True where a value is valid (invalid entries are never fitted).
      metadata: provenance, instrument, units, and for simulated data the true model.
      lines: optional (N,) file line numbers, used only to name rows in error messages.
    """

    wi: np.ndarray
    wo: np.ndarray
    values: np.ndarray
    sigma: np.ndarray | None = None
    channels: tuple[str, ...] = ("brdf",)
    mask: np.ndarray | None = None
    metadata: dict[str, Any] = dataclasses.field(default_factory=dict)
    lines: np.ndarray | None = dataclasses.field(default=None, repr=False)

    def __post_init__(self):
        source = self.metadata.get("source")
        # Own copies, aligned so that fits read them in place (see _host)
        self.wi = aligned_copy(self.wi, dtype=np.float64)
        self.wo = aligned_copy(self.wo, dtype=np.float64)
        values = aligned_copy(self.values, dtype=np.float64)
        if values.ndim == 1:
            values = values[:, None]
        self.values = values
        self.channels = tuple(str(c) for c in self.channels)
        if self.sigma is not None:
            s = aligned_copy(self.sigma, dtype=np.float64)
            self.sigma = s[:, None] if s.ndim == 1 else s
        if self.mask is None:
            self.mask = aligned_full(self.values.shape, True, dtype=bool)
        else:
            mk = np.asarray(self.mask, dtype=bool)  # copied (aligned) below
            mk = mk[:, None] if mk.ndim == 1 else mk
            try:
                self.mask = aligned_copy(np.broadcast_to(mk, values.shape))
            except ValueError:
                src = f"{source}: " if source else ""
                raise ValueError(
                    f"{src}mask has shape {mk.shape}; expected (N,) or (N, C) = {values.shape}"
                ) from None
        self.metadata = dict(self.metadata)
        if self.lines is not None:
            self.lines = np.asarray(self.lines)
            if self.lines.shape != (self.values.shape[0],):
                src = f"{source}: " if source else ""
                raise ValueError(
                    f"{src}lines has shape {self.lines.shape}; expected one line number per "
                    f"sample ({self.values.shape[0]},)"
                )
        self._validate(source)

    # -- validation ---------------------------------------------------------------------
    def _validate(self, source: str | None) -> None:
        src = f"{source}: " if source else ""
        n = self.values.shape[0]
        for name, arr in (("wi", self.wi), ("wo", self.wo)):
            if arr.ndim != 2 or arr.shape != (n, 3):
                raise ValueError(f"{src}{name} must have shape ({n}, 3), got {arr.shape}")
        if self.values.ndim != 2:
            raise ValueError(f"{src}values must have shape (N, C), got {self.values.shape}")
        c = self.values.shape[1]
        if len(self.channels) != c:
            raise ValueError(
                f"{src}{c} value columns but {len(self.channels)} channel names {self.channels}"
            )
        if len(set(self.channels)) != c:
            raise ValueError(f"{src}channel names must be unique, got {self.channels}")
        if self.sigma is not None and self.sigma.shape != self.values.shape:
            raise ValueError(
                f"{src}sigma has shape {self.sigma.shape}, values have {self.values.shape}"
            )
        if n == 0:
            raise ValueError(f"{src}the measurement has no samples")
        for name, arr in (("wi", self.wi), ("wo", self.wo)):
            # column by column: numpy's reductions over a length-3 axis are ~10× slower
            x, y, z = arr[:, 0], arr[:, 1], arr[:, 2]
            with np.errstate(over="ignore", invalid="ignore"):
                bad = ~(np.abs(np.sqrt(x * x + y * y + z * z) - 1.0) <= UNIT_TOL)  # NaN: bad
            if bad.any():
                i = int(np.argmax(bad))
                raise ValueError(
                    f"{_where(source, self.lines, i)}: {name} = {arr[i]} is not a unit vector"
                )
        valid_row = self.mask.any(axis=1)
        for name, arr in (("wi", self.wi), ("wo", self.wo)):
            below = valid_row & (arr[:, 2] < -HORIZON_TOL)
            if below.any():
                i = int(np.argmax(below))
                raise ValueError(
                    f"{_where(source, self.lines, i)}: {name} points below the surface "
                    f"(θ = {np.rad2deg(np.arccos(np.clip(arr[i, 2], -1, 1))):.3f}° > 90°)"
                )
        bad = self.mask & ~np.isfinite(self.values)
        if bad.any():
            i = int(np.argmax(bad.any(axis=1)))
            raise ValueError(f"{_where(source, self.lines, i)}: BRDF value is not finite")
        bad = self.mask & (self.values < 0)
        if bad.any():
            i = int(np.argmax(bad.any(axis=1)))
            raise ValueError(
                f"{_where(source, self.lines, i)}: negative BRDF value {self.values[i].min():g} "
                "(a BRDF is ≥ 0)"
            )
        if self.sigma is not None:
            bad = self.mask & ~(np.isfinite(self.sigma) & (self.sigma > 0))
            if bad.any():
                i = int(np.argmax(bad.any(axis=1)))
                raise ValueError(
                    f"{_where(source, self.lines, i)}: sigma must be finite and > 0, "
                    f"got {self.sigma[i]}"
                )

    # -- shape ---------------------------------------------------------------------------
    @property
    def n_samples(self) -> int:
        return int(self.values.shape[0])

    @property
    def n_channels(self) -> int:
        return int(self.values.shape[1])

    @property
    def n_valid(self) -> int:
        """Number of valid (sample, channel) values."""
        return int(self.mask.sum())

    def __len__(self) -> int:
        return self.n_samples

    # -- constructors ---------------------------------------------------------------------
    @classmethod
    def from_spherical(cls, theta_i, phi_i, theta_o, phi_o, values, **kw) -> "Measurement":
        """Build from spherical angles in **radians** (θ from the normal, φ from +x)."""

        def direction(theta, phi):
            return np.asarray(
                spherical_to_direction(np.asarray(theta, float), np.asarray(phi, float))
            )

        wi, wo = direction(theta_i, phi_i), direction(theta_o, phi_o)
        return cls(wi=wi, wo=wo, values=values, **kw)

    @classmethod
    def from_half_diff(cls, theta_h, theta_d, phi_d, values, **kw) -> "Measurement":
        """Build from Rusinkiewicz half/difference angles (radians), φh = 0."""
        wi, wo = from_half_diff(
            np.asarray(theta_h, float), np.asarray(theta_d, float), np.asarray(phi_d, float)
        )
        return cls(wi=np.asarray(wi), wo=np.asarray(wo), values=values, **kw)

    # -- angles ---------------------------------------------------------------------------
    def spherical(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(θi, φi, θo, φo) in radians; θ via atan2, φ ∈ (−π, π]."""

        ti, pi = direction_to_spherical_np(self.wi)
        to, po = direction_to_spherical_np(self.wo)
        return ti, pi, to, po

    def half_diff(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Rusinkiewicz (θh, θd, φd) in radians."""
        return to_half_diff_np(self.wi, self.wo)

    # -- selections -----------------------------------------------------------------------
    def _replace(self, **changes) -> "Measurement":
        fields = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        fields.update(changes)
        return Measurement(**fields)

    def subset(self, index) -> "Measurement":
        """The samples selected by a boolean mask or index array."""
        idx = np.asarray(index)
        return self._replace(
            wi=self.wi[idx],
            wo=self.wo[idx],
            values=self.values[idx],
            sigma=None if self.sigma is None else self.sigma[idx],
            mask=self.mask[idx],
            lines=None if self.lines is None else self.lines[idx],
        )

    def valid(self) -> "Measurement":
        """Only the samples with at least one valid channel."""
        return self.subset(self.mask.any(axis=1))

    def select_channels(self, channels) -> "Measurement":
        """Keep the named channels (or integer positions), in the order given."""
        if isinstance(channels, (str, int)):
            channels = [channels]
        idx = []
        for ch in channels:
            if isinstance(ch, (int, np.integer)):
                if not 0 <= ch < self.n_channels:
                    raise ValueError(f"channel index {ch} out of range 0..{self.n_channels - 1}")
                idx.append(int(ch))
            elif ch in self.channels:
                idx.append(self.channels.index(ch))
            else:
                raise ValueError(
                    f"no channel '{ch}' in this measurement; its channels are: "
                    + ", ".join(self.channels)
                )
        return self._replace(
            values=self.values[:, idx],
            sigma=None if self.sigma is None else self.sigma[:, idx],
            mask=self.mask[:, idx],
            channels=tuple(self.channels[i] for i in idx),
        )

    def mask_max_theta(self, max_theta_deg: float) -> "Measurement":
        """Mask samples whose θi or θo exceeds ``max_theta_deg`` (degrees)."""
        if not 0 < max_theta_deg <= 90:
            raise ValueError(f"max_theta must be in (0, 90] degrees, got {max_theta_deg}")
        c = np.cos(np.deg2rad(max_theta_deg))
        keep = (self.wi[:, 2] >= c - 1e-12) & (self.wo[:, 2] >= c - 1e-12)
        return self._replace(mask=self.mask & keep[:, None])

    # -- colour ---------------------------------------------------------------------------
    def wavelengths(self) -> np.ndarray | None:
        """Wavelengths in nm when every channel is named like ``'550nm'``, else None."""
        nm = [_SPECTRAL.match(c) for c in self.channels]
        if all(nm):
            return np.array([float(m.group(1)) for m in nm])
        return None

    def luminance(self, illuminant: str = "D65") -> np.ndarray:
        """Photometric Y of every sample, in 1/sr (a luminance-weighted BRDF), shape (N,).

        RGB channels (``r, g, b``) are taken as linear sRGB (Y = row 2 of the sRGB → XYZ
        matrix, colour-science); spectral channels (``'400nm'``, …) are weighted by the CIE
        1931 ȳ(λ) and the ``illuminant`` SPD: Y = Σ f S ȳ / Σ S ȳ. A single channel is
        returned as is. Invalid entries are ignored (NaN when a sample has none valid).
        """
        import colour

        names = [c.lower() for c in self.channels]
        vals = np.where(self.mask, self.values, np.nan)
        if self.n_channels == 1:
            return vals[:, 0]
        if names == ["r", "g", "b"]:
            w = np.asarray(colour.RGB_COLOURSPACES["sRGB"].matrix_RGB_to_XYZ)[1]
            return vals @ w
        lam = self.wavelengths()
        if lam is None:
            raise ValueError(
                f"cannot compute luminance for channels {self.channels}: expected 'r,g,b' or "
                "spectral names like '550nm'"
            )
        cmfs = colour.MSDS_CMFS["CIE 1931 2 Degree Standard Observer"]
        ybar = np.interp(lam, cmfs.wavelengths, cmfs.values[:, 1], left=0.0, right=0.0)
        ill = colour.SDS_ILLUMINANTS[illuminant]
        s = np.interp(lam, ill.wavelengths, ill.values)
        w = s * ybar
        if w.sum() <= 0:
            raise ValueError(f"channels {self.channels} lie outside the visible range")
        valid = np.isfinite(vals)
        num = np.nansum(vals * w, axis=1)
        den = (valid * w).sum(axis=1)
        return np.where(den > 0, num / np.where(den > 0, den, 1.0), np.nan)

    def __repr__(self) -> str:
        sig = "with σ" if self.sigma is not None else "no σ"
        return (
            f"Measurement({self.n_samples} samples × {self.n_channels} channels "
            f"{list(self.channels)[:4]}{'…' if self.n_channels > 4 else ''}, "
            f"{self.n_valid} valid values, {sig})"
        )
