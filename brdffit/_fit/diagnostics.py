"""Checks that say when a fit is poor, on the host (numpy), for a whole batch of fits at once.

* :func:`strong_correlations`: pairs of parameters whose estimates are correlated beyond
  ``CORRELATION_MAX`` (a near-singular covariance: the data fix only a combination of them).
* :func:`cost_increases`: the final solve ended above the cost of the start it came from.
* :func:`systematic_residuals`: regions of the angular domain where the residuals have a
  non-zero mean, or (residuals in units of σ) a scatter far beyond the noise: where the
  model misses the data.
* :func:`data_reciprocity`: for a fit whose residuals are systematically off, whether
  the data themselves break reciprocity (brdffit._inspect.reciprocity): then the misfit is
  the data's defect, and the warning says so.

Every check first tests its condition for the whole batch with array operations; sentences
are built only for the fits it holds for (most fits have none), so a batch of 10³ fits with
no warning costs no Python loop over its items.
"""

import hashlib
import math
import statistics

import numpy as np

from .defaults import (
    CORRELATION_MAX,
    CORRELATION_PAIRS_NAMED,
    COST_INCREASE_ATOL,
    COST_INCREASE_RTOL,
    RESIDUAL_ALPHA,
    RESIDUAL_BIN_MIN,
    RESIDUAL_BINS,
    RESIDUAL_EFFECT,
    RESIDUAL_EXACT,
    RESIDUAL_REGIONS,
    RESIDUAL_SCATTER,
    RESIDUAL_SPAN_MIN_DEG,
)
from .lru import LRU


def strong_correlations(corr: np.ndarray, labels: list[str]) -> list[list[str]]:
    """For each fit of a batch (``corr`` (B, P, P) correlation matrices over the parameters
    ``labels``), a sentence naming its pairs with |correlation| > ``CORRELATION_MAX``.

    Undetermined parameters have zero correlations in ``corr`` (their own warning names
    them), so they never appear here; non-finite entries are ignored."""
    b, p = corr.shape[0], corr.shape[-1]
    out: list[list[str]] = [[] for _ in range(b)]
    if p < 2:
        return out
    iu, ju = np.triu_indices(p, k=1)
    pairs = corr[:, iu, ju]  # (B, P(P−1)/2)
    with np.errstate(invalid="ignore"):
        strong = np.abs(pairs) > CORRELATION_MAX  # NaN compares False
    for i in np.flatnonzero(strong.any(axis=1)):
        ks = np.flatnonzero(strong[i])
        ks = ks[np.argsort(-np.abs(pairs[i, ks]), kind="stable")]  # the strongest first
        named = ", ".join(f"{labels[iu[k]]} and {labels[ju[k]]} ({_signed(pairs[i, k], 4)})"
                          for k in ks[:CORRELATION_PAIRS_NAMED])
        if ks.size > CORRELATION_PAIRS_NAMED:
            named += f" and {ks.size - CORRELATION_PAIRS_NAMED} more pairs"
        out[i].append(
            f"the covariance is nearly singular: the estimates of {named} are correlated "
            f"beyond ±{CORRELATION_MAX:g}, so the data determine only a combination of them "
            "(fix one with fixed={...}, add samples that separate them, or use a simpler model)"
        )
    return out


def cost_increases(cost: np.ndarray, cost_start: np.ndarray) -> list[list[str]]:
    """For each fit of a batch, a sentence when its final cost (B,) exceeds ``cost_start``
    (B,), the cost of the start its final solve came from on the same data, by more than
    the relative ``COST_INCREASE_RTOL`` (plus the round-off floor ``COST_INCREASE_ATOL``):
    the solver made the fit worse than its start."""
    cost = np.asarray(cost, dtype=float)
    cost_start = np.asarray(cost_start, dtype=float)
    with np.errstate(invalid="ignore"):
        worse = cost > cost_start * (1.0 + COST_INCREASE_RTOL) + COST_INCREASE_ATOL
    out: list[list[str]] = [[] for _ in range(cost.shape[0])]
    for i in np.flatnonzero(worse):
        out[i].append(
            f"the solver made the fit worse: its final cost {cost[i]:.6g} is above the cost "
            f"{cost_start[i]:.6g} of the start it came from (a solver failure; try other "
            "starts=, init=... or another solver)"
        )
    return out


def _normal_quantile(p: np.ndarray) -> np.ndarray:
    """The standard normal quantile of each upper-tail probability in ``p`` (looked up per
    distinct value: a batch has a handful, one per Bonferroni family size)."""
    values, inverse = np.unique(p, return_inverse=True)
    norm = statistics.NormalDist()
    return np.array([norm.inv_cdf(1.0 - v) for v in values])[inverse].reshape(p.shape)


def _t_quantile(dof: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Student's t quantile with ``dof`` degrees of freedom of each upper-tail probability
    in ``p`` (scipy's ``stdtrit``, a numpy ufunc; scipy is a dependency of jax; imported
    only when a bin needs it)."""
    from scipy.special import stdtrit

    return stdtrit(dof, 1.0 - p)


class _Bins:
    """Per (angle, item, channel, bin) sums of B fits' residuals, each array (A, B, C, K):
    ``cnt`` values, ``s1`` Σr, ``s2`` Σr²; ``lo``, ``width`` (A, B) each angle's bin edges;
    ``total`` the same sums of any other (B, N, C) array; ``rms`` (B,) each item's residual
    RMS.

    Each angle's range over the fitted samples is cut into RESIDUAL_BINS bins of equal width
    (an angle spanning less than RESIDUAL_SPAN_MIN_DEG is not binned). Angles the items
    share ((N,) each: one geometry) are binned once, over the samples any item fitted, and
    the sums are matrix products with the samples' one-hot bin matrix (N, A·K): a few
    milliseconds for 10³ items × 10³ samples. Angles per item ((B, N)) are binned over each
    item's own samples, the sums one ``bincount`` each over the group index
    ((angle·B + item)·C + channel)·K + bin."""

    def __init__(self, valid, angles):
        """The bins of the values ``valid`` (B, N, C) by ``angles``: they depend on the data
        only (a single fit makes them while its program runs); :meth:`add` sums residuals."""
        b, n, c = valid.shape
        rows = valid.any(axis=2)  # (B, N): a sample with a fitted value
        if all(np.ndim(a) == 1 for a in angles):
            self.total = self._shared(angles, rows.any(axis=0), b, n, c)
        else:
            self.total = self._per_item(angles, rows, valid, b, n, c)

    def add(self, r, valid) -> "_Bins":
        """The sums of the residuals ``r`` (B, N, C) where ``valid``."""
        r0 = np.where(valid, r, 0.0)
        sq = r0 * r0
        self.cnt, self.s1, self.s2 = self.total(valid.astype(float)), self.total(r0), self.total(sq)
        with np.errstate(invalid="ignore", divide="ignore"):
            self.rms = np.sqrt(sq.sum(axis=(1, 2)) / valid.sum(axis=(1, 2)))
        return self

    @staticmethod
    def _edges(ang, rows):
        """Bin index (…, N) of each sample (−1: not binned), and the bins' lower edge and
        width (…,), over the samples where ``rows``."""
        k = RESIDUAL_BINS
        a_lo = np.where(rows, ang, np.inf).min(axis=-1)
        span = np.where(rows, ang, -np.inf).max(axis=-1) - a_lo
        ok = np.isfinite(span) & (span >= RESIDUAL_SPAN_MIN_DEG)
        w = np.where(ok, span / k, 1.0)
        with np.errstate(invalid="ignore"):
            kk = np.clip(np.floor((ang - a_lo[..., None]) / w[..., None]), 0, k - 1)
        idx = np.where(rows & ok[..., None], kk, -1).astype(np.int64)
        return idx, np.where(ok, a_lo, 0.0), w

    def _shared(self, angles, rows, b, n, c):
        a_n, k = len(angles), RESIDUAL_BINS
        onehot = np.zeros((n, a_n * k))
        self.lo, self.width = np.zeros((a_n, b)), np.ones((a_n, b))
        for j, ang in enumerate(angles):
            idx, lo, w = self._edges(np.asarray(ang, dtype=float), rows)
            binned = np.flatnonzero(idx >= 0)
            onehot[binned, j * k + idx[binned]] = 1.0
            self.lo[j], self.width[j] = lo, w

        def total(x):  # (B, N, C) → (A, B, C, K)
            flat = x.reshape(b, n) if c == 1 else x.transpose(0, 2, 1).reshape(b * c, n)
            return (flat @ onehot).reshape(b, c, a_n, k).transpose(2, 0, 1, 3)

        return total

    def _per_item(self, angles, rows, valid, b, n, c):
        a_n, k = len(angles), RESIDUAL_BINS
        idx = np.empty((a_n, b, n), dtype=np.int64)
        self.lo, self.width = np.zeros((a_n, b)), np.ones((a_n, b))
        for j, ang in enumerate(angles):
            ang = np.broadcast_to(np.asarray(ang, dtype=float), (b, n))
            idx[j], self.lo[j], self.width[j] = self._edges(ang, rows)
        group = (np.arange(a_n)[:, None] * b + np.arange(b)[None, :])[:, :, None, None] * c
        g = (group + np.arange(c)) * k + idx[..., None]  # (A, B, N, C)
        use = (idx[..., None] >= 0) & valid[None]
        spare = a_n * b * c * k  # the unbinned values' group, dropped
        g = np.where(use, g, spare).ravel()

        def total(x):  # (B, N, C) → (A, B, C, K)
            w = np.broadcast_to(x[None], use.shape).ravel()
            return np.bincount(g, weights=w, minlength=spare + 1)[:-1].reshape(a_n, b, c, k)

        return total


def systematic_residuals(residuals: np.ndarray, angles: dict[str, np.ndarray],
                         noise_normalised: bool, channels: tuple[str, ...] = (),
                         model_values: np.ndarray | None = None,
                         data_values: np.ndarray | None = None,
                         bins: "_Bins | None" = None) -> list[list[str]]:
    """For each fit of a batch, sentences naming the angular regions where its residuals
    are systematically off (at most ``RESIDUAL_REGIONS``, strongest first).

    ``residuals`` (B, N, C): residual = model − measurement in the loss's units (a
    monotonic function of the model value, so a negative mean means "model too dark"),
    NaN where a value was not fitted. ``angles``: name → (B, N) or (N,) angles in degrees
    (e.g. θi, θh, θd). ``noise_normalised``: the residuals are in units of σ.
    ``model_values``, ``data_values`` (B, N, C): f_model and f_meas, for the floor below.
    ``bins``: the :class:`_Bins` of these angles, when already made (:func:`residual_bins`).

    The residuals are binned per angle and channel (:class:`_Bins`); a bin of at least
    ``RESIDUAL_BIN_MIN`` values is tested

    * for a zero mean: t = mean / (s/√n), s the scatter inside the bin (in units of σ,
      max(1, scatter): the noise unless the scatter is larger), against Student's t with
      n − 1 degrees of freedom;
    * in units of σ, also for excess scatter: Σr²/s₀² against χ²(n) (Wilson & Hilferty
      1931's normal approximation), s₀² = max(1, the median bin's mean r²) so that a σ
      misjudged by a common factor does not count. This catches a feature a few samples
      miss by far more than σ, which inflates the bin's own scatter and so hides from t.

    Over all the item's tests the family-wise false-alarm rate is held at
    ``RESIDUAL_ALPHA`` (Bonferroni). A significant bin is flagged only if its effect is
    also large: |mean| > ``RESIDUAL_EFFECT`` × the item's residual RMS, or an RMS above
    ``RESIDUAL_SCATTER`` × s₀; on large data smaller deviations are significant but of
    no consequence. With the values, a bin whose mean |f_model − f_meas| is below
    ``RESIDUAL_EXACT`` × its mean |f_meas| is not flagged (a noise-free fit's residuals are
    rounding, not model error). Adjacent flagged bins of one angle, channel and kind
    (too dark, too bright, excess scatter) merge into one region.
    """
    r = np.asarray(residuals, dtype=float)
    b, _, c = r.shape
    valid = np.isfinite(r)
    names = list(angles)
    if bins is None:
        bins = _Bins(valid, [angles[k] for k in names])
    bins.add(r, valid)
    cnt, s1, s2, rms = bins.cnt, bins.s1, bins.s2, bins.rms
    tested = cnt >= RESIDUAL_BIN_MIN
    item = (None, slice(None), None, None)  # an item's value (B,) over its bins (A, B, C, K)
    n_tests = tested.sum(axis=(0, 2, 3)) * (2 if noise_normalised else 1)  # (B,)
    p_bonf = RESIDUAL_ALPHA / np.maximum(n_tests, 1)  # each test's level
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = s1 / cnt
        ms = s2 / cnt  # mean square about zero
        sd = np.sqrt(np.maximum(s2 - cnt * mean * mean, 0.0) / (cnt - 1))
        if noise_normalised:
            sd = np.maximum(sd, 1.0)
        t = np.where(tested, mean / (sd / np.sqrt(cnt)), 0.0)
    t = np.where(np.isfinite(t), t, 0.0)
    # Mean test: the normal critical value lies below Student's t's at every dof, a cheap
    # first cut; the exact t test only for the few bins that pass it.
    big = tested & (np.abs(mean) > RESIDUAL_EFFECT * rms[item])
    z2 = _normal_quantile(p_bonf / 2.0)  # two-sided
    cand = big & (np.abs(t) > z2[item])
    dark = np.zeros_like(cand)
    bright = np.zeros_like(cand)
    if cand.any():
        at = np.nonzero(cand)
        hit = np.abs(t[at]) > _t_quantile(cnt[at] - 1, p_bonf[at[1]] / 2.0)
        at = tuple(w[hit] for w in at)
        dark[at] = t[at] < 0
        bright[at] = t[at] > 0
    scatter = np.zeros_like(cand)
    s0 = np.ones(b)
    if noise_normalised:
        with np.errstate(invalid="ignore"):
            typical = np.nanmedian(np.where(tested, ms, np.nan).transpose(1, 0, 2, 3)
                                   .reshape(b, -1), axis=1)
        s0 = np.sqrt(np.maximum(np.nan_to_num(typical, nan=1.0), 1.0))
        z_chi = _wilson_hilferty(s2 / (s0**2)[item], cnt)
        z1 = _normal_quantile(p_bonf)  # one-sided: excess only
        scatter = (tested & ~(dark | bright) & (z_chi > z1[item])
                   & (ms > (RESIDUAL_SCATTER * s0)[item] ** 2))
    kind = np.where(dark, 1, np.where(bright, 2, np.where(scatter, 3, 0)))
    if model_values is not None and data_values is not None and kind.any():
        # the noise-free floor, only where a bin is flagged (two more sums)
        y = np.where(valid, data_values, 0.0)
        dev = bins.total(np.where(valid, model_values, 0.0) - y)
        kind = np.where(np.abs(dev) > RESIDUAL_EXACT * bins.total(np.abs(y)), kind, 0)
    out: list[list[str]] = [[] for _ in range(b)]
    for i in np.flatnonzero((kind > 0).any(axis=(0, 2, 3))):
        regions = []
        for j, ch in zip(*np.nonzero((kind[:, i] > 0).any(axis=2)), strict=True):
            channel = channels[ch] if c > 1 and ch < len(channels) else None
            regions += _regions(kind[j, i, ch], cnt[j, i, ch], s1[j, i, ch], s2[j, i, ch],
                                noise_normalised, s0[i], names[j], bins.lo[j, i],
                                bins.width[j, i], channel)
        regions.sort(key=lambda reg: -reg[0])
        out[i] += [text for _, text in regions[:RESIDUAL_REGIONS]]
    return out


def _wilson_hilferty(x: np.ndarray, n: np.ndarray) -> np.ndarray:
    """The normal deviate of x under χ²(n): ((x/n)^(1/3) − (1 − 2/(9n))) / √(2/(9n))
    (Wilson & Hilferty 1931); 0 where n is 0."""
    with np.errstate(invalid="ignore", divide="ignore"):
        v = 2.0 / (9.0 * n)
        z = (np.cbrt(x / n) - (1.0 - v)) / np.sqrt(v)
    return np.where(n > 0, np.nan_to_num(z, nan=0.0), 0.0)


def _regions(kind, cnt, s1, s2, noise_normalised, s0, angle, lo, width, channel):
    """(strength, sentence) of each run of adjacent bins of one kind (1 too dark, 2 too
    bright, 3 excess scatter; 0 not flagged) of one angle and channel."""
    out = []
    k = len(kind)
    units = " σ" if noise_normalised else ""
    j = 0
    while j < k:
        if not kind[j]:
            j += 1
            continue
        e = j
        while e + 1 < k and kind[e + 1] == kind[j]:
            e += 1
        n = int(cnt[j : e + 1].sum())
        mean = float(s1[j : e + 1].sum()) / n
        sq = float(s2[j : e + 1].sum())
        where = f"{angle} {lo + j * width:.0f}–{lo + (e + 1) * width:.0f}°"
        if channel is not None:
            where += f" in channel {channel}"
        if kind[j] < 3:
            sd = math.sqrt(max(sq - n * mean * mean, 0.0) / (n - 1))
            if noise_normalised:
                sd = max(sd, 1.0)
            strength = abs(mean) / (sd / math.sqrt(n)) if sd > 0 else math.inf
            text = (f"the model is too {'dark' if mean < 0 else 'bright'} at {where} (mean "
                    f"residual {_signed(mean)}{units} over {n} values, {strength:.1f} "
                    "standard errors)")
        else:
            strength = float(_wilson_hilferty(np.float64(sq / s0**2), np.float64(n)))
            text = (f"the model misses the data at {where} (RMS residual "
                    f"{math.sqrt(sq / n):.3g}{units} over {n} values, against {s0:.3g}{units} "
                    f"elsewhere; mean residual {_signed(mean)}{units}), or σ understates the "
                    "noise there")
        out.append((strength, "systematic residuals: " + text))
        j = e + 1
    return out


def _signed(v: float, decimals: int | None = None) -> str:
    """``v`` with its sign (a typographic minus for negatives): to 3 significant digits, or
    to ``decimals`` places."""
    text = f"{v:+.3g}" if decimals is None else f"{v:+.{decimals}f}"
    return text.replace("-", "\u2212")


def residual_bins(valid: np.ndarray, angles: dict[str, np.ndarray]) -> _Bins:
    """The bins :func:`systematic_residuals` sums residuals in, made from where values are
    fitted (``valid`` (B, N, C)) and the ``angles``, before the residuals are known."""
    return _Bins(np.asarray(valid, bool), [angles[k] for k in angles])


_DATA_NOTES = LRU(16)  # data digest → its reciprocity note (data_reciprocity)
_MISSING = object()


def data_reciprocity(flagged: list[list[str]], directions, y: np.ndarray, mask: np.ndarray,
                     channels: tuple[str, ...]) -> list[list[str]]:
    """For a single fit (``flagged`` of length 1) whose systematic-residual check found
    regions (``flagged[0]`` not empty), the data's own reciprocity (``directions`` (ωi, ωo)
    (N, 3), ``y``, ``mask`` (N, C)): a sentence when they break it. Fits without such
    warnings pay nothing (the statistic is computed only for the flagged ones)."""
    out: list[list[str]] = [[] for _ in flagged]
    if len(flagged) != 1 or not flagged[0] or directions is None:
        return out
    wi, wo = (np.asarray(a) for a in directions)
    n = min(len(wi), y.shape[0])  # the data before padding
    args = (np.ascontiguousarray(wi[:n]), np.ascontiguousarray(wo[:n]),
            np.ascontiguousarray(np.asarray(y)[:n]), np.ascontiguousarray(np.asarray(mask)[:n]))
    # A property of the data alone: computed once per distinct data (a comparison of many
    # models, or repeated fits of one file, pay it once)
    h = hashlib.blake2b(digest_size=16)
    for a in args:
        h.update(str((a.shape, a.dtype)).encode())
        h.update(a.data)
    key = (h.digest(), tuple(channels))
    note = _DATA_NOTES.get(key, _MISSING)
    if note is _MISSING:
        try:
            # imported here: the inspection package (scipy's KD-tree) is needed only now
            from .._inspect.remedies import reciprocity_note

            note = reciprocity_note(*args, channels)
        except (ValueError, np.linalg.LinAlgError):  # a statistic the data cannot give
            note = None
        _DATA_NOTES.put(key, note)
    if note is not None:
        out[0].append(note)
    return out
