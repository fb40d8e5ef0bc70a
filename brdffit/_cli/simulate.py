"""``brdffit simulate``: a gonioreflectometer session from a preset or a true model, written
as a measurement file, with its acquisition budget."""

from typing import Annotated

import typer
from rich.table import Table

from . import helptext
from .common import (
    check_output,
    checked_params,
    console,
    err_console,
    errors,
    fail,
    parse_assignments,
    parse_options,
    split_list,
)


def simulate_cmd(
    output: str | None = typer.Option(None, "--output", "-o",
                                      help="file to write ({write_suffixes})"),
    preset: str = typer.Option("red-plastic", "--preset",
                               help="material preset (see --list); ignored with --model"),
    model: str | None = typer.Option(None, "--model",
                                     help="true model instead of a preset (registry or extra "
                                          "truths such as anisotropic-ward)"),
    param: Annotated[list[str] | None, typer.Option(
        "--param", help="true model parameter NAME=VALUE (with --model)",
        metavar="NAME=VALUE")] = None,
    plan: str = typer.Option("hemispherical", "--plan",
                             help="acquisition plan: {plans}; or a plan CSV (brdffit plan -o)"),
    plan_opt: Annotated[list[str] | None, typer.Option(
        "--plan-opt", help="plan option KEY=VALUE, e.g. theta_step_deg=5",
        metavar="KEY=VALUE")] = None,
    instrument_opt: Annotated[list[str] | None, typer.Option(
        "--instrument-opt", help="instrument setting KEY=VALUE, e.g. read_noise_e=10",
        metavar="KEY=VALUE")] = None,
    without: str | None = typer.Option(None, "--without",
                                       help="imperfections to switch off, e.g. jitter,apertures"),
    noise_free: bool = typer.Option(False, "--noise-free", help="an ideal, noise-free instrument"),
    channels: str | None = typer.Option(None, "--channels",
                                        help="channel set, e.g. rgb, or 450nm,550nm,650nm"),
    seed: int = typer.Option(0, "--seed", help="random seed (the same seed gives the same file)"),
    file_format: str | None = typer.Option(None, "--format", help=helptext.WRITE_FORMAT),
    force: bool = typer.Option(False, "--force", help=helptext.FORCE),
    list_presets: bool = typer.Option(False, "--list", help="list presets and plans, then exit"),
) -> None:
    """Simulate a gonioreflectometer session and write the measurement file.

    Prints the acquisition budget: shots, time, shutter wear and data volume.
    """
    if list_presets:
        _list_presets()
        return
    if output is None:
        fail("missing --output FILE (or --list to see presets and plans)")
    out = check_output(output, force)
    from .. import _simulate
    from .._simulate.presets import truth_class

    with errors():
        if model is not None:
            cls = truth_class(model)
            params = checked_params(cls, parse_assignments(param, "--param"), "--param")
            truth = cls(**{p.name: params.get(p.name, p.default) for p in cls.PARAMS})
        else:
            if param:
                fail("--param needs --model (a preset fixes its own parameters)")
            truth = _simulate.preset(preset)
        the_plan = _plan_from(plan, plan_opt)
        inst_kw = parse_options(instrument_opt, "--instrument-opt")
        if channels is not None:
            inst_kw["channels"] = channels if "," not in channels else tuple(split_list(channels))
        if noise_free:
            instrument = _simulate.Gonioreflectometer.noise_free(**inst_kw)
        else:
            instrument = _simulate.Gonioreflectometer(**inst_kw)
        if without:
            instrument = instrument.without(*split_list(without))
        m = _simulate_with_progress(_simulate.simulate, truth, the_plan, instrument, seed)
        from .._io import write_measurement

        write_measurement(out, m, format=file_format, overwrite=force)
        budget = _simulate.budget_of(m) if "budget" in m.metadata else None
    console.print(f"wrote {out}: {m.n_samples} samples × {m.n_channels} channels "
                  f"({', '.join(m.channels[:6])}{'…' if m.n_channels > 6 else ''}), "
                  f"{m.n_valid} valid values", highlight=False)
    if budget is not None:
        console.print("acquisition budget:", highlight=False)
        console.print(budget.summary(), highlight=False)


def _plan_from(plan: str, plan_opt):
    """A plan by name, or read from a plan CSV (a name ending in .csv or an existing file)."""
    import pathlib

    from .. import _simulate

    if plan.lower().endswith(".csv") or pathlib.Path(plan).is_file():
        if plan_opt:
            fail("--plan-opt applies to named plans, not to a plan file")
        from .._design import read_plan

        return read_plan(plan)
    return _simulate.plan(plan, **parse_options(plan_opt, "--plan-opt"))


def _simulate_with_progress(simulate, truth, plan, instrument, seed):
    """Run the simulation with a progress bar over its truth evaluations (on a terminal)."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    progress = Progress(TextColumn("simulating"), BarColumn(), TimeElapsedColumn(),
                        console=err_console, transient=True, disable=not err_console.is_terminal)
    with progress:
        task = progress.add_task("simulate", total=None)

        def report(done, total):
            progress.update(task, completed=done, total=total)

        return simulate(truth, plan, instrument=instrument, seed=seed, progress=report)


def _list_presets() -> None:
    from .. import _simulate

    table = Table(title="material presets", title_justify="left")
    for col in ("preset", "truth model", "suggested plan", "description"):
        table.add_column(col)
    for name, p in _simulate.PRESETS.items():
        table.add_row(name, p.model, p.plan, p.description)
    console.print(table)
    console.print("plans: " + ", ".join(_simulate.PLANS), highlight=False)
    console.print("imperfections (--without): " + ", ".join(_simulate.IMPERFECTIONS),
                  highlight=False)
