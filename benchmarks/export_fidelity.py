"""Every shared real file fitted with its best registry model and exported to every renderer:
the fidelity of each export, and Mitsuba 3's own evaluation of the Mitsuba export.

``python benchmarks/export_fidelity.py [--output FILE.md] [--files NAME …] [--targets …]``
prints one Markdown report. Files are read through :func:`brdffit.datasets.load` (set
``BRDFFIT_DATA_DIR``; ``../shared/data/real`` beside the repository is used when unset and
present); the ALTA file is read as f_r (``param_out="INV_STERADIAN_COSINE_FACTOR"``: it has
no ``#PARAM_OUT`` line, and ALTA's default is f·cosθv).

Per file: ``brdffit.compare(m, AUTO_MODELS, criterion="aic", loss="log")`` on the whole file
(every channel), the best model exported to each target with ΔE renders; for the Mitsuba
export, ``bsdf.eval`` at 1 000 random pairs (both ≥ 3° above the horizon) against brdffit's
evaluation of the exported material — max and median relative difference.
"""

import argparse
import os
import pathlib
import sys
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
_SHARED_REAL = ROOT.parent / "shared" / "data" / "real"
if "BRDFFIT_DATA_DIR" not in os.environ and _SHARED_REAL.is_dir():
    os.environ["BRDFFIT_DATA_DIR"] = str(_SHARED_REAL)

TARGETS = ("mitsuba", "pbrt", "gltf", "materialx")


def load(name: str):
    import brdffit.datasets as ds

    if name.startswith("alta-"):
        from brdffit._io.alta import read_alta

        return read_alta(ds.path(name), param_out="INV_STERADIAN_COSINE_FACTOR")
    return ds.load(name)


def mitsuba_check(exp) -> tuple[float, float]:
    from brdffit._export.refit import material_function
    from brdffit._export.verify import float32_pairs, mitsuba_eval

    rng = np.random.default_rng(7)

    def dirs(n):
        v = rng.standard_normal((n, 3))
        v[:, 2] = np.abs(v[:, 2]) + 0.06
        return v / np.linalg.norm(v, axis=1, keepdims=True)

    wi, wo = float32_pairs(dirs(1000), dirs(1000))
    theirs = mitsuba_eval(exp.parameters, exp.material.channels, wi, wo)
    ours = material_function(exp.material, exp.values)(wi, wo)
    rel = np.abs(theirs - ours) / np.maximum(np.abs(ours), 1e-6 * np.max(np.abs(ours)))
    return float(np.max(rel)), float(np.median(rel))


def main() -> None:
    import brdffit as bf
    import brdffit.datasets as ds
    from brdffit._export import export
    from brdffit._fit.selection import AUTO_MODELS

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--output")
    ap.add_argument("--files", nargs="*", default=list(ds.REGISTRY))
    ap.add_argument("--targets", nargs="*", default=list(TARGETS))
    args = ap.parse_args()
    lines = ["| file | channels | best model (AIC) | target | mapping | RMS log diff | "
             "ΔE point mean/p95 | ΔE env mean/p95 | Mitsuba eval rel. diff max / median | "
             "export s |", "|---|---|---|---|---|---|---|---|---|---|"]
    for name in args.files:
        m = load(name)
        t0 = time.perf_counter()
        cmp = bf.compare(m, AUTO_MODELS, criterion="aic", loss="log")
        best = cmp.best
        print(f"{name}: best {best.model_name} (compare {time.perf_counter() - t0:.0f} s)",
              file=sys.stderr, flush=True)
        for target in args.targets:
            t = time.perf_counter()
            try:
                exp = export(best, target)
            except (ImportError, ValueError) as e:
                lines.append(f"| {name} | {m.n_channels} | {best.model_name} | {target} | "
                             f"not exported: {e} | | | | | |")
                continue
            dt = time.perf_counter() - t
            f = exp.fidelity
            check = ""
            if target == "mitsuba":
                mx, med = mitsuba_check(exp)
                check = f"{mx:.1e} / {med:.1e}"
            lines.append(
                f"| {name} | {m.n_channels} | {best.model_name} | {target} | "
                f"{'exact' if f.exact else f'refit ({f.refit_steps} steps)'} | "
                f"{f.rms_log:.3g} | {f.delta_e_point[0]:.2f} / {f.delta_e_point[1]:.2f} | "
                f"{f.delta_e_environment[0]:.2f} / {f.delta_e_environment[1]:.2f} | {check} | "
                f"{dt:.1f} |")
            print(lines[-1], file=sys.stderr, flush=True)
    report = "\n".join(lines) + "\n"
    print(report)
    if args.output:
        pathlib.Path(args.output).write_text(report, encoding="utf-8")


if __name__ == "__main__":
    main()
