"""The result of a fit (:class:`FitResult`), model comparison tables, and their JSON form."""

import dataclasses
import json
import math
from typing import Any

import numpy as np

from ._scale import ScaleFactor

JSON_FORMAT = "brdffit.FitResult/1"
NOTE = "; note: "  # between a fit's status and its warnings in ``FitResult.message``


def _to_jsonable(x: Any) -> Any:
    """numpy → lists/floats; non-finite floats → the strings "inf", "-inf", "nan"."""
    if isinstance(x, dict):
        return {str(k): _to_jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_to_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        if x.dtype.kind in "biu":
            return x.tolist()
        if x.dtype.kind == "f":  # whole arrays at once (a spectral fit's residuals: 10⁵ values)
            finite = np.isfinite(x)
            if finite.all():
                return x.tolist()
            out = x.astype(object)
            out[np.isnan(x)] = "nan"
            out[np.isposinf(x)] = "inf"
            out[np.isneginf(x)] = "-inf"
            return out.tolist()
        return _to_jsonable(x.tolist())
    if isinstance(x, (np.bool_, bool)):
        return bool(x)
    if isinstance(x, (np.integer, int)):
        return int(x)
    if isinstance(x, (np.floating, float)):
        v = float(x)
        if math.isfinite(v):
            return v
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")
    return x


def _from_jsonable(x: Any) -> Any:
    """Inverse of :func:`_to_jsonable` for numbers (lists stay lists)."""
    if isinstance(x, str) and x in ("inf", "-inf", "nan"):
        return float(x)
    if isinstance(x, list):
        return [_from_jsonable(v) for v in x]
    if isinstance(x, dict):
        return {k: _from_jsonable(v) for k, v in x.items()}
    return x


def _param_value(v: Any) -> float | np.ndarray:
    a = np.asarray(_from_jsonable(v), dtype=float)
    return float(a) if a.ndim == 0 else a


class Deferred:
    """A value built on first use: what a batch of fits stores as each result's model
    (building 10⁴ eqx modules of device arrays costs ~0.5 ms each; most are never read)."""

    __slots__ = ("build",)

    def __init__(self, build):
        self.build = build


class _DeferredField:
    """Dataclass field descriptor: holds a value and builds a :class:`Deferred` on first
    read (Python's descriptor-typed dataclass fields; no default, so the field stays
    required)."""

    def __set_name__(self, owner, name):
        self.attr = f"_{name}_value"

    def __get__(self, obj, objtype=None):
        if obj is None:
            raise AttributeError("no default")  # dataclasses: the field has no default
        v = obj.__dict__[self.attr]
        if isinstance(v, Deferred):
            v = obj.__dict__[self.attr] = v.build()
        return v

    def __set__(self, obj, value):
        obj.__dict__[self.attr] = value


@dataclasses.dataclass(eq=False)
class FitResult:
    """Everything a fit found: parameters, how well they are known, and how good the fit is.

    Attributes:
      model: the fitted BRDF module (an ``eqx.Module``; ``model(wi, wo)`` evaluates it).
      model_name: its registry name, e.g. ``"cook-torrance"``.
      params: name → float, or a numpy array (C,) for per-channel parameters (fixed ones
        included).
      stderr: same layout; 1-σ standard errors by the estimator named in ``errors`` (0 for
        fixed parameters, ``inf`` where the data cannot determine a parameter).
      covariance, correlation: (P, P) over the free flat parameters, in ``param_labels`` order.
      param_labels: P labels, ``"kd"`` or ``"kd[r]"`` per channel.
      cost: ½ Σ r² of the chosen loss; rmse: √(Σ r² / n_samples) (loss units).
      chi2, reduced_chi2: Σ((f_model − f_meas)/σ)² and chi2/(n − P) (None when σ unknown).
      aic, bic: Akaike/Bayes information criteria (Gaussian likelihood of the loss's
        residuals; see :func:`brdffit.fit`).
      n_samples: number of valid values fitted; n_params: number of free parameters.
      converged, message: whether the solver stopped on its tolerance, and why it stopped
        (for failures: what usually causes it for BRDFs), followed by the warnings (after
        "; note: ").
      n_steps: solver steps of the final solve (rejected steps included); wall_time_s.
      residuals: (N, C) numpy residual of the chosen loss, NaN where a value was not fitted.
      loss: loss name; channels: channel names; fixed: the parameters held fixed.
      n_steps_start: solver steps of the winning start on the start-finding subsample.
      solver: solver name; n_starts: number of starts run.
      warnings: sentences saying where the fit is poor: parameters at a bound or not
        determined, strongly correlated parameters, a lobe narrower than the sampling, a
        poorly constrained Fresnel term, a solve that ended above its start's cost, and
        regions of systematic residuals (empty: none of these was found).
      scale: for a measurement in arbitrary units (``fit(..., scale="free")``, the default
        when its metadata says ``unknown_scale``), the fitted overall scale s
        (:class:`brdffit.ScaleFactor`): ``model`` and ``params`` are then the BRDF in 1/sr
        normalised to the stated albedo, and the signal is s · f_r (:attr:`signal_model`);
        None when the values are f_r in 1/sr.
      errors: the estimator that produced ``stderr``, ``covariance`` and ``correlation``:
        ``"classic"`` (s² (JᵀJ)⁻¹), ``"sandwich"``, ``"cluster"``, ``"jackknife"`` or
        ``"bootstrap"`` (:func:`brdffit.fit`'s ``errors``; docs/physics.md P53–P57).
      errors_detail: how: "reason" (why the default chose it), "clusters" and "grouping",
        "correction" and "factor" (small-sample factor), "resamples", "failed" (refits
        left out) and "seed" (bootstrap); empty for classic errors chosen explicitly.
    """

    model: Any = _DeferredField()
    model_name: str
    params: dict[str, Any]
    stderr: dict[str, Any]
    covariance: np.ndarray
    correlation: np.ndarray
    param_labels: list[str]
    cost: float
    rmse: float
    chi2: float | None
    reduced_chi2: float | None
    aic: float
    bic: float
    n_samples: int
    n_params: int
    converged: bool
    message: str
    n_steps: int
    wall_time_s: float
    residuals: np.ndarray
    loss: str
    channels: tuple[str, ...]
    fixed: dict[str, Any]
    n_steps_start: int = 0
    solver: str = "lm"
    n_starts: int = 1
    per_channel: bool = False
    warnings: list[str] = dataclasses.field(default_factory=list)
    scale: ScaleFactor | None = None
    errors: str = "classic"
    errors_detail: dict[str, Any] = dataclasses.field(default_factory=dict)

    @property
    def signal_model(self) -> Any:
        """What the fit compared with the measured values: :attr:`model`, times the
        :attr:`scale` when the measurement's units are unknown."""
        if self.scale is None:
            return self.model
        from ._models import ScaledBRDF

        return ScaledBRDF(self.model, np.asarray(self.scale.value, dtype=float))

    @property
    def status(self) -> str:
        """:attr:`message` without the warnings: why the solver stopped."""
        tail = NOTE + "; ".join(self.warnings)
        if self.warnings and self.message.endswith(tail):
            return self.message[: -len(tail)]
        return self.message

    def describe_errors(self) -> str:
        """One line: which estimator gave the standard errors, and how (or why)."""
        d = self.errors_detail
        text = {
            "classic": "classic s²(JᵀJ)⁻¹ (model and noise taken as true)",
            "sandwich": "sandwich (heteroscedasticity-robust)",
            "cluster": "cluster-robust sandwich",
            "jackknife": "leave-one-cluster-out jackknife",
            "bootstrap": "cluster bootstrap",
        }.get(self.errors, self.errors)
        how = []
        if "clusters" in d:
            how.append(f"{d['clusters']} clusters by {d.get('grouping', '?')}")
        if "correction" in d:
            how.append(f"{d['correction'].split(':')[0]} correction")
        if "resamples" in d:
            how.append(f"{d['resamples']} refits" + (f", seed {d['seed']}" if "seed" in d
                                                      else "")
                       + (f", {d['failed']} failed" if d.get("failed") else ""))
        line = f"errors: {text}" + (f" ({'; '.join(how)})" if how else "")
        if "reason" in d:
            line += f"; {d['reason']}"
        return line

    # -- presentation ---------------------------------------------------------------------
    def summary(self) -> str:
        """A few human lines: status, parameters ± 1σ, goodness of fit, warnings."""
        lines = [f"{self.model_name}: {self.status}"]
        for name, v in self.params.items():
            se = self.stderr[name]
            tag = " (fixed)" if name in self.fixed else ""
            if np.ndim(v):
                pairs = zip(np.ravel(v), np.ravel(se), strict=True)
                vals = ", ".join(f"{a:.6g} ± {b:.2g}" for a, b in pairs)
                lines.append(f"  {name} = [{vals}]{tag}")
            else:
                lines.append(f"  {name} = {v:.6g} ± {se:.2g}{tag}")
        chi = "" if self.reduced_chi2 is None else f", reduced χ² {self.reduced_chi2:.4g}"
        lines.append(
            f"  cost {self.cost:.6g} ({self.loss}), rmse {self.rmse:.4g}{chi}, "
            f"AIC {self.aic:.6g}, BIC {self.bic:.6g}, {self.n_samples} values, "
            f"{self.n_params} free parameters, {self.n_steps} steps, {self.wall_time_s:.3g} s"
        )
        lines.append(f"  {self.describe_errors()}")
        if self.scale is not None:
            lines.append(f"  {self.scale.describe()}")
        lines += [f"  warning: {w}" for w in self.warnings]
        return "\n".join(lines)

    def __repr__(self) -> str:
        return f"FitResult({self.summary()})"

    # -- JSON -------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """Plain-Python form (what :meth:`to_json` writes); residuals are left out."""
        d = {
            "format": JSON_FORMAT,
            "model_name": self.model_name,
            "params": self.params,
            "stderr": self.stderr,
            "param_labels": list(self.param_labels),
            "covariance": self.covariance,
            "correlation": self.correlation,
        }
        for f in ("cost", "rmse", "chi2", "reduced_chi2", "aic", "bic", "n_samples",
                  "n_params", "converged", "message", "n_steps", "n_steps_start",
                  "wall_time_s", "loss", "solver", "n_starts", "per_channel"):
            d[f] = getattr(self, f)
        d["channels"] = list(self.channels)
        d["fixed"] = self.fixed
        d["warnings"] = list(self.warnings)
        d["errors"] = self.errors
        d["errors_detail"] = dict(self.errors_detail)
        if self.scale is not None:
            d["scale"] = self.scale.to_dict()
        return _to_jsonable(d)

    def to_json(self, indent: int | None = 2) -> str:
        """JSON text of :meth:`to_dict` (strict JSON: non-finite numbers as strings)."""
        return json.dumps(self.to_dict(), indent=indent, ensure_ascii=False, allow_nan=False)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "FitResult":
        """Rebuild from :meth:`to_dict` output; the model is rebuilt with ``make_model``."""
        if d.get("format") != JSON_FORMAT:
            raise ValueError(
                f"not a brdffit fit result: expected format '{JSON_FORMAT}', "
                f"got {d.get('format')!r}"
            )
        from ._models import rebuild_model

        params = {k: _param_value(v) for k, v in d["params"].items()}
        stderr = {k: _param_value(v) for k, v in d["stderr"].items()}
        channels = tuple(d["channels"])
        per_channel = bool(d.get("per_channel", False))
        model = rebuild_model(d["model_name"], params, len(channels), per_channel)
        p = len(d["param_labels"])

        def matrix(key):
            return np.asarray(_from_jsonable(d[key]), dtype=float).reshape(p, p)

        def opt(key):
            v = _from_jsonable(d.get(key))
            return None if v is None else float(v)

        warnings = d.get("warnings", [])  # results written by older versions have none
        if not isinstance(warnings, list) or not all(isinstance(w, str) for w in warnings):
            raise ValueError("fit result JSON: 'warnings' must be a list of strings, got "
                             f"{warnings!r}")

        errors = d.get("errors", "classic")  # results written by older versions: classic
        detail = _from_jsonable(d.get("errors_detail", {}))
        if not isinstance(errors, str) or not isinstance(detail, dict):
            raise ValueError("fit result JSON: 'errors' must be a string and 'errors_detail' "
                             f"an object, got {errors!r} and {detail!r}")

        return cls(
            model=model, model_name=d["model_name"], params=params, stderr=stderr,
            covariance=matrix("covariance"), correlation=matrix("correlation"),
            param_labels=list(d["param_labels"]), cost=float(_from_jsonable(d["cost"])),
            rmse=float(_from_jsonable(d["rmse"])), chi2=opt("chi2"),
            reduced_chi2=opt("reduced_chi2"), aic=float(_from_jsonable(d["aic"])),
            bic=float(_from_jsonable(d["bic"])), n_samples=int(d["n_samples"]),
            n_params=int(d["n_params"]), converged=bool(d["converged"]),
            message=str(d["message"]), n_steps=int(d["n_steps"]),
            wall_time_s=float(d["wall_time_s"]), residuals=np.empty((0, len(channels))),
            loss=str(d["loss"]), channels=channels,
            fixed={k: _param_value(v) for k, v in d.get("fixed", {}).items()},
            n_steps_start=int(d.get("n_steps_start", 0)), solver=str(d.get("solver", "lm")),
            n_starts=int(d.get("n_starts", 1)), per_channel=per_channel,
            warnings=list(warnings),
            scale=None if d.get("scale") is None else ScaleFactor.from_dict(
                _from_jsonable(d["scale"])),
            errors=errors, errors_detail=detail,
        )

    @classmethod
    def from_json(cls, s: str) -> "FitResult":
        """Inverse of :meth:`to_json` (residuals are not stored: they come back empty)."""
        try:
            d = json.loads(s)
        except json.JSONDecodeError as e:
            raise ValueError(f"fit result JSON is malformed: {e}") from None
        if not isinstance(d, dict):
            raise ValueError("fit result JSON must be an object")
        return cls.from_dict(d)


@dataclasses.dataclass(eq=False)
class ComparisonResult:
    """Several models fitted to one measurement, ranked by a model-selection criterion.

    ``results`` is sorted best first: lowest ``criterion`` (``"aic"``, ``"bic"``, or
    ``"cv"``: the cross-validated held-out cost), non-converged fits after converged ones.
    ``held_out``: aligned with ``results``, each model's held-out cost
    (:class:`brdffit._fit.selection.HeldOutCost`: the total, per-fold numbers), or None when
    not computed (criterion ``"aic"``/``"bic"``); ``folds``: the folds used
    (:class:`brdffit._fit.selection.Folds`), or None.
    """

    results: list[FitResult]
    criterion: str = "aic"
    held_out: list[Any] | None = None
    folds: Any = None

    @property
    def best(self) -> FitResult:
        return self.results[0]

    def _held(self) -> list[Any]:
        return list(self.held_out) if self.held_out is not None else [None] * len(self.results)

    def rows(self) -> list[dict[str, Any]]:
        """One dict per model: rank, model, parameters, cost, AIC/BIC and their deltas, the
        held-out cost (None when not computed or a fold failed), its delta to the lowest
        and the standard error of that delta (paired over the held-out values), and a note
        on failed or non-converged fold fits."""
        if not self.results:
            return []
        aic0 = min(r.aic for r in self.results)
        bic0 = min(r.bic for r in self.results)
        held = self._held()
        costs = [h.cost for h in held if h is not None and h.cost is not None]
        ref = next((h for h in held if h is not None and h.cost is not None
                    and h.cost == min(costs)), None)
        rows = []
        for i, (r, h) in enumerate(zip(self.results, held, strict=True)):
            cv = None if h is None else h.cost
            rows.append({
                "rank": i + 1, "model": r.model_name, "n_params": r.n_params,
                "cost": r.cost, "rmse": r.rmse, "reduced_chi2": r.reduced_chi2,
                "aic": r.aic, "delta_aic": r.aic - aic0, "bic": r.bic,
                "delta_bic": r.bic - bic0,
                "held_out_cost": cv,
                "delta_held_out": None if cv is None or ref is None else cv - ref.cost,
                "delta_held_out_se": None if cv is None or ref is None
                else _paired_se(h.pointwise, ref.pointwise),
                "held_out_note": None if h is None else h.note(),
                "converged": r.converged,
            })
        return rows

    def table(self) -> str:
        """Markdown table, best model first (held-out columns when they were computed; the
        folds are described by ``folds.describe()``)."""
        cv = self.held_out is not None
        cols = ["rank", "model", "params", "cost", "rmse", "reduced χ²", "AIC", "ΔAIC", "BIC",
                "ΔBIC"] + (["held-out cost", "Δheld-out ± se"] if cv else []) + ["converged"]
        lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
        for row in self.rows():
            chi = "—" if row["reduced_chi2"] is None else f"{row['reduced_chi2']:.4g}"
            cells = [str(row["rank"]), row["model"], str(row["n_params"]), f"{row['cost']:.6g}",
                     f"{row['rmse']:.4g}", chi, f"{row['aic']:.2f}", f"{row['delta_aic']:.2f}",
                     f"{row['bic']:.2f}", f"{row['delta_bic']:.2f}"]
            if cv:
                cells += [_held_out_text(row), _delta_text(row)]
            cells.append("yes" if row["converged"] else "no")
            lines.append("| " + " | ".join(cells) + " |")
        return "\n".join(lines)

    def __str__(self) -> str:
        return self.table()

    def to_dict(self) -> dict[str, Any]:
        d = {
            "criterion": self.criterion,
            "best": self.best.model_name if self.results else None,
            "table": self.rows(),
            "results": [r.to_dict() for r in self.results],
            "folds": None if self.folds is None else self.folds.to_dict(),
        }
        if self.held_out is not None:
            d["held_out"] = [None if h is None else h.to_dict() for h in self.held_out]
        return _to_jsonable(d)


def _paired_se(a: np.ndarray, b: np.ndarray) -> float:
    """Standard error of Σ(a − b) over the values both predicted: √(n · var(a − b))
    (pointwise differences, as for leave-one-out differences in Vehtari, Gelman & Gabry
    2017, Stat. Comput. 27, 1413)."""
    both = np.isfinite(a) & np.isfinite(b)
    d = (a - b)[both]
    return float(math.sqrt(d.size * np.var(d, ddof=1))) if d.size > 1 else 0.0


def _held_out_text(row: dict[str, Any]) -> str:
    v = "—" if row["held_out_cost"] is None else f"{row['held_out_cost']:.6g}"
    return v + (f" ({row['held_out_note']})" if row["held_out_note"] else "")


def _delta_text(row: dict[str, Any]) -> str:
    if row["delta_held_out"] is None:
        return "—"
    return f"{row['delta_held_out']:.4g} ± {row['delta_held_out_se']:.2g}"
