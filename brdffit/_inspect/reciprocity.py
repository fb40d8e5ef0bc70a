"""Reciprocity of the data: each measured pair (ωi, ωo) against its swap (ωo, ωi).

Helmholtz reciprocity (Nicodemus et al. 1977, NBS Monograph 160; docs/physics.md,
"Reciprocity of measured data") says f_r(ωi, ωo) = f_r(ωo, ωi); an instrument need not.
For an isotropic sample a configuration is (θi, θo, Δφ), and its swap is (θo, θi, Δφ).
Every sample with θi > θo (the larger angle on the source side) is paired with the value
at its swap: a sample there within ``MATCH_DEG`` (exact), or else the inverse-distance
mean of the log values within ``INTERP_DEG`` (interpolated). The ratio

    ρ = f(θi, θo, Δφ) / f(θo, θi, Δφ)      (the larger θi over its partner)

is 1 for reciprocal data. Per bin of θi and per channel: the median of ln ρ, its robust
standard error 1.2533 · 1.4826 · MAD / √n (the median's efficiency at the normal law), and
a finding where |ln median ρ| > ln ``RATIO_TOL`` and either > ``Z_BREAK`` standard errors
or the sign test (the share of ρ < 1 against ½) exceeds ``Z_SIGN`` standard deviations.

Gain-like or offset-like: a gain error g at grazing gives ρ = g at every level; an additive
error b gives ρ = 1 + b/f, so that ln ρ grows in size as the level f of the partner falls.
Only pairs whose partner lies outside the broken band are used (both sides spoiled would
read as reciprocal). The pairs are fitted by f_grazing = g·f_partner + b through the
medians of (f_partner, f_grazing) in ``LEVEL_BINS`` quantile bins of the level (robust to
the spread of single ratios), b with its standard error; the diagnosis is offset-like
when b is significant (> 3 standard errors) and carries most of ρ − 1 at the median level
f̃: (b/f̃) / (g − 1 + b/f̃) > ½, or when the Spearman rank correlation of ln ρ with
ln f_partner exceeds ``SPEARMAN_OFFSET`` in size (p < 10⁻³) with the sign an offset gives
(ρ = 1 + b/f: opposite to b's; data clipped at zero or quantised bend the line, not the
ranks); gain-like otherwise. The offset is reported as the median of f_grazing −
f_partner (a pure offset) with its robust standard error.
"""

import numpy as np

from .local import MAD_TO_SIGMA

MATCH_DEG = 1.5  # a swap within this (degrees, in (θi, θo, Δφ·√(sinθi sinθo))) is matched
INTERP_DEG = 4.0  # otherwise interpolate from samples within this distance
INTERP_MIN = 2  # ... at least this many
RATIO_TOL = 1.10  # |ln ρ| below ln 1.1 is not reported (calibration-level differences)
Z_BREAK = 5.0  # standard errors of the median ln ρ for a broken bin
Z_SIGN = 3.5  # ... or standard deviations of the sign test (P ≈ 2e-4 under reciprocity)
MIN_PAIRS = 8  # pairs in a bin for a statistic
BIN_DEG = 10.0  # θi bins (degrees) of the statistics
SPEARMAN_OFFSET = 0.4  # |rank correlation of ln ρ with the level| for an offset
LEVEL_BINS = 8  # quantile bins of the partner's level for the gain/offset fit
MEDIAN_SE = 1.2533  # √(π/2): standard error of a median over that of a mean (normal law)


def configuration(wi: np.ndarray, wo: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(θi, θo, Δφ ∈ [0, π]) in radians of isotropic configurations."""
    ti = np.arccos(np.clip(wi[:, 2], -1.0, 1.0))
    to = np.arccos(np.clip(wo[:, 2], -1.0, 1.0))
    dphi = np.abs(np.mod(np.arctan2(wo[:, 1], wo[:, 0]) - np.arctan2(wi[:, 1], wi[:, 0])
                         + np.pi, 2 * np.pi) - np.pi)
    return ti, to, dphi


def _features(ti, to, dphi):
    w = np.sqrt(np.sin(ti) * np.sin(to))  # Δφ matters little near the normal
    return np.rad2deg(np.stack([ti, to, dphi * w], axis=1))


def swap_pairs(wi, wo, values, mask):
    """Per channel, the pairs (sample, partner value, exact?) of samples with θi > θo.

    Returns a list over channels of dicts with ``rows`` (n,), ``f`` (n,) sample values,
    ``partner`` (n,) partner values, ``exact`` (n,) bool and ``theta`` (n,) θi in degrees."""
    from scipy.spatial import cKDTree  # imported when needed (the fit's data check)

    ti, to, dphi = configuration(wi, wo)
    feat = _features(ti, to, dphi)
    swap = _features(to, ti, dphi)
    out = []
    queries: dict[bytes, tuple] = {}  # the neighbour search, once per distinct set of rows
    for c in range(values.shape[1]):
        ok = mask[:, c] & (values[:, c] > 0) & np.isfinite(values[:, c])
        rows = np.flatnonzero(ok)
        src = rows[np.rad2deg(ti[rows] - to[rows]) > MATCH_DEG]
        if len(rows) < 2 or len(src) == 0:
            out.append(None)
            continue
        key = rows.tobytes()
        if key not in queries:  # channels sharing their valid rows share the geometry
            d, j = cKDTree(feat[rows]).query(swap[src], k=min(8, len(rows)))
            queries[key] = np.atleast_2d(d), np.atleast_2d(j)
        d, j = queries[key]
        exact = d[:, 0] <= MATCH_DEG
        z = np.log(values[rows[j], c])
        near = d <= INTERP_DEG
        wgt = np.where(near, 1.0 / np.maximum(d, 1e-3) ** 2, 0.0)
        # interpolation, not extrapolation: the neighbours bracket the swap in θi and θo
        fn = feat[rows[j]]
        target = swap[src]
        bracket = np.ones(len(src), bool)
        for axis in (0, 1):
            lo = np.where(near, fn[:, :, axis], np.inf).min(axis=1)
            hi = np.where(near, fn[:, :, axis], -np.inf).max(axis=1)
            bracket &= (lo <= target[:, axis] + MATCH_DEG) & (hi >= target[:, axis] - MATCH_DEG)
        interp_ok = (near.sum(axis=1) >= INTERP_MIN) & bracket
        z_i = np.sum(wgt * z, axis=1) / np.maximum(wgt.sum(axis=1), 1e-300)
        partner = np.where(exact, np.exp(z[:, 0]), np.exp(z_i))
        keep = exact | interp_ok
        out.append({"rows": src[keep], "f": values[src[keep], c], "partner": partner[keep],
                    "exact": exact[keep], "theta": np.rad2deg(ti[src[keep]]),
                    "theta_o": np.rad2deg(to[src[keep]])})
    return out


def _average_ranks(a: np.ndarray) -> np.ndarray:
    """Ranks 1…n of ``a``, ties given their average rank (as scipy.stats.rankdata)."""
    order = np.argsort(a, kind="mergesort")
    s = a[order]
    first = np.r_[True, s[1:] != s[:-1]]  # the first of each group of equal values
    group = np.cumsum(first)  # 1 … number of groups
    edges = np.r_[np.flatnonzero(first), len(a)]
    ranks = np.empty(len(a))
    ranks[order] = 0.5 * (edges[group - 1] + edges[group] + 1)
    return ranks


def spearman(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """Spearman's rank correlation ρ of ``x`` and ``y`` and its two-sided p-value from
    Student's t with n − 2 degrees of freedom, t = ρ √((n − 2)/(1 − ρ²)) (as
    scipy.stats.spearmanr, without importing scipy.stats: a second of a command's start)."""
    from scipy.special import stdtr

    n = len(x)
    rx, ry = _average_ranks(np.asarray(x, float)), _average_ranks(np.asarray(y, float))
    rx, ry = rx - rx.mean(), ry - ry.mean()
    den = np.sqrt(np.sum(rx * rx) * np.sum(ry * ry))
    if den == 0:
        return float("nan"), float("nan")
    rho = float(np.clip(np.sum(rx * ry) / den, -1.0, 1.0))
    if abs(rho) == 1.0:  # perfectly monotonic: t is infinite
        return rho, 0.0
    t = rho * np.sqrt((n - 2) / ((rho + 1.0) * (1.0 - rho)))
    return rho, float(2.0 * stdtr(n - 2, -abs(t)))


def _gain_offset(f, partner):
    """f = g·partner + b fitted through the medians of (partner, f) in ``LEVEL_BINS``
    quantile bins of the partner's level (robust to the spread of single ratios):
    (g, b, standard error of b from the bins' residuals)."""
    n_bins = min(LEVEL_BINS, len(f) // 3)
    if n_bins < 3:
        return float(np.median(f / partner)), 0.0, float("inf")
    edges = np.quantile(partner, np.linspace(0.0, 1.0, n_bins + 1))
    idx = np.clip(np.searchsorted(edges, partner, side="right") - 1, 0, n_bins - 1)
    used = [k for k in range(n_bins) if np.any(idx == k)]  # equal edges leave bins empty
    x = np.array([np.median(partner[idx == k]) for k in used])
    y = np.array([np.median(f[idx == k]) for k in used])
    n_bins = len(used)
    if n_bins < 3 or np.ptp(x) <= 0:
        return float(np.median(f / partner)), 0.0, float("inf")
    A = np.stack([x, np.ones_like(x)], axis=1)
    coef, *_ = np.linalg.lstsq(A, y, rcond=None)
    r = y - A @ coef
    s2 = float(r @ r) / max(n_bins - 2, 1)
    cov = s2 * np.linalg.pinv(A.T @ A)
    return float(coef[0]), float(coef[1]), float(np.sqrt(max(cov[1, 1], 0.0)))


def _bin_row(lr, exact, n_eff=None):
    """Statistics of the log ratios of one bin; ``n_eff`` independent pairs (default all)."""
    med = float(np.median(lr))
    mad = float(np.median(np.abs(lr - med)))
    n = len(lr) if n_eff is None else n_eff
    se = MEDIAN_SE * MAD_TO_SIGMA * mad / np.sqrt(n) + 1e-12
    # sign test: under reciprocity ln ρ is as often < 0 as > 0 (robust to the spread of
    # the ratios with the level, which an offset causes)
    z_sign = float((np.mean(lr < 0) - 0.5) * 2.0 * np.sqrt(n))
    broken = abs(med) > np.log(RATIO_TOL) and (abs(med) > Z_BREAK * se or abs(z_sign) > Z_SIGN)
    return {"n_pairs": int(len(lr)), "n_matched": int(exact.sum()),
            "median_ratio": float(np.exp(med)), "p16": float(np.exp(np.percentile(lr, 16))),
            "p84": float(np.exp(np.percentile(lr, 84))), "se_log": float(se),
            "z_sign": z_sign, "broken": bool(broken)}


def _broken_from(rows: list[dict]) -> float | None:
    """The lowest θ from which every bin is broken in one sense (None: none broken)."""
    start = None
    for k in range(len(rows) - 1, -1, -1):
        same = start is None or (np.log(rows[k]["median_ratio"])
                                 * np.log(rows[start]["median_ratio"]) > 0)
        if rows[k]["broken"] and same:
            start = k
        else:
            break
    return None if start is None else rows[start]["theta"]


def reciprocity_stats(wi, wo, values, mask, channels) -> dict:
    """The ratio statistics by θi bin (per channel and pooled over the channels), the θi
    from which the data break reciprocity, and the gain/offset diagnosis."""
    pairs = swap_pairs(wi, wo, values, mask)
    bins: list[dict] = []
    pooled: dict[float, list] = {}
    for c, p in enumerate(pairs):
        if p is None or len(p["f"]) == 0:
            continue
        lr = np.log(p["f"] / p["partner"])
        b = np.round(p["theta"] / BIN_DEG) * BIN_DEG
        for t in np.unique(b):
            sel = b == t
            pooled.setdefault(float(t), []).append((lr[sel], p["exact"][sel], c, sel))
            if sel.sum() >= MIN_PAIRS:
                bins.append({"channel": channels[c], "theta": float(t),
                             **_bin_row(lr[sel], p["exact"][sel])})
    all_rows = []
    for t in sorted(pooled):
        lr = np.concatenate([x[0] for x in pooled[t]])
        ex = np.concatenate([x[1] for x in pooled[t]])
        own = [r for r in bins if r["theta"] == t]
        if len(lr) < MIN_PAIRS or not own:
            continue
        # Pooled over channels: the channels of one pair are not independent, so the
        # statistics count the pairs of one channel (the median number per channel).
        n_eff = int(np.median([r["n_pairs"] for r in own]))
        row = _bin_row(lr, ex, n_eff)
        all_rows.append({"channel": "all", "theta": t, **row})
    theta_from = _broken_from(all_rows)
    per_channel_from = {}
    for ch in channels:
        rows = sorted((r for r in bins if r["channel"] == ch), key=lambda r: r["theta"])
        t = _broken_from(rows)
        if t is not None:
            per_channel_from[ch] = t
    diagnosis = None
    if theta_from is not None:
        f_all, p_all, per_channel = [], [], []
        for c, p in enumerate(pairs):
            if p is None:
                continue
            # the grazing side in the broken band, its partner outside it (a trusted row)
            sel = ((p["theta"] >= theta_from - BIN_DEG / 2)
                   & (p["theta_o"] < theta_from - BIN_DEG / 2))
            f_all.append(p["f"][sel])
            p_all.append(p["partner"][sel])
            if sel.sum() >= MIN_PAIRS:
                g, b0, se_b = _gain_offset(p["f"][sel], p["partner"][sel])
                per_channel.append({"channel": channels[c], "gain": g, "offset": b0,
                                    "offset_se": se_b, "ratio": float(np.exp(np.median(
                                        np.log(p["f"][sel] / p["partner"][sel]))))})
        f_all, p_all = np.concatenate(f_all), np.concatenate(p_all)
        lr = np.log(f_all / p_all)
        factor = float(np.exp(np.median(lr)))
        rho_s, p_s = spearman(lr, np.log(p_all)) if len(lr) > 3 else (0.0, 1.0)
        g, b0, se_b = _gain_offset(f_all, p_all)
        # a pure offset b: f_grazing − f_partner = b at every level (median, robust SE)
        diff = f_all - p_all
        b_diff = float(np.median(diff))
        se_diff = float(MEDIAN_SE * MAD_TO_SIGMA * np.median(np.abs(diff - b_diff))
                        / np.sqrt(len(diff)))
        # offset-like: ln ρ depends on the level (ρ = 1 + b/f changes as f falls), or the
        # affine fit puts most of ρ − 1 at the median level on b (significant)
        level = float(np.median(p_all))
        share = (b0 / level) / ((g - 1.0) + b0 / level) if abs((g - 1.0) + b0 / level) > 0 \
            else 0.0
        offset_like = bool((share > 0.5 and abs(b0) > 3 * se_b)
                           or (abs(rho_s) > SPEARMAN_OFFSET and p_s < 1e-3
                               and np.sign(rho_s) == -np.sign(b_diff)))
        diagnosis = {
            "theta_from": float(theta_from), "factor": factor, "darker": factor < 1.0,
            "kind": "offset-like" if offset_like else "gain-like",
            "spearman_level": rho_s, "spearman_p": p_s, "gain": g, "offset": b0,
            "offset_share": float(share),
            "offset_se": se_b, "offset_diff": b_diff, "offset_diff_se": se_diff,
            "per_channel": per_channel,
        }
    n_pairs = sum(0 if p is None else len(p["f"]) for p in pairs)
    n_exact = sum(0 if p is None else int(p["exact"].sum()) for p in pairs)
    return {"bins": bins, "pooled": all_rows, "broken_from": per_channel_from,
            "diagnosis": diagnosis, "n_pairs": int(n_pairs), "n_matched": int(n_exact)}
