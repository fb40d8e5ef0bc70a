"""``brdffit view``'s library side: a report folder for a measurement, and a local server.

:func:`view` fits the default model when no fit is given (or reads a fit or a comparison
JSON), writes the report folder (whose ``index.html`` is the interactive page);
:func:`serve` serves a folder on 127.0.0.1 only.
"""

import functools
import http.server
import json
import pathlib

DEFAULT_MODEL = "cook-torrance"  # brdffit.fit's default model
HOST = "127.0.0.1"  # never another interface: the page is the user's own data


def read_fit(path) -> object:
    """A FitResult (``brdffit fit -o``) or a ComparisonResult (``brdffit compare -o``)."""
    from .._result import ComparisonResult, FitResult

    p = pathlib.Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"{p}: no such fit file")
    try:
        d = json.loads(p.read_text(encoding="utf-8"))
    except UnicodeDecodeError:
        raise ValueError(f"{p}: not a text (JSON) file") from None
    except json.JSONDecodeError as e:
        raise ValueError(f"{p}: not JSON ({e.msg}, line {e.lineno})") from None
    if not isinstance(d, dict):
        raise ValueError(f"{p}: expected a fit or comparison JSON object")
    try:
        if "results" in d:  # a comparison: every model, ranked
            results = [FitResult.from_dict(r) for r in d["results"]]
            if not results:
                raise ValueError("the comparison holds no fits")
            return ComparisonResult(results=results, criterion=d.get("criterion", "aic"))
        return FitResult.from_dict(d)
    except (ValueError, KeyError, TypeError) as e:
        raise ValueError(f"{p}: not a brdffit fit or comparison JSON ({e})") from None


def view(measurement, out_dir, fit=None, *, force: bool = False, model: str = DEFAULT_MODEL,
         log=None):
    """Write the report folder ``out_dir`` on ``measurement`` and return the Report.

    ``fit``: a FitResult, a ComparisonResult, a path to either's JSON, or None (fit
    ``model``). Raises ``FileExistsError`` when ``out_dir`` exists and ``force`` is False.
    """
    from .._report import write_report

    say = log or (lambda s: None)
    out = pathlib.Path(out_dir)
    if out.exists() and not force:
        raise FileExistsError(f"{out}: exists (use --force to replace it)")
    if isinstance(fit, (str, pathlib.Path)):
        fit = read_fit(fit)
    if fit is None:
        from .._fit import fit as fit_measurement

        say(f"fitting {model} (no fit given)")
        fit = fit_measurement(measurement, model)
    best = fit.best if hasattr(fit, "best") else fit
    names = list(best.channels)
    if names and tuple(names) != tuple(measurement.channels):
        try:
            measurement = measurement.select_channels(names)
        except ValueError as e:
            raise ValueError(f"the fit's channels {names} do not match the measurement's "
                             f"({e})") from None
    say("writing the report")
    return write_report(measurement, fit, out, force=force)


def make_server(folder, port: int = 0) -> http.server.ThreadingHTTPServer:
    """An HTTP server of ``folder`` on 127.0.0.1 (``port`` 0: any free port)."""

    class Quiet(http.server.SimpleHTTPRequestHandler):
        def log_message(self, format, *args):  # noqa: A002 (the stdlib's signature)
            pass

    handler = functools.partial(Quiet, directory=str(folder))
    return http.server.ThreadingHTTPServer((HOST, port), handler)


def address(server) -> str:
    """The page's address on ``server``."""
    return f"http://{HOST}:{server.server_address[1]}/index.html"
