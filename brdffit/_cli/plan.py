"""``brdffit plan``: design which direction pairs to measure (a plan CSV), or run the
simulated adaptive loop (``--adaptive``)."""

from typing import Annotated

import typer

from .common import (
    check_output,
    console,
    errors,
    fail,
    parse_assignments,
    parse_options,
    split_list,
)

PLAN_COLUMNS_HELP = ("columns theta_i, phi_i, theta_o, phi_o (degrees), shots, order")


def plan_cmd(
    output: str | None = typer.Option(None, "--output", "-o",
                                      help="plan CSV to write (" + PLAN_COLUMNS_HELP + "); "
                                           "with --adaptive: the measurement file of all rounds"),
    model: str | None = typer.Option(None, "--model",
                                     help="model to design for (default: the preset's model)"),
    preset: str | None = typer.Option(None, "--preset",
                                      help="prior: a material preset (its values ± --spread)"),
    prior: str | None = typer.Option(None, "--prior",
                                     help="prior: a fit result JSON (its estimate and covariance)"),
    box: Annotated[list[str] | None, typer.Option(
        "--box", help="prior: a parameter interval NAME=LO:HI (repeat; others held at defaults)",
        metavar="NAME=LO:HI")] = None,
    n: int | None = typer.Option(None, "-n", help="number of direction pairs"),
    budget_hours: float | None = typer.Option(None, "--budget-hours",
                                              help="session time budget (hours) instead of -n"),
    budget_shots: int | None = typer.Option(None, "--budget-shots",
                                            help="shutter actuations budget instead of -n"),
    shots: int = typer.Option(1, "--shots", help="shots per pair (with -n)"),
    criterion: str | None = typer.Option(None, "--criterion",
                                         help="d (Bayesian D-optimal, default), a, targeted"),
    target: str | None = typer.Option(None, "--target",
                                      help="targeted design: parameter names (m,eta) or albedo"),
    fixed: Annotated[list[str] | None, typer.Option(
        "--fixed", help="hold a parameter NAME=VALUE out of the design",
        metavar="NAME=VALUE")] = None,
    spread: float = typer.Option(0.3, "--spread", help="relative spread of a preset prior"),
    candidates: int = typer.Option(10_000, "--candidates", help="candidate pairs to choose from"),
    instrument_opt: Annotated[list[str] | None, typer.Option(
        "--instrument-opt", help="instrument setting KEY=VALUE", metavar="KEY=VALUE")] = None,
    without: str | None = typer.Option(None, "--without", help="imperfections to switch off"),
    adaptive: bool = typer.Option(False, "--adaptive",
                                  help="run the simulated adaptive loop on the preset instead"),
    target_stderr: str | None = typer.Option(None, "--target-stderr",
                                             help="adaptive stop: NAME=SE,… e.g. m=0.005,eta=0.02"),
    batch: int = typer.Option(16, "--batch", help="adaptive: pairs per round"),
    max_rounds: int = typer.Option(12, "--max-rounds", help="adaptive: most rounds"),
    seed: int = typer.Option(0, "--seed", help="seed of the candidates, prior draws and noise"),
    force: bool = typer.Option(False, "--force", help="overwrite an existing output"),
) -> None:
    """Design an acquisition plan that pins the model's parameters down, or run the adaptive loop.

    Writes a plan CSV that `brdffit simulate --plan FILE` executes and a lab can run; prints
    the predicted standard errors and the session's time, shots and shutter actuations.
    """
    out = check_output(output, force)
    from .. import _design, _simulate

    with errors():
        if sum(x is not None for x in (preset, prior, box or None)) != 1:
            fail("give one prior: --preset NAME, --prior FIT.json or --box NAME=LO:HI")
        the_prior, model_name = _prior(preset, prior, box, model)
        inst_kw = parse_options(instrument_opt, "--instrument-opt")
        instrument = _simulate.Gonioreflectometer(**inst_kw)
        if without:
            instrument = instrument.without(*split_list(without))
        held = parse_assignments(fixed, "--fixed") or None
        tgt = split_list(target)
        tgt = "albedo" if tgt == ["albedo"] else tgt
        if adaptive:
            if preset is None:
                fail("--adaptive simulates a preset: give --preset NAME")
            stop = _design.Stop(target_stderr=_stderr_targets(target_stderr),
                                max_seconds=3600.0 * budget_hours if budget_hours else float("inf"),
                                max_shots=budget_shots or float("inf"), max_rounds=max_rounds)
            prior_obj = _design.make_prior(model_name, the_prior, fixed=held, spread=spread,
                                           seed=seed)

            def show(r):
                console.print(_round_line(r), highlight=False)

            res = _design.acquire(instrument, preset, model_name, prior_obj, stop, batch=batch,
                                  criterion=criterion, target=tgt, n_candidates=candidates,
                                  seed=seed, callback=show)
            console.print(f"stopped: {res.reason}", highlight=False)
            console.print(res.budget.summary(), highlight=False)
            if out is not None:
                from .._io import write_measurement

                write_measurement(out, res.measurement, overwrite=force)
                console.print(f"wrote {out}: {res.measurement.n_samples} samples", highlight=False)
            return
        if target_stderr:
            fail("--target-stderr is the adaptive loop's stop: add --adaptive")
        if (n is None) == (budget_hours is None and budget_shots is None):
            fail("give -n PAIRS or a budget (--budget-hours H and/or --budget-shots N)")
        budget = None
        if n is None:
            budget = {k: v for k, v in (("hours", budget_hours), ("shots", budget_shots))
                      if v is not None}
        prior_obj = _design.make_prior(model_name, the_prior, fixed=held, spread=spread, seed=seed)
        plan = _design.design(model_name, prior_obj, instrument, n=n, budget=budget, shots=shots,
                              criterion=criterion, target=tgt, n_candidates=candidates, seed=seed)
        if out is not None:
            _design.write_plan(out, plan, comment=f"model {model_name}, prior {prior_obj.source}",
                               overwrite=force)
    console.print(plan.summary(), highlight=False)
    console.print(f"designed in {plan.info['seconds']:.1f} s from {plan.info['candidates']:,} "
                  "candidate pairs", highlight=False)
    if out is not None:
        console.print(f"wrote {out}: {plan.n_pairs} pairs ({PLAN_COLUMNS_HELP})", highlight=False)


def _prior(preset, prior, box, model):
    from .. import _simulate

    if preset is not None:
        p = _simulate.preset(preset)
        return p, model or p.model
    if prior is not None:
        import pathlib

        from .._result import FitResult

        path = pathlib.Path(prior)
        if not path.is_file():
            fail(f"--prior: {prior} is not a file (a fit result JSON from `brdffit fit --json`)")
        try:
            res = FitResult.from_json(path.read_text(encoding="utf-8"))
        except (ValueError, KeyError) as e:
            fail(f"--prior: {prior} is not a fit result JSON ({e})")
        return res, model or res.model_name
    intervals = {}
    for item in box:
        name, sep, rng = item.partition("=")
        lo, sep2, hi = rng.partition(":")
        try:
            intervals[name.strip()] = (float(lo), float(hi))
        except ValueError:
            fail(f"--box: '{item}' is not NAME=LO:HI (e.g. m=0.05:0.3)")
        if not (sep and sep2):
            fail(f"--box: '{item}' is not NAME=LO:HI (e.g. m=0.05:0.3)")
    return intervals, model or "cook-torrance"


def _stderr_targets(text: str | None) -> dict[str, float] | None:
    if not text:
        return None
    out = {}
    for item in split_list(text) or []:
        name, sep, value = item.partition("=")
        try:
            out[name.strip()] = float(value)
        except ValueError:
            fail(f"--target-stderr: '{item}' is not NAME=VALUE (e.g. m=0.005)")
        if not sep:
            fail(f"--target-stderr: '{item}' is not NAME=VALUE (e.g. m=0.005)")
    return out


def _round_line(r) -> str:
    fit = r.fit
    ps = ", ".join(f"{k} {float(fit.params[k]):.5g} ± {float(fit.stderr[k]):.2g}"
                   for k in fit.param_labels)
    return (f"round {r.index:2d}: {r.samples:4d} samples, {r.budget.session_time_s / 60:6.1f} min, "
            f"{r.budget.shots:5d} shots | {ps}")
