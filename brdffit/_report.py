"""A fit report: a folder of figures, renders, slices, the result JSON and an index.html.

Layout of ``out_dir`` (everything relative, so the folder can be moved or zipped)::

    index.html                     the page that shows all of it
    result.json                    the fit (same keys as ``brdffit fit -o``) + ΔE summary
    figures/*.png                  in-plane slices, residuals, residual image, histogram/QQ,
                                   correlation matrix, sphere renders, θh×θd slices
    renders/{measured,fitted,difference}_{point,environment}.{exr,png}
                                   linear EXR and tone-mapped sRGB PNG; the difference EXR
                                   also holds the per-pixel CIEDE2000 ΔE as channel "dE"
    slices/{measured,fitted,difference}_theta_h_theta_d.exr
                                   f_r (1/sr) over θh (rows) × θd (columns), φd = 90°
    viewer/{data.js,viewer.js,viewer.css}
                                   the interactive viewer index.html embeds (brdffit._viewer)

The folder is built beside ``out_dir`` and renamed into place when complete, so a failed
report never leaves a half-written folder, and an existing one is only replaced with
``force=True``.
"""

import dataclasses
import html
import json
import os
import pathlib
import shutil
import tempfile
from collections.abc import Sequence
from typing import Any

import numpy as np

from ._atomic import DIR_MODE, created_mode, write_text_atomic  # the CLI imports it from here
from ._measurement import Measurement
from ._render import percent_text

REPORT_RESOLUTION = 96  # sphere render size (pixels) in reports
SLICE_SIZE = 90  # θh × θd slice size (1° cells)
SLICE_PHI_D_DEG = 90.0
LIGHTINGS = ("point", "environment")
FIGURE_DPI = 96


def result_json_dict(result, **extra) -> dict[str, Any]:
    """The JSON form of a fit that the CLI writes (``fit -o``) and reports store.

    ``FitResult.to_dict()`` plus ``model`` (the registry name) and ``brdffit_version``;
    ``reduced_chi2`` is null when σ is unknown. ``extra`` keys are added as they are.
    """
    from ._result import _to_jsonable
    from ._version import __version__

    d = result.to_dict()
    out = {"model": result.model_name}
    out.update(d)
    out["brdffit_version"] = __version__
    out.update(_to_jsonable(extra))
    return out


@dataclasses.dataclass
class Report:
    """What :func:`write_report` wrote."""

    out_dir: pathlib.Path
    index: pathlib.Path
    files: list[pathlib.Path]
    delta_e: dict[str, dict[str, float]]  # lighting → ΔE summary (mean, median, p95, max, …)


def write_report(
    measurement: Measurement,
    result,
    out_dir,
    force: bool = False,
    *,
    comparison=None,
    resolution: int = REPORT_RESOLUTION,
    exports: Sequence[str] = (),
) -> Report:
    """Write a report folder on ``result`` (a FitResult) fitted to ``measurement``.

    ``result`` may also be a ComparisonResult: its best fit is reported and its ranking
    table shown (or pass ``comparison=`` beside a FitResult). The report carries the
    measurement's inspection (:func:`brdffit.inspect`: its findings and advice, and
    ``inspection.json``) and, for each renderer in ``exports`` (``"mitsuba"``, ``"pbrt"``,
    ``"gltf"``, ``"materialx"``), the exported material under ``exports/`` with its fidelity.
    Returns a :class:`Report`. Raises ``FileExistsError`` when ``out_dir`` exists and
    ``force`` is False.
    """
    if exports:
        from ._export import target_module

        for t in exports:
            target_module(t)  # an unknown target fails before any work
    if hasattr(result, "results") and hasattr(result, "best"):
        comparison, result = result, result.best
    out = pathlib.Path(out_dir)
    if out.exists() and not force:
        raise FileExistsError(f"{out}: exists (use --force / force=True to replace it)")
    if out.exists() and not out.is_dir():
        raise FileExistsError(f"{out}: exists and is not a folder")
    parent = out.resolve().parent
    if not parent.exists():
        raise FileNotFoundError(f"{out}: folder {parent} does not exist")
    tmp = pathlib.Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".tmp", dir=parent))
    try:
        delta_e = _build(measurement, result, comparison, tmp, resolution, tuple(exports))
        files = sorted(p.relative_to(tmp) for p in tmp.rglob("*") if p.is_file())
        os.chmod(tmp, created_mode(DIR_MODE))  # mkdtemp makes 0o700; mkdir() would not
        if out.exists():
            trash = pathlib.Path(tempfile.mkdtemp(prefix=f".{out.name}.old.", dir=parent))
            os.replace(out, trash / out.name)
            os.replace(tmp, out)
            shutil.rmtree(trash, ignore_errors=True)
        else:
            os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return Report(out, out / "index.html", [out / f for f in files], delta_e)


def _build(measurement, result, comparison, root: pathlib.Path, resolution: int,
           exports: tuple[str, ...] = ()):
    from . import _plot, _render

    for sub in ("figures", "renders", "slices"):
        (root / sub).mkdir()
    meas = measurement
    if tuple(result.channels) and tuple(result.channels) != tuple(meas.channels):
        try:
            meas = meas.select_channels(list(result.channels))
        except ValueError:
            pass
    model = result.model

    def save(fig, name):
        fig.savefig(root / "figures" / name, dpi=FIGURE_DPI)

    save(_plot.plot_in_plane(meas, result), "in_plane.png")
    save(_plot.plot_residuals(meas, result), "residuals.png")
    save(_plot.plot_residual_image(meas, result), "residual_image.png")
    save(_plot.plot_residual_histogram(meas, result), "residual_histogram.png")
    if np.size(result.correlation):
        save(_plot.plot_correlation(result), "correlation.png")

    # renders and slices are of f_r: a signal of unknown scale is divided by the fitted s
    measured_brdf = _render.MeasuredBRDF(meas if result.scale is None
                                         else result.scale.brdf_of(meas))
    renders, delta_e, de_maps = {}, {}, {}
    for lighting in LIGHTINGS:
        fitted = _render.render_sphere(model, lighting, resolution, channels=meas.channels)
        measured = _render.render_sphere(measured_brdf, lighting, resolution)
        diff = _render.render_difference(fitted, measured)
        de = _render.delta_e_2000(measured, fitted)
        delta_e[lighting] = de.to_dict()
        de_maps[f"ΔE00, {lighting}"] = de
        for kind, r in (("measured", measured), ("fitted", fitted), ("difference", diff)):
            renders[f"{kind}, {lighting}"] = r
            _render.write_png(root / "renders" / f"{kind}_{lighting}.png", r)
            if kind == "difference":
                _render.write_exr(root / "renders" / f"{kind}_{lighting}.exr", r,
                                  extra={"dE": np.nan_to_num(de.image, nan=0.0)})
            else:
                _render.write_exr(root / "renders" / f"{kind}_{lighting}.exr", r)
    save(_plot.plot_sphere(renders, delta_e=de_maps), "spheres.png")

    f_meas, ang, _ = _render.half_diff_slice(measured_brdf, SLICE_PHI_D_DEG, SLICE_SIZE)
    f_fit, _, _ = _render.half_diff_slice(model, SLICE_PHI_D_DEG, SLICE_SIZE)
    if f_fit.shape[-1] != f_meas.shape[-1]:
        f_fit = np.broadcast_to(f_fit, f_meas.shape)
    for kind, f in (("measured", f_meas), ("fitted", f_fit), ("difference", f_fit - f_meas)):
        chans = {c: np.nan_to_num(f[..., i], nan=0.0) for i, c in enumerate(meas.channels)}
        chans["A"] = np.all(np.isfinite(f), axis=-1).astype(float)
        _render.write_exr_channels(root / "slices" / f"{kind}_theta_h_theta_d.exr", chans)
    save(_slice_figure(f_meas, f_fit, meas.channels), "slices.png")

    summary = result_json_dict(
        result, delta_e=delta_e,
        comparison=None if comparison is None else comparison.rows(),
        measurement={"n_samples": measurement.n_samples, "channels": list(measurement.channels),
                     "source": str(measurement.metadata.get("source", ""))},
    )
    (root / "result.json").write_text(
        json.dumps(summary, indent=2, ensure_ascii=False, allow_nan=False), encoding="utf-8"
    )
    from ._report_extra import exports_html, inspection_html, write_exports, write_inspection
    from ._viewer import embed, write_viewer  # the interactive viewer (viewer/ folder)

    extra = inspection_html(write_inspection(measurement, root))
    extra += exports_html(write_exports(result, exports, root))
    viewer = write_viewer(meas, result, comparison, root, param_rows)
    page = _html(measurement, result, comparison, delta_e, root)
    page = page.replace("<h2>Fit quality</h2>", extra + "<h2>Fit quality</h2>", 1)
    (root / "index.html").write_text(embed(page, viewer), encoding="utf-8")
    return delta_e


def _slice_figure(f_meas, f_fit, channels):
    """log10 f_r over θh × θd for the measured (interpolated) data and the fit."""
    from ._plot import _figure

    j = 0 if len(channels) <= 3 else len(channels) // 2
    fig = _figure(10.0, 4.2)
    axes = fig.subplots(1, 2, sharey=True)
    with np.errstate(divide="ignore", invalid="ignore"):
        logs = [np.log10(np.where(f[..., j] > 0, f[..., j], np.nan)) for f in (f_meas, f_fit)]
    finite = np.concatenate([v[np.isfinite(v)] for v in logs]) if logs else np.array([])
    lo, hi = (np.percentile(finite, [1, 99.5]) if finite.size else (-3.0, 1.0))
    for ax, v, t in zip(axes, logs, ("measured (interpolated)", "fitted"), strict=True):
        im = ax.imshow(v.T, origin="lower", extent=(0, 90, 0, 90), vmin=lo, vmax=hi,
                       cmap="viridis", aspect="auto", interpolation="nearest")
        ax.set_title(f"{t}, φd = {SLICE_PHI_D_DEG:g}°, channel {channels[j]}", fontsize="small")
        ax.set_xlabel("θh (°)")
    axes[0].set_ylabel("θd (°)")
    fig.colorbar(im, ax=list(axes), label="log10 f_r (f_r in 1/sr)")
    return fig


def _fmt(v) -> str:
    if v is None:
        return "—"
    if np.ndim(v):
        return ", ".join(_fmt(x) for x in np.ravel(v))
    v = float(v)
    return f"{v:.6g}"


def param_rows(result) -> list[tuple[str, str, str, str, bool]]:
    """(name, value, ± stderr, unit, fixed) for the fit table."""
    from ._models import MODELS

    cls = MODELS.get(result.model_name)
    units = {p.name: p.unit for p in cls.PARAMS} if cls is not None else {}
    rows = []
    for name, v in result.params.items():
        rows.append((name, _fmt(v), _fmt(result.stderr.get(name)), units.get(name, ""),
                     name in (result.fixed or {})))
    return rows


def _table(head, rows) -> str:
    th = "".join(f"<th>{html.escape(str(h))}</th>" for h in head)
    body = "".join(
        "<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in r) + "</tr>" for r in rows
    )
    return f"<table><thead><tr>{th}</tr></thead><tbody>{body}</tbody></table>"


_CSS = """body{font-family:system-ui,sans-serif;max-width:1200px;margin:2em auto;padding:0 1em;
color:#222}table{border-collapse:collapse;margin:.5em 0 1.5em}td,th{border:1px solid #ccc;
padding:.25em .6em;text-align:right}th{background:#f3f3f3}td:first-child{text-align:left}
img{max-width:100%;border:1px solid #eee;margin:.3em 0}.grid{display:flex;flex-wrap:wrap;gap:1em}
.grid figure{margin:0}.bad{color:#b00;font-weight:bold}.ok{color:#070;font-weight:bold}"""


def fmt_held(v) -> str:
    """A held-out cost for the report's table ("—" when a fold failed)."""
    return "—" if v is None else f"{float(v):.6g}"


def _html(measurement, result, comparison, delta_e, root: pathlib.Path) -> str:
    from ._version import __version__

    e = html.escape
    src = measurement.metadata.get("source", "")
    # the status without the warnings, which follow as a list of their own
    why = e(getattr(result, "status", result.message))
    status = (f'<span class="ok">converged</span> — {why}' if result.converged
              else f'<span class="bad">did not converge</span> — {why}')
    warnings = list(getattr(result, "warnings", []))
    chi = "—" if result.reduced_chi2 is None else f"{result.reduced_chi2:.4g}"
    quality = _table(
        ("cost", "rmse", "reduced χ²", "AIC", "BIC", "values fitted", "free parameters",
         "steps", "time (s)"),
        [(f"{result.cost:.6g}", f"{result.rmse:.4g}", chi, f"{result.aic:.2f}",
          f"{result.bic:.2f}", result.n_samples, result.n_params, result.n_steps,
          f"{result.wall_time_s:.3g}")],
    )
    params = _table(("parameter", "value",
                     f"± stderr (1σ, {getattr(result, 'errors', 'classic')})", "unit", "fixed"),
                    [(n, v, s, u, "yes" if f else "") for n, v, s, u, f in param_rows(result)])
    parts = [
        "<!doctype html><html><head><meta charset='utf-8'>",
        f"<title>brdffit report: {e(result.model_name)}</title><style>{_CSS}</style></head><body>",
        f"<h1>Fit report: {e(result.model_name)}</h1>",
        f"<p>Measurement {e(str(src)) or '(in memory)'}: {measurement.n_samples} samples × "
        f"{measurement.n_channels} channels ({e(', '.join(measurement.channels[:8]))}"
        f"{'…' if measurement.n_channels > 8 else ''}), "
        f"{'with' if measurement.sigma is not None else 'without'} σ. "
        f"Loss <code>{e(result.loss)}</code>. brdffit {e(__version__)}.</p>",
        f"<p>Status: {status}</p>",
    ]
    if warnings:
        parts += [f"<h2 class='bad'>Warnings ({len(warnings)})</h2><ul class='warnings'>"
                  + "".join(f"<li>{e(w)}</li>" for w in warnings) + "</ul>"]
    parts += ["<h2>Parameters</h2>", params]
    if hasattr(result, "describe_errors"):
        parts += [f"<p class='errors'>Standard errors — {e(result.describe_errors())}.</p>"]
    if getattr(result, "scale", None) is not None:
        parts += [f"<p class='scale'>The values are a signal of unknown scale: "
                  f"{e(result.scale.describe())}.</p>"]
    parts += ["<h2>Fit quality</h2>", quality]
    if comparison is not None:
        criterion = getattr(comparison, "criterion", "aic")
        held = criterion == "cv"
        rows = [(r["rank"], r["model"], r["n_params"], f"{r['cost']:.6g}", f"{r['aic']:.2f}",
                 f"{r['delta_aic']:.2f}", f"{r['bic']:.2f}", f"{r['delta_bic']:.2f}",
                 *((fmt_held(r.get("held_out_cost")),) if held else ()),
                 "yes" if r["converged"] else "no") for r in comparison.rows()]
        title = {"aic": "AIC", "bic": "BIC", "cv": "cross-validated held-out cost"}
        parts += [f"<h2>Model comparison (ranked by {title.get(criterion, criterion)})</h2>",
                  _table(("rank", "model", "params", "cost", "AIC", "ΔAIC", "BIC", "ΔBIC",
                          *(("held-out cost",) if held else ()), "converged"), rows)]
    de_rows = [(k, f"{v['mean']:.3g}", f"{v['median']:.3g}", f"{v['p95']:.3g}",
                f"{v['max']:.3g}", v["n_pixels"], percent_text(v['coverage']))
               for k, v in delta_e.items()]
    parts += [
        "<h2>Colour difference, measured vs fitted renders (CIEDE2000 ΔE00)</h2>",
        _table(("lighting", "mean", "median", "95th pct", "max", "lit pixels",
                "sphere covered by data"), de_rows),
        "<p>ΔE ≈ 1 is a just-noticeable difference. Measured renders interpolate the samples "
        "in (θh, θd, φd); pixels without nearby data are shown as a grey checkerboard and "
        "left out of ΔE.</p>",
        "<h2>Sphere renders</h2>",
        "<p>Orthographic view, reflectance equation L<sub>r</sub> = ∫ L<sub>i</sub> f<sub>r</sub> "
        "cos θ<sub>i</sub> dω<sub>i</sub>, point light and a "
        "sky/ground environment. Linear EXR beside each PNG.</p><div class='grid'>",
    ]
    for lighting in LIGHTINGS:
        for kind in ("measured", "fitted", "difference"):
            stem = f"renders/{kind}_{lighting}"
            parts.append(
                f"<figure><img src='{stem}.png' width='192'><figcaption>{kind}, {lighting} "
                f"(<a href='{stem}.exr'>EXR</a>)</figcaption></figure>"
            )
    parts.append("</div><img src='figures/spheres.png'>")
    figures = [("in_plane.png", "In-plane (specular-plane) slices"),
               ("residuals.png", "Residuals vs θh and θd"),
               ("residual_image.png", "Residual image over (θh, θd)"),
               ("residual_histogram.png", "Normalised residuals: histogram and QQ plot"),
               ("correlation.png", "Parameter correlation"),
               ("slices.png", "θh × θd slices")]
    for name, title in figures:
        if (root / "figures" / name).exists():
            parts.append(f"<h2>{e(title)}</h2><img src='figures/{name}'>")
    parts.append("<p>θh × θd slices (φd = 90°) as EXR: " + ", ".join(
        f"<a href='slices/{k}_theta_h_theta_d.exr'>{k}</a>"
        for k in ("measured", "fitted", "difference")) + "</p>")
    parts.append("<p><a href='result.json'>result.json</a></p></body></html>")
    return "\n".join(parts)


# -- the end-to-end demo ----------------------------------------------------------------------
DEMO_PRESET = "red-plastic"
DEMO_MODELS = ("phong", "torrance-sparrow", "cook-torrance")


@dataclasses.dataclass
class Demo:
    """What :func:`run_demo` produced."""

    out_dir: pathlib.Path
    measurement_path: pathlib.Path
    comparison: Any
    report: Report


def run_demo(
    out_dir, force: bool = False, seed: int = 0, log=None, *, models=DEMO_MODELS
) -> Demo:
    """Simulate → fit model families (three by default) → compare → report, into ``out_dir``.

    The measurement: preset ``red-plastic`` (Cook–Torrance truth, RGB) on the default
    hemispherical plan with the default (noisy, realistic) gonioreflectometer. Writes
    ``measurement.csv``, ``comparison.json`` and the report folder ``report/``.
    ``log(text)`` is called with one line per stage. ``models``: the registry names to
    compare (default: Phong, Torrance–Sparrow and Cook–Torrance).
    """
    from ._fit import compare
    from ._io import write_measurement
    from ._simulate import Gonioreflectometer, budget_of, hemispherical, simulate
    from ._version import __version__

    say = log or (lambda s: None)
    out = pathlib.Path(out_dir)
    if out.exists() and not force:
        raise FileExistsError(f"{out}: exists (use --force / force=True to overwrite)")
    out.mkdir(parents=True, exist_ok=True)
    say(f"simulating preset {DEMO_PRESET} on a hemispherical plan (seed {seed})")
    m = simulate(DEMO_PRESET, hemispherical(), Gonioreflectometer(channels="rgb"), seed=seed)
    budget = budget_of(m)
    say(f"  {m.n_samples} samples × {m.n_channels} channels; {budget.shots:,} shots, "
        f"session {budget.session_time_s / 3600:.1f} h")
    path = write_measurement(out / "measurement.csv", m, overwrite=True)
    say(f"fitting {', '.join(models)}")
    comparison = compare(m, list(models))
    data = comparison.to_dict()
    data["brdffit_version"] = __version__
    write_text_atomic(out / "comparison.json",
                      json.dumps(data, indent=2, ensure_ascii=False, allow_nan=False) + "\n",
                      force=True)
    say(f"best model: {comparison.best.model_name}; writing the report")
    report = write_report(m, comparison, out / "report", force=True)
    return Demo(out, path, comparison, report)
