"""The fitted parameters' standard errors when the model may not be the truth: the estimators
:func:`~brdffit.fit` offers (``errors=``), the default choice between them, and the
resampling refits (docs/physics.md P53–P57).

With J = ∂r/∂x (n × P, one row per fitted value, x the physical free parameters) and the
residuals r at the optimum, A = JᵀJ and sᵢ = Jᵢ rᵢ (a value's score):

* ``classic``: s² A⁻¹, s² = 1 for residuals in units of σ, else Σr²/(n − P) (statistics.py);
* ``sandwich``: n/(n − P) · A⁻¹ (Σᵢ sᵢ sᵢᵀ) A⁻¹, the heteroscedasticity-consistent
  covariance of White (1980) with the HC1 degrees-of-freedom factor (MacKinnon & White 1985);
* ``cluster``: the cluster-robust covariance over G clusters (Liang & Zeger 1986), with the
  CR3 small-sample form (Bell & McCaffrey 2002; Cameron & Miller 2015, "A practitioner's
  guide to cluster-robust inference", J. Human Resources 50, 317, §VI.B; MacKinnon, Nielsen
  & Webb 2023, J. Econometrics 232, 272, "CV3"): (G − 1)/G · Σ_g δ_g δ_gᵀ with
  δ_g = (A − A_g)⁻¹ S_g, S_g = Σ_{i∈g} sᵢ and A_g = J_gᵀ J_g — the Gauss–Newton step that
  deleting cluster g makes, so a linearised jackknife, computed on the host from one
  Jacobian. Not CR1, c · A⁻¹ (Σ_g S_g S_gᵀ) A⁻¹ with c = G/(G − 1) · (n − 1)/(n − P)
  (kept as ``correction="CR1"`` of :func:`robust_covariance`): with the few clusters of
  a gonioreflectometer (7–16 incidence directions) it under-covers (benchmarks/README.md,
  "Error estimators");
* ``jackknife``: (G − 1)/G · Σ_g (θ₍g₎ − θ̄)(θ₍g₎ − θ̄)ᵀ over the G refits that leave out one
  cluster each (the delete-a-group jackknife; Efron & Tibshirani 1993, *An Introduction to
  the Bootstrap*, eq. 11.5);
* ``bootstrap``: the sample covariance of θ* over B refits to clusters drawn with
  replacement (the cluster or "block" bootstrap; Efron & Tibshirani 1993, §6 and §8.5;
  Cameron & Miller 2015, §VI.A).

The refits run as one :func:`~brdffit.fit_many` batch of the resampled problems (masks for
the left-out clusters, weights k_g for a cluster drawn k_g times), started from the full
fit's optimum. Clusters are the measurement's incidence directions unless a grouping is given.
"""

import dataclasses
import statistics
from collections.abc import Mapping
from typing import Any

import jax.numpy as jnp
import numpy as np

from .._measurement import Measurement
from .._models import suggest
from .._result import FitResult
from .._xla import filter_jit
from .defaults import (
    BOOTSTRAP_RESAMPLES,
    BOOTSTRAP_SEED,
    CHI2_ALPHA,
    CLUSTER_MIN_GROUPS,
    CR3_MAX_GROUPS,
    DIRECTION_DECIMALS,
    ERRORS,
    NULL_LOADING,
    RCOND,
    REFIT_BATCH,
)
from .diagnostics import _wilson_hilferty
from .preparation import Problem, sample_weights
from .robust import _robust_sums, robust_layout

RESAMPLED = ("jackknife", "bootstrap")
SYSTEMATIC = "systematic residuals"  # how diagnostics' residual-structure warnings begin


@dataclasses.dataclass(frozen=True)
class ErrorOptions:
    """The checked ``errors``, ``groups``, ``resamples`` and ``seed`` of a fit."""

    errors: str | None  # None: the default rule (:func:`default_estimator`)
    groups: np.ndarray | None  # (N,) cluster labels per sample, or None: incidence directions
    resamples: int
    seed: int


def check_error_options(errors, groups, resamples, seed, n_samples: int) -> ErrorOptions:
    """``fit``'s error options validated (ValueError naming the option otherwise)."""
    if errors is not None:
        name = str(errors).strip().lower()
        if name not in ERRORS and name != "auto":
            raise ValueError(f"errors: unknown estimator {errors!r}{suggest(name, ERRORS)}; "
                             f"known: {', '.join(ERRORS)} (or None for the default)")
        errors = None if name == "auto" else name
    labels = None
    if groups is not None:
        labels = np.asarray(groups)
        if labels.ndim != 1 or labels.shape[0] != n_samples:
            raise ValueError(f"groups must hold one cluster label per sample, shape "
                             f"({n_samples},), got shape {labels.shape}")
        if labels.dtype.kind == "f" and not np.all(np.isfinite(labels)):
            raise ValueError("groups: cluster labels must be finite")
    if resamples is None:
        resamples = BOOTSTRAP_RESAMPLES
    if isinstance(resamples, bool) or not isinstance(resamples, (int, np.integer)) or (
            resamples < 2):
        raise ValueError(f"resamples must be a whole number ≥ 2, got {resamples!r}")
    if seed is None:
        seed = BOOTSTRAP_SEED
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a whole number ≥ 0, got {seed!r}")
    return ErrorOptions(errors, labels, int(resamples), int(seed))


def incidence_groups(wi: np.ndarray) -> np.ndarray:
    """Cluster labels (N,) 0…G−1: one per distinct incidence direction ωi (rounded to
    DIRECTION_DECIMALS, so that a file's printed angles group exactly).

    The three rounded components, as integers (|k| ≤ 10^DIRECTION_DECIMALS), are packed
    into one int64 key and grouped by a 1-D ``np.unique`` — ~20× faster than
    ``np.unique(axis=0)`` on a MERL-size table (which sorts rows lexicographically)."""
    scale = 10.0**DIRECTION_DECIMALS
    k = np.rint(np.asarray(wi, float) * scale).astype(np.int64) + int(scale)  # 0 … 2·10^d
    base = 2 * int(scale) + 1
    if base**3 >= 2**63:  # not packable: the row-wise unique
        _, labels = np.unique(k, axis=0, return_inverse=True)
        return labels.reshape(-1)
    key = (k[:, 0] * base + k[:, 1]) * base + k[:, 2]
    _, labels = np.unique(key, return_inverse=True)
    return labels.reshape(-1)


def cluster_labels(measurement: Measurement, opts: ErrorOptions, fitted: np.ndarray
                   ) -> tuple[np.ndarray, int, str]:
    """(labels (N,) 0…G−1 over the samples holding a fitted value, −1 elsewhere; G; what
    the clusters are). ``fitted``: (N,) whether a sample has a fitted value."""
    if opts.groups is None:
        raw, what = incidence_groups(measurement.wi), "incidence direction"
    else:
        raw, what = opts.groups, "the given groups"
    out = np.full(raw.shape[0], -1, dtype=np.int64)
    uniq, inv = np.unique(raw[fitted], return_inverse=True)
    out[fitted] = inv.reshape(-1)
    return out, int(uniq.shape[0]), what


_robust_sums_jit = filter_jit(_robust_sums)  # when the fit's program did not form them


def _bread(A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(A⁻¹, identifiable mask (P,)), A⁻¹ with inf rows and columns where a parameter is
    undetermined: as :func:`~.statistics._covariance` with s² = 1 (the same column scaling,
    eigenvalue cut RCOND and null loadings NULL_LOADING), in numpy."""
    diag = np.diagonal(A)
    ok_col = diag > 0
    ds = np.sqrt(np.where(ok_col, diag, 1.0))
    outer = np.outer(ds, ds)
    evals, V = np.linalg.eigh(A / outer)
    good = evals > RCOND * max(float(np.max(evals, initial=0.0)), 0.0)
    inv = (V * np.where(good, 1.0 / np.where(good, evals, 1.0), 0.0)) @ V.T / outer
    ident = ok_col & ~np.any((np.abs(V) > NULL_LOADING) & ~good[None, :], axis=1)
    return np.where(ident[:, None] & ident[None, :], inv, np.inf), ident


def _sandwich(inv: np.ndarray, ident: np.ndarray, meat: np.ndarray, factor: float
              ) -> np.ndarray:
    """factor · A⁻¹ B A⁻¹ over the identifiable parameters, inf elsewhere."""
    ok = np.ix_(ident, ident)
    cov = np.full(inv.shape, np.inf)
    a = inv[ok]
    cov[ok] = factor * (a @ meat[ok] @ a)
    return np.where(np.isfinite(cov), 0.5 * (cov + cov.T), cov)


def robust_covariance(prob: Problem, x: np.ndarray, kind: str, labels: np.ndarray,
                      n_groups: int, correction: str = "CR3", sums: dict | None = None
                      ) -> tuple[np.ndarray, dict]:
    """The ``sandwich`` or ``cluster`` covariance (P, P) at the optimum ``x`` and what the
    result records about it (module docstring; ``labels`` (N,): :func:`cluster_labels`,
    −1 for samples without a fitted value). ``correction`` of the cluster estimator:
    ``"CR3"`` (what ``errors="cluster"`` uses; CR1 beyond CR3_MAX_GROUPS clusters, where
    the two agree and G solves would cost more than the fit) or ``"CR1"``. ``sums``: the
    sums of :func:`~.robust._robust_sums` at ``x`` when the fit's program formed them."""
    cr3 = kind == "cluster" and correction == "CR3" and n_groups <= CR3_MAX_GROUPS
    if sums is None:  # not computed by the fit's program (robust_layout)
        n_seg, per_cluster = robust_layout(n_groups, prob.mask.shape[0], prob.cfg.n_free)
        sums = _robust_sums_jit(prob.cfg, prob.base, prob.data, prob.wi, prob.wo,
                                jnp.asarray(x), jnp.asarray(labels), int(n_seg),
                                bool(per_cluster))
    A = np.asarray(sums["A"])
    inv, ident = _bread(A)
    n, p = int(np.count_nonzero(prob.mask)), prob.cfg.n_free
    if kind == "sandwich":
        factor = n / max(n - p, 1)
        return _sandwich(inv, ident, np.asarray(sums["meat"]), factor), {
            "correction": "HC1: n/(n − P)", "factor": factor}
    S = np.asarray(sums["S"])[:n_groups]
    if not cr3:
        factor = n_groups / (n_groups - 1) * (n - 1) / max(n - p, 1)
        return _sandwich(inv, ident, S.T @ S, factor), {
            "correction": "CR1: G/(G − 1) · (n − 1)/(n − P)", "factor": factor}
    factor = (n_groups - 1) / n_groups
    d = _deletion_steps(A, np.asarray(sums["Ag"])[:n_groups], S, ident)
    cov = np.full((p, p), np.inf)
    ok = np.ix_(ident, ident)
    cov[ok] = (factor * d.T @ d)[ok]
    return cov, {"correction": "CR3: (G − 1)/G · Σ_g δ_g δ_gᵀ, δ_g = (A − A_g)⁻¹ S_g",
                 "factor": factor}


def _deletion_steps(A: np.ndarray, Ag: np.ndarray, S: np.ndarray, ident: np.ndarray
                    ) -> np.ndarray:
    """δ_g = (A − A_g)⁻¹ S_g (G, P) over the identifiable parameters (0 elsewhere): the
    Gauss–Newton step from the full fit to the fit without cluster g (the CR3 meat; a
    cluster that alone determines a parameter gets the least-squares step)."""
    g, p = S.shape
    d = np.zeros((g, p))
    ok = np.flatnonzero(ident)
    M = A[np.ix_(ok, ok)][None] - Ag[:, ok][:, :, ok]
    try:
        d[:, ok] = np.linalg.solve(M, S[:, ok][..., None])[..., 0]
    except np.linalg.LinAlgError:  # a singular A − A_g: its least-squares step
        d[:, ok] = np.stack([np.linalg.lstsq(mi, ri, rcond=None)[0]
                             for mi, ri in zip(M, S[:, ok], strict=True)])
    return d


# --- resampling refits --------------------------------------------------------------------
def _flat_params(res: FitResult, names: list[str]) -> np.ndarray:
    return np.concatenate([np.atleast_1d(np.asarray(res.params[k], float)) for k in names])


def resampled_covariance(measurement: Measurement, prob: Problem, result: FitResult,
                         options: Mapping[str, Any], kind: str, labels: np.ndarray,
                         n_groups: int, opts: ErrorOptions) -> tuple[np.ndarray, dict]:
    """The ``jackknife`` or ``bootstrap`` covariance from refits of ``measurement`` (the
    data the full fit saw, in the units it saw them; ``labels`` (N,) its clusters, −1
    where nothing is fitted) as one :func:`~brdffit.fit_many` batch started from
    ``result``'s optimum; ``options``: the full fit's options of :func:`prepare`. A refit
    that does not converge is left out (the count is recorded as "failed")."""
    from .batch import fit_many

    names = _slot_names(result)
    m = measurement
    base_w = sample_weights(options.get("weights"), m.metadata, prob.loss, m.n_samples,
                            m.n_samples, m.values.shape, m.mask)
    items, weights = [], []
    if kind == "jackknife":
        for g in range(n_groups):
            items.append(dataclasses.replace(m, mask=m.mask & (labels != g)[:, None]))
            weights.append(base_w)
    else:  # each resample: G clusters drawn with replacement, cluster g drawn k_g times
        rng = np.random.default_rng(opts.seed)
        for _ in range(opts.resamples):
            k = np.bincount(rng.integers(0, n_groups, n_groups), minlength=n_groups)
            mult = np.where(labels >= 0, k[np.maximum(labels, 0)], 0).astype(float)
            items.append(dataclasses.replace(m, mask=m.mask & (mult > 0)[:, None]))
            weights.append(base_w * mult[:, None])
    refit = {k: v for k, v in options.items() if k not in ("weights", "init", "starts")}
    start = {k: result.params[k] for k in names}
    fits = []
    # batches of REFIT_BATCH items (the last one filled up by repeating its final item): one
    # compiled batch program serves every number of clusters and resamples. lanes=0: one
    # refit after another (lax.map); started at the optimum, each takes a few steps, and the
    # pool of lanes costs more to compile and to run (benchmarks/README.md, "Error estimators")
    for lo in range(0, len(items), REFIT_BATCH):
        part = list(range(lo, min(lo + REFIT_BATCH, len(items))))
        fill = part + [part[-1]] * (REFIT_BATCH - len(part))
        out = fit_many([items[i] for i in fill], prob.cfg.cls, init=start,
                       weights=[weights[i] for i in fill], scale="known", lanes=0, **refit)
        fits += out[: len(part)]
    theta = np.stack([_flat_params(f, names) for f in fits])
    ok = np.array([f.converged for f in fits]) & np.all(np.isfinite(theta), axis=1)
    t = theta[ok]
    q = t.shape[0]
    if q < 2:
        raise ValueError(f"errors='{kind}': only {q} of {len(fits)} refits converged; use "
                         "errors='cluster', or groups=... with fewer, larger clusters")
    dev = t - t.mean(axis=0)
    cov = (q - 1) / q * dev.T @ dev if kind == "jackknife" else dev.T @ dev / (q - 1)
    ident = np.isfinite(np.diagonal(result.covariance))  # the classic fit's determined ones
    cov = np.where(ident[:, None] & ident[None, :], cov, np.inf)
    info: dict[str, Any] = {"resamples": len(fits), "failed": int(len(fits) - q)}
    if kind == "bootstrap":
        info["seed"] = opts.seed
    return cov, info


# --- the default ----------------------------------------------------------------------------
def default_estimator(prob: Problem, result: FitResult, n_groups: int, what: str
                      ) -> tuple[str, str]:
    """(estimator, reason) of the default rule: ``classic`` when the residuals are in units
    of a stated σ, χ² is consistent with n − P degrees of freedom (upper tail above
    CHI2_ALPHA) and no systematic residuals were warned; otherwise ``cluster`` (by
    ``what``; ``sandwich`` when there are fewer than CLUSTER_MIN_GROUPS clusters)."""
    systematic = any(w.startswith(SYSTEMATIC) for w in result.warnings)
    if prob.loss.noise_normalised and result.chi2 is not None and not systematic:
        dof = max(result.n_samples - result.n_params, 1)
        z = float(_wilson_hilferty(np.float64(result.chi2), np.float64(dof)))
        z_max = statistics.NormalDist().inv_cdf(1.0 - CHI2_ALPHA)
        if z <= z_max:
            return "classic", (f"σ given, χ² = {result.chi2:.4g} for {dof} degrees of freedom "
                               "and no systematic residuals: the model and σ are consistent")
        why = (f"χ² = {result.chi2:.4g} for {dof} degrees of freedom is too large (upper tail "
               f"below {CHI2_ALPHA:g}): σ or the model is wrong")
    elif systematic:
        why = "systematic residuals were found: the model is not the truth"
    else:
        why = "no σ: the residuals' scale and independence are assumed, not known"
    if n_groups < CLUSTER_MIN_GROUPS:
        return "sandwich", why + (f"; only {n_groups} cluster(s) by {what}, fewer than "
                                  f"{CLUSTER_MIN_GROUPS}: heteroscedasticity-robust")
    return "cluster", why + f"; cluster-robust by {what}"


def _stderr_of(cov: np.ndarray) -> np.ndarray:
    d = np.diagonal(cov)
    return np.where(np.isfinite(d), np.sqrt(np.maximum(np.where(np.isfinite(d), d, 0), 0)),
                    np.inf)


def with_covariance(result: FitResult, cov: np.ndarray, estimator: str, detail: dict
                    ) -> FitResult:
    """``result`` with covariance ``cov`` (P, P): standard errors and correlation from it,
    ``errors``/``errors_detail`` saying which estimator produced them."""
    se = _stderr_of(cov)
    known = np.isfinite(se) & (se > 0)
    both = known[:, None] & known[None, :]
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = np.where(both, cov / np.where(both, np.outer(se, se), 1.0),
                        np.eye(se.size))
    corr = np.where(np.isfinite(cov) | np.eye(se.size, dtype=bool), corr, result.correlation)
    corr = np.clip(corr, -1.0, 1.0)
    stderr = dict(result.stderr)
    k = 0
    for lbl_name in _slot_names(result):
        v = np.asarray(result.params[lbl_name])
        size = v.size if v.ndim else 1
        stderr[lbl_name] = se[k : k + size].copy() if v.ndim else float(se[k])
        k += size
    return dataclasses.replace(result, stderr=stderr, covariance=cov, correlation=corr,
                               errors=estimator, errors_detail=detail)


def _slot_names(result: FitResult) -> list[str]:
    """The free parameters in covariance order (labels ``kd`` or ``kd[r]``, per slot)."""
    out = []
    for lbl in result.param_labels:
        name = lbl.split("[", 1)[0]
        if not out or out[-1] != name:
            out.append(name)
    return out


def with_robust_sums(measurement: Measurement, prob: Problem, opts: ErrorOptions) -> Problem:
    """``prob`` set to form the robust covariances' sums inside its fit program, when its
    errors will need them: ``errors`` "sandwich" or "cluster", or the default without σ
    (which is one of them, :func:`default_estimator`). One program instead of two per data
    shape, and the sums' JᵀJ stands in for the solver's at a bound (no third program)."""
    robust = opts.errors in ("sandwich", "cluster") or (
        opts.errors is None and not prob.loss.noise_normalised)
    if not robust or prob.cfg.n_free == 0:
        return prob
    n, n_pad = prob.n_orig, prob.mask.shape[0]
    labels, n_groups, _ = cluster_labels(measurement, opts, np.asarray(prob.mask[:n]).any(1))
    n_seg, per_cluster = robust_layout(n_groups, n_pad, prob.cfg.n_free)
    cfg = dataclasses.replace(prob.cfg, robust_segments=n_seg, robust_per_cluster=per_cluster)
    full = np.concatenate([labels, np.full(n_pad - n, -1)]).astype(np.int32)
    return dataclasses.replace(prob, cfg=cfg, labels_robust=full)


def estimate(measurement: Measurement, prob: Problem, result: FitResult,
             options: Mapping[str, Any], opts: ErrorOptions, sums: dict | None = None
             ) -> FitResult:
    """``result`` (classic errors) with the standard errors of ``opts.errors`` (None: the
    default rule, :func:`default_estimator`). ``measurement``, ``prob``: the data the fit
    saw and its problem; ``options``: prepare's options; ``sums``: the robust sums as the
    fit's program formed them (:func:`with_robust_sums`), or None."""
    n, n_pad = prob.n_orig, prob.mask.shape[0]
    fitted = np.asarray(prob.mask[:n]).any(axis=1)
    labels, n_groups, what = cluster_labels(measurement, opts, fitted)
    kind, reason = opts.errors, None
    if kind is None:
        kind, reason = default_estimator(prob, result, n_groups, what)
    detail: dict[str, Any] = {} if reason is None else {"reason": "default: " + reason}
    if kind == "classic" or prob.cfg.n_free == 0:  # no free parameter: nothing to estimate
        return dataclasses.replace(result, errors=kind, errors_detail=detail)
    if kind != "sandwich":
        if n_groups < 2:
            raise ValueError(f"errors='{kind}' needs at least 2 clusters; the fitted values "
                             f"form {n_groups} by {what} (give groups=..., or use "
                             "errors='sandwich')")
        detail |= {"clusters": n_groups, "grouping": what}
    if kind in RESAMPLED:
        cov, extra = resampled_covariance(measurement, prob, result, options, kind, labels,
                                          n_groups, opts)
    else:
        x = _flat_params(result, _slot_names(result))
        sums = None if sums is None else {k: np.asarray(v) for k, v in sums.items()}
        cov, extra = robust_covariance(
            prob, x, kind, np.concatenate([labels, np.full(n_pad - n, -1)]), n_groups,
            sums=sums)
    return with_covariance(result, cov, kind, detail | extra)
