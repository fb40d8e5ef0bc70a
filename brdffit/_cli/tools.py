"""The commands around fitting: ``models`` and ``check`` (the model registry and its physical
properties), ``convert`` (file formats), ``report`` (figures and renders of a fit) and
``demo`` (simulate → compare → report in one go)."""

import json
import os
import pathlib
from typing import Annotated

import typer
from rich.table import Table

from . import helptext
from .common import (
    EXIT_NOT_CONVERGED,
    check_output,
    checked_params,
    console,
    enable_compilation_cache,
    errors,
    escape,
    fail,
    fmt,
    model_class,
    parse_assignments,
    read,
    status,
)
from .fit import print_comparison


def models_cmd(
    names: Annotated[list[str] | None, typer.Argument(
        help="models to show (registry names or compositions such as 'lambert+ggx+ggx'); "
             "default: every registered model", show_default=False, metavar="[MODEL]...")] = None,
    terms: bool = typer.Option(False, "--terms",
                               help="list the building blocks of composed models instead"),
    as_json: bool = typer.Option(False, "--json", help="print JSON instead of tables"),
) -> None:
    """List the reflectance models with their parameters, units and ranges, and the building
    blocks (diffuse terms, lobes, their options) that compose new ones with '+'."""
    from .._models import MODELS
    from .._models.terms import TERM_KINDS

    if terms:
        rows = {k.name: {"kind": k.kind, "options": list(k.options), "summary": k.summary}
                for k in TERM_KINDS.values()}
        if as_json:
            typer.echo(json.dumps(rows, indent=2, ensure_ascii=False))
            return
        _print_terms(rows)
        return
    classes = {n: model_class(n) for n in names} if names else dict(MODELS)
    if as_json:
        typer.echo(json.dumps({
            name: {"reference": cls.REFERENCE, "reciprocal": cls.RECIPROCAL,
                   "composition": getattr(cls, "SPEC", None) or None,
                   "params": [{"name": p.name, "unit": p.unit, "range": p.range_text(),
                               "default": p.default, "per_channel": p.per_channel,
                               "description": p.description} for p in cls.PARAMS]}
            for name, cls in classes.items()
        }, indent=2, ensure_ascii=False))
        return
    for name, cls in classes.items():
        spec = getattr(cls, "SPEC", "")
        title = f"{name}{f' = {spec}' if spec and spec != name else ''} — {cls.REFERENCE}"
        table = Table(title=title, title_justify="left")
        for col in ("parameter", "unit", "range", "default", "per channel", "meaning"):
            table.add_column(col)
        for p in cls.PARAMS:
            table.add_row(
                p.name, p.unit, p.range_text(), f"{p.default:g}",
                "yes" if p.per_channel else "no", p.description,
            )
        console.print(table)
    if not names:
        console.print("Compose new models from building blocks with '+' and ':option', e.g. "
                      "--model 'fresnel-diffuse+ggx:schlick+ggx'; list them with "
                      "`brdffit models --terms`.", highlight=False)


def _print_terms(rows: dict) -> None:
    table = Table(title="building blocks of composed models (join with '+', options with ':')",
                  title_justify="left")
    for col in ("term", "kind", "options", "what it is"):
        table.add_column(col)
    for name, r in rows.items():
        table.add_row(name, r["kind"], ", ".join(r["options"]) or "—", r["summary"])
    console.print(table)


def check_cmd(
    model: str = typer.Option(..., "--model", "-m", help=helptext.MODEL, show_default=False),
    param: Annotated[list[str] | None, typer.Option(
        "--param", "-p", help="parameter NAME=VALUE (defaults otherwise)",
        metavar="NAME=VALUE")] = None,
    as_json: bool = typer.Option(False, "--json", help="print JSON instead of the table"),
) -> None:
    """Check reciprocity, energy conservation, isotropy and directional albedo of a model.

    Exit status 0 when every check passes, 1 when one fails, 2 for bad input.
    """
    cls = model_class(model)
    params = checked_params(cls, parse_assignments(param, "--param"), "--param")
    import numpy as np

    from .._models import make_model
    from .._properties import (
        albedo_curve,
        check_energy_conservation,
        check_isotropy,
        check_reciprocity,
    )

    with errors():
        m = make_model(cls.NAME, **params)
        checks = [check_reciprocity(m), check_energy_conservation(m), check_isotropy(m)]
        thetas = np.array([0.0, 30.0, 60.0, 80.0, 89.0])
        albedo = np.asarray(albedo_curve(m, thetas))
    if as_json:
        typer.echo(json.dumps({
            "model": cls.NAME, "params": {k: np.asarray(v).tolist() for k, v in m.params().items()},
            "checks": [{"name": c.name, "passed": bool(c.passed), "worst": float(c.worst),
                        "where": c.where, "tolerance": float(c.tolerance)} for c in checks],
            "albedo": {"theta_deg": thetas.tolist(), "value": albedo.tolist()},
        }, indent=2, ensure_ascii=False))
    else:
        shown = ", ".join(f"{k}={fmt(v)}" for k, v in m.params().items())
        table = Table(title=f"{cls.NAME} ({shown})", title_justify="left")
        for col in ("property", "result", "worst", "where", "tolerance"):
            table.add_column(col)
        for c in checks:
            table.add_row(c.name, "[green]pass[/]" if c.passed else "[bold red]FAIL[/]",
                          f"{c.worst:.3g}", c.where, f"{c.tolerance:g}")
        console.print(table)
        at = Table(title="directional albedo ρ(θ) = ∫ f_r cos θi dωi", title_justify="left")
        at.add_column("θ (°)", justify="right")
        at.add_column("ρ", justify="right")
        for t, a in zip(thetas, albedo, strict=True):
            at.add_row(f"{t:g}", fmt(a))
        console.print(at)
    if not all(c.passed for c in checks):
        raise typer.Exit(EXIT_NOT_CONVERGED)


def convert_cmd(
    source: str = typer.Argument(..., help="input measurement file", show_default=False),
    target: str = typer.Argument(..., help="output file", show_default=False),
    from_format: str | None = typer.Option(None, "--from", help=helptext.READ_FORMAT),
    to_format: str | None = typer.Option(None, "--to", help=helptext.WRITE_FORMAT),
    force: bool = typer.Option(False, "--force", help=helptext.FORCE),
) -> None:
    """Convert a measurement between file formats (the input is only read)."""
    if os.path.abspath(source) == os.path.abspath(target):
        fail("the output would overwrite the input; give another output file")
    out = check_output(target, force)
    m = read(source, from_format)
    from .._io import write_measurement

    with errors(), status(f"writing {out.name}", m.n_samples > 100_000):
        write_measurement(out, m, format=to_format, overwrite=force)
    console.print(f"wrote {out}: {m.n_samples} samples × {m.n_channels} channels",
                  highlight=False)


def report_cmd(
    file: str = typer.Argument(..., help="measurement file", show_default=False),
    result_json: str = typer.Argument(..., help="fit result JSON (from `brdffit fit -o`)",
                                      show_default=False),
    output: str = typer.Option(..., "--output", "-o", help="report folder to write",
                               show_default=False),
    file_format: str | None = typer.Option(None, "--format", help=helptext.READ_FORMAT),
    resolution: int = typer.Option(96, "--resolution", min=16, max=1024,
                                   help="sphere render size in pixels"),
    force: bool = typer.Option(False, "--force", help="replace an existing report folder"),
    export: str | None = typer.Option(None, "--export", show_default=False,
                                      help="also export the fit to these renderers "
                                           "(comma-separated: mitsuba, pbrt, gltf, materialx) "
                                           "into the report, with their fidelity"),
) -> None:
    """Write a report folder (figures, EXR/PNG sphere renders, θh×θd slices, the data's
    inspection, renderer exports, index.html with an interactive viewer)."""
    out = pathlib.Path(output)
    if out.exists() and not force:
        fail(f"{escape(output)} exists; use --force to replace it")
    targets = tuple(t.strip() for t in (export or "").split(",") if t.strip())
    from .export import TARGET_CHOICES

    for t in targets:
        if t not in TARGET_CHOICES:
            fail(f"unknown target '{escape(t)}' for --export (choose from "
                 f"{', '.join(TARGET_CHOICES)})")
    rp = pathlib.Path(result_json)
    if not rp.is_file():
        fail(f"no such file: {escape(result_json)}")
    measurement = read(file, file_format)
    from .._report import write_report
    from .._result import FitResult

    with errors():
        try:
            text = rp.read_text(encoding="utf-8")
        except UnicodeDecodeError:
            raise ValueError(f"{result_json}: not a text (JSON) file") from None
        try:
            result = FitResult.from_json(text)
        except (ValueError, KeyError) as e:
            raise ValueError(f"{result_json}: {e}") from None
        names = list(result.channels)
        if tuple(names) != tuple(measurement.channels):
            measurement = measurement.select_channels(names)
        with status("writing the report"):
            report = write_report(measurement, result, out, force=force, resolution=resolution,
                                  exports=targets)
    _print_report(report)


def _print_report(report) -> None:
    from .._render import percent_text

    table = Table(title="ΔE00 between measured and fitted renders", title_justify="left")
    for col in ("lighting", "mean", "median", "95th pct", "max", "sphere with data"):
        table.add_column(col, justify="left" if col == "lighting" else "right")
    for k, v in report.delta_e.items():
        table.add_row(k, f"{v['mean']:.3g}", f"{v['median']:.3g}", f"{v['p95']:.3g}",
                      f"{v['max']:.3g}", percent_text(v['coverage']))
    console.print(table)
    console.print(f"report: {report.index}", highlight=False)


def demo_cmd(
    output: str = typer.Option("demo-output", "--output", "-o", help="folder for the demo's files"),
    force: bool = typer.Option(False, "--force", help="overwrite an existing demo folder"),
) -> None:
    """Simulate a measurement, fit three model families, compare them, write a report.

    What `make demo` runs: preset red-plastic on a hemispherical plan → phong,
    torrance-sparrow and cook-torrance → AIC/BIC ranking → report folder with index.html.
    """
    out = pathlib.Path(output)
    if out.exists() and not force:
        fail(f"{escape(output)} exists; use --force to overwrite it")
    if out.exists() and not out.is_dir():
        fail(f"{escape(output)} exists and is not a folder")
    enable_compilation_cache()
    from .._report import run_demo

    with errors():
        demo = run_demo(out, force=force, log=lambda s: console.print(s, highlight=False))
    print_comparison(demo.comparison, str(demo.measurement_path))
    _print_report(demo.report)
    console.print(f"open {demo.report.index} in a browser", highlight=False)
