"""Dense tables of a BRDF over Rusinkiewicz (θh, θd, φd), their interpolation, its error.

The interactive page draws every model value from such a table, computed here by
brdffit's own evaluator (:func:`brdffit._render.evaluator`), and interpolated in the page
by ``static/viewer.js`` with exactly the scheme of :func:`interpolate`:

* cells over (u, θd, φd) with u = √(θh / 90°), the warp of the MERL tables (Matusik et
  al. 2003, "A data-driven reflectance model"): finer near the specular peak; the same
  grid as :class:`brdffit.MeasuredBRDF`;
* φd over [0°, 180°) for reciprocal models (φd and φd + 180° are the same pair swapped,
  Rusinkiewicz 1998), over [0°, 360°) for non-reciprocal ones; periodic;
* each table value is f_r at its cell centre; a query interpolates trilinearly between the
  neighbouring centres, over the defined (finite) corners only; 0 where ωi or ωo is below
  the horizon, NaN where the query's own cell is undefined (measured tables).

:func:`interpolation_error` measures, for a model, how far that interpolation is from the
model itself along the page's in-plane curves, so the page can state it.
"""

import dataclasses
import math

import numpy as np

from .._geometry import to_half_diff_np
from .._render.measured import cell_coordinates, trilinear

MODEL_BINS = (90, 45, 12)  # model tables: cells over (u, θd, φd), for up to 3 channels
MODEL_VALUES = 90 * 45 * 12 * 3  # more channels: fewer cells (θh, θd), as many values
MIN_BINS = (24, 16)  # the fewest (u, θd) cells a model table gets
MEASURED_MAX_BINS = (32, 32, 16)  # the measured sphere's table: at most these cells
CURVE_THETA_O_DEG = np.arange(-89.0, 89.5, 1.0)  # the page's in-plane curve: signed θo
PROBE_THETA_I_STEP_DEG = 0.5  # the error probes: θi every 0.5° (off the 1° slider grid too)
PROBE_PHI_DEG = (0.0, 30.0, 60.0, 90.0, 135.0)  # and these planes
GRAZING_DEG = 80.0  # the error is also stated for θi, |θo| ≤ this (grazing peaks diverge)
ERROR_FLOOR = 1e-3  # relative error: |f̃ − f| / max(|f|, ERROR_FLOOR · max f of the probes)
TINY = 1e-300  # guards a division by a weight sum that can be exactly 0
HORIZON_COS = 1e-3  # cell centres below the horizon are evaluated at cos θ = this (θ ≈ 89.94°)


@dataclasses.dataclass
class Table:
    """f_r (1/sr) at cell centres: ``values`` (nh, nd, npd, C) float32, φd period in degrees."""

    values: np.ndarray
    phi_d_period_deg: float

    @property
    def bins(self) -> tuple[int, int, int]:
        return tuple(int(b) for b in self.values.shape[:3])


def cell_centres(bins, phi_d_period_deg: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(θh, θd, φd) in radians of every cell centre, flattened in table order."""
    nh, nd, npd = bins
    u = (np.arange(nh) + 0.5) / nh
    th = (math.pi / 2) * u * u
    td = (np.arange(nd) + 0.5) / nd * (math.pi / 2)
    pd = (np.arange(npd) + 0.5) / npd * np.deg2rad(phi_d_period_deg)
    TH, TD, PD = np.meshgrid(th, td, pd, indexing="ij")
    return TH.ravel(), TD.ravel(), PD.ravel()


def from_half_diff_np(th, td, pd) -> tuple[np.ndarray, np.ndarray]:
    """(ωi, ωo) of (θh, θd, φd) with h in the xz plane (φh = 0), as brdffit.from_half_diff."""
    d = np.stack([np.sin(td) * np.cos(pd), np.sin(td) * np.sin(pd), np.cos(td)], axis=-1)
    c_h, s_h = np.cos(th), np.sin(th)
    wi = np.stack([c_h * d[:, 0] + s_h * d[:, 2], d[:, 1], -s_h * d[:, 0] + c_h * d[:, 2]], -1)
    h = np.stack([s_h, np.zeros_like(th), c_h], axis=-1)
    wo = 2.0 * np.sum(wi * h, -1)[:, None] * h - wi
    return wi, wo


def bins_for(n_channels: int) -> tuple[int, int, int]:
    """Table cells for ``n_channels``: :data:`MODEL_BINS`, or fewer (u, θd) cells in the
    same proportion so that cells × channels stays at :data:`MODEL_VALUES`."""
    nh, nd, npd = MODEL_BINS
    if nh * nd * npd * n_channels <= MODEL_VALUES:
        return MODEL_BINS
    s = math.sqrt(MODEL_VALUES / (nh * nd * npd * n_channels))
    return (max(MIN_BINS[0], round(nh * s)), max(MIN_BINS[1], round(nd * s)), npd)


def model_table(evaluate, n_channels: int, reciprocal: bool, bins=MODEL_BINS) -> Table:
    """The table of a model: ``evaluate(wi, wo) → (M, C)`` at every cell centre."""
    period = 180.0 if reciprocal else 360.0
    wi, wo = from_half_diff_np(*cell_centres(bins, period))
    # a centre below the horizon holds the value just above it, so that queries near the
    # horizon interpolate toward the model's grazing value rather than toward 0
    f = np.asarray(evaluate(_lift(wi), _lift(wo)), dtype=float)
    f = np.broadcast_to(f, (f.shape[0], n_channels))
    return Table(f.reshape(*bins, n_channels).astype(np.float32), period)


def _lift(w: np.ndarray) -> np.ndarray:
    """``w`` with cos θ raised to at least :data:`HORIZON_COS`, azimuth kept, unit length."""
    z = np.maximum(w[:, 2], HORIZON_COS)
    xy = w[:, :2]
    r = np.linalg.norm(xy, axis=-1, keepdims=True)
    # at the pole (r = 0) there is nothing to lift: keep the direction
    scale = np.where(r > 0, np.sqrt(1.0 - z * z)[:, None] / np.where(r > 0, r, 1.0), 1.0)
    return np.concatenate([xy * scale, z[:, None]], axis=-1)


def interpolate(table: Table, wi, wo) -> np.ndarray:
    """f_r (M, C) at direction pairs by the page's trilinear interpolation of ``table``."""
    wi = np.asarray(wi, dtype=float).reshape(-1, 3)
    wo = np.asarray(wo, dtype=float).reshape(-1, 3)
    th, td, pd = to_half_diff_np(wi, wo)
    nh, nd, npd = table.bins
    c = table.values.shape[-1]
    flat = table.values.reshape(-1, c).astype(float)
    period = np.deg2rad(table.phi_d_period_deg)
    x = cell_coordinates(th, td, pd, table.bins, period)
    num, den = trilinear(flat, table.bins, x)
    own_h = np.clip(np.floor(x[0] + 0.5).astype(int), 0, nh - 1)
    own_d = np.clip(np.floor(x[1] + 0.5).astype(int), 0, nd - 1)
    own_p = np.mod(np.floor(x[2] + 0.5).astype(int), npd)
    own = flat[(own_h * nd + own_d) * npd + own_p]
    f = np.where(np.isfinite(own) & (den > 0), num / np.maximum(den, TINY), np.nan)
    below = (wi[:, 2] <= 0) | (wo[:, 2] <= 0)
    f[below] = 0.0
    return f


def curve_directions(theta_i_deg: float, phi_deg: float, theta_o_deg=CURVE_THETA_O_DEG):
    """(ωi, ωo) of the page's in-plane curve: ωi at θi in the xz plane (φi = 0); ωo in the
    plane at azimuth φ from the incidence plane, θo signed: > 0 at φo = φ + 180° (the
    specular side when φ = 0), < 0 at φo = φ."""
    t_o = np.deg2rad(np.asarray(theta_o_deg, dtype=float))
    t_i = np.deg2rad(theta_i_deg)
    phi_o = np.where(t_o >= 0, np.deg2rad(phi_deg) + math.pi, np.deg2rad(phi_deg))
    a = np.abs(t_o)
    wo = np.stack([np.sin(a) * np.cos(phi_o), np.sin(a) * np.sin(phi_o), np.cos(a)], -1)
    wi = np.tile([math.sin(t_i), 0.0, math.cos(t_i)], (t_o.size, 1))
    return wi, wo


def relative_error(approx: np.ndarray, exact: np.ndarray, floor: np.ndarray) -> np.ndarray:
    """|f̃ − f| / max(|f|, floor): relative, with a floor so values near 0 do not dominate."""
    return np.abs(approx - exact) / np.maximum(np.abs(exact), floor)


def interpolation_error(table: Table, evaluate) -> dict[str, float]:
    """The table's interpolation error along the page's in-plane curves.

    Probes: θi every :data:`PROBE_THETA_I_STEP_DEG` in [0°, 89°), the planes
    :data:`PROBE_PHI_DEG`, every θo of the curve; the error of each value is
    :func:`relative_error` with floor :data:`ERROR_FLOOR` × the probes' largest f_r
    (per channel). Returns max, 99th percentile, median, the floor and the probe count;
    ``max_inner``: the max over θi, θo ≤ :data:`GRAZING_DEG` (``inner_deg``). The maxima
    are rounded up to two significant digits (the numbers the page states).
    """
    thetas = np.arange(PROBE_THETA_I_STEP_DEG / 2, 89.0, PROBE_THETA_I_STEP_DEG)
    pairs = [curve_directions(t, p) for t in thetas for p in PROBE_PHI_DEG]
    wi = np.concatenate([a for a, _ in pairs])
    wo = np.concatenate([b for _, b in pairs])
    exact = np.asarray(evaluate(wi, wo), dtype=float)
    exact = np.broadcast_to(exact, (wi.shape[0], table.values.shape[-1]))
    approx = interpolate(table, wi, wo)
    floor = ERROR_FLOOR * np.maximum(np.nanmax(np.abs(exact), axis=0), TINY)
    err = relative_error(approx, exact, floor)
    theta_i = np.degrees(np.arccos(np.clip(wi[:, 2], -1.0, 1.0)))
    theta_o = np.degrees(np.arccos(np.clip(wo[:, 2], -1.0, 1.0)))
    inner = ((theta_i <= GRAZING_DEG) & (theta_o <= GRAZING_DEG))[:, None] & np.isfinite(err)
    inside = err[inner]
    err = err[np.isfinite(err)]
    top = float(np.max(err)) if err.size else 0.0
    return {"max": ceil_2(top), "p99": float(np.percentile(err, 99)) if err.size else 0.0,
            "median": float(np.median(err)) if err.size else 0.0,
            "max_inner": ceil_2(float(np.max(inside))) if inside.size else 0.0,
            "inner_deg": GRAZING_DEG, "floor": ERROR_FLOOR, "n_probes": int(err.size)}


def ceil_2(x: float) -> float:
    """``x`` rounded up to two significant digits (so the stated bound is never below it)."""
    if x <= 0 or not math.isfinite(x):
        return x
    e = math.floor(math.log10(x)) - 1
    return float(f"{math.ceil(x / 10.0**e) * 10.0**e:.3g}")
