"""A robust local model of the log BRDF in (θh, θd, φd): each value against its neighbours.

For every valid value z_i = ln f_i, its K nearest neighbours (itself left out) in the
half/difference coordinates x = (θh, θd, sin θd · φd′) (Rusinkiewicz 1998; φd′ folded to
[0, π/2] by the isotropy and reciprocity symmetries φd → −φd, φd → φd + π) give a local
linear model z ≈ a + bᵀ(x − x_i), fitted by iteratively reweighted least squares with
Tukey's bisquare weights (Holland & Welsch 1977, "Robust regression using iteratively
reweighted least-squares", Comm. Statist. A6). The prediction a, the residual
e_i = z_i − a and the neighbours' own robust scatter s_i = 1.4826 · MAD of their local
residuals (the MAD scaled to σ of a normal law) say how far a value is from what its
neighbours predict.

These residuals serve twice: outliers are values with |e_i| large against s_i (the
inspection), and the robust losses' scale is 1.4826 · median |e_i| per channel, the
data's own noise-and-roughness level in log space (``brdffit._losses.robust_scale_of``).
"""

import numpy as np

from .._geometry import to_half_diff_np

K_NEIGHBOURS = 12  # neighbours of each value in the local model (≥ 3 × the 4 coefficients)
BISQUARE_C = 4.685  # Tukey's bisquare constant (95 % efficiency at the normal law)
MAD_TO_SIGMA = 1.4826  # σ = 1.4826 · MAD for a normal law (1/Φ⁻¹(3/4))
IRLS_STEPS = 4  # reweighting passes of the local fits
RIDGE = 1e-6  # relative ridge on the slopes (collinear neighbours on a grid line)
DUPLICATE_TOL = 1e-7  # rad: coordinates this close are one configuration (a stored copy)
SCALE_FLOOR = 1e-3  # the robust losses' smallest scale (log units: 0.1 %)
LOG_TINY = 1e-300  # ln of positive values only; zeros are left out of the model


ANISOTROPIC_DEG = 1.0  # incidence azimuths spread over more than this: anisotropic data


def is_anisotropic(wi: np.ndarray) -> bool:
    """Whether the incidence azimuths vary (sample rotations: an anisotropic data set)."""
    tilted = wi[:, 2] < np.cos(np.deg2rad(1.0))
    if not tilted.any():
        return False
    phi = np.arctan2(wi[tilted, 1], wi[tilted, 0])
    spread = np.angle(np.exp(1j * (phi - phi[0])))
    return bool(np.rad2deg(np.ptp(spread)) > ANISOTROPIC_DEG)


def half_diff_features(wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
    """(N, 3) coordinates (θh, θd, sin θd · φd′) in radians, φd′ ∈ [0, π/2] (see module);
    for anisotropic data (N, 4): the half vector's position (θh cos φh, θh sin φh), θd and
    sin θd · φd (φh matters there, and φd is not folded by isotropy)."""
    th, td, pd = to_half_diff_np(wi, wo)
    pd = np.mod(pd, np.pi)  # reciprocity: φd and φd + π are the same configuration
    if is_anisotropic(wi):
        h = wi + wo
        ph = np.arctan2(h[:, 1], h[:, 0])
        return np.stack([th * np.cos(ph), th * np.sin(ph), td, np.sin(td) * pd], axis=1)
    pd = np.minimum(pd, np.pi - pd)  # isotropy: φd and −φd alike
    return np.stack([th, td, np.sin(td) * pd], axis=1)


def _local_fit(x: np.ndarray, z: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Leave-one-out local linear predictions a (n,) and neighbour scatter s (n,)."""
    n = len(z)
    k = min(k, n - 1)
    from scipy.spatial import cKDTree  # imported when needed

    tree = cKDTree(x)
    _, idx = tree.query(x, k=k + 1)
    idx = idx[:, 1:]  # leave the value itself out
    dx = x[idx] - x[:, None, :]  # (n, k, d)
    d = x.shape[1]
    A = np.concatenate([np.ones((n, k, 1)), dx], axis=2)  # (n, k, 1 + d)
    zn = z[idx]
    w = np.ones((n, k))
    scale = np.maximum(np.abs(dx).max(axis=1), 1e-9)  # per-coordinate spread (ridge units)
    ridge = np.zeros((n, d + 1, d + 1))
    ridge[:, np.arange(1, d + 1), np.arange(1, d + 1)] = RIDGE * k / scale**2
    beta = np.zeros((n, d + 1))
    for _ in range(IRLS_STEPS + 1):
        AtW = A.transpose(0, 2, 1) * w[:, None, :]
        M = AtW @ A + ridge
        M[:, 0, 0] += 1e-12
        beta = np.linalg.solve(M, (AtW @ zn[:, :, None]))[:, :, 0]
        r = zn - np.einsum("nkp,np->nk", A, beta)
        s = MAD_TO_SIGMA * np.median(np.abs(r), axis=1)
        u = r / (BISQUARE_C * np.maximum(s, 1e-12)[:, None])
        w = np.where(np.abs(u) < 1.0, (1.0 - u * u) ** 2, 0.0)
    return beta[:, 0], s


def local_log_residuals(wi: np.ndarray, wo: np.ndarray, values: np.ndarray, mask: np.ndarray,
                        k: int = K_NEIGHBOURS) -> tuple[np.ndarray, np.ndarray]:
    """(N, C) residuals e = ln f − (local prediction) and (N, C) neighbour scatter s, NaN
    where a value is masked, ≤ 0, or its channel has fewer than k + 2 positive values."""
    values = np.asarray(values, dtype=float)
    x_all = half_diff_features(wi, wo)
    e = np.full(values.shape, np.nan)
    s = np.full(values.shape, np.nan)
    for c in range(values.shape[1]):
        ok = np.asarray(mask[:, c], bool) & (values[:, c] > 0) & np.isfinite(values[:, c])
        if ok.sum() < k + 2:
            continue
        rows = np.flatnonzero(ok)
        z = np.log(np.maximum(values[rows, c], LOG_TINY))
        # One configuration stored twice (a plane-symmetric half unfolded to the full
        # circle) is one measurement: fit the distinct ones, give the copies the result.
        key = np.concatenate([np.round(x_all[rows] / DUPLICATE_TOL), z[:, None]], axis=1)
        _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
        a, sc = _local_fit(x_all[rows[first]], z[first], k)
        e[rows, c] = z - a[inverse.ravel()]
        s[rows, c] = sc[inverse.ravel()]
    return e, s


def robust_log_scale(wi: np.ndarray, wo: np.ndarray, values: np.ndarray, mask: np.ndarray
                     ) -> np.ndarray:
    """(C,) 1.4826 · median |e| of the local log residuals per channel, at least
    ``SCALE_FLOOR`` (1 where a channel has too few values): the MAD scale of the data in
    log space (Holland & Welsch 1977)."""
    e, _ = local_log_residuals(wi, wo, values, mask)
    with np.errstate(all="ignore"):
        med = np.array([np.nanmedian(np.abs(col)) if np.isfinite(col).any() else np.nan
                        for col in e.T])
    # noise-free data have MAD 0: the floor stands for the values' print precision
    return np.where(np.isfinite(med), np.maximum(MAD_TO_SIGMA * med, SCALE_FLOOR), 1.0)
