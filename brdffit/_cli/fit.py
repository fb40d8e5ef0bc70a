"""``brdffit fit`` (one file, or every file of a folder or glob) and ``brdffit compare``: the
commands that run the fit engine, and their printed tables.

A file gets the same fit options however it is fitted — alone, in a batch, or by compare —
from :func:`file_fit_options`, so the same file gives the same result.
"""

import pathlib
from typing import Annotated, Any

import typer
from rich.table import Table

from . import helptext
from .common import (
    EXIT_BAD_INPUT,
    EXIT_NOT_CONVERGED,
    EXIT_OK,
    check_max_theta,
    check_output,
    checked_params,
    console,
    enable_compilation_cache,
    err_console,
    errors,
    escape,
    expand_inputs,
    fail,
    fmt,
    json_text,
    model_class,
    parse_assignments,
    read,
    select,
    split_list,
    status,
    write_json,
)


def file_fit_options(measurement, options: dict[str, Any]) -> dict[str, Any]:
    """The options :func:`brdffit.fit` gets for one file: ``options`` and, for a file of at
    most ``ONE_OFF_SINGLE_STAGE_N`` samples, ``subsample`` = its size.

    A one-off fit of such a file is dominated by compiling: its starts are found on all its
    samples (one solver stage to compile), not on a subsample followed by a full-data stage.
    """
    from .._fit.defaults import ONE_OFF_SINGLE_STAGE_N

    if measurement.n_samples <= ONE_OFF_SINGLE_STAGE_N:
        return {**options, "subsample": measurement.n_samples}
    return dict(options)


def scale_options(scale: str, albedo: str | None) -> dict[str, Any]:
    """``scale``/``albedo`` of :func:`brdffit.fit` from ``--scale``/``--albedo`` (exit 2 on a
    bad value)."""
    if scale not in ("auto", "free", "known"):
        fail(f"--scale must be auto, free or known, got {scale!r}")
    out: dict[str, Any] = {"scale": scale}
    if albedo is not None:
        try:
            values = [float(v) for v in split_list(albedo)]
        except ValueError:
            fail(f"--albedo must be a number or comma-separated numbers, got {albedo!r}")
        if not values or not all(0.0 < v <= 1.0 for v in values):
            fail(f"--albedo must lie in (0, 1], got {albedo!r}")
        out["albedo"] = values[0] if len(values) == 1 else values
    return out


def error_options(kind: str | None, resamples: int | None, seed: int | None
                  ) -> dict[str, Any]:
    """``errors``/``resamples``/``seed`` of :func:`brdffit.fit` from ``--errors``,
    ``--resamples``, ``--seed`` (exit 2 on a bad value)."""
    from .._fit.defaults import ERRORS  # pure Python: no jax

    out: dict[str, Any] = {}
    if kind is not None:
        if kind.strip().lower() not in ERRORS:
            fail(f"--errors must be one of {', '.join(ERRORS)}, got {kind!r}")
        out["errors"] = kind.strip().lower()
    if (resamples is not None or seed is not None) and out.get("errors") != "bootstrap":
        fail("--resamples and --seed are for --errors bootstrap")
    if resamples is not None:
        out["resamples"] = resamples
    if seed is not None:
        out["seed"] = seed
    return out


def fit_cmd(
    files: Annotated[list[str], typer.Argument(
        help="measurement file, folder or quoted glob (batch)", show_default=False,
        metavar="FILE")],
    model: str = typer.Option("cook-torrance", "--model", "-m", help=helptext.FIT_MODEL),
    loss: str | None = typer.Option(None, "--loss", help=helptext.LOSS),
    fix: Annotated[list[str] | None, typer.Option("--fix", help=helptext.FIX,
                                                  metavar="NAME=VALUE")] = None,
    max_theta: float | None = typer.Option(None, "--max-theta", help=helptext.MAX_THETA),
    exclude_grazing: float | None = typer.Option(None, "--exclude-grazing", metavar="DEG",
                                                 help=helptext.EXCLUDE_GRAZING),
    mask_outliers: bool = typer.Option(False, "--mask-outliers", help=helptext.MASK_OUTLIERS),
    offset: bool = typer.Option(False, "--offset", help=helptext.OFFSET),
    channels: str | None = typer.Option(None, "--channels", help=helptext.CHANNELS),
    per_channel: bool = typer.Option(False, "--per-channel",
                                     help="independent fits per channel (default: shared shape)"),
    starts: int | None = typer.Option(None, "--starts", min=1,
                                      help="solver starts from the parameter grid "
                                           "(default {n_starts})"),
    max_steps: int | None = typer.Option(None, "--max-steps", min=1,
                                         help="solver step limit per solve "
                                              "(default {max_steps})"),
    scale: str = typer.Option("auto", "--scale", help=helptext.SCALE),
    albedo: str | None = typer.Option(None, "--albedo", help=helptext.ALBEDO,
                                      metavar="RHO"),
    criterion: str | None = typer.Option(None, "--criterion", help=helptext.AUTO_CRITERION),
    error_kind: str | None = typer.Option(None, "--errors", help=helptext.ERRORS),
    resamples: int | None = typer.Option(None, "--resamples", min=2, help=helptext.RESAMPLES),
    seed: int | None = typer.Option(None, "--seed", min=0, help=helptext.SEED),
    output: str | None = typer.Option(None, "--output", "-o",
                                      help="write the result JSON here (batch: a folder)"),
    as_json: bool = typer.Option(False, "--json", help="print the JSON to stdout, not the table"),
    file_format: str | None = typer.Option(None, "--format", help=helptext.READ_FORMAT),
    force: bool = typer.Option(False, "--force", help=helptext.FORCE),
    workers: int | None = typer.Option(
        None, "--workers", metavar="N",
        help="batch: fit the files in N worker processes (a local Dask cluster); 1: in this "
             "process (default)"),
    scheduler: str | None = typer.Option(
        None, "--scheduler", metavar="ADDRESS",
        help="batch: fit the files on the workers of the Dask scheduler at ADDRESS "
             "(e.g. tcp://10.0.0.5:8786); the files must be readable there at their paths"),
) -> None:
    """Fit a reflectance model to a measurement file (or to every file of a folder or glob).

    Prints the parameters with standard errors and units, the fit quality and status.
    A file of up to {one_off_n} samples finds its starts on all of them; a larger one on a
    strided subsample (at most {subsample} values), then refines on all data. `--model auto`
    fits the candidates {auto_models}, ranks them by {auto_criterion} (as `brdffit compare
    --criterion {auto_criterion}`: cross-validation by incidence angle, with or without σ),
    prints the ranking, then the best one's fit. Exit status 0 when the fit converged, 1 when
    it did not, 2 for bad input.
    """
    auto = model.strip().lower() == "auto"
    if auto and fix:
        fail("--fix cannot be used with --model auto (the candidates have different "
             "parameters)")
    if criterion is not None and not auto:
        fail("--criterion ranks the candidates of --model auto (use `brdffit compare` to rank "
             "other models)")
    if criterion is not None and criterion.strip().lower() not in ("aic", "bic", "cv"):
        fail(f"--criterion must be aic, bic or cv, got {criterion!r}")
    cls = None if auto else model_class(model)
    fixed = None if auto else checked_params(cls, parse_assignments(fix, "--fix"), "--fix")
    check_max_theta(max_theta)
    paths, batch = expand_inputs(files)
    if auto and batch:
        fail("--model auto fits one file (compare the candidates on each file with "
             "`brdffit fit FILE --model auto`)")
    options = dict(loss=loss, fixed=fixed or None, max_theta=max_theta, per_channel=per_channel,
                   starts=starts, **scale_options(scale, albedo),
                   **error_options(error_kind, resamples, seed))
    if max_steps is not None:
        options["max_steps"] = max_steps
    remedies = dict(exclude_grazing_deg=exclude_grazing, outliers=mask_outliers, offset=offset)
    if batch and (exclude_grazing is not None or mask_outliers or offset):
        fail("--exclude-grazing, --mask-outliers and --offset act on one file (inspect each "
             "file with `brdffit inspect FILE`)")
    if auto:
        _fit_auto(paths[0], options, criterion, output, as_json, file_format, channels, force,
                  remedies)
        return
    distributed = _distributed_options(workers, scheduler, batch)
    if batch:
        _fit_batch(paths, cls.NAME, options, output, as_json, file_format, channels, force,
                   distributed)
        return
    out = check_output(output, force)
    measurement = select(read(paths[0], file_format), channels, str(paths[0]))
    enable_compilation_cache()
    from .._fit import fit
    from .._inspect.remedies import remedied
    from .._report import result_json_dict

    with errors():
        measurement, fit_model = remedied(measurement, cls, **remedies)
    with errors(), status(f"fitting {fit_model.NAME} to {paths[0].name}"):
        result = fit(measurement, fit_model.NAME, **file_fit_options(measurement, options))
    data = result_json_dict(result, file=str(paths[0]))
    if out is not None:
        write_json(out, data, force)
    if as_json:
        typer.echo(json_text(data))
    else:
        print_fit(result, str(paths[0]))
        if out is not None:
            console.print(f"wrote {out}", highlight=False)
    if not result.converged:
        fail(f"the fit did not converge: {escape(result.message)}", EXIT_NOT_CONVERGED)


def _fit_auto(path, options, criterion, output, as_json, file_format, channels, force,
              remedies) -> None:
    """``fit --model auto``: compare the candidates (``AUTO_MODELS``) by ``criterion``
    (default ``AUTO_CRITERION``), print the ranking and the best fit; the JSON is the best
    fit's, with the ranking under ``"model_selection"``. The inspection's findings are
    printed first (on stderr) and go into the JSON under ``"inspection"``."""
    out = check_output(output, force)
    measurement = select(read(path, file_format), channels, str(path))
    enable_compilation_cache()
    from .._fit import compare
    from .._fit.selection import AUTO_CRITERION, AUTO_MODELS
    from .._inspect import inspect
    from .._inspect.remedies import remedied
    from .._report import result_json_dict

    with errors():
        findings = inspect(measurement).findings
        measurement, _ = remedied(measurement, None, **{**remedies, "offset": False})
    for f in findings:
        err_console.print(f"inspection: {escape(f.message)} → {escape(f.advice)}",
                          highlight=False, soft_wrap=True)
    candidates = [m + "+offset" if remedies["offset"] else m for m in AUTO_MODELS]
    options = {k: v for k, v in options.items() if k != "fixed"}
    with errors(), status(f"fitting {len(AUTO_MODELS)} candidate models to {path.name}"):
        comparison = compare(measurement, candidates, criterion=criterion or
                             AUTO_CRITERION, **file_fit_options(measurement, options))
    result = comparison.best
    selection = comparison.to_dict()
    selection.pop("results")
    selection["candidates"] = candidates
    data = result_json_dict(result, file=str(path))
    data["model_selection"] = selection
    data["inspection"] = [{"kind": f.kind, "message": f.message, "advice": f.advice}
                          for f in findings]
    if out is not None:
        write_json(out, data, force)
    if as_json:
        typer.echo(json_text(data))
    else:
        print_comparison(comparison, str(path))
        console.print(f"chosen: {result.model_name}", highlight=False)
        print_fit(result, str(path))
        if out is not None:
            console.print(f"wrote {out}", highlight=False)
    if not result.converged:
        fail(f"the fit did not converge: {escape(result.message)}", EXIT_NOT_CONVERGED)


def _distributed_options(workers: int | None, scheduler: str | None, batch: bool
                         ) -> dict[str, Any] | None:
    """``--workers``/``--scheduler`` → :func:`brdffit.fit_files`'s ``workers``/``scheduler``
    (None: fit in this process); exit 2 on a bad value."""
    if workers is not None and workers < 1:
        fail(f"--workers must be at least 1, got {workers}")
    if scheduler is not None and workers is not None:
        fail("--workers sets the size of a local cluster; with --scheduler the cluster's own "
             "workers fit the files (leave --workers out)")
    if scheduler is None and (workers is None or workers == 1):
        return None
    if not batch:
        fail("--workers and --scheduler distribute a batch (a folder or a glob); one file is "
             "fitted in this process")
    return {"workers": workers, "scheduler": scheduler}


def _fit_distributed(paths, model, options, file_format, channels, distributed, advance):
    """Every file's FitResult (or its ValueError/OSError) from Dask workers
    (:func:`brdffit.fit_files`, each file with :func:`file_fit_options`); exit 2 when the
    cluster fails (no scheduler at the address, no local cluster, workers lost too often) or
    Dask distributed is not installed."""
    from .._distributed import fit_files
    from .._distributed.cluster import DistributedError

    try:
        return fit_files(paths, model, format=file_format, channels=split_list(channels),
                         options_for=file_fit_options, on_error="return",
                         compilation_cache=enable_compilation_cache(), progress=advance,
                         **distributed, **options)
    except (DistributedError, ImportError, ValueError) as e:
        fail(escape(str(e)))


def _fit_batch(paths, model, options, output, as_json, file_format, channels, force,
               distributed=None) -> None:
    """Fit every file with a progress bar, then print a summary table; with ``distributed``
    (``--workers N`` > 1 or ``--scheduler``) the files are fitted by Dask workers."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    out_dir = None
    if output is not None:
        out_dir = pathlib.Path(output)
        if out_dir.exists() and not out_dir.is_dir():
            fail(f"batch output {escape(output)} must be a folder (one JSON per input file)")
        with errors():
            out_dir.mkdir(parents=True, exist_ok=True)
        for p in paths:
            target = out_dir / f"{p.stem}.{model}.json"
            if target.exists() and not force:
                fail(f"{escape(str(target))} exists; use --force to overwrite it")
    enable_compilation_cache()
    from .._fit import fit
    from .._io import read_measurement
    from .._report import result_json_dict, write_text_atomic

    rows, records = [], []
    worst = EXIT_OK
    progress = Progress(TextColumn("fitting {task.fields[name]}"), BarColumn(),
                        MofNCompleteColumn(), TimeElapsedColumn(), console=err_console,
                        transient=True, disable=not err_console.is_terminal)
    with progress:
        task = progress.add_task("fit", total=len(paths), name="")
        done = None
        if distributed is not None:
            progress.update(task, name=f"{len(paths)} files on Dask workers")
            done = _fit_distributed(paths, model, options, file_format, channels, distributed,
                                    lambda n: progress.update(task, completed=n))
            progress.update(task, completed=0)
        for k, p in enumerate(paths):
            progress.update(task, name=p.name)
            try:
                if done is not None:
                    if isinstance(done[k], Exception):
                        raise done[k]
                    result = done[k]
                else:
                    m = read_measurement(p, format=file_format)
                    names = split_list(channels)
                    if names is not None:
                        m = m.select_channels(names)
                    result = fit(m, model, **file_fit_options(m, options))
                data = result_json_dict(result, file=str(p))
                if out_dir is not None:
                    write_text_atomic(out_dir / f"{p.stem}.{model}.json", json_text(data) + "\n",
                                      force=force)
                if not result.converged:
                    worst = max(worst, EXIT_NOT_CONVERGED)
                rows.append((p.name, "converged" if result.converged else "did not converge",
                             f"{result.cost:.4g}", f"{result.rmse:.4g}",
                             "; ".join(f"{k}={fmt(v)}" for k, v in result.params.items()),
                             result.message if not result.converged
                             else "; ".join(result.warnings)))
                records.append(data)
            except (ValueError, OSError) as e:
                worst = EXIT_BAD_INPUT
                rows.append((p.name, "bad input", "", "", "", str(e)))
                records.append({"file": str(p), "error": str(e)})
            progress.advance(task)
    if as_json:
        typer.echo(json_text(records))
    else:
        table = Table(title=f"{model}: {len(paths)} files", title_justify="left")
        for col in ("file", "status", "cost", "rmse", "parameters", "note"):
            table.add_column(col)
        for r in rows:
            table.add_row(*(escape(c) for c in r))
        console.print(table)
        n_ok = sum(r[1] == "converged" for r in rows)
        console.print(f"{n_ok} of {len(rows)} fits converged"
                      + (f"; results in {out_dir}" if out_dir else ""), highlight=False)
    if worst:
        raise typer.Exit(worst)


def compare_cmd(
    file: str = typer.Argument(..., help="measurement file", show_default=False),
    models: str = typer.Option("phong,torrance-sparrow,cook-torrance", "--models",
                               help="comma-separated model names, from: {models}"),
    loss: str | None = typer.Option(None, "--loss", help=helptext.LOSS),
    criterion: str | None = typer.Option(None, "--criterion", help=helptext.CRITERION),
    max_theta: float | None = typer.Option(None, "--max-theta", help=helptext.MAX_THETA),
    channels: str | None = typer.Option(None, "--channels", help=helptext.CHANNELS),
    scale: str = typer.Option("auto", "--scale", help=helptext.SCALE),
    albedo: str | None = typer.Option(None, "--albedo", help=helptext.ALBEDO,
                                      metavar="RHO"),
    output: str | None = typer.Option(None, "--output", "-o",
                                      help="write the comparison JSON here"),
    as_json: bool = typer.Option(False, "--json", help="print the JSON to stdout, not the table"),
    file_format: str | None = typer.Option(None, "--format", help=helptext.READ_FORMAT),
    force: bool = typer.Option(False, "--force", help=helptext.FORCE),
) -> None:
    """Fit several models to one file and rank them by AIC, BIC or cross-validation.

    Each model is fitted as `brdffit fit` fits it. With cross-validation (the default for a
    file without σ), each model is also fitted once per fold and predicts the held-out
    directions: the held-out cost. Exit status 0 when the best-ranked fit converged, 1 when
    none converged, 2 for bad input.
    """
    names = [model_class(n).NAME for n in (split_list(models) or [])]
    if not names:
        fail("--models needs at least one model name")
    if criterion is not None and criterion.strip().lower() not in ("aic", "bic", "cv"):
        fail(f"--criterion must be aic, bic or cv, got {criterion!r}")
    check_max_theta(max_theta)
    out = check_output(output, force)
    measurement = select(read(file, file_format), channels, file)
    enable_compilation_cache()
    from .._fit import compare
    from .._version import __version__

    options = file_fit_options(measurement, dict(loss=loss, max_theta=max_theta,
                                                 **scale_options(scale, albedo)))
    with errors(), status(f"fitting {len(names)} models to {pathlib.Path(file).name}"):
        comparison = compare(measurement, names, criterion=criterion, **options)
    data = comparison.to_dict()
    data["file"] = file
    data["brdffit_version"] = __version__
    if out is not None:
        write_json(out, data, force)
    if as_json:
        typer.echo(json_text(data))
    else:
        print_comparison(comparison, file)
        console.print(f"best: {comparison.best.model_name}"
                      + (f"; wrote {out}" if out is not None else ""), highlight=False)
    if not comparison.best.converged:
        fail(f"no model converged: {escape(comparison.best.message)}", EXIT_NOT_CONVERGED)


def print_fit(result, source: str) -> None:
    """The parameter table, the fit quality line and the status line of one fit."""
    from .._report import param_rows

    table = Table(title=f"{result.model_name} fitted to {source}", title_justify="left")
    for col, just in (("parameter", "left"), ("value", "right"),
                      (f"± stderr ({result.errors})", "right"), ("unit", "left"),
                      ("note", "left")):
        table.add_column(col, justify=just)
    for name, value, se, unit, fixed in param_rows(result):
        table.add_row(name, value, "± " + se, unit, "fixed" if fixed else "")
    console.print(table)
    console.print(escape(result.describe_errors()), highlight=False)
    chi = "—" if result.reduced_chi2 is None else f"{result.reduced_chi2:.4g}"
    console.print(
        f"loss {result.loss}: cost {result.cost:.6g}, rmse {result.rmse:.4g}, reduced χ² {chi}, "
        f"AIC {result.aic:.2f}, BIC {result.bic:.2f}; {result.n_samples} values, "
        f"{result.n_params} free parameters, {result.n_steps} steps, {result.wall_time_s:.2f} s",
        highlight=False,
    )
    state = "[green]converged[/]" if result.converged else "[bold red]did not converge[/]"
    console.print(f"status: {state}: {escape(result.status)}", highlight=False)
    if result.scale is not None:
        console.print(escape(result.scale.describe()), highlight=False)
    for w in result.warnings:
        console.print(f"[yellow]warning:[/] {escape(w)}", highlight=False)


CRITERION_NAMES = {"aic": "AIC", "bic": "BIC",
                   "cv": "held-out cost (within one standard error of the lowest: fewer "
                         "parameters first)"}


def print_comparison(comparison, source: str) -> None:
    """The ranking table of a model comparison; with held-out costs (then without the
    absolute AIC and BIC, which the JSON has), the folds used and the failed or
    non-converged fold fits."""
    cv = comparison.held_out is not None
    title = (f"model comparison on {source} (ranked by "
             f"{CRITERION_NAMES.get(comparison.criterion, comparison.criterion)})")
    table = Table(title=escape(title), title_justify="left")
    cols = (["rank", "model", "params", "cost", "rmse", "reduced χ²"]
            + (["ΔAIC", "ΔBIC", "held-out cost", "Δ held-out ± se"] if cv
               else ["AIC", "ΔAIC", "BIC", "ΔBIC"]) + ["converged"])
    for col in cols:
        table.add_column(col, justify="left" if col == "model" else "right")
    notes = []
    for r in comparison.rows():
        cells = [str(r["rank"]), r["model"], str(r["n_params"]), f"{r['cost']:.6g}",
                 f"{r['rmse']:.4g}", fmt(r["reduced_chi2"])]
        if cv:
            delta = ("—" if r["delta_held_out"] is None
                     else f"{r['delta_held_out']:.4g} ± {r['delta_held_out_se']:.2g}")
            cells += [f"{r['delta_aic']:.2f}", f"{r['delta_bic']:.2f}",
                      fmt(r["held_out_cost"]), delta]
            if r["held_out_note"]:
                notes.append(f"{r['model']}: {r['held_out_note']}")
        else:
            cells += [f"{r['aic']:.2f}", f"{r['delta_aic']:.2f}", f"{r['bic']:.2f}",
                      f"{r['delta_bic']:.2f}"]
        cells.append("yes" if r["converged"] else "[red]no[/]")
        table.add_row(*cells)
    console.print(table)
    if comparison.folds is not None:
        console.print(f"held-out cost: {escape(comparison.folds.describe())}", highlight=False)
    for note in notes:
        console.print(f"[yellow]note:[/] {escape(note)}", highlight=False)
