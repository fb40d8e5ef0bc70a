"""Layered (clear-coat) models on the shared real files: the cost against Cook–Torrance's on
the model-zoo metric, and cross-validated model selection by incidence angle.

``python benchmarks/layered_models.py [--output FILE.md] [--files NAME …]``

Metric (as benchmarks/model_zoo.py): ``log-floor`` loss, max_theta 79.999°: r = ln(f_model + ε)
− ln(f_meas + ε), ε = 10⁻³ · median f_meas, cost ½ Σ r²; brdffit's own fits (default starts;
the layered models take 8). Selection: ``brdffit.compare(m, CANDIDATES, criterion="cv")``
with one fold per incidence angle (the default), the same loss.

Files: the coated ones — cayman 470 nm, acryl_blue 450 nm, BrownVinyl — where the layered
model should win, and the matte black anodised coating (``zemax-anoblack-ec2-alum``), where
it should not (no overfitting).
"""

import argparse
import os
import pathlib
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
_SHARED_REAL = ROOT.parent / "shared" / "data" / "real"
if "BRDFFIT_DATA_DIR" not in os.environ and _SHARED_REAL.is_dir():
    os.environ["BRDFFIT_DATA_DIR"] = str(_SHARED_REAL)

FILES = (("cornell-cayman", "470nm", True), ("cornell-acryl-blue", "450nm", True),
         ("zemax-brown-vinyl", None, True), ("zemax-anoblack-ec2-alum", None, False))
LAYERED = ("car-paint", "coated-diffuse")
CANDIDATES = ("lambert", "cook-torrance", "torrance-sparrow", "ggx", "gtr", "coated-ggx",
              "coated-2ggx") + LAYERED
LOSS, MAX_THETA = "log-floor", 79.999


def main() -> None:
    import brdffit as bf
    import brdffit.datasets as ds

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--output")
    ap.add_argument("--files", nargs="*")
    args = ap.parse_args()
    out = ["| file | coated | CT cost | car-paint cost (÷ CT) | coated-diffuse (÷ CT) | "
           "cv winner | car-paint cv rank | held-out cost: winner / car-paint | wall s |",
           "|---|---|---|---|---|---|---|---|---|"]
    for name, channel, coated in FILES:
        if args.files and name not in args.files:
            continue
        t0 = time.perf_counter()
        m = ds.load(name)
        m = m.select_channels(channel) if channel else m
        opts = dict(loss=LOSS, max_theta=MAX_THETA)
        ct = bf.fit(m, "cook-torrance", **opts)
        cmp = bf.compare(m, CANDIDATES, criterion="cv", **opts)
        names = [r.model_name for r in cmp.results]
        by = dict(zip(names, cmp.results, strict=True))
        held = dict(zip(names, cmp.held_out, strict=True))
        rank = names.index("car-paint") + 1
        cost = {k: by[k].cost for k in LAYERED}
        out.append(
            f"| {name}{' ' + channel if channel else ''} | {'yes' if coated else 'no'} | "
            f"{ct.cost:.4g} | {cost['car-paint']:.4g} ({cost['car-paint'] / ct.cost:.3f}) | "
            f"{cost['coated-diffuse']:.4g} ({cost['coated-diffuse'] / ct.cost:.3f}) | "
            f"{names[0]} | {rank} of {len(names)} | "
            f"{held[names[0]].cost:.4g} / {held['car-paint'].cost:.4g} | "
            f"{time.perf_counter() - t0:.0f} |")
        print(out[-1], file=sys.stderr, flush=True)
    text = "\n".join(out) + "\n"
    print(text)
    if args.output:
        pathlib.Path(args.output).write_text(text, encoding="utf-8")


if __name__ == "__main__":
    main()
