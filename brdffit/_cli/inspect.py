"""``brdffit inspect``: a quality report of a measurement file before any fit."""

from typing import Annotated

import typer

from .common import check_output, console, errors, escape, json_text, read, select, write_json


def inspect_cmd(
    path: Annotated[str, typer.Argument(help="measurement file (any readable format)",
                                        metavar="FILE", show_default=False)],
    fmt: Annotated[str | None, typer.Option("--format", help="file format (default: detect)",
                                            show_default=False)] = None,
    channels: Annotated[str | None, typer.Option(
        "--channels", help="comma-separated channels to inspect (default: all)",
        show_default=False)] = None,
    json_out: Annotated[str | None, typer.Option(
        "--json", help="write the full report as JSON to this file ('-': print it)",
        show_default=False)] = None,
    figures: Annotated[str | None, typer.Option(
        "--figures", help="write reciprocity.png, coverage.png, outliers.png into this folder",
        show_default=False)] = None,
    force: Annotated[bool, typer.Option("--force", help="overwrite the JSON file")] = False,
) -> None:
    """Check the data alone: reciprocity of the pairs and their swaps, noise floor and
    quantisation, outliers by file line, coverage and the sampling near the mirror, each
    finding with what to do about it (the fit's --exclude-grazing, --mask-outliers,
    --offset and the huber/cauchy losses act on them)."""
    out = None if json_out in (None, "-") else check_output(json_out, force)
    m = select(read(path, fmt), channels, path)
    from .._inspect import inspect

    with errors():
        report = inspect(m)
    if json_out == "-":
        console.print(json_text(report.to_dict()), highlight=False, soft_wrap=True)
    else:
        console.print(escape(report.table()), highlight=False, soft_wrap=True)
    if out is not None:
        write_json(out, report.to_dict(), force)
    if figures is not None:
        from .._inspect.figures import inspection_figures

        with errors():
            for p in inspection_figures(report, m, figures):
                console.print(f"wrote {escape(str(p))}", highlight=False, soft_wrap=True)
