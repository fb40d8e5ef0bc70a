"""From a fit program's outputs to :class:`~brdffit.FitResult`: diagnostics and warnings,
messages, information criteria."""

import functools
import math

import jax.numpy as jnp
import numpy as np

from .._models import AbstractBRDF, ChannelStack
from .._result import NOTE, Deferred, FitResult
from .._scale import ScaleFactor
from .defaults import (
    GRAZING_DEG,
    GRAZING_MIN,
    KS_ON,
    LOBE_MIN_SAMPLES,
    RESIDUAL_SAMPLE_MAX,
)
from .diagnostics import (
    cost_increases,
    data_reciprocity,
    residual_bins,
    strong_correlations,
    systematic_residuals,
)
from .exchange import in_canonical_order
from .preparation import Problem
from .problem import (
    _Config,
    _set,
)
from .solver import result_message

FAILURE_HINTS = (
    "For BRDF fits this is usually caused by a specular lobe narrower than the angular "
    "sampling (too few samples near the mirror direction), too few grazing samples to "
    "constrain the Fresnel term (eta), or a parameter running to a bound (e.g. ks → 0 on a "
    "matte surface). Try init=..., more starts=, fixed={...} for the parameter at its "
    "bound, a simpler model, or a larger max_steps."
)


def _diagnose(prob: Problem, x: np.ndarray, ident: np.ndarray, se: np.ndarray,
              lobe_samples: np.ndarray, n_grazing: np.ndarray, at_lo: np.ndarray,
              at_hi: np.ndarray) -> list[list[str]]:
    """Notes on each fit of a batch: parameters at a bound, undetermined parameters, a lobe
    narrower than the sampling, a poorly constrained Fresnel term (``n_grazing`` fitted
    samples beyond GRAZING_DEG). All arrays have a leading batch axis (B); ``at_lo``,
    ``at_hi`` are :func:`_bound_flags`. The conditions are tested for the whole batch at
    once and text is built only for the fits they hold for (most have none; timing:
    benchmarks/README.md, "Fit engine measurements")."""
    b = x.shape[0]
    undetermined = ~ident
    ks_slot = next((s for s in prob.cfg.slots if s.name == "ks"), None)
    ks_on = (np.ones(b, bool) if ks_slot is None
             else (x[:, ks_slot.start : ks_slot.start + ks_slot.size] > KS_ON).all(axis=1))
    narrow = ks_on & (lobe_samples >= 0) & (lobe_samples < LOBE_MIN_SAMPLES)
    eta_slot = next((s for s in prob.cfg.slots if s.name == "eta"), None)
    if eta_slot is not None:
        e = eta_slot.start
        with np.errstate(invalid="ignore", divide="ignore"):
            rel = se[:, e] / np.maximum(x[:, e] - 1.0, 1e-12)
        fresnel = (n_grazing < GRAZING_MIN) & ((rel > 0.5) | ~np.isfinite(rel))
    else:
        fresnel = np.zeros(b, bool)
    any_note = (at_lo | at_hi | undetermined).any(axis=1) | narrow | fresnel
    out: list[list[str]] = [[] for _ in range(b)]
    if not any_note.any():
        return out
    params = [s.param for s in prob.cfg.slots for _ in range(s.size)]
    for i in np.flatnonzero(any_note):
        notes = out[i]
        for lbl, p, lo, hi in zip(prob.labels, params, at_lo[i], at_hi[i], strict=True):
            if lo:
                notes.append(f"{lbl} is at its lower bound {p.lower:g}")
            elif hi:
                notes.append(f"{lbl} is at its upper bound {p.upper:g}")
        bad = [lbl for lbl, u in zip(prob.labels, undetermined[i], strict=True) if u]
        if bad:
            notes.append(
                "the data do not determine " + ", ".join(bad) + " (their standard errors are "
                "infinite; fix them with fixed={...} or use a simpler model)"
            )
        if narrow[i]:
            notes.append(
                f"only {lobe_samples[i]} samples lie inside the fitted specular lobe: the lobe "
                "is narrower than the angular sampling, so its width and height are poorly "
                "constrained (sample more densely near the mirror direction)"
            )
        if fresnel[i]:
            notes.append(
                f"only {n_grazing[i]} samples beyond {GRAZING_DEG:g}° constrain the Fresnel "
                "term: eta is poorly determined (add grazing samples or fix eta)"
            )
    return out


def _fitted_model(base: AbstractBRDF, cfg: _Config, x: np.ndarray) -> AbstractBRDF:
    """The model with the fitted flat parameters ``x`` (host values) set."""
    return _set(base, [s.name for s in cfg.slots], [
        jnp.asarray(x[s.start : s.start + s.size] if s.channelled else x[s.start])
        for s in cfg.slots
    ])


def _half_diff_angles(wi: np.ndarray, wo: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """θh = ∠(h, n) and θd = ∠(ωi, h) in degrees (Rusinkiewicz 1998) for unit directions
    (…, 3), from d = ωi·ωo alone: ‖ωi + ωo‖ = √(2 + 2d), so cos θh = (cos θi + cos θo) /
    √(2 + 2d) and cos θd = ωi·h = √((1 + d)/2) (h = n for back-scatter pairs, d = −1)."""
    d = np.einsum("...k,...k->...", wi, wo)
    s = np.sqrt(np.maximum(2.0 + 2.0 * d, 0.0))
    cos_h = np.where(s > 1e-12, (wi[..., 2] + wo[..., 2]) / np.where(s > 1e-12, s, 1.0), 1.0)
    cos_d = np.sqrt(np.maximum(0.5 + 0.5 * d, 0.0))
    return (np.degrees(np.arccos(np.clip(cos_h, -1.0, 1.0))),
            np.degrees(np.arccos(np.minimum(cos_d, 1.0))))


def _residual_angles(prob: Problem, cos_i, wi=None, wo=None, rows=None
                     ) -> dict[str, np.ndarray]:
    """The angles (degrees) the residuals of B fits are binned by
    (:func:`~.diagnostics.systematic_residuals`): θi from ``cos_i`` (B, N); θh and θd of
    Rusinkiewicz (1998) from the directions ``wi``, ``wo`` ((B, N, 3) or (N, 3)) when given,
    else from the problem's own host directions when every item shares them (a single fit,
    or a batch of one geometry); otherwise θi alone. ``rows``: the samples ``cos_i``, ``wi``,
    ``wo`` were taken at (the problem's directions are taken there too; None: all)."""
    cos_i = np.asarray(cos_i, dtype=float)
    one_geometry = prob.cfg.shared_geometry or cos_i.shape[0] == 1
    if one_geometry:
        cos_i = cos_i[0]  # one row for all items: binned once (diagnostics._Bins)
    angles = {"θi": np.degrees(np.arccos(np.clip(cos_i, -1.0, 1.0)))}
    if wi is None and one_geometry and prob.directions is not None:
        wi, wo = (a if rows is None else a[rows] for a in prob.directions)
    if wi is not None:
        theta_h, theta_d = _half_diff_angles(np.asarray(wi, float), np.asarray(wo, float))
        n, extra = cos_i.shape[-1], cos_i.shape[-1] - theta_h.shape[-1]
        for name, theta in (("θh", theta_h), ("θd", theta_d)):
            if extra > 0:  # directions of the data before padding (pad_to): rows not fitted
                theta = np.concatenate([theta, np.full(theta.shape[:-1] + (extra,), np.nan)],
                                       axis=-1)
            angles[name] = theta[..., :n]
    return angles


def _data_facts(prob: Problem, masks, cos_i, cos_o) -> dict:
    """What the results of B fits need from their data alone (``masks`` (B, N, C),
    ``cos_i``, ``cos_o`` (B, N)) and from the problem: computed by a single fit while its
    program runs (dispatched asynchronously), so off the critical path."""
    c_grazing = math.cos(math.radians(GRAZING_DEG))
    fitted = masks[..., 0] if masks.shape[2] == 1 else masks.any(axis=2)
    # fixed parameters included; slots replaced per result (arrays copied: results own theirs)
    base_params = {k: (v.copy() if isinstance(v, np.ndarray) else v)
                   for k, v in (prob.base_params or prob.base.params()).items()}
    return {
        "n_grazing": np.count_nonzero(((cos_i < c_grazing) | (cos_o < c_grazing)) & fitted,
                                      axis=1),
        "base_params": base_params,
        "zero_se": {k: (np.zeros_like(v) if np.ndim(v) else 0.0) for k, v in base_params.items()},
    }


def _residual_rows(n: int) -> np.ndarray | None:
    """The samples the residual checks look at: a strided subsample of at most
    RESIDUAL_SAMPLE_MAX (enough to find any bias above the effect floor, at a cost
    independent of N); None: all ``n``."""
    return None if n <= RESIDUAL_SAMPLE_MAX else np.linspace(
        0, n - 1, RESIDUAL_SAMPLE_MAX).astype(np.int64)


def _single_facts(prob: Problem) -> dict:
    """:func:`_data_facts` of a single fit, with the angles its residuals are binned by
    (:func:`_residual_angles`: they depend on the data only, so are computed while the
    program runs)."""
    facts = _data_facts(prob, prob.mask[None], prob.cos_i[None], prob.cos_o[None])
    rows = _residual_rows(prob.mask.shape[0])
    cos_i = prob.cos_i[None] if rows is None else prob.cos_i[None][:, rows]
    angles = facts["residual_angles"] = _residual_angles(prob, cos_i, rows=rows)
    mask = prob.mask[None] if rows is None else prob.mask[None][:, rows]
    facts["residual_bins"] = residual_bins(mask, angles)
    return facts


def _result_from(prob: Problem, out: dict, wall: float, facts: dict | None = None
                 ) -> FitResult:
    """The FitResult of one fit (``out``: the program's outputs, numpy or jax arrays;
    ``facts``: its :func:`_single_facts`, when already computed)."""
    batch = {k: np.asarray(v)[None] for k, v in out.items()}
    return _results_from(prob, batch, wall, prob.mask[None], prob.y[None],
                         None if prob.sigma is None else prob.sigma[None],
                         prob.cos_i[None], prob.cos_o[None],
                         facts if facts is not None else _single_facts(prob))[0]


def _warnings(prob: Problem, notes: list[list[str]], out: dict, cost, corr, residuals, f,
              ys, cos_i, wi, wo, angles=None, bins=None) -> list[list[str]]:
    """Each fit's warnings: the notes of :func:`_diagnose`, then strongly correlated
    parameters, a final cost above its start's ("cost_start", when the program gives it)
    and systematic residuals (:mod:`.diagnostics`), every check over the whole batch."""
    checks = [notes, strong_correlations(corr, list(prob.labels))]
    if "cost_start" in out:
        checks.append(cost_increases(cost, np.asarray(out["cost_start"], float).reshape(-1)))
    rows = _residual_rows(residuals.shape[1])
    if rows is not None:
        residuals, f, ys = (None if a is None else a[:, rows] for a in (residuals, f, ys))
        cos_i = np.asarray(cos_i)[..., rows]
        wi, wo = (None if a is None else np.asarray(a)[..., rows, :] for a in (wi, wo))
    if angles is None or wi is not None:
        angles, bins = _residual_angles(prob, cos_i, wi, wo, rows), None
    checks.append(systematic_residuals(residuals, angles, prob.loss.noise_normalised,
                                       prob.channels, f, ys, bins))
    checks.append(data_reciprocity(checks[-1], prob.directions, prob.y, prob.mask,
                                   prob.channels))  # the data's own defect, if it is one
    return [sum(lists, []) for lists in zip(*checks, strict=True)]


def _results_from(prob: Problem, out: dict, wall: float, masks, ys, sigmas, cos_i,
                  cos_o, facts: dict | None = None, n_orig=None, wi=None, wo=None
                  ) -> list[FitResult]:
    """FitResults of a batch of B fits of one configuration: ``out`` holds the program's
    outputs with a leading batch axis; ``masks``, ``ys``, ``sigmas`` (B, N, C), ``cos_i``,
    ``cos_o`` (B, N) the items' data (``facts``: their :func:`_data_facts`, when already
    computed; ``wi``, ``wo``: their directions, (B, N, 3) or shared (N, 3), optional: see
    :func:`_residual_angles`). The covariances, standard errors and bound flags come from
    the program (:func:`_statistics`); the rest is computed for the whole batch at once;
    each result's model is built on first use (:class:`Deferred`)."""
    cfg = prob.cfg
    out = in_canonical_order(cfg, out)  # identical lobes narrowest first
    b = masks.shape[0]
    if facts is None:
        facts = _data_facts(prob, masks, cos_i, cos_o)
    x = np.asarray(out["x"], dtype=float).reshape(b, -1)
    r = np.asarray(out["r"], dtype=float)
    f = np.asarray(out["f"], dtype=float)
    cost = np.asarray(out["cost"], dtype=float).reshape(b)
    n = np.asarray(out["n_fitted"]).reshape(b)
    p = cfg.n_free
    ss = 2.0 * cost
    dof = np.maximum(n - p, 1)
    # copies: the results own writable arrays (the program's outputs are read-only views)
    cov, corr = (np.array(out[k], dtype=float).reshape(b, p, p) for k in ("cov", "corr"))
    ident = np.asarray(out["ident"]).reshape(b, p)
    se = np.array(out["se"], dtype=float).reshape(b, p)
    chi2 = None
    if sigmas is not None:
        with np.errstate(invalid="ignore", divide="ignore"):
            z = np.where(masks, (f - ys) / sigmas, 0.0)
        chi2 = np.sum(z * z, axis=(1, 2))
    if prob.loss.noise_normalised:
        nll2 = ss
    else:
        nll2 = n * np.log(np.maximum(ss / n, 1e-300))
    aic = nll2 + 2.0 * p
    bic = nll2 + p * np.log(n)
    codes = np.asarray(out["result"]).reshape(b)
    steps = np.asarray(out["steps"]).reshape(b)
    steps_start = np.asarray(out["steps_start"]).reshape(b)
    lobe = np.asarray(out["lobe_samples"]).reshape(b)
    finite = np.asarray(out["finite"]).reshape(b)
    n_grazing, base_params, zero_se = (facts[k] for k in ("n_grazing", "base_params",
                                                          "zero_se"))
    residuals = np.where(masks, r, np.nan)
    n_orig = [prob.n_orig] * b if n_orig is None else list(n_orig)
    at_lo, at_hi = (np.asarray(out[k]).reshape(b, p) for k in ("at_lo", "at_hi"))
    names = [s.name for s in cfg.slots]
    warnings_all = _warnings(prob, _diagnose(prob, x, ident, se, lobe, n_grazing, at_lo,
                                             at_hi), out, cost, corr, residuals, f, ys, cos_i,
                             wi, wo, facts.get("residual_angles"), facts.get("residual_bins"))
    # Per-item scalars as Python lists, read once: numpy scalar indexing inside the loop is
    # slow (benchmarks/README.md, "Fit engine measurements")
    x_l, se_l, cost_l, ss_l, n_l, aic_l, bic_l, dof_l = (
        a.tolist() for a in (x, se, cost, ss, n, aic, bic, dof))
    chi2_l = None if chi2 is None else chi2.tolist()
    steps_l, start_l, codes_l = steps.tolist(), steps_start.tolist(), codes.tolist()
    ok_l = (finite & (codes == 0)).tolist()
    scalar_slots = [(s.name, s.start) for s in cfg.slots if not s.channelled]
    array_slots = [(s.name, slice(s.start, s.start + s.size)) for s in cfg.slots
                   if s.channelled]
    converged_msg = f"steps (parameter changes below rtol={cfg.rtol:g})"
    results = []
    for i in range(b):
        params = dict(base_params)
        stderr = dict(zero_se)
        for name, k in scalar_slots:
            params[name] = x_l[i][k]
            stderr[name] = se_l[i][k]
        for name, seg in array_slots:
            params[name] = x[i, seg].copy()
            stderr[name] = se[i, seg].copy()
        converged = ok_l[i]
        if converged:
            msg = f"converged after {steps_l[i]} {converged_msg}"
        else:
            code = codes_l[i]
            why = result_message(code) if code else "non-finite cost"
            msg = f"did not converge after {steps_l[i]} steps: {why} {FAILURE_HINTS}"
        if warnings_all[i]:
            msg += NOTE + "; ".join(warnings_all[i])
        c2 = None if chi2_l is None else chi2_l[i]
        results.append(FitResult(
            model=Deferred(functools.partial(_fitted_model, prob.base, cfg, x[i])) if names
            else prob.base,
            model_name=cfg.cls.NAME, params=params, stderr=stderr, covariance=cov[i],
            correlation=corr[i], param_labels=list(prob.labels), cost=cost_l[i],
            rmse=math.sqrt(ss_l[i] / n_l[i]), chi2=c2,
            reduced_chi2=None if c2 is None else c2 / dof_l[i],
            aic=aic_l[i], bic=bic_l[i], n_samples=n_l[i], n_params=p,
            converged=converged, message=msg, n_steps=steps_l[i], wall_time_s=wall,
            residuals=residuals[i, : n_orig[i]], loss=prob.loss.name, channels=prob.channels,
            fixed=dict(prob.fixed), n_steps_start=start_l[i], solver=cfg.solver,
            n_starts=prob.n_starts, warnings=warnings_all[i],
        ))
    return results


def _combine_channels(results: list[FitResult], channels: tuple[str, ...]) -> FitResult:
    p = sum(r.n_params for r in results)
    cov = np.zeros((p, p))
    corr = np.zeros((p, p))
    labels = []
    k = 0
    for r, ch in zip(results, channels, strict=True):
        q = r.n_params
        cov[k : k + q, k : k + q] = r.covariance
        corr[k : k + q, k : k + q] = r.correlation
        labels += [f"{lbl}[{ch}]" for lbl in r.param_labels]
        k += q
    names = list(results[0].params)
    chi = None if results[0].chi2 is None else sum(r.chi2 for r in results)
    n = sum(r.n_samples for r in results)
    conv = all(r.converged for r in results)
    # each channel's status without its warnings; the warnings, named by channel, follow
    pairs = list(zip(results, channels, strict=True))
    if conv:
        msg = "converged in every channel: " + "; ".join(f"{ch}: {r.status}" for r, ch in pairs)
    else:
        msg = "did not converge in channel(s) " + ", ".join(
            ch for r, ch in pairs if not r.converged
        ) + ": " + "; ".join(f"{ch}: {r.status}" for r, ch in pairs if not r.converged)
    warnings = [f"channel {ch}: {w}" for r, ch in pairs for w in r.warnings]
    if warnings:
        msg += NOTE + "; ".join(warnings)
    return FitResult(
        model=ChannelStack(tuple(r.model for r in results)), model_name=results[0].model_name,
        params={k: np.array([float(r.params[k]) for r in results]) for k in names},
        stderr={k: np.array([float(r.stderr[k]) for r in results]) for k in names},
        covariance=cov, correlation=corr, param_labels=labels,
        cost=sum(r.cost for r in results), rmse=math.sqrt(sum(r.rmse**2 * r.n_samples
                                                              for r in results) / n),
        chi2=chi, reduced_chi2=None if chi is None else chi / max(n - p, 1),
        aic=sum(r.aic for r in results), bic=sum(r.bic for r in results), n_samples=n,
        n_params=p, converged=conv, message=msg, n_steps=max(r.n_steps for r in results),
        wall_time_s=sum(r.wall_time_s for r in results),
        residuals=np.concatenate([r.residuals for r in results], axis=1), loss=results[0].loss,
        channels=channels,
        fixed={k: np.array([float(np.asarray(r.fixed[k])) for r in results])
               for k in results[0].fixed},
        n_steps_start=max(r.n_steps_start for r in results), solver=results[0].solver,
        n_starts=results[0].n_starts, per_channel=True, warnings=warnings,
        scale=_stack_scales([r.scale for r in results]),
        **_channel_errors(results, channels),
    )


def _channel_errors(results: list[FitResult], channels: tuple[str, ...]) -> dict:
    """``errors``/``errors_detail`` of per-channel fits: the estimator they share (or
    "mixed"), each channel's detail under its name when they differ."""
    kinds = {r.errors for r in results}
    if len(kinds) == 1 and all(r.errors_detail == results[0].errors_detail for r in results):
        return {"errors": results[0].errors, "errors_detail": dict(results[0].errors_detail)}
    return {"errors": kinds.pop() if len(kinds) == 1 else "mixed",
            "errors_detail": {"per_channel": {ch: {"errors": r.errors, **r.errors_detail}
                                              for r, ch in zip(results, channels,
                                                               strict=True)}}}


def _stack_scales(scales: list) -> ScaleFactor | None:
    """The per-channel fits' scale factors as one (None when the values are f_r)."""
    if scales[0] is None:
        return None
    return ScaleFactor(
        value=np.concatenate([s.value for s in scales]),
        stderr=np.concatenate([s.stderr for s in scales]), units=scales[0].units,
        theta_ref_deg=scales[0].theta_ref_deg,
        albedo=np.concatenate([s.albedo for s in scales]))

