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
The diagnosis is offset-like when the Spearman rank correlation of ln ρ with ln f_partner
exceeds ``SPEARMAN_OFFSET`` in size (p < 10⁻³), gain-like otherwise. The offset is
estimated twice: as the median of f_grazing − f_partner (a pure offset, robust standard
error), and with the gain by f_grazing = g·f_partner + b (Huber-weighted least squares
on the relative residual, Huber 1964, with its standard error).
"""

import numpy as np
from scipy import stats
from scipy.spatial import cKDTree

from .local import MAD_TO_SIGMA

MATCH_DEG = 1.5  # a swap within this (degrees, in (θi, θo, Δφ·√(sinθi sinθo))) is matched
INTERP_DEG = 4.0  # otherwise interpolate from samples within this distance
INTERP_MIN = 2  # ... at least this many
RATIO_TOL = 1.10  # |ln ρ| below ln 1.1 is not reported (calibration-level differences)
Z_BREAK = 5.0  # standard errors of the median ln ρ for a broken bin
Z_SIGN = 3.5  # ... or standard deviations of the sign test (P ≈ 2e-4 under reciprocity)
MIN_PAIRS = 8  # pairs in a bin for a statistic
BIN_DEG = 10.0  # θi bins (degrees) of the statistics
SPEARMAN_OFFSET = 0.3  # |rank correlation of ln ρ with the level| above this: offset-like
HUBER_K = 1.345  # Huber's constant (95 % efficiency at the normal law; Huber 1964)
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
    ti, to, dphi = configuration(wi, wo)
    feat = _features(ti, to, dphi)
    swap = _features(to, ti, dphi)
    out = []
    for c in range(values.shape[1]):
        ok = mask[:, c] & (values[:, c] > 0) & np.isfinite(values[:, c])
        rows = np.flatnonzero(ok)
        src = rows[np.rad2deg(ti[rows] - to[rows]) > MATCH_DEG]
        if len(rows) < 2 or len(src) == 0:
            out.append(None)
            continue
        tree = cKDTree(feat[rows])
        d, j = tree.query(swap[src], k=min(8, len(rows)))
        d, j = np.atleast_2d(d), np.atleast_2d(j)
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
                    "exact": exact[keep], "theta": np.rad2deg(ti[src[keep]])})
    return out


def _gain_offset(f, partner):
    """Huber fit of f = g·partner + b on relative residuals: (g, b, se_b)."""
    A = np.stack([partner, np.ones_like(partner)], axis=1) / partner[:, None]
    y = f / partner
    w = np.ones_like(y)
    coef = np.array([1.0, 0.0])
    for _ in range(20):
        Aw = A * w[:, None]
        coef = np.linalg.lstsq(Aw.T @ A, Aw.T @ y, rcond=None)[0]
        r = y - A @ coef
        s = max(MAD_TO_SIGMA * np.median(np.abs(r - np.median(r))), 1e-12)
        u = np.abs(r) / (HUBER_K * s)
        w = np.where(u <= 1.0, 1.0, 1.0 / np.maximum(u, 1e-12))
    r = y - A @ coef
    dof = max(len(y) - 2, 1)
    s2 = np.sum(w * r * r) / dof
    cov = s2 * np.linalg.pinv((A * w[:, None]).T @ A)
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
            sel = p["theta"] >= theta_from - BIN_DEG / 2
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
        test = stats.spearmanr(lr, np.log(p_all)) if len(lr) > 3 else None
        rho_s = float(test.statistic) if test is not None else 0.0
        p_s = float(test.pvalue) if test is not None else 1.0
        g, b0, se_b = _gain_offset(f_all, p_all)
        # a pure offset b: f_grazing − f_partner = b at every level (median, robust SE)
        diff = f_all - p_all
        b_diff = float(np.median(diff))
        se_diff = float(MEDIAN_SE * MAD_TO_SIGMA * np.median(np.abs(diff - b_diff))
                        / np.sqrt(len(diff)))
        # offset-like: ln ρ depends on the level (ρ = 1 + b/f changes as f falls)
        offset_like = bool(abs(rho_s) > SPEARMAN_OFFSET and p_s < 1e-3)
        diagnosis = {
            "theta_from": float(theta_from), "factor": factor, "darker": factor < 1.0,
            "kind": "offset-like" if offset_like else "gain-like",
            "spearman_level": rho_s, "spearman_p": p_s, "gain": g, "offset": b0,
            "offset_se": se_b, "offset_diff": b_diff, "offset_diff_se": se_diff,
            "per_channel": per_channel,
        }
    n_pairs = sum(0 if p is None else len(p["f"]) for p in pairs)
    n_exact = sum(0 if p is None else int(p["exact"].sum()) for p in pairs)
    return {"bins": bins, "pooled": all_rows, "broken_from": per_channel_from,
            "diagnosis": diagnosis, "n_pairs": int(n_pairs), "n_matched": int(n_exact)}
