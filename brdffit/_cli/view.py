"""``view``: the interactive report page for a measurement, served on 127.0.0.1."""

import pathlib

import typer

from . import helptext
from .common import console, enable_compilation_cache, errors, escape, fail, model_class, read


def view_cmd(
    file: str = typer.Argument(..., help="measurement file", show_default=False),
    fit_json: str | None = typer.Argument(
        None, help="fit JSON (`brdffit fit -o`) or comparison JSON (`brdffit compare -o`); "
                   "default: fit the model given by --model", show_default=False,
        metavar="[FIT.json]"),
    output: str | None = typer.Option(None, "--output", "-o",
                                      help="report folder to write (default: FILE's name "
                                           "with '-view', in the current folder)",
                                      show_default=False),
    model: str = typer.Option("cook-torrance", "--model", "-m", help=helptext.MODEL),
    file_format: str | None = typer.Option(None, "--format", help=helptext.READ_FORMAT),
    no_serve: bool = typer.Option(False, "--no-serve",
                                  help="write the report folder only; do not serve it"),
    port: int = typer.Option(0, "--port", min=0, max=65535,
                             help="port on 127.0.0.1 (0: any free port)"),
    force: bool = typer.Option(False, "--force", help="replace an existing report folder"),
) -> None:
    """Build the interactive report page for a measurement and serve it on 127.0.0.1.

    The page (index.html in the report folder) works without a network and can also be
    opened from the file system. Stop the server with Ctrl-C.
    """
    out = pathlib.Path(output if output is not None else f"{pathlib.Path(file).stem}-view")
    if out.exists() and not force:
        fail(f"{escape(str(out))} exists; use --force to replace it")
    if fit_json is not None and not pathlib.Path(fit_json).is_file():
        fail(f"no such fit file: {escape(fit_json)}")
    if fit_json is None:
        model_class(model)
    measurement = read(file, file_format)
    enable_compilation_cache()
    from .._viewer.serve import address, make_server, view

    with errors():
        report = view(measurement, out, fit_json, force=force, model=model,
                      log=lambda s: console.print(s, highlight=False))
    console.print(f"wrote {report.index}", highlight=False)
    if no_serve:
        return
    with errors():
        server = make_server(report.out_dir, port)
    console.print(f"serving {address(server)} (Ctrl-C to stop)", highlight=False)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.server_close()
