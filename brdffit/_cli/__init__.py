"""The ``brdffit`` command line: a thin layer that parses, calls one library function, prints.

Heavy imports (jax, brdffit's internals, colour-science, matplotlib) happen inside the
commands, so that ``brdffit --help`` answers at once; the fit path never imports
colour-science or matplotlib.

Exit status: 0 success (fits converged), 1 a fit did not converge (or a property check
failed, or a data file could not be fetched or verified), 2 bad input or usage. Bad input
is one red line on stderr, never a traceback.
Outputs are written atomically (temporary file, then rename) and never overwrite an
existing file without ``--force``; input files are only read.

Environment:

* ``BRDFFIT_CACHE_DIR``: folder of JAX's persistent compilation cache (default: a
  ``brdffit/jax`` folder in the user's cache directory).
* ``BRDFFIT_NO_FAST_EXIT=1``: end the process through ``sys.exit`` and the interpreter's
  normal teardown instead of :func:`exit_now`'s ``os._exit`` (see :func:`main`).

The modules, split by what a command needs (and so imports) and kept small:

* ``__init__``: the typer app — every command is registered here, so no command module
  imports the package — and :func:`main`, the one place where the process ends.
* ``common``: what every command shares: consoles, exit codes, one-line errors, reading
  inputs, ``NAME=VALUE`` parsing, checking outputs before any work.
* ``helptext``: help texts that name the library's defaults and choices, filled in when a
  command's help is shown.
* ``fit``: ``fit`` (one file or a batch) and ``compare``: the commands of the fit engine.
* ``simulate``: ``simulate``: the acquisition simulator.
* ``plan``: ``plan``: designed acquisition plans and the simulated adaptive loop.
* ``inspect``: ``inspect``: a measurement's quality report before any fit.
* ``tools``: ``models``, ``check``, ``convert``, ``report``, ``demo``.
* ``data``: ``data list`` and ``data fetch``: the registry of public measured files.
* ``export``: ``export``: a fit written for a renderer (Mitsuba 3, pbrt-v4, glTF, MaterialX).
"""

import os
import sys
from typing import Any

import typer

from . import data, export, fit, plan, simulate, tools
from .common import enable_compilation_cache, err_console
from .helptext import LibraryHelpCommand
from .inspect import inspect_cmd
from .view import view_cmd

__all__ = ["FAST_EXIT_SWITCH", "app", "enable_compilation_cache", "exit_now", "main"]

FAST_EXIT_SWITCH = "BRDFFIT_NO_FAST_EXIT"

app = typer.Typer(
    name="brdffit",
    help="Differentiable BRDF fitting: simulate, read, fit and report on reflectance measurements.",
    epilog=f"Environment: BRDFFIT_CACHE_DIR sets the folder of the compilation cache; "
           f"{FAST_EXIT_SWITCH}=1 ends the process through the interpreter's normal teardown "
           f"instead of os._exit.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
)
for _name, _command in (
    ("fit", fit.fit_cmd),
    ("inspect", inspect_cmd),
    ("compare", fit.compare_cmd),
    ("simulate", simulate.simulate_cmd),
    ("plan", plan.plan_cmd),
    ("report", tools.report_cmd),
    ("check", tools.check_cmd),
    ("models", tools.models_cmd),
    ("convert", tools.convert_cmd),
    ("export", export.export_cmd),
    ("demo", tools.demo_cmd),
    ("view", view_cmd),
):
    app.command(_name, cls=LibraryHelpCommand)(_command)
app.add_typer(data.app, name="data")


def main() -> None:
    """Entry point of the ``brdffit`` console script and of ``python -m brdffit``.

    When the command is done, the process ends at once (:func:`exit_now`): the exit handlers
    run, the standard streams are flushed, then ``os._exit``. The interpreter's own teardown
    (freeing every module, jax's and XLA's runtime) does nothing a finished command needs
    and takes a noticeable part of a short command (``benchmarks/README.md``, "Notes moved
    from the code: command line"). What it skips: ``finally`` blocks and ``except
    SystemExit`` handlers of a caller of ``main``, joining non-daemon threads, finalizers of
    objects still alive, and flushing files other than stdout and stderr (the commands
    close every file they write).

    With ``BRDFFIT_NO_FAST_EXIT`` set to anything but ``""`` or ``0``, ``main`` ends with
    ``sys.exit(code)`` instead: for profilers, coverage, leak checkers, or a program that
    calls ``main`` and goes on.
    """
    try:
        app()
        code: Any = 0
    except SystemExit as e:
        code = e.code
    except KeyboardInterrupt:
        err_console.print("interrupted")
        code = 130
    if os.environ.get(FAST_EXIT_SWITCH, "") in ("", "0"):
        exit_now(code)
    sys.exit(code)


def exit_now(code: Any) -> None:
    """``sys.exit(code)`` without the interpreter's teardown (see :func:`main`)."""
    import atexit

    if code is None:
        code = 0
    elif not isinstance(code, int):  # sys.exit("message"): printed, status 1
        print(code, file=sys.stderr)
        code = 1
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed pipe (`brdffit … | head`) or stream
            pass
    os._exit(code)
