"""A measurement as a callable BRDF: binned inverse-distance interpolation, NaN where sparse."""

import math

import numpy as np

from .._geometry import to_half_diff_np
from .._measurement import Measurement

BINS_PER_CUBE_ROOT = 1.5  # grid cells per axis per N^(1/3) samples (see auto_bins)
MIN_BINS, MAX_BINS = 8, 64  # auto_bins' range of cells per axis
RADIUS_CELLS = 2  # default interpolation radius, in grid cells
TINY = 1e-300  # guards a division by a weight sum that can be exactly 0


class MeasuredBRDF:
    """A measurement as a callable BRDF: binned inverse-distance interpolation, NaN where sparse.

    Samples are placed on a regular grid over the isotropic Rusinkiewicz coordinates
    (u, θd, φd) (Rusinkiewicz 1998, "A new change of variables for efficient BRDF
    representation") with u = √(θh / 90°) (the warp of the MERL tables, Matusik et al.
    2003: finer near the specular peak), θd ∈ [0°, 90°), φd folded into [0°, 180°)
    (reciprocity, ``docs/physics.md#reciprocity``: φd and φd + 180° are the same pair
    swapped). Each grid cell's value is an inverse-distance-weighted mean, w = 1/(d² + ½),
    of the per-cell means of all samples within ``radius`` cells (distance d in cells; φd is
    periodic). A cell with no sample within the radius is NaN, and so is every query that
    falls in it: the renders mask those pixels. Queries interpolate trilinearly between the
    defined neighbouring cell centres.
    Per-channel masks of the measurement are honoured. The default grid has
    :func:`auto_bins` cells per axis, so that N samples spread over the isotropic domain
    are about one to two cells apart (sparser data: coarser cells, so that the
    ``radius`` still bridges the gaps between the samples).
    """

    def __init__(
        self,
        measurement: Measurement,
        bins: tuple[int, int, int] | None = None,
        radius: int = RADIUS_CELLS,
    ):
        if bins is None:
            b = auto_bins(int(measurement.mask.any(axis=1).sum()))
            bins = (b, b, b)
        if radius < 0 or min(bins) < 2:
            raise ValueError(f"bins must be ≥ 2 and radius ≥ 0, got bins={bins}, radius={radius}")
        self.channels = tuple(measurement.channels)
        self.bins = tuple(int(b) for b in bins)
        self.radius = int(radius)
        th, td, pd = to_half_diff_np(measurement.wi, measurement.wo)
        idx = self._cell(th, td, pd)
        nh, nd, npd = self.bins
        ncell = nh * nd * npd
        c = measurement.n_channels
        sums = np.zeros((ncell, c))
        counts = np.zeros((ncell, c))
        for j in range(c):
            ok = measurement.mask[:, j]
            sums[:, j] = np.bincount(idx[ok], measurement.values[ok, j], minlength=ncell)
            counts[:, j] = np.bincount(idx[ok], minlength=ncell)
        means = np.where(counts > 0, sums / np.maximum(counts, 1), 0.0).reshape(nh, nd, npd, c)
        occupied = (counts > 0).reshape(nh, nd, npd, c).astype(float)
        num = np.zeros_like(means)
        den = np.zeros_like(means)
        r = self.radius
        for dh in range(-r, r + 1):
            for dd in range(-r, r + 1):
                for dp in range(-r, r + 1):
                    d2 = dh * dh + dd * dd + dp * dp
                    if d2 > r * r:
                        continue
                    w = 1.0 / (d2 + 0.5)
                    sm = _shift(means * occupied, dh, dd, dp)
                    so = _shift(occupied, dh, dd, dp)
                    num += w * sm
                    den += w * so
        self.table = np.where(den > 0, num / np.maximum(den, TINY), np.nan)
        self.coverage = float(np.mean(np.isfinite(self.table)))

    def _cell(self, th, td, pd) -> np.ndarray:
        nh, nd, npd = self.bins
        u = np.sqrt(np.clip(np.asarray(th) / (math.pi / 2), 0.0, 1.0))
        ih = np.clip((u * nh).astype(int), 0, nh - 1)
        idd = np.clip((np.asarray(td) / (math.pi / 2) * nd).astype(int), 0, nd - 1)
        ip = np.clip((np.mod(np.asarray(pd), math.pi) / math.pi * npd).astype(int), 0, npd - 1)
        return (ih * nd + idd) * npd + ip

    def _trilinear(self, th, td, pd) -> np.ndarray:
        """Trilinear interpolation between cell centres over the defined corners; NaN where
        the query's own cell is undefined (so the mask is exactly the table's)."""
        c = len(self.channels)
        table = self.table.reshape(-1, c)
        num, den = trilinear(table, self.bins, cell_coordinates(th, td, pd, self.bins))
        f = num / np.maximum(den, TINY)
        own = table[self._cell(th, td, pd)]
        return np.where(np.isfinite(own) & (den > 0), f, np.nan)

    def __call__(self, wi, wo) -> np.ndarray:
        """f_r (1/sr) at (…, 3) direction pairs, (…, C).

        NaN where no data is near, 0 where a direction is below the horizon.
        """
        wi = np.asarray(wi, dtype=float)
        wo = np.asarray(wo, dtype=float)
        th, td, pd = to_half_diff_np(wi.reshape(-1, 3), wo.reshape(-1, 3))
        f = self._trilinear(th, td, pd)
        below = (wi.reshape(-1, 3)[:, 2] <= 0) | (wo.reshape(-1, 3)[:, 2] <= 0)
        f[below] = 0.0
        return f.reshape(*wi.shape[:-1], len(self.channels))


def cell_coordinates(th, td, pd, bins, period: float = math.pi):
    """Continuous cell coordinates (cell centres at integers) of half/difference angles in
    a table over (√(θh/90°), θd, φd mod ``period``) with ``bins`` = (nh, nd, nφ) cells."""
    nh, nd, npd = bins
    return (np.sqrt(np.clip(th / (math.pi / 2), 0.0, 1.0)) * nh - 0.5,
            np.clip(td / (math.pi / 2), 0.0, 1.0) * nd - 0.5,
            np.mod(pd, period) / period * npd - 0.5)


def trilinear(flat: np.ndarray, bins, x) -> tuple[np.ndarray, np.ndarray]:
    """(Σ w v, Σ w) over the 8 corner cells of each query at cell coordinates ``x``
    (:func:`cell_coordinates`) in the (nh·nd·nφ, C) table ``flat``, over the defined
    (finite) corners only; θh and θd clamp at the edges, φd wraps."""
    nh, nd, npd = bins
    n, c = x[0].size, flat.shape[-1]
    lo = [np.floor(v).astype(int) for v in x]
    fr = [v - k for v, k in zip(x, lo, strict=True)]
    num = np.zeros((n, c))
    den = np.zeros((n, c))
    for corner in range(8):
        bits = [(corner >> k) & 1 for k in range(3)]
        ih = np.clip(lo[0] + bits[0], 0, nh - 1)
        idd = np.clip(lo[1] + bits[1], 0, nd - 1)
        ip = np.mod(lo[2] + bits[2], npd)  # φd is periodic
        w = np.ones(n)
        for k in range(3):
            w *= fr[k] if bits[k] else 1.0 - fr[k]
        v = flat[(ih * nd + idd) * npd + ip]
        ok = np.isfinite(v)
        num += np.where(ok, v, 0.0) * w[:, None]
        den += ok * w[:, None]
    return num, den


def auto_bins(n_samples: int) -> int:
    """Grid cells per axis for N samples: round(1.5 N^(1/3)), clipped to [8, 64]."""
    b = round(BINS_PER_CUBE_ROOT * max(n_samples, 1) ** (1.0 / 3.0))
    return int(np.clip(b, MIN_BINS, MAX_BINS))


def _shift(a: np.ndarray, dh: int, dd: int, dp: int) -> np.ndarray:
    """a shifted by (dh, dd) with zero fill and by dp periodically (φd has period 180°)."""
    out = np.roll(a, dp, axis=2)
    out = _shift_axis(out, dh, 0)
    return _shift_axis(out, dd, 1)


def _shift_axis(a: np.ndarray, k: int, axis: int) -> np.ndarray:
    if k == 0:
        return a
    out = np.zeros_like(a)
    src = [slice(None)] * a.ndim
    dst = [slice(None)] * a.ndim
    if k > 0:
        src[axis], dst[axis] = slice(0, -k), slice(k, None)
    else:
        src[axis], dst[axis] = slice(-k, None), slice(0, k)
    out[tuple(dst)] = a[tuple(src)]
    return out
