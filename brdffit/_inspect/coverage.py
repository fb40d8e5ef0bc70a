"""Coverage of (θh, θd) and the sampling density near the mirror direction.

The (θh, θd) plane (Rusinkiewicz 1998) is cut in ``COVER_BIN_DEG`` squares; the report
lists the share of the squares a measurement can reach (θd < 90°, θh < 90°) that hold a
sample, and the largest θh that is sampled.

Near the mirror direction, per incidence angle (samples grouped by θi to 1°): α = ∠(ωo,
mirror of ωi) of every sample within ``MIRROR_ZONE_DEG``, the closest distance α1 and the
next one α2 (the second ring of samples around the mirror). A lobe narrower than α2 has
at most one ring of samples on it: its height and width are not determined by the data.
The peak is unresolved when the value closest to the mirror exceeds the median of the
values at α2 by more than ``UNRESOLVED_RATIO`` (for a Gaussian lobe exp(−α²/2w²) centred
on the mirror that means w < α2/√(2 ln 10) ≈ 0.47 α2: finer than the sampling).
"""

import numpy as np

COVER_BIN_DEG = 5.0
MIRROR_ZONE_DEG = 10.0
UNRESOLVED_RATIO = 10.0
MIN_ROW_SAMPLES = 2  # incidence rows with fewer samples near the mirror are skipped
RING_TOL_DEG = 0.05  # mirror distances closer than this are one ring of samples


def _angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.rad2deg(np.arccos(np.clip(np.sum(a * b, axis=1), -1.0, 1.0)))


def coverage_stats(wi, wo, values, mask, theta_h, theta_d) -> dict:
    """(θh, θd) occupancy and, per incidence angle, the mirror sampling (module docstring)."""
    valid = mask.any(axis=1)
    th, td = np.rad2deg(theta_h[valid]), np.rad2deg(theta_d[valid])
    nb = int(90 / COVER_BIN_DEG)
    hist, _, _ = np.histogram2d(th, td, bins=nb, range=[[0, 90], [0, 90]])
    occupied = float(np.mean(hist > 0))
    with np.errstate(all="ignore"):
        level = np.nanmax(np.where(mask, values, -np.inf), axis=1)  # one value per sample
    mirror = wi * np.array([-1.0, -1.0, 1.0])
    alpha = _angle_deg(wo, mirror)
    theta_i = np.rint(np.rad2deg(np.arccos(np.clip(wi[:, 2], -1.0, 1.0))))
    rows = []
    for t in np.unique(theta_i[valid]):
        sel = np.flatnonzero(valid & (theta_i == t) & (alpha < MIRROR_ZONE_DEG)
                             & np.isfinite(level))
        if len(sel) < MIN_ROW_SAMPLES:
            continue
        a = np.sort(alpha[sel])
        distinct = a[np.concatenate([[True], np.diff(a) > RING_TOL_DEG])]
        if len(distinct) < 2:
            continue
        a1, a2 = float(distinct[0]), float(distinct[1])
        near = sel[np.argmin(alpha[sel])]
        ring = sel[np.abs(alpha[sel] - a2) <= RING_TOL_DEG]
        ring_level = float(np.median(level[ring]))
        ratio = float(level[near] / ring_level) if ring_level > 0 else None
        rows.append({"theta_i": float(t), "n_zone": int(len(sel)), "closest_deg": a1,
                     "spacing_deg": a2, "peak_ratio": ratio,
                     "unresolved": bool(ratio is not None and ratio > UNRESOLVED_RATIO)})
    spacing = float(np.max([r["spacing_deg"] for r in rows])) if rows else None
    return {"occupied": occupied, "theta_h_max": float(th.max()) if len(th) else None,
            "theta_d_max": float(td.max()) if len(td) else None, "mirror": rows,
            "mirror_spacing_deg": spacing,
            "unresolved_rows": [r["theta_i"] for r in rows if r["unresolved"]],
            "histogram": hist.astype(int).tolist(), "bin_deg": COVER_BIN_DEG}
