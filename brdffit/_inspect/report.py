"""The inspection report: findings with their advice, as a table, JSON and figures.

:func:`inspect` measures the data alone, before any fit: reciprocity (:mod:`.reciprocity`),
noise floor and quantisation (:mod:`.noise`), outliers (:mod:`.outliers`), coverage and
the sampling near the mirror direction (:mod:`.coverage`). Each finding carries what to do
about it; the fit (``exclude_grazing``, ``mask_outliers``, the ``offset`` term, the robust
losses) acts on them, and the fit's warnings cite them.
"""

import dataclasses
import json
from typing import Any

import numpy as np

from .._measurement import Measurement
from .coverage import coverage_stats
from .local import local_log_residuals
from .noise import FEW_QUANTA, noise_stats
from .outliers import outlier_table
from .reciprocity import reciprocity_stats

MAX_LISTED = 12  # outliers listed in the table (all of them are in the JSON)


@dataclasses.dataclass(frozen=True, kw_only=True)
class Finding:
    """One defect of the data: its kind, a one-line statement, what to do about it, and
    the numbers behind it."""

    kind: str  # "reciprocity", "outliers", "edge", "quantisation", "undersampled-spike"
    message: str
    advice: str
    data: dict[str, Any] = dataclasses.field(default_factory=dict)


@dataclasses.dataclass(frozen=True, kw_only=True)
class InspectionReport:
    """What :func:`inspect` found (see the module docstring); ``findings`` empty: nothing
    to report. ``outlier_mask`` is the (N, C) bool mask of the outliers (edge included)."""

    source: str
    n_samples: int
    channels: tuple[str, ...]
    findings: tuple[Finding, ...]
    reciprocity: dict
    noise: list
    outliers: list
    coverage: dict
    outlier_mask: np.ndarray = dataclasses.field(repr=False)

    def kinds(self) -> set[str]:
        """The kinds of the findings."""
        return {f.kind for f in self.findings}

    def finding(self, kind: str) -> Finding | None:
        """The finding of ``kind``, or None."""
        return next((f for f in self.findings if f.kind == kind), None)

    @property
    def grazing_limit(self) -> float | None:
        """θi (degrees) from which the data break reciprocity, or None."""
        d = self.reciprocity.get("diagnosis")
        return None if d is None else float(d["theta_from"])

    def to_dict(self) -> dict:
        """JSON-ready dict (every number; the outlier mask as the listed entries; a
        non-finite number as None)."""
        return _finite({
            "source": self.source, "n_samples": self.n_samples, "channels": list(self.channels),
            "findings": [dataclasses.asdict(f) for f in self.findings],
            "reciprocity": self.reciprocity, "noise": self.noise, "outliers": self.outliers,
            "coverage": self.coverage,
        })

    def to_json(self, indent: int = 1) -> str:
        return json.dumps(self.to_dict(), indent=indent, default=_json_default)

    def table(self) -> str:
        """A plain-text report: one block per finding, then the statistics."""
        out = [f"inspect {self.source}: {self.n_samples} samples × {len(self.channels)} "
               f"channels"]
        if not self.findings:
            out.append("no findings: the data pass every check")
        for k, f in enumerate(self.findings, 1):
            out.append(f"{k}. [{f.kind}] {f.message}")
            out.append(f"   → {f.advice}")
        rec = self.reciprocity
        out.append(f"reciprocity: {rec['n_pairs']} pairs with their swaps "
                   f"({rec['n_matched']} matched within tolerance, the rest interpolated)")
        out.append("  θi   pairs  median ratio  [p16, p84]   sign z  broken")
        for r in rec["pooled"]:
            out.append(f"  {r['theta']:3.0f}° {r['n_pairs']:6d}  {r['median_ratio']:12.3f}  "
                       f"[{r['p16']:.2f}, {r['p84']:.2f}]  {r['z_sign']:6.1f}  "
                       f"{'yes' if r['broken'] else ''}")
        out.append(f"noise and quantisation (quantum q; low: ≤ {FEW_QUANTA} q):")
        out.append("  channel     quantum    zeros   low    5% floor")
        for r in self.noise:
            q = "—" if r["quantum"] is None else f"{r['quantum']:.3g}"
            fl = "—" if r["floor"] is None else f"{r['floor']:.3g}"
            out.append(f"  {r['channel']:10s} {q:>9s}  {100 * r['zeros']:5.1f}%  "
                       f"{100 * r['low']:5.1f}%  {fl:>9s}{'  quantised' if r['quantised'] else ''}")
        cov = self.coverage
        out.append(f"coverage: {100 * cov['occupied']:.0f}% of the (θh, θd) squares of "
                   f"{cov['bin_deg']:g}°; θh up to {cov['theta_h_max'] or 0:.0f}°")
        for r in cov["mirror"]:
            pr = "—" if r["peak_ratio"] is None else f"{r['peak_ratio']:.3g}"
            out.append(f"  θi {r['theta_i']:3.0f}°: closest to the mirror {r['closest_deg']:.2f}°,"
                       f" next ring {r['spacing_deg']:.2f}°, peak/next {pr}"
                       f"{'  unresolved' if r['unresolved'] else ''}")
        if self.outliers:
            out.append(f"outliers ({len(self.outliers)}; the first {MAX_LISTED} by |z|):")
            for r in self.outliers[:MAX_LISTED]:
                copies = f" ({r['copies']} copies)" if r["copies"] > 1 else ""
                out.append(f"  {r['where']}: {r['value']:.4g} where the neighbours predict "
                           f"{r['expected']:.4g} (×{r['factor']:.2f}, z {r['z']:.0f})"
                           f"{' [edge]' if r['edge'] else ''}{copies}")
        return "\n".join(out)


def _finite(x):
    """``x`` with numpy scalars as Python numbers and NaN/∞ as None (strict JSON)."""
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return float(x) if np.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def _json_default(x):
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")


def _fmt_factor(f: float) -> str:
    return f"×{1 / f:.2f} darker" if f < 1 else f"×{f:.2f} brighter"


def _findings(rec, noise, outliers, cov) -> list[Finding]:
    found = []
    d = rec.get("diagnosis")
    if d is not None:
        t = d["theta_from"]
        size = 1 / d["factor"] if d["darker"] else d["factor"]
        offset = (f"; offset ≈ {d['offset_diff']:.3g} ± {d['offset_diff_se']:.2g} 1/sr "
                  f"(f_grazing − f_partner)" if d["kind"] == "offset-like" else "")
        found.append(Finding(
            kind="reciprocity",
            message=(f"the data break reciprocity at θi ≥ {t:.0f}° by ×{size:.2f} "
                     f"({'darker' if d['darker'] else 'brighter'} than the swapped pair); "
                     f"{d['kind']} (rank correlation of the ratio with the level "
                     f"{d['spearman_level']:+.2f}){offset}"),
            advice=(f"fit without these rows (--exclude-grazing {t - 5:.0f}, "
                    f"exclude_grazing={t - 5:.0f})"
                    + ("; a brighter, offset-like break is what stray light does: --offset "
                       "fits it (b/cos θi)" if d["kind"] == "offset-like" and not d["darker"]
                       else "")),
            data={"theta_from": t, "factor": d["factor"], "kind": d["kind"]}))
    isolated = [r for r in outliers if not r["edge"]]
    edge = [r for r in outliers if r["edge"]]
    if isolated:
        shown = "; ".join(f"{r['where']} = {r['value']:.3g} (×{r['factor']:.2f})"
                          for r in isolated[:4])
        bright = sum(r["factor"] > 1 for r in isolated)
        found.append(Finding(
            kind="outliers",
            message=f"{len(isolated)} value(s) inconsistent with their neighbours "
                    f"({len(isolated) - bright} darker, {bright} brighter): {shown}"
                    + (" …" if len(isolated) > 4 else ""),
            advice="mask them (--mask-outliers, mask_outliers=True) or fit a robust loss "
                   "(--loss huber or cauchy); brighter ones may be a real glint: look first",
            data={"n": len(isolated), "entries": isolated[:20]}))
    if edge:
        found.append(Finding(
            kind="edge",
            message=f"{len(edge)} value(s) at θ ≥ 80° depart from their neighbours (the "
                    "instrument's edge), e.g. " + "; ".join(r["where"] for r in edge[:2]),
            advice="exclude the grazing band (--exclude-grazing 80) or mask them "
                   "(--mask-outliers)",
            data={"n": len(edge)}))
    quant = [r for r in noise if r["quantised"]]
    if quant:
        worst = sorted(quant, key=lambda r: -r["low"])[:3]
        shown = ", ".join(f"{r['channel']}: {100 * r['zeros']:.0f}% zeros, "
                          f"{100 * r['low']:.0f}% ≤ {FEW_QUANTA} quanta" for r in worst)
        q = float(np.median([r["quantum"] for r in quant]))
        found.append(Finding(
            kind="quantisation",
            message=f"{len(quant)} channel(s) quantised at q ≈ {q:.2g} with many values near "
                    f"zero ({shown})",
            advice=f"values below ~{FEW_QUANTA * q:.1g} carry ≥ 10 % error: use --loss "
                   "log-floor (or huber), or drop the worst channels",
            data={"channels": [r["channel"] for r in quant], "quantum": q}))
    if cov["unresolved_rows"]:
        x = cov["mirror_spacing_deg"]
        found.append(Finding(
            kind="undersampled-spike",
            message=("the specular peak is not resolved at θi = "
                     + ", ".join(f"{t:.0f}°" for t in cov["unresolved_rows"])
                     + f": the value nearest the mirror exceeds the next ring of samples "
                     f"by more than ×10; the sampling near the mirror is {x:.2g}°"),
            advice=f"do not trust a fitted lobe narrower than ≈ {x:.2g}° (its height and "
                   "width are not determined by the data); fix the lobe width or measure "
                   "finer near the mirror",
            data={"rows": cov["unresolved_rows"], "spacing_deg": x}))
    return found


def inspect(measurement: Measurement) -> InspectionReport:
    """A quality report of ``measurement`` alone, before any fit (module docstring): the
    reciprocity of the data, noise floor and quantisation, outliers by file line, coverage
    and the sampling near the mirror direction, each finding with what to do about it."""
    if not isinstance(measurement, Measurement):
        raise ValueError(f"inspect needs a Measurement, got {type(measurement).__name__}")
    m = measurement
    mask = np.asarray(m.mask, bool) & np.isfinite(m.values)
    rec = reciprocity_stats(m.wi, m.wo, m.values, mask, m.channels)
    noise = noise_stats(m.values, mask, m.channels)
    e, s = local_log_residuals(m.wi, m.wo, m.values, mask)
    low = np.zeros(mask.shape, bool)
    for c, r in enumerate(noise):
        if r["quantised"]:
            low[:, c] = m.values[:, c] <= FEW_QUANTA * r["quantum"] * (1 + 1e-9)
    out = outlier_table(m, e, s, low)
    th, td, _ = m.half_diff()
    cov = coverage_stats(m.wi, m.wo, m.values, mask, th, td)
    return InspectionReport(
        source=str(m.metadata.get("source", "measurement")), n_samples=m.n_samples,
        channels=m.channels, findings=tuple(_findings(rec, noise, out["entries"], cov)),
        reciprocity=rec, noise=noise, outliers=out["entries"], coverage=cov,
        outlier_mask=out["mask"])
