"""Designed plans against standard ones, the adaptive loop against the full hemispherical
plan, predicted errors against the scatter over seeds, and the design's speed.

Every preset whose truth is a registry model (the Cook–Torrance, Phong and Lambert
materials), measured by the default simulated gonioreflectometer (every imperfection on:
shot/read noise, 1 % calibration, apertures, jitter, stray light, ADC, saturation, grazing
limit, blind spot), fitted with the truth's model (``fit(..., errors="classic")``). Cases:

* ``k``: at K ∈ {16, 32, 64} pairs, the designed plan (``design(model, preset, n=K)``:
  Bayesian D-optimal over 8 draws of the preset's values ± 30 %, 10⁴ candidates, seed 0)
  against a uniform hemispherical plan (``random_pairs(K, "uniform", θ ≤ 85°)``, its own
  geometry per seed) and an in-plane plan of K pairs (a θi × signed-θo grid, 4×4, 4×8,
  8×8); per parameter the RMS over seeds of (estimate − truth)/truth, and the ratio
  baseline/designed; the median ratio over presets and parameters per K and baseline.
* ``predict``: for the designed plans, the standard error the design predicts at the truth
  (:func:`brdffit.predict_stderr`, (P60) with the calibration term) against the standard
  deviation of the estimates over the seeds.
* ``adaptive``: ``acquire`` (batches of 16 designed pairs from 3 000 candidates, prior the
  preset ± 30 %) with every parameter's target the standard error of a fit to the preset's
  full ``hemispherical`` plan (seed 0), the budget 10 % of that plan's session time and
  shots: the fraction of seeds that reach every target, and the session time and shots.
* ``speed``: seconds to design K = 64 from 10⁴ candidates (red-plastic), after a first
  call that compiles, median of 3.

Usage: ``python benchmarks/design_eval.py [--seeds 20] [--cases k,predict,adaptive,speed]
[--presets red-plastic,…] [--without calibration] [--json FILE]``; prints a Markdown
report (``--report FILE.json`` remakes it from a saved run).
"""

import argparse
import json
import pathlib
import sys
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

import brdffit as bf  # noqa: E402
from brdffit._models import MODELS  # noqa: E402
from brdffit._simulate import InPlanePlan  # noqa: E402

KS = (16, 32, 64)
IN_PLANE = {16: (4, 4), 32: (4, 8), 64: (8, 8)}
ADAPTIVE_CANDIDATES = 3000
ADAPTIVE_BATCH = 16
FRACTION = 0.10


def registry_presets():
    return [n for n, p in bf.PRESETS.items() if p.model in MODELS]


def in_plane_plan(k):
    a, b = IN_PLANE[k]
    return InPlanePlan(
        theta_i_deg=tuple(np.linspace(5, 75, a)), theta_o_deg=tuple(np.linspace(-80, 80, b))
    )


def fit_params(m, model, labels):
    r = bf.fit(m, model, errors="classic")
    return np.array([float(r.params[k]) for k in labels]), r


def case_k(name, seeds, inst):
    p = bf.preset(name)
    truth = p.truth()
    labels = [q.name for q in type(truth).PARAMS]
    tv = np.array([float(truth.params()[k]) for k in labels])
    out = {}
    for k in KS:
        plan = bf.design(p.model, name, inst, n=k, seed=0)
        plans = {
            "designed": lambda s, plan=plan: plan,
            "uniform": lambda s, k=k: bf.random_pairs(n=k, theta_max_deg=85.0, seed=s),
            "in-plane": lambda s, k=k: in_plane_plan(k),
        }
        row = {}
        for pname, make in plans.items():
            est = []
            for s in seeds:
                m = bf.simulate(name, make(s), inst, seed=s)
                e, _ = fit_params(m, p.model, labels)
                est.append(e)
            est = np.array(est)
            rel = (est - tv) / tv
            row[pname] = {
                "rms": dict(zip(labels, np.sqrt(np.mean(rel**2, 0)).tolist(), strict=True)),
                "std": dict(zip(labels, est.std(0, ddof=1).tolist(), strict=True)),
            }
        row["predicted"] = bf.predict_stderr(plan, truth, inst)
        row["design_s"] = plan.info["seconds"]
        row["budget"] = plan.budget.to_dict()
        out[k] = row
    return out


def case_adaptive(name, seeds, inst):
    p = bf.preset(name)
    m = bf.simulate(name, bf.hemispherical(), inst, seed=0)
    r = bf.fit(m, p.model)
    hb = bf.budget_of(m)
    target = {k: float(r.stderr[k]) for k in r.param_labels}
    stop = bf.Stop(
        target_stderr=target,
        max_seconds=FRACTION * hb.session_time_s,
        max_shots=FRACTION * hb.shots,
        max_rounds=60,
    )
    runs = []
    for s in seeds:
        t0 = time.perf_counter()
        res = bf.acquire(
            inst,
            name,
            p.model,
            name,
            stop,
            batch=ADAPTIVE_BATCH,
            n_candidates=ADAPTIVE_CANDIDATES,
            seed=s,
        )
        f = res.fit
        runs.append(
            {
                "seed": s,
                "reached": res.reason.startswith("every"),
                "time_s": res.budget.session_time_s,
                "shots": res.budget.shots,
                "rounds": len(res.rounds),
                "stderr_ratio": {k: float(f.stderr[k]) / target[k] for k in target},
                "wall_s": time.perf_counter() - t0,
            }
        )
    return {
        "hemispherical": {
            "stderr": target,
            "errors": r.errors,
            "session_time_s": hb.session_time_s,
            "shots": hb.shots,
        },
        "runs": runs,
    }


def case_speed(inst):
    bf.design("cook-torrance", "red-plastic", inst, n=64)
    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        bf.design("cook-torrance", "red-plastic", inst, n=64)
        times.append(time.perf_counter() - t0)
    return {"median_s": float(np.median(times)), "all_s": times}


def report(results):
    lines = []
    if "k" in results:
        lines.append("### Designed vs standard plans at equal K (RMS relative error over seeds)\n")
        lines.append(
            "| preset | K | parameter | designed | uniform | in-plane | uniform/designed "
            "| in-plane/designed |"
        )
        lines.append("|---|---|---|---|---|---|---|---|")
        ratios = {(k, b): [] for k in KS for b in ("uniform", "in-plane")}
        kinds = {k: [] for k in KS}  # True for an amplitude (kd, ks, ks1, …)
        for name, per_k in results["k"].items():
            for k, row in per_k.items():
                for par, d in row["designed"]["rms"].items():
                    u, ip = row["uniform"]["rms"][par], row["in-plane"]["rms"][par]
                    ratios[(int(k), "uniform")].append(u / d)
                    ratios[(int(k), "in-plane")].append(ip / d)
                    kinds[int(k)].append(par.startswith(("kd", "ks")))
                    lines.append(
                        f"| {name} | {k} | {par} | {d:.3g} | {u:.3g} | {ip:.3g} | "
                        f"{u / d:.2f} | {ip / d:.2f} |"
                    )
        lines.append("\nMedian ratio over presets and parameters (all; amplitudes kd, ks…; "
                     "shape parameters m, η, n, α…):\n")
        lines.append("| K | uniform/designed | in-plane/designed | amplitudes: uniform, in-plane "
                     "| shape: uniform, in-plane |")
        lines.append("|---|---|---|---|---|")
        for k in KS:
            amp = [i for i, a in enumerate(kinds[k]) if a]
            shp = [i for i, a in enumerate(kinds[k]) if not a]
            u, ip = np.array(ratios[(k, "uniform")]), np.array(ratios[(k, "in-plane")])
            lines.append(
                f"| {k} | {np.median(u):.2f} | {np.median(ip):.2f} | "
                f"{np.median(u[amp]):.2f}, {np.median(ip[amp]):.2f} | "
                f"{np.median(u[shp]):.2f}, {np.median(ip[shp]):.2f} |"
            )
        lines.append("")
        if "predict" in results:
            lines.append(
                "### Predicted standard error vs the scatter over seeds (designed plans)\n"
            )
            lines.append("| preset | K | parameter | predicted | scatter | scatter/predicted |")
            lines.append("|---|---|---|---|---|---|")
            q = []
            for name, per_k in results["k"].items():
                for k, row in per_k.items():
                    for par, pr in row["predicted"].items():
                        sd = row["designed"]["std"][par]
                        q.append(sd / pr)
                        lines.append(
                            f"| {name} | {k} | {par} | {pr:.3g} | {sd:.3g} | {sd / pr:.2f} |"
                        )
            names = [n for n, per_k in results["k"].items() for row in per_k.values()
                     for _ in row["predicted"]]
            q = np.array(q)
            for name in dict.fromkeys(names):
                sel = np.array([n == name for n in names])
                lines.append(f"- {name}: scatter/predicted median {np.median(q[sel]):.2f}, "
                             f"within ±25 % in {np.mean(np.abs(q[sel] - 1) <= 0.25):.0%}")
            lines.append(
                f"\nscatter/predicted: median {np.median(q):.2f}, within ±25 % in "
                f"{np.mean(np.abs(q - 1) <= 0.25):.0%} of {len(q)} (preset, K, "
                f"parameter) cases; range {q.min():.2f}–{q.max():.2f}\n"
            )
    if "adaptive" in results:
        lines.append(
            "### Adaptive loop vs the full hemispherical plan (budget: 10 % of its "
            "time and shots)\n"
        )
        lines.append(
            "| preset | hemispherical time, shots | seeds reaching every target | "
            "median time, shots at stop | median stderr/target per parameter |"
        )
        lines.append("|---|---|---|---|---|")
        for name, a in results["adaptive"].items():
            h, runs = a["hemispherical"], a["runs"]
            reached = sum(r["reached"] for r in runs)
            t = np.median([r["time_s"] for r in runs])
            s = np.median([r["shots"] for r in runs])
            per = ", ".join(
                f"{k} {np.median([r['stderr_ratio'][k] for r in runs]):.2f}" for k in h["stderr"]
            )
            lines.append(
                f"| {name} | {h['session_time_s'] / 60:.0f} min, {h['shots']} | "
                f"{reached}/{len(runs)} | {t / 60:.1f} min ({t / h['session_time_s']:.1%}), "
                f"{s:.0f} ({s / h['shots']:.1%}) | {per} |"
            )
        lines.append("")
    if "speed" in results:
        sp = results["speed"]
        lines.append(
            f"### Speed\n\nK = 64 from 10⁴ candidates (cook-torrance, 8 prior draws): "
            f"median {sp['median_s']:.2f} s of {', '.join(f'{t:.2f}' for t in sp['all_s'])}\n"
        )
    return "\n".join(lines)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--cases", default="k,predict,adaptive,speed")
    ap.add_argument("--presets", default=None)
    ap.add_argument("--json", default=None)
    ap.add_argument(
        "--without",
        default=None,
        help="imperfections to switch off, e.g. calibration (the common gain error)",
    )
    ap.add_argument("--report", default=None, help="make the report from a --json file only")
    args = ap.parse_args()
    if args.report:
        print(report(json.loads(pathlib.Path(args.report).read_text())))
        return
    cases = args.cases.split(",")
    presets = args.presets.split(",") if args.presets else registry_presets()
    seeds = list(range(1000, 1000 + args.seeds))
    inst = bf.Gonioreflectometer()
    if args.without:
        inst = inst.without(*args.without.split(","))
    results = {"instrument_off": args.without or ""}
    t0 = time.perf_counter()
    if "speed" in cases:
        results["speed"] = case_speed(inst)
    if "k" in cases or "predict" in cases:
        results["k"] = {}
        results["predict"] = True
        for name in presets:
            results["k"][name] = case_k(name, seeds, inst)
            if args.json:
                pathlib.Path(args.json).write_text(json.dumps(results, indent=1, default=float))
            print(f"# k: {name} done at {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    if "adaptive" in cases:
        results["adaptive"] = {}
        for name in presets:
            results["adaptive"][name] = case_adaptive(name, seeds, inst)
            if args.json:  # written after every preset: a long run keeps what it has done
                pathlib.Path(args.json).write_text(json.dumps(results, indent=1, default=float))
            print(f"# adaptive: {name} done at {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    results["wall_s"] = time.perf_counter() - t0
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(results, indent=1, default=float))
    print(report(json.loads(json.dumps(results, default=float))))
    print(f"\n(wall {results['wall_s']:.0f} s, {len(seeds)} seeds, presets: {', '.join(presets)})")


if __name__ == "__main__":
    main()
