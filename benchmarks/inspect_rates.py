"""Detection rates of ``brdffit.inspect`` on simulated sessions with injected defects.

Every scenario simulates one session per seed (the default Gonioreflectometer, the
hemispherical plan: 10° × 15° steps, 1 737 pairs; a GGX material kd 0.3, ks 0.5, α 0.3) and
inspects it. A defect counts as found when the inspection reports its finding (a reciprocity break:
from θi within 10° of the injected 70°; outliers: ≥ 90 % of the injected rows listed);
the diagnosis rows also ask for the right kind (gain-like, offset-like); a clean session
counts as clean when the inspection reports nothing at all.

    .venv/bin/python benchmarks/inspect_rates.py [--seeds 100] [--json out.json]

Results: benchmarks/README.md, "Inspection: detection rates".
"""

import argparse
import json
import time

import numpy as np

import brdffit as bf

GLOSSY = dict(kd=0.3, ks=0.5, alpha=0.3, eta=1.5)


def truth(**changes):
    cls = bf.model_class("ggx")
    values = {p.name: p.default for p in cls.PARAMS} | GLOSSY | changes
    return cls(**values)


# name → (truth changes, instrument changes, the check of a report)
def _outliers_found(report, m):
    injected = set(m.metadata.get("defects", {}).get("outlier_rows", []))
    listed = {o["sample"] for o in report.outliers}
    return bool(injected) and len(injected & listed) >= 0.9 * len(injected)


def _broken(report, m):
    return report.grazing_limit is not None and abs(report.grazing_limit - 70.0) <= 10.0


def _diagnosed(kind):
    def check(report, m):
        d = report.reciprocity.get("diagnosis")
        return _broken(report, m) and d["kind"] == kind
    return check


SCENARIOS = {
    "clean": ({}, {}, lambda r, m: not r.findings),
    "clean, dark (kd 0.02)": ({"kd": 0.02}, {}, lambda r, m: not r.findings),
    "outliers (0.5 % of rows, ×3–10)": ({}, {"outlier_fraction": 0.005}, _outliers_found),
    "reciprocity gain ×0.7 at θi ≥ 70°: found": ({}, {"grazing_gain": 0.7}, _broken),
    "… and diagnosed gain-like": ({}, {"grazing_gain": 0.7}, _diagnosed("gain-like")),
    "reciprocity offset −0.03 at θi ≥ 70°: found": ({}, {"grazing_offset": -0.03}, _broken),
    "… and diagnosed offset-like": ({}, {"grazing_offset": -0.03}, _diagnosed("offset-like")),
    "print quantum 1e-3 (kd 0.02)": ({"kd": 0.02}, {"print_quantum": 1e-3},
                                     lambda r, m: "quantisation" in r.kinds()),
    "unresolved spike (α 0.02)": ({"alpha": 0.02}, {},
                                  lambda r, m: "undersampled-spike" in r.kinds()),
}


def rates(seeds, scenarios=SCENARIOS, verbose=False) -> dict:
    """{scenario: {"rate", "n", "failed" seeds}} over ``seeds``."""
    out = {}
    for name, (t, inst, check) in scenarios.items():
        model, ok, failed = truth(**t), 0, []
        for seed in seeds:
            m = bf.simulate(model, "hemispherical", bf.Gonioreflectometer(**inst), seed=seed)
            r = bf.inspect(m)
            if check(r, m):
                ok += 1
            else:
                failed.append(int(seed))
                if verbose:
                    print(f"  {name} seed {seed}: {sorted(r.kinds())}")
        out[name] = {"rate": ok / len(seeds), "n": len(seeds), "failed": failed}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=100)
    ap.add_argument("--json", default=None)
    ap.add_argument("--verbose", action="store_true")
    args = ap.parse_args()
    t0 = time.perf_counter()
    res = rates(np.arange(args.seeds), verbose=args.verbose)
    print(f"| scenario | rate (seeds 0–{args.seeds - 1}) | failed seeds |")
    print("|---|---|---|")
    for name, r in res.items():
        shown = ", ".join(map(str, r["failed"][:8])) + (" …" if len(r["failed"]) > 8 else "")
        print(f"| {name} | {100 * r['rate']:.0f} % | {shown or '—'} |")
    print(f"({time.perf_counter() - t0:.0f} s)")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(res, fh, indent=1)


if __name__ == "__main__":
    main()
