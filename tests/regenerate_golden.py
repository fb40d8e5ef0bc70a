"""Regenerate the frozen golden fits in tests/golden/ (``make golden``).

Every measurement file in data/synthetic/ is fitted with every model of GOLDEN_MODELS (the
card's families and a few composed ones, tests/helpers.py), with the
options below, and each result is written as ``tests/golden/<file>.<model>.json``
(:meth:`brdffit.FitResult.to_json`). ``tests/test_fit_golden.py`` refits and compares.

Regenerating is deliberate: run it only when a change of the fitter or of the synthetic
data is *meant* to change the results, and say so in the commit message. Usage::

    .venv/bin/python tests/regenerate_golden.py            # all files
    .venv/bin/python tests/regenerate_golden.py --check    # compare only, write nothing
"""

import argparse
import pathlib
import sys

REPO = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402

import brdffit  # noqa: E402
from tests.helpers import (  # noqa: E402
    FIT_PAD_MONO,
    FIT_PAD_RGB,
    GOLDEN,
    GOLDEN_MODELS,
    GOLDEN_PARAMS,
    SYNTHETIC,
)

# The golden fits use the relative loss (defined with or without σ) and pad every file to one
# shape per channel count, so that all files share one compiled program per model.
OPTIONS = {"loss": "relative"}
SUFFIXES = (".csv", ".exr", ".astm", ".bsdf", ".binary")


def synthetic_files() -> list[pathlib.Path]:
    """The measurement files of data/synthetic/ (README.md and others are skipped)."""
    return sorted(p for p in SYNTHETIC.iterdir() if p.suffix.lower() in SUFFIXES)


def golden_path(data_file: pathlib.Path, model: str) -> pathlib.Path:
    return GOLDEN / f"{data_file.name}.{model}.json"


def fit_file(data_file: pathlib.Path, model: str) -> brdffit.FitResult:
    meas = brdffit.read_measurement(data_file)
    pad = FIT_PAD_MONO if meas.n_channels == 1 else FIT_PAD_RGB
    if meas.n_samples > pad:
        raise ValueError(f"{data_file.name}: {meas.n_samples} samples exceed the padding {pad}")
    # subsample=pad: the starts are found on all values (no separate refinement stage).
    return brdffit.fit(meas, model, pad_to=pad, subsample=pad, **OPTIONS)


def differences(golden: brdffit.FitResult, res: brdffit.FitResult, rtol: float = GOLDEN_PARAMS):
    """What differs between a golden and a new fit (empty: they match).

    Parameters the golden fit determined (converged, finite standard error) must agree to
    ``rtol`` relative; the others lie on a flat valley of the cost, so there the cost itself
    must agree to ``rtol`` and the ``converged`` flag must be the same.
    """
    out = []
    if golden.converged != res.converged:
        out.append(f"converged {golden.converged} → {res.converged}")
    if abs(res.cost - golden.cost) > rtol * max(abs(golden.cost), 1e-300):
        out.append(f"cost {golden.cost:.10g} → {res.cost:.10g}")
    for k, g in golden.params.items():
        g, r = np.asarray(g, float), np.asarray(res.params[k], float)
        se = np.asarray(golden.stderr[k], float)
        determined = golden.converged & np.isfinite(se) & (se < np.abs(g))
        off = np.abs(r - g) > rtol * np.abs(g)
        if np.any(off & determined):
            out.append(f"{k} {g} → {r}")
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="compare only, write nothing")
    args = ap.parse_args(argv)
    files = synthetic_files()
    if not files:
        print(f"no measurement files in {SYNTHETIC}: run `make synthetic` first", file=sys.stderr)
        return 2
    GOLDEN.mkdir(parents=True, exist_ok=True)
    for f in files:
        for model in GOLDEN_MODELS:
            res = fit_file(f, model)
            path = golden_path(f, model)
            status = "converged" if res.converged else "NOT converged"
            if args.check:
                old = brdffit.FitResult.from_json(path.read_text()) if path.exists() else None
                bad = ["missing"] if old is None else differences(old, res)
                verdict = "same" if not bad else "DIFFERENT: " + "; ".join(bad)
                print(f"{path.name}: {status}, {verdict}")
            else:
                res.wall_time_s = 0.0  # timing is not a result: keep the files reproducible
                path.write_text(res.to_json() + "\n", encoding="utf-8")
                print(f"wrote {path.relative_to(REPO)} ({status}, cost {res.cost:.6g})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
