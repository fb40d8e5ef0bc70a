"""Outliers: values inconsistent with their neighbours under the robust local model.

A value is an outlier when its log residual e against the local model (:mod:`.local`) is
both large in itself, |e| > ln ``MIN_FACTOR``, and large against the scatter of its
neighbours and of the whole channel, |e| / √(s_local² + s_channel²) > ``Z_OUTLIER``
(s_channel = 1.4826 · median |e| of the channel, the MAD scale; Holland & Welsch 1977).
Values within a few quanta of zero are left to the quantisation check, and values within
``SPECULAR_DEG`` of the mirror direction to the coverage check (a local linear model
cannot follow the specular peak; an unresolved one looks like a bright outlier). Values at θi or
θo ≥ ``EDGE_DEG`` are listed apart ("edge"): there a drop below the
neighbours is usually the instrument's edge (a detector or sphere that no longer sees the
whole spot), not a corrupted entry. Copies of one measurement (a plane-symmetric table
unfolded to the full circle) are listed once, with the number of copies.
"""

import numpy as np

from .local import MAD_TO_SIGMA, local_log_residuals
from .locate import describe, sample_positions

Z_OUTLIER = 8.0  # robust z of an outlier (≈ 1e-15 for a normal law: only real defects)
MIN_FACTOR = 2.5  # ... and at least this factor from the local prediction (a local
# linear model misses a value by up to ×2 where the sampling is sparse)
EDGE_DEG = 80.0  # outliers at θi or θo ≥ this are reported as the instrument's edge
SPECULAR_DEG = 5.0  # no outliers are called this close to the mirror (the peak's zone)
EDGE_TOL_DEG = 0.5  # angles stored rounded (80° read as 79.99…°)


def outlier_table(m, e: np.ndarray | None = None, s: np.ndarray | None = None,
                  low: np.ndarray | None = None) -> dict:
    """The outliers of measurement ``m``: a list of entries (sample, channel, file line and
    column, value, prediction, factor, z, edge?) and the (N, C) bool mask of them.
    ``low`` (N, C) marks values within a few quanta of zero: their relative error is the
    quantisation's (reported as such), so they are not listed here."""
    if e is None or s is None:
        e, s = local_log_residuals(m.wi, m.wo, m.values, m.mask)
    with np.errstate(all="ignore"):
        s_ch = MAD_TO_SIGMA * np.nanmedian(np.abs(e), axis=0)
    s_ch = np.where(np.isfinite(s_ch), s_ch, np.inf)
    z = e / np.sqrt(np.nan_to_num(s, nan=np.inf) ** 2 + s_ch**2)
    flag = np.isfinite(z) & (np.abs(z) > Z_OUTLIER) & (np.abs(e) > np.log(MIN_FACTOR))
    if low is not None:
        flag &= ~low
    # Near the mirror a local linear model cannot follow the specular peak (its curvature,
    # or an unresolved peak: the coverage check's finding): no outliers are called there.
    alpha = np.rad2deg(np.arccos(np.clip(np.sum(m.wo * (m.wi * [-1.0, -1.0, 1.0]), axis=1),
                                         -1.0, 1.0)))
    flag &= (alpha >= SPECULAR_DEG)[:, None]
    lines, columns = sample_positions(m)
    ti = np.rad2deg(np.arccos(np.clip(m.wi[:, 2], -1, 1)))
    to = np.rad2deg(np.arccos(np.clip(m.wo[:, 2], -1, 1)))
    rows, cols = np.nonzero(flag)
    entries: dict[tuple, dict] = {}
    for i, c in zip(rows, cols, strict=True):
        key = ((int(lines[i]), -1 if columns is None else int(columns[i]), int(c))
               if lines is not None and lines[i] >= 0 else (-1, int(i), int(c)))
        if key in entries:
            entries[key]["copies"] += 1
            continue
        v = float(m.values[i, c])
        entries[key] = {
            "sample": int(i), "channel": m.channels[c],
            "line": None if lines is None or lines[i] < 0 else int(lines[i]),
            "column": None if columns is None or columns[i] < 0 else int(columns[i]),
            "theta_i": float(ti[i]), "theta_o": float(to[i]), "value": v,
            "expected": float(v * np.exp(-e[i, c])), "factor": float(np.exp(e[i, c])),
            "z": float(z[i, c]), "copies": 1,
            "edge": bool(max(ti[i], to[i]) >= EDGE_DEG - EDGE_TOL_DEG),
            "where": describe(int(i), lines, columns, ti[i], to[i], f", {m.channels[c]}"
                              if m.n_channels > 1 else ""),
        }
    listed = sorted(entries.values(), key=lambda r: -abs(r["z"]))
    return {"entries": listed, "mask": flag, "scale": [float(x) for x in s_ch]}
