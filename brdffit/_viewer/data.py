"""What the interactive page shows, as one JSON-able dict: samples, model tables, residuals.

Arrays travel as base64 little-endian float32 (``{"f32": …, "shape": […]}``); NaN marks a
masked value or an undefined cell. Large measurements are subsampled (the page says how).
"""

import base64

import numpy as np

from .._measurement import Measurement
from . import tables

MAX_SAMPLES = 20_000  # measured samples sent to the page (a seeded random subset beyond)
MAX_CHANNELS = 8  # channels sent to the page (evenly chosen beyond)
SUBSAMPLE_SEED = 0
RESIDUAL_BINS = 30  # residual map: cells over θh × θd (3° each)
SLICE_TOL_DEG = (2.5, 7.5)  # samples shown: θi ± 2.5° of the nearest measured θi, azimuth ± 7.5°


def f32(a) -> dict:
    """An array as base64 float32 with its shape (NaN kept)."""
    a = np.ascontiguousarray(np.asarray(a, dtype="<f4"))
    return {"f32": base64.b64encode(a.tobytes()).decode("ascii"), "shape": list(a.shape)}


def channel_subset(channels) -> list[int]:
    """Indices of the channels the page shows: all of ≤ MAX_CHANNELS, else evenly chosen."""
    n = len(channels)
    if n <= MAX_CHANNELS:
        return list(range(n))
    return sorted(set(np.round(np.linspace(0, n - 1, MAX_CHANNELS)).astype(int).tolist()))


def sample_subset(measurement: Measurement) -> np.ndarray:
    """Indices of the samples the page shows (all of ≤ MAX_SAMPLES, else a seeded subset)."""
    ok = np.flatnonzero(measurement.mask.any(axis=1))
    if ok.size <= MAX_SAMPLES:
        return ok
    rng = np.random.default_rng(SUBSAMPLE_SEED)
    return np.sort(rng.choice(ok, MAX_SAMPLES, replace=False))


def samples_dict(measurement: Measurement, chans: list[int]) -> dict:
    """θi, azimuth φo − φi (degrees in [0, 360)), θo and f (NaN where masked) of the subset."""
    idx = sample_subset(measurement)
    ti, pi, to, po = measurement.spherical()
    dphi = np.mod(np.rad2deg(po - pi), 360.0)
    vals = np.where(measurement.mask, measurement.values, np.nan)[idx][:, chans]
    geo = np.stack([np.rad2deg(ti[idx]), dphi[idx], np.rad2deg(to[idx])], axis=-1)
    n_total = int(measurement.mask.any(axis=1).sum())
    return {"geometry": f32(geo), "values": f32(vals), "n_shown": int(idx.size),
            "n_total": n_total, "seed": SUBSAMPLE_SEED if idx.size < n_total else None}


def residual_map(measurement: Measurement, result, chans: list[int]) -> dict:
    """Mean fit residual per (θh, θd) cell, per channel, and the sample count per cell."""
    from .._geometry import to_half_diff_np
    from .._plot import _residual_label, residuals_of

    r = residuals_of(measurement, result)[:, chans]
    th, td, _ = to_half_diff_np(measurement.wi, measurement.wo)
    edges = np.linspace(0.0, 90.0, RESIDUAL_BINS + 1)
    means, counts = [], []
    for j in range(r.shape[1]):
        ok = np.isfinite(r[:, j])
        a, b = np.rad2deg(th[ok]), np.rad2deg(td[ok])
        s, _, _ = np.histogram2d(a, b, [edges, edges], weights=r[ok, j])
        c, _, _ = np.histogram2d(a, b, [edges, edges])
        means.append(np.where(c > 0, s / np.maximum(c, 1), np.nan))
        counts.append(c)
    return {"mean": f32(np.stack(means, -1)), "count": f32(np.stack(counts, -1)),
            "bins": RESIDUAL_BINS, "label": _residual_label(result)}


def model_dict(measurement: Measurement, result, chans: list[int], rank: int | None,
               param_rows) -> dict:
    """One model: its table (of the signal the fit compared with the data), the table's
    interpolation error, residual map, parameter table (``param_rows(result)``: the
    report's (name, value, ± stderr, unit, fixed) rows), warnings and fit statistics."""
    from .._models import MODELS
    from .._plot import _model_of
    from .._render import evaluator

    evaluate_all, _ = evaluator(_model_of(result))

    def evaluate(wi, wo):
        f = np.asarray(evaluate_all(wi, wo), dtype=float)
        f = np.broadcast_to(f, (f.shape[0], measurement.n_channels))
        return f[:, chans]

    cls = MODELS.get(result.model_name)
    reciprocal = bool(getattr(cls, "RECIPROCAL", getattr(result.model, "RECIPROCAL", True)))
    table = tables.model_table(evaluate, len(chans), reciprocal, tables.bins_for(len(chans)))
    return {
        "name": result.model_name, "rank": rank,
        "table": f32(table.values), "phi_d_period": table.phi_d_period_deg,
        "error": tables.interpolation_error(table, evaluate),
        "residuals": residual_map(measurement, result, chans),
        "params": [{"name": n, "value": v, "stderr": s, "unit": u, "fixed": bool(f)}
                   for n, v, s, u, f in param_rows(result)],
        "errors": result.describe_errors() if hasattr(result, "describe_errors") else "",
        "warnings": list(getattr(result, "warnings", [])),
        "status": str(getattr(result, "status", result.message)),
        "converged": bool(result.converged),
        "stats": {"cost": result.cost, "rmse": result.rmse, "aic": result.aic,
                  "bic": result.bic, "reduced_chi2": result.reduced_chi2,
                  "n_samples": result.n_samples, "n_params": result.n_params,
                  "loss": result.loss},
        "scale": None if getattr(result, "scale", None) is None else result.scale.describe(),
    }


def measured_sphere_table(measurement: Measurement, chans: list[int]) -> dict:
    """The measurement as :class:`brdffit.MeasuredBRDF`'s interpolation table, on a grid of
    at most :data:`tables.MEASURED_MAX_BINS` cells (NaN where no data is near)."""
    from .._render import MeasuredBRDF, auto_bins

    b = auto_bins(int(measurement.mask.any(axis=1).sum()))
    bins = tuple(min(b, cap) for cap in tables.MEASURED_MAX_BINS)
    sub = measurement.select_channels([measurement.channels[j] for j in chans])
    mb = MeasuredBRDF(sub, bins=bins)
    return {"table": f32(mb.table), "phi_d_period": 180.0, "coverage": mb.coverage,
            "bins": list(bins)}


def rgb_matrix(channels) -> list[list[float]]:
    """(C, 3): linear sRGB of one unit of each channel (brdffit._render.channels_to_rgb)."""
    from .._render import channels_to_rgb

    eye = np.eye(len(channels))
    return np.asarray(channels_to_rgb(eye, list(channels)), dtype=float).tolist()


def viewer_data(measurement: Measurement, results: list, ranked: bool, param_rows) -> dict:
    """Everything the page shows, for ``results`` (FitResults, best first) on
    ``measurement`` (channels already matching the fits); ``param_rows`` as for
    :func:`model_dict`."""
    chans = channel_subset(measurement.channels)
    names = [measurement.channels[j] for j in chans]
    models = [model_dict(measurement, r, chans, i + 1 if ranked else None, param_rows)
              for i, r in enumerate(results)]
    return {
        "channels": names,
        "channels_total": measurement.n_channels,
        "rgb": rgb_matrix(names),
        "samples": samples_dict(measurement, chans),
        "slice_tol_deg": list(SLICE_TOL_DEG),
        "curve_theta_o": tables.CURVE_THETA_O_DEG.tolist(),
        "measured": measured_sphere_table(measurement, chans),
        "models": models,
        "source": str(measurement.metadata.get("source", "")),
        "unknown_scale": any(m["scale"] for m in models),
    }
