"""The remedies of ``brdffit inspect``'s findings on the shared real files: GGX fits (log
residuals) as read, with the outliers masked, without the grazing rows, with the background
term, and with the robust losses; the parameters of each.

    BRDFFIT_DATA_DIR=../shared/data/real .venv/bin/python benchmarks/inspect_remedies.py [out.json]

Results: benchmarks/README.md, "Inspection: detection rates … and the remedies".
"""

import json
import sys
import time
import warnings

import numpy as np

import brdffit as bf
import brdffit.datasets

CASES = {  # file → (channels, model)
    "zemax-brown-vinyl": (None, "ggx"),
    "cornell-acryl-blue": (["450nm", "550nm", "650nm"], "ggx"),
    "cornell-cayman": (["450nm", "550nm", "650nm"], "ggx"),
    "zemax-anoblack-ec2-alum": (None, "ggx"),
}


def main() -> None:
    warnings.simplefilter("ignore")
    out = {}
    for name, (channels, model) in CASES.items():
        m = bf.datasets.load(name)
        if channels:
            m = m.select_channels(channels)
        rep = bf.inspect(m)
        variants = {"as read": (m, model, "log")}
        if rep.outliers:
            variants["--mask-outliers"] = (bf.mask_outliers(m, rep), model, "log")
        if rep.grazing_limit is not None:
            t = rep.grazing_limit - 5
            variants[f"--exclude-grazing {t:.0f}"] = (bf.exclude_grazing(m, t), model, "log")
        variants["--offset"] = (m, model + "+offset", "log")
        variants["--loss huber"] = (m, model, "huber")
        variants["--loss cauchy"] = (m, model, "cauchy")
        out[name] = {}
        for label, (mm, mod, loss) in variants.items():
            t0 = time.perf_counter()
            r = bf.fit(mm, mod, loss=loss)
            params = {p: np.atleast_1d(v).tolist() for p, v in r.params.items()}
            out[name][label] = {"params": params, "rmse": float(r.rmse),
                                "converged": bool(r.converged),
                                "seconds": time.perf_counter() - t0}
            shown = {p: np.round(v, 4).tolist() for p, v in params.items()}
            print(f"{name} | {label} | {shown} | rmse {r.rmse:.3f}", flush=True)
    if len(sys.argv) > 1:
        with open(sys.argv[1], "w") as fh:
            json.dump(out, fh, indent=1)


if __name__ == "__main__":
    main()
