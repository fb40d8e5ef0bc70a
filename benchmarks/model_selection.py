"""How often ``brdffit fit FILE --model auto`` picks the true family (issue: honest model
selection), on simulated sessions whose truth is in the registry.

Each session: a truth from :data:`TRUTHS` (a candidate family of
``brdffit._fit.selection.AUTO_MODELS``), the hemispherical plan (θ step 10°, φ step 15°:
nine incidence angles 0–80°, 1 737 direction pairs), the default simulated
gonioreflectometer (every imperfection on, as the presets simulate: shot and read noise,
1 % calibration, apertures, jitter, stray light, quantisation, saturation, grazing limit,
blind spot), one seed. The candidates are compared as ``fit --model auto`` compares them
(:func:`brdffit.compare` with ``criterion=AUTO_CRITERION``, "cv": leave one incidence angle
out, ties within one standard error broken towards fewer parameters; and
``file_fit_options``' subsample), in two modes:

* ``σ``: the session as simulated (σ known): loss chi2;
* ``no σ``: the same session with σ dropped: loss log.

Reported per truth and mode: the fraction of seeds whose ``--model auto`` pick is the true
family, the picks, and how often a model with more parameters than the truth was picked
although the truth's own fit was within noise (χ²/ν of the truth family's fit, evaluated
with the simulated σ, at most 1 + 3·√(2/ν)); beside them, for reference, how often AIC and
BIC of the same full-data fits (converged first, lowest first — ``compare``'s ranking by
those criteria; AIC is ``compare``'s default with σ) pick the true family.

Usage: ``python benchmarks/model_selection.py [--seeds 20] [--truths ggx,phong]
[--output FILE]``; prints a Markdown report. Runtime on the shared 2-core VM: 2–6 s per
session and mode once the programs are compiled (15–20 s for the lambert truth, whose
specular candidates run their lobes to the bounds); 31 minutes for the default 20 seeds.

Measured (2-core VM, 20 seeds 1000–1019, all ten truths): ``--model auto`` picked the true
family in 18/20 (ggx without σ) to 20/20 sessions, ≥ 19/20 with σ; a model with more
parameters than the truth while the truth's fit was within noise in 4 of 400 sessions
(lambert → phong once per mode, ggx → gtr twice without σ). AIC of the same fits: 12/20
(lambert) and 15/20 (ggx) with σ, 7/20 and 11/20 without; BIC 18/20–20/20.
"""

import argparse
import collections
import math
import pathlib
import platform
import sys
import time

import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

# Truths: one per candidate family, moderate lobes (as tests/helpers.py FIT_TRUTHS).
TRUTHS = {
    "lambert": {"kd": 0.45},
    "oren-nayar": {"kd": 0.6, "sigma_on": 0.4},
    "phong": {"kd": 0.3, "ks": 0.4, "n": 40.0},
    "blinn-phong": {"kd": 0.25, "ks": 0.5, "n": 80.0},
    "torrance-sparrow": {"kd": 0.2, "ks": 0.6, "sigma": 0.2, "eta": 1.6},
    "cook-torrance": {"kd": 0.3, "ks": 0.5, "m": 0.25, "eta": 1.5},
    "ggx": {"kd": 0.3, "ks": 0.6, "alpha": 0.15, "eta": 1.6},
    "beckmann": {"kd": 0.3, "ks": 0.5, "alpha": 0.2, "eta": 1.5},
    "gtr": {"kd": 0.3, "ks": 0.6, "alpha": 0.15, "gamma": 1.6, "eta": 1.5},
    "coated-ggx": {"kd": 0.4, "ks": 0.6, "eta": 1.5, "alpha": 0.12},
}
TARGET = 0.90  # the pick rate of the true family
WITHIN_NOISE_Z = 3.0  # χ²/ν ≤ 1 + this · √(2/ν): the truth's fit is within noise
SEED0 = 1000


def session(name: str, seed: int):
    import brdffit

    truth = brdffit.make_model(name, **TRUTHS[name])
    return brdffit.simulate(truth, brdffit.hemispherical(), brdffit.Gonioreflectometer(),
                            seed=seed)


def chi2_nu(result, measurement) -> float:
    """χ²/ν of a fit's prediction against the simulated values and σ (fitted values)."""
    f = np.asarray(result.signal_model(measurement.wi, measurement.wo), dtype=float)
    f = f[:, None] if f.ndim == 1 else f
    m = measurement.mask & np.isfinite(measurement.sigma)
    z = ((f - measurement.values) / np.where(m, measurement.sigma, 1.0))[m]
    return float(np.sum(z * z) / max(z.size - result.n_params, 1))


def run(truths, seeds, log) -> dict:
    import brdffit
    from brdffit._cli.fit import file_fit_options
    from brdffit._fit.selection import AUTO_CRITERION, AUTO_MODELS, rank

    n_params = {m: len(brdffit.MODELS[m].PARAMS) for m in AUTO_MODELS}
    out = {}
    for name in truths:
        for mode in ("σ", "no σ"):
            out[(name, mode)] = {"picks": [], "bigger_within_noise": 0, "within_noise": 0,
                                 "criterion": None, "seconds": 0.0, "aic": [], "bic": []}
        for seed in seeds:
            meas = session(name, SEED0 + seed)
            for mode in ("σ", "no σ"):
                data = meas if mode == "σ" else meas._replace(sigma=None)
                t0 = time.perf_counter()
                cmp = brdffit.compare(data, list(AUTO_MODELS), criterion=AUTO_CRITERION,
                                      **file_fit_options(data, {}))
                rec = out[(name, mode)]
                rec["seconds"] += time.perf_counter() - t0
                rec["criterion"] = f"{cmp.results[0].loss}, {cmp.criterion}"
                pick = cmp.best.model_name
                rec["picks"].append(pick)
                for crit in ("aic", "bic"):
                    rec[crit].append(rank(cmp.results, None, crit)[0][0].model_name)
                own = next(r for r in cmp.results if r.model_name == name)
                ok = chi2_nu(own, meas) <= 1 + WITHIN_NOISE_Z * math.sqrt(
                    2.0 / max(own.n_samples - own.n_params, 1))
                rec["within_noise"] += ok
                if ok and n_params[pick] > n_params[name]:
                    rec["bigger_within_noise"] += 1
                log(f"{name:17s} seed {seed:3d} {mode:5s} {cmp.criterion}: {pick}; "
                    f"aic: {rec['aic'][-1]}, bic: {rec['bic'][-1]}")
    return out


def report(out, seeds, wall) -> str:
    lines = [
        "## Model selection: `fit --model auto` picks the true family",
        "",
        f"Machine: {platform.machine()}, {platform.python_version()}; {len(seeds)} seeds "
        f"({SEED0 + seeds[0]}–{SEED0 + seeds[-1]}) per truth; hemispherical plan, default "
        f"gonioreflectometer; total {wall:.0f} s.",
        "",
        "| truth | mode | loss, criterion | `--model auto` picks the true family | its picks "
        "| bigger model picked with the truth's fit within noise | truth's fit within noise "
        "| AIC picks the true family | BIC picks the true family | s / session |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for (name, mode), rec in out.items():
        n = len(rec["picks"])
        hit = rec["picks"].count(name)
        counts = collections.Counter(rec["picks"])
        picks = ", ".join(f"{m} {k}" for m, k in counts.most_common())
        lines.append(
            f"| {name} | {mode} | {rec['criterion']} | {hit}/{n} ({hit / n:.0%})"
            f"{'' if hit / n >= TARGET else ' **below target**'} | {picks} "
            f"| {rec['bigger_within_noise']} | {rec['within_noise']}/{n} "
            f"| {rec['aic'].count(name)}/{n} | {rec['bic'].count(name)}/{n} "
            f"| {rec['seconds'] / n:.1f} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--truths", default=",".join(TRUTHS))
    ap.add_argument("--output")
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)
    truths = [t.strip() for t in args.truths.split(",") if t.strip()]
    unknown = [t for t in truths if t not in TRUTHS]
    if unknown:
        ap.error(f"unknown truths {unknown}; known: {', '.join(TRUTHS)}")
    seeds = list(range(args.seeds))
    t0 = time.perf_counter()
    out = run(truths, seeds, (lambda s: None) if args.quiet else
              (lambda s: print(s, file=sys.stderr, flush=True)))
    text = report(out, seeds, time.perf_counter() - t0)
    print(text)
    if args.output:
        pathlib.Path(args.output).write_text(text + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
