"""Acting on an inspection in the fit: exclude the grazing rows, mask the outliers, add a
background term; and the inspection's notes for the fit's warnings.

Each remedy returns a new measurement (the input, and its file, are never changed); the
background term is a model: ``with_offset(model)`` (brdffit._models.offset).
"""

import numpy as np

from .._measurement import Measurement
from .._models import AbstractBRDF, model_class
from .._models.offset import with_offset
from .reciprocity import reciprocity_stats


def exclude_grazing(measurement: Measurement, theta_deg: float) -> Measurement:
    """``measurement`` with the samples at incidence θi ≥ ``theta_deg`` masked (the rows a
    reciprocity break at grazing incidence spoils; ``max_theta`` masks θi and θo alike)."""
    try:
        t = float(theta_deg)
    except (TypeError, ValueError):
        raise ValueError(f"exclude_grazing must be an angle in degrees, got {theta_deg!r}"
                         ) from None
    if not 0.0 < t <= 90.0:
        raise ValueError(f"exclude_grazing must be in (0, 90] degrees, got {theta_deg!r}")
    keep = measurement.wi[:, 2] > np.cos(np.deg2rad(t)) + 1e-12
    if not (measurement.mask & keep[:, None]).any():
        raise ValueError(f"exclude_grazing={t:g}° masks every sample of "
                         f"{measurement.metadata.get('source', 'the measurement')}")
    return measurement._replace(mask=measurement.mask & keep[:, None])


def mask_outliers(measurement: Measurement, report=None) -> Measurement:
    """``measurement`` with the outliers of its inspection (``report``, or a new one)
    masked: the isolated ones and those at the instrument's edge."""
    from .report import inspect

    rep = inspect(measurement) if report is None else report
    if rep.outlier_mask.shape != measurement.mask.shape:
        raise ValueError("mask_outliers: the report is of another measurement "
                         f"({rep.outlier_mask.shape} values, this one {measurement.mask.shape})")
    return measurement._replace(mask=measurement.mask & ~rep.outlier_mask)


def remedied(measurement: Measurement, model, *, exclude_grazing_deg: float | None = None,
             outliers: bool = False, offset: bool = False):
    """(measurement, model) with the remedies applied: θi ≥ ``exclude_grazing_deg``
    masked, the inspection's outliers masked, the model given a background term."""
    m = measurement
    if exclude_grazing_deg is not None:
        m = exclude_grazing(m, exclude_grazing_deg)
    if outliers:
        m = mask_outliers(m)
    if offset:
        cls = model_class(model) if isinstance(model, str) else (
            type(model) if isinstance(model, AbstractBRDF) else model)
        model = with_offset(cls)
    return m, model


def reciprocity_note(wi, wo, values, mask, channels) -> str | None:
    """'the data break reciprocity at θi ≥ 70° by ×1.6 (darker …); see brdffit inspect'
    when they do, else None (the fit's warnings cite it where the residuals are off)."""
    d = reciprocity_stats(wi, wo, values, mask, channels)["diagnosis"]
    if d is None:
        return None
    size = 1 / d["factor"] if d["darker"] else d["factor"]
    return (f"the data break reciprocity at θi ≥ {d['theta_from']:.0f}° by ×{size:.2f} "
            f"({'darker' if d['darker'] else 'brighter'} than the swapped pairs, "
            f"{d['kind']}): a defect of the data, not of the model; see `brdffit inspect`, "
            f"or fit with exclude_grazing={d['theta_from'] - 5:.0f}")
