"""Model selection: information criteria, and cross-validation by incidence angle.

With σ and the ``chi2`` loss, the residuals are in units of the noise and AIC/BIC
(:mod:`.results`) are calibrated likelihood criteria. Without σ — log, relative or any
other loss — the variance is profiled out of the information criteria, which then assume
independent, identically distributed Gaussian residuals of the loss; real and simulated
sessions have neither (the noise varies by decades over a BRDF, and a model misfit is
correlated over neighbouring directions), and AIC then favours models that fit the
measured directions' particulars. Cross-validation asks the question directly: how well
does a model fitted to the other directions *predict* directions it has not seen?

**Folds** (:func:`make_folds`), built from the samples with a fitted value (valid, within
``max_theta``, and positive for the losses that need it):

* ``"incidence"`` — one fold per distinct incidence angle θi, when the measurement has at
  least :data:`MIN_INCIDENCE_ANGLES` of them: the sorted θi are grouped where neighbours
  lie within :data:`INCIDENCE_TOL_DEG` (encoder jitter and file rounding stay inside a
  group), and the grouping counts as distinct incidence angles only when every group spans
  at most :data:`INCIDENCE_SPAN_DEG`. Leave one θi out: the fit on the other incidence
  angles predicts it.
* ``"blocks"`` — otherwise (θi continuous, as for random pairs or a MERL grid, or fewer
  than three incidence angles): :data:`N_BLOCKS` contiguous blocks of equal size in the
  samples sorted by (θi, θo) — each block a band of incidence (within one incidence angle:
  a band of θo). The continuous form of leave-one-θi-out, deterministic.

**Held-out cost** (:func:`cross_validate`): for each fold, the model is fitted to the
measurement with that fold's samples masked out (the same options, so the same loss; the
data keep their shape — masked rows are padding — so every fold reuses the full fit's
compiled program), and the fit predicts the held-out values: ½ Σ r² of the same loss over
the held-out values (for ``log-floor``, with the floor ε of all fitted values). Every
fitted value is held out exactly once, so the total over the folds is comparable between
models, as their costs are. A fold whose fit fails (e.g. too few values left to fit) is
reported with its error and leaves the total undefined (None): a model that cannot predict
a fold has no complete held-out cost. A fold fit that does not converge still predicts (its
parameters are a model); it is counted and reported.

Leave-one-out cross-validation is asymptotically equivalent to AIC for correctly specified
models (Stone 1977, J. R. Stat. Soc. B 39, 44); blocking the folds by incidence angle keeps
the correlated residuals of one incidence together, so that a fold is not predicted from
its own neighbours (Roberts et al. 2017, Ecography 40, 913: block cross-validation).
"""

import dataclasses
import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from .._losses import Loss, get_loss
from .._measurement import Measurement

CRITERIA = ("aic", "bic", "cv")
INCIDENCE_TOL_DEG = 0.5  # sorted θi closer than this to their neighbour: one incidence angle
INCIDENCE_SPAN_DEG = 1.0  # a group of θi spanning more is not one incidence angle
MIN_INCIDENCE_ANGLES = 3  # fewer distinct θi: blocks of directions instead
N_BLOCKS = 5  # folds of the blocks of directions (θi continuous)
MIN_FOLDS = 2
# Held-out costs within this many standard errors (paired) of the lowest are ties, broken
# towards fewer parameters (the one-standard-error rule, :func:`rank`).
CV_TIE_SE = 1.0

# The candidates of ``brdffit fit FILE --model auto``: the isotropic one- and two-term
# families of the registry (the diffuse terms, the Phong lobes, one of each microfacet
# distribution, the coated lobe). Left out, to keep an automatic fit to ten compiled
# programs: the anisotropic models, phong-classic (a variant of phong), the three-term
# oren-nayar-ggx and two-lobe coated-2ggx, and the non-microfacet lobes (ward,
# ashikhmin-shirley, lafortune, abc); compare them with ``brdffit compare --models``.
AUTO_MODELS = (
    "lambert", "oren-nayar", "phong", "blinn-phong", "torrance-sparrow", "cook-torrance",
    "ggx", "beckmann", "gtr", "coated-ggx",
)
# The criterion ``--model auto`` picks by, with or without σ: cross-validation. On simulated
# sessions with σ (benchmarks/model_selection.py, 20 seeds per truth), AIC picks a family
# nesting the truth — gtr for ggx, oren-nayar or phong for lambert — in 25 % (ggx) and 40 %
# (lambert) of them, as it does by design for nested models (P(χ²₁ > 2) ≈ 16 % per
# uninformative extra parameter); the held-out cost with the one-standard-error rule picks
# the true family in ≥ 90 % of the sessions of every candidate family, with σ or without.
AUTO_CRITERION = "cv"


# --- folds ---------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Fold:
    """One fold: the samples it holds out (``held_out``, (N,) bool) and a label."""

    label: str
    held_out: np.ndarray
    theta_i_deg: tuple[float, float]  # the range of θi held out (degrees)

    @property
    def n_samples(self) -> int:
        return int(np.count_nonzero(self.held_out))

    def to_dict(self) -> dict[str, Any]:
        return {"label": self.label, "n_samples": self.n_samples,
                "theta_i_deg": list(self.theta_i_deg)}


@dataclasses.dataclass(frozen=True)
class Folds:
    """The folds of a cross-validation: ``kind`` ``"incidence"`` (one per θi), ``"blocks"``
    (bands of θi, θo) or ``"given"`` (the caller's)."""

    kind: str
    folds: tuple[Fold, ...]

    def __len__(self) -> int:
        return len(self.folds)

    def __iter__(self):
        return iter(self.folds)

    def describe(self) -> str:
        what = {"incidence": "leave one incidence angle out",
                "blocks": "blocks of directions by θi, θo",
                "given": "given folds"}[self.kind]
        return f"{len(self.folds)} folds ({what})"

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "folds": [f.to_dict() for f in self.folds]}


def fitted_values(measurement: Measurement, loss: Loss, max_theta: float | None = None
                  ) -> np.ndarray:
    """(N, C) bool: the values a fit with this loss and ``max_theta`` fits (as
    :func:`~brdffit._fit.preparation.prepare` selects them)."""
    m = measurement.mask_max_theta(float(max_theta)) if max_theta is not None else measurement
    mask = np.array(m.mask, dtype=bool)
    if loss.positive_data:
        mask &= m.values > 0
    return mask


def incidence_groups(theta_i_deg: np.ndarray) -> list[np.ndarray] | None:
    """The samples (index arrays) of each distinct incidence angle, or None when θi is not a
    set of distinct angles (a group spans more than ``INCIDENCE_SPAN_DEG``)."""
    order = np.argsort(theta_i_deg, kind="stable")
    t = theta_i_deg[order]
    cuts = np.flatnonzero(np.diff(t) > INCIDENCE_TOL_DEG) + 1
    groups = np.split(order, cuts)
    spans = [float(np.ptp(theta_i_deg[g])) for g in groups]
    if max(spans, default=0.0) > INCIDENCE_SPAN_DEG:
        return None
    return groups


def make_folds(measurement: Measurement, loss: str | Loss | None = None,
               max_theta: float | None = None, folds: Any = None) -> Folds:
    """The cross-validation folds of ``measurement`` (see the module docstring).

    ``folds``: None (incidence angles when there are at least ``MIN_INCIDENCE_ANGLES``, else
    blocks), ``"incidence"``, ``"blocks"``, an int K (K blocks), or a sequence of (N,) bool
    masks or index arrays (``"given"``; samples may be left in no fold). Only samples with a
    fitted value are placed in the generated folds. Raises ValueError when fewer than
    ``MIN_FOLDS`` folds can be made.
    """
    if isinstance(folds, Folds):
        return folds
    loss_obj = loss if isinstance(loss, Loss) else get_loss(loss, measurement.sigma is not None)
    n = measurement.n_samples
    theta_i = np.degrees(np.arccos(np.clip(measurement.wi[:, 2], -1.0, 1.0)))
    theta_o = np.degrees(np.arccos(np.clip(measurement.wo[:, 2], -1.0, 1.0)))
    if folds is not None and not isinstance(folds, (str, int, np.integer)):
        out = []
        for i, f in enumerate(folds):
            held = np.zeros(n, bool)
            a = np.asarray(f)
            if a.dtype == bool:
                if a.shape != (n,):
                    raise ValueError(f"folds[{i}]: a bool mask needs shape ({n},), got {a.shape}")
                held = a.copy()
            else:
                held[a.astype(np.int64)] = True
            out.append(_fold(f"fold {i + 1}", held, theta_i))
        if len(out) < MIN_FOLDS:
            raise ValueError(f"cross-validation needs at least {MIN_FOLDS} folds, got {len(out)}")
        return Folds("given", tuple(out))
    if folds not in (None, "incidence", "blocks") and not isinstance(folds, (int, np.integer)):
        raise ValueError(f"folds must be 'incidence', 'blocks', a number of blocks or a list "
                         f"of sample masks, got {folds!r}")
    rows = np.flatnonzero(fitted_values(measurement, loss_obj, max_theta).any(axis=1))
    if folds in (None, "incidence"):
        groups = incidence_groups(theta_i[rows]) if rows.size else None
        if groups is not None and len(groups) >= MIN_INCIDENCE_ANGLES:
            out = []
            for g in groups:
                held = np.zeros(n, bool)
                held[rows[g]] = True
                out.append(_fold(f"θi = {np.median(theta_i[rows[g]]):.3g}°", held, theta_i))
            return Folds("incidence", tuple(out))
        if folds == "incidence":
            k = 0 if groups is None else len(groups)
            raise ValueError(
                "folds='incidence' needs at least "
                f"{MIN_INCIDENCE_ANGLES} distinct incidence angles; this measurement has "
                + (f"{k}" if groups is not None else "a continuous range of θi")
                + " (use folds='blocks')")
    k = N_BLOCKS if folds in (None, "blocks") else int(folds)
    if k < MIN_FOLDS:
        raise ValueError(f"cross-validation needs at least {MIN_FOLDS} blocks, got {k}")
    if rows.size < k:
        raise ValueError(f"cross-validation in {k} blocks needs at least {k} samples with a "
                         f"fitted value, got {rows.size}")
    order = rows[np.lexsort((theta_o[rows], theta_i[rows]))]
    out = []
    for j, part in enumerate(np.array_split(order, k)):
        held = np.zeros(n, bool)
        held[part] = True
        out.append(_fold(f"block {j + 1}/{k}", held, theta_i))
    return Folds("blocks", tuple(out))


def _fold(label: str, held: np.ndarray, theta_i: np.ndarray) -> Fold:
    t = theta_i[held]
    rng = (float(t.min()), float(t.max())) if t.size else (math.nan, math.nan)
    return Fold(label, held, rng)


# --- the held-out cost -----------------------------------------------------------------------
@dataclasses.dataclass
class FoldScore:
    """One fold of one model: values fitted and held out, the held-out cost ½ Σ r² (None
    when the fold's fit failed, ``error`` then says why), and whether the fit converged."""

    label: str
    n_train: int
    n_held_out: int
    cost: float | None
    converged: bool | None
    error: str | None = None

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclasses.dataclass(eq=False)
class HeldOutCost:
    """The cross-validated held-out cost of one model.

    ``cost``: Σ over the folds of ½ Σ r² of the held-out values, in the loss's units (None
    when a fold failed); ``folds``: one :class:`FoldScore` per fold; ``pointwise``: (N, C)
    ½ r² of each held-out value (NaN where not predicted), for paired comparisons.
    """

    model_name: str
    loss: str
    cost: float | None
    folds: list[FoldScore]
    pointwise: np.ndarray

    @property
    def n_failed(self) -> int:
        return sum(f.cost is None for f in self.folds)

    @property
    def n_not_converged(self) -> int:
        return sum(f.converged is False for f in self.folds)

    @property
    def complete(self) -> bool:
        return self.cost is not None

    def note(self) -> str:
        """'' or a short note on failed and non-converged fold fits."""
        parts = []
        if self.n_failed:
            parts.append(f"{self.n_failed} of {len(self.folds)} folds failed")
        if self.n_not_converged:
            parts.append(f"{self.n_not_converged} of {len(self.folds)} fold fits did not "
                         "converge")
        return "; ".join(parts)

    def to_dict(self) -> dict[str, Any]:
        return {"model": self.model_name, "loss": self.loss, "cost": self.cost,
                "n_failed": self.n_failed, "n_not_converged": self.n_not_converged,
                "folds": [f.to_dict() for f in self.folds]}


def held_out_residuals(result, measurement: Measurement, loss: Loss, values: np.ndarray,
                       weights: np.ndarray, fitted: np.ndarray | None = None) -> np.ndarray:
    """(N, C) residuals of ``loss`` for the fit ``result`` at the (N, C) bool ``values``
    (0 elsewhere): the prediction of the fitted model (times the fitted scale for data of
    unknown units) against the measured values, σ, cos θi and sample weights.

    For a floored loss (``log-floor``) the floor ε is that of the ``fitted`` values (default
    ``values``; :func:`cross_validate` passes every fitted value, so that all folds and
    models are scored with one ε, the full fit's)."""
    import jax.numpy as jnp

    from .._losses import floor_of

    n, c = measurement.values.shape
    # all N rows: one shape for every fold (no new programs for eager evaluation)
    f = np.asarray(result.signal_model(measurement.wi, measurement.wo), dtype=float)
    f = np.broadcast_to(f[:, None] if f.ndim == 1 else f, (n, c))
    y = np.where(values, measurement.values, 1.0)
    if getattr(loss, "floored", False):  # the sigma slot carries ε
        eps = floor_of(measurement.values, values if fitted is None else fitted, loss,
                       measurement.wi, measurement.wo)
        sigma = np.broadcast_to(eps, (n, c))
    elif measurement.sigma is None:
        sigma = np.ones((n, c))
    else:
        sigma = np.where(values, measurement.sigma, 1.0)
    r = np.asarray(loss.residual(jnp.asarray(f), jnp.asarray(y), jnp.asarray(sigma),
                                 jnp.asarray(measurement.wi[:, 2:3]), jnp.asarray(weights)),
                   dtype=float)
    return np.where(values, r, 0.0)


def cross_validate(fit: Callable[..., Any], measurement: Measurement, model,
                   folds: Any = None, **options) -> HeldOutCost:
    """The cross-validated held-out cost of ``model`` on ``measurement``.

    ``fit``: the fitter, :func:`brdffit.fit` (passed in: this module sits below
    :mod:`.api`, which calls it); ``folds``: as :func:`make_folds` (default: by incidence
    angle, else blocks); ``options``: those of :func:`brdffit.fit`, used for every fold's
    fit and for the held-out residuals (the loss, ``max_theta``, ``weights``). A fold's fit
    that raises ValueError (too few values left, …) is a failed fold: reported, and the
    total is None.
    """
    from .preparation import sample_weights

    loss = get_loss(options.get("loss"), measurement.sigma is not None)
    fold_set = make_folds(measurement, loss, options.get("max_theta"), folds)
    values = fitted_values(measurement, loss, options.get("max_theta"))
    n, c = measurement.values.shape
    weights = sample_weights(options.get("weights"), measurement.metadata, loss, n, n,
                             (n, c), values)
    pointwise = np.full((n, c), np.nan)
    scores = []
    name = getattr(model, "NAME", None) or str(model)
    for fold in fold_set:
        held = values & fold.held_out[:, None]
        n_held = int(np.count_nonzero(held))
        n_train = int(np.count_nonzero(values & ~fold.held_out[:, None]))
        if n_held == 0:
            scores.append(FoldScore(fold.label, n_train, 0, None, None,
                                    "no fitted values held out"))
            continue
        train = measurement._replace(mask=measurement.mask & ~fold.held_out[:, None])
        try:
            res = fit(train, model, **options)
        except ValueError as e:
            scores.append(FoldScore(fold.label, n_train, n_held, None, None, str(e)))
            continue
        name = res.model_name
        r = held_out_residuals(res, measurement, loss, held, weights, values)
        half = 0.5 * r * r
        if not np.all(np.isfinite(half[held])):
            scores.append(FoldScore(fold.label, n_train, n_held, None, res.converged,
                                    "the fit's prediction of the held-out values is not "
                                    "finite"))
            continue
        pointwise[held] = half[held]
        scores.append(FoldScore(fold.label, n_train, n_held, float(half[held].sum()),
                                bool(res.converged)))
    total = (None if any(s.cost is None for s in scores)
             else float(sum(s.cost for s in scores)))
    return HeldOutCost(model_name=name, loss=loss.name, cost=total, folds=scores,
                       pointwise=pointwise)


# --- criteria and ranking ----------------------------------------------------------------------
def default_criterion(measurement: Measurement, loss: str | None = None) -> str:
    """``"aic"`` when the residuals are in units of σ (the measurement has σ and the loss is
    ``chi2``, the default then), else ``"cv"``."""
    return "aic" if get_loss(loss, measurement.sigma is not None).noise_normalised else "cv"


def check_criterion(criterion: str | None, measurement: Measurement, loss: str | None) -> str:
    """The criterion to rank by: ``criterion`` checked, or :func:`default_criterion`."""
    if criterion is None:
        return default_criterion(measurement, loss)
    key = str(criterion).strip().lower()
    if key not in CRITERIA:
        raise ValueError(f"unknown criterion '{criterion}'; known: {', '.join(CRITERIA)}")
    return key


def tied_with_lowest(results: Sequence, held_out: Sequence) -> list[bool]:
    """For ``"cv"``: which models' held-out cost lies within :data:`CV_TIE_SE` standard
    errors of the lowest (paired over the held-out values; converged fits with a complete
    held-out cost only) — models the held-out data cannot tell apart from the best."""
    from .._result import _paired_se

    ok = [r.converged and h is not None and h.cost is not None
          for r, h in zip(results, held_out, strict=True)]
    if not any(ok):
        return [False] * len(results)
    ref = min((h for h, k in zip(held_out, ok, strict=True) if k), key=lambda h: h.cost)
    return [k and h.cost - ref.cost <= CV_TIE_SE * _paired_se(h.pointwise, ref.pointwise)
            for h, k in zip(held_out, ok, strict=True)]


def rank(results: Sequence, held_out: Sequence | None, criterion: str):
    """``results`` and ``held_out`` (aligned; None: not computed), best first: converged fits
    before non-converged ones, then by the criterion, lowest first.

    For ``"cv"``, models with a complete held-out cost come before those with a failed fold,
    and the models tied with the lowest held-out cost (:func:`tied_with_lowest`) come first,
    fewest parameters first — the one-standard-error rule (Breiman, Friedman, Olshen & Stone
    1984, *Classification and Regression Trees*, §3.4.3; Hastie, Tibshirani & Friedman 2009,
    *The Elements of Statistical Learning*, §7.10): a model with more parameters is chosen
    only when it predicts the held-out directions better by more than the noise of that
    comparison.
    """
    held = list(held_out) if held_out is not None else [None] * len(results)
    if criterion == "cv":
        tied = tied_with_lowest(results, held)

        def key(i):
            r, h = results[i], held[i]
            missing = h is None or h.cost is None
            return (not r.converged, missing, not tied[i], r.n_params if tied[i] else 0,
                    math.inf if missing else h.cost)
    else:
        def key(i):
            return (not results[i].converged, getattr(results[i], criterion))
    order = sorted(range(len(results)), key=key)
    return [results[i] for i in order], [held[i] for i in order]
