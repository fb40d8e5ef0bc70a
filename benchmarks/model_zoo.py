"""The model zoo on real measured files: brdffit's own fits against a careful scipy multistart,
and how much each model improves on Cook–Torrance, on the issue's metric, in one run.

``python benchmarks/model_zoo.py [--output FILE.md]`` prints one Markdown report (``--output``
also writes it). The files are read through :func:`brdffit.datasets.load`; set
``BRDFFIT_DATA_DIR`` to the mirror folder (``../shared/data/real`` beside the repository is
used when the variable is unset and that folder exists).

Files: ``cornell-acryl-blue`` (450 nm channel), ``zemax-brown-vinyl`` (its one channel),
``cornell-cayman`` (470 nm). Models: those of :data:`MODEL_LIST`, then every other name in
``brdffit.MODELS`` at run time, then the compositions of :data:`COMPOSITIONS`.

The metric (the issue's): r = ln(f_model + ε) − ln(f_meas + ε), ε = 10⁻³ · median f_meas over
the fitted samples, on the valid samples with f_meas > 0 and both polar angles strictly below
80° — the files' rows at 80° (computed as 79.99998° from the Cornell files' unit vectors) are
out; cost = ½ Σ r². This is brdffit's ``log-floor`` loss with ``max_theta=79.999``.

Per (file, model):

* brdffit: ``brdffit.fit(m, name, loss="log-floor", max_theta=79.999)`` with its default
  starts (timed cold, compile included, and warm) and with ``starts=8`` (one call).
* scipy: ``scipy.optimize.least_squares(method="trf")`` on the same samples and the same
  residual (the same ε; ln of f_model + ε floored at 1e-300 as brdffit's), f_model from the
  model's own JAX code (jitted; exact Jacobian by ``jax.jacfwd``). Starts: the declared
  defaults plus a Latin hypercube of ``--starts`` (default 32) points, each parameter taking
  every value of ``Param.spread(K)`` once (fixed-seed permutations), solved in the fitter's
  unconstrained coordinates (``Param.to_physical``/``to_unconstrained``); the three best
  distinct ends are then polished in physical coordinates with the declared bounds (open ends
  pulled in by 1e-9), so that an optimum on a bound is reached exactly.
* The samples and ε are derived twice — as brdffit does (``Measurement.mask_max_theta`` and
  ``brdffit._losses.floor_of``) and from the issue's words (polar angles rounded to 1e-4°,
  < 80) — and must agree (asserted), as must brdffit's sample count. Every cost is recomputed
  by one numpy function from the parameters; brdffit's ``result.cost`` must equal it
  (asserted, 1e-9 relative).
* Reported: each cost, brdffit/scipy − 1, and each cost ÷ Cook–Torrance's on the same file
  (brdffit's Cook–Torrance fit, and scipy's).

Targets: the best registry model's cost ≤ 0.40 × Cook–Torrance's on acryl_blue 450 nm and
BrownVinyl, ≤ 0.60 × on cayman 470 nm; brdffit's cost within 1 % of the scipy multistart's
for every model (brdffit/scipy − 1 ≤ 0.01).
"""

import argparse
import math
import os
import pathlib
import sys
import time
import warnings

import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))
_SHARED_REAL = REPO.parent / "shared" / "data" / "real"
if "BRDFFIT_DATA_DIR" not in os.environ and _SHARED_REAL.is_dir():
    os.environ["BRDFFIT_DATA_DIR"] = str(_SHARED_REAL)

FILES = (  # (dataset name, channel or None for the only one, label, target ratio to CT)
    ("cornell-acryl-blue", "450nm", "acryl_blue 450 nm", 0.40),
    ("zemax-brown-vinyl", None, "BrownVinyl", 0.40),
    ("cornell-cayman", "470nm", "cayman 470 nm", 0.60),
)
MODEL_LIST = ("cook-torrance", "torrance-sparrow", "phong", "ggx", "beckmann", "gtr",
              "oren-nayar-ggx", "coated-ggx", "coated-2ggx")
COMPOSITIONS = ("lambert+gtr:own-fresnel+gtr:own-fresnel", "fresnel-diffuse+gtr+gtr",
                "lambert+gtr+ggx")
REFERENCE_MODEL = "cook-torrance"
LOSS = "log-floor"
MAX_THETA = 79.999  # degrees: keeps θ < 80° strictly, the files' "80°" rows (79.99998°) out
THETA_LIMIT = 80.0  # the issue's words: both polar angles strictly below this
EPS_REL = 1e-3  # the metric's ε, relative to the median measured value
BRDFFIT_STARTS = 8  # the second brdffit fit's starts= (the first: the default)
LOG_FLOOR = 1e-300  # = brdffit._losses.LOG_FLOOR
OPEN_END = 1e-9  # open bounds pulled in by this (relative to max(1, |bound|)) for scipy
N_POLISH = 3  # best distinct multistart ends polished with physical bounds
COST_TARGET = 0.01  # brdffit within 1 % of scipy


# --- data ----------------------------------------------------------------------------------
def load(name: str, channel: str | None):
    import brdffit.datasets as ds

    m = ds.load(name)
    return m.select_channels(channel) if channel else m


def fitted_samples(m):
    """(keep, eps) as brdffit's log-floor fit with max_theta selects them: keep (N,) bool,
    eps = ``floor_of`` of channel 0."""
    from brdffit._losses import floor_of

    mm = m.mask_max_theta(MAX_THETA)
    y = mm.values[:, 0]
    keep = mm.mask[:, 0] & (y > 0)
    return keep, float(floor_of(mm.values, mm.mask)[0])


def issue_samples(m):
    """(keep, eps) from the issue's words: valid, f_meas > 0, θi and θo < 80° strictly (the
    angles rounded to 1e-4°, so that a row at 80° is one whatever its unit vectors' rounding),
    ε = 1e-3 · median of those f_meas."""
    ti, _, to, _ = m.spherical()
    y = m.values[:, 0]
    keep = (m.mask[:, 0] & (y > 0) & (np.round(np.degrees(ti), 4) < THETA_LIMIT)
            & (np.round(np.degrees(to), 4) < THETA_LIMIT))
    return keep, EPS_REL * float(np.median(y[keep]))


# --- numpy-side costs (the same code for every fit) ----------------------------------------
def model_values(cls, params: dict, wi, wo) -> np.ndarray:
    return np.asarray(cls(**{p.name: float(params[p.name]) for p in cls.PARAMS})(wi, wo))


def residual(cls, params, wi, wo, y, eps) -> np.ndarray:
    """r = ln(f_model + ε) − ln(f_meas + ε) (ln floored at 1e-300, as brdffit's)."""
    f = model_values(cls, params, wi, wo)
    return np.log(np.maximum(f + eps, LOG_FLOOR)) - np.log(y + eps)


def cost(cls, params, wi, wo, y, eps) -> float:
    r = residual(cls, params, wi, wo, y, eps)
    return 0.5 * float(np.sum(r * r))


# --- scipy multistart ----------------------------------------------------------------------
def scipy_problem(cls, wi, wo, y, eps):
    """Jitted residual and exact Jacobian in unconstrained (u) and physical (x) coordinates."""
    import jax
    import jax.numpy as jnp

    params = cls.PARAMS
    wi_j, wo_j, ln_y = jnp.asarray(wi), jnp.asarray(wo), jnp.asarray(np.log(y + eps))

    def res_x(x):
        f = cls(**{p.name: x[i] for i, p in enumerate(params)})(wi_j, wo_j) + eps
        ok = f > LOG_FLOOR
        return jnp.where(ok, jnp.log(jnp.where(ok, f, 1.0)), math.log(LOG_FLOOR)) - ln_y

    def to_x(u):
        return jnp.stack([p.to_physical(u[i]) for i, p in enumerate(params)])

    def res_u(u):
        return res_x(to_x(u))

    jit = jax.jit
    return (jit(res_u), jit(jax.jacfwd(res_u)), jit(res_x), jit(jax.jacfwd(res_x)), jit(to_x))


def starts(cls, k: int) -> np.ndarray:
    """(k + 1, P) physical starts: the defaults, then a Latin hypercube over Param.spread(k)."""
    cols = []
    for i, p in enumerate(cls.PARAMS):
        vals = p.spread(k)
        cols.append(vals[np.random.default_rng(1000 + i).permutation(k)])
    grid = np.stack(cols, axis=1)
    return np.vstack([[p.default for p in cls.PARAMS], grid])


def bounds(cls):
    lo, hi = [], []
    for p in cls.PARAMS:
        pad_lo = OPEN_END * max(1.0, abs(p.lower)) if p.lower_open else 0.0
        lo.append(p.lower + pad_lo)
        if math.isinf(p.upper):
            hi.append(np.inf)
        else:
            hi.append(p.upper - (OPEN_END * max(1.0, abs(p.upper)) if p.upper_open else 0.0))
    return np.array(lo), np.array(hi)


def run_scipy(cls, wi, wo, y, eps, k: int) -> dict:
    from scipy.optimize import least_squares

    t0 = time.perf_counter()
    res_u, jac_u, res_x, jac_x, to_x = scipy_problem(cls, wi, wo, y, eps)
    x0s = starts(cls, k)
    u0s = np.stack([[float(p.to_unconstrained(x[i])) for i, p in enumerate(cls.PARAMS)]
                    for x in x0s])

    def np_fn(fn):
        return lambda v: np.asarray(fn(v))

    res_u(u0s[0]).block_until_ready()
    jac_u(u0s[0]).block_until_ready()
    t_compile = time.perf_counter() - t0
    tol = dict(ftol=1e-12, xtol=1e-12, gtol=1e-12, max_nfev=3000)
    ends, nfev, failed = [], 0, 0
    for u0 in u0s:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                sol = least_squares(np_fn(res_u), u0, jac=np_fn(jac_u), method="trf",
                                    x_scale="jac", **tol)
        except ValueError:  # a start whose residual or Jacobian is not finite
            failed += 1
            continue
        nfev += sol.nfev
        ends.append((float(sol.cost), np.asarray(to_x(sol.x))))
    ends.sort(key=lambda e: e[0])
    lo, hi = bounds(cls)
    picked: list[np.ndarray] = []
    for _, x in ends:  # distinct ends (relative parameter difference > 1e-4)
        if all(np.max(np.abs(x - q) / np.maximum(np.abs(q), 1e-12)) > 1e-4 for q in picked):
            picked.append(x)
        if len(picked) == N_POLISH:
            break
    best_cost, best_x = ends[0]
    for x in picked:
        x = np.clip(x, lo, hi)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                sol = least_squares(np_fn(res_x), x, jac=np_fn(jac_x), method="trf",
                                    bounds=(lo, hi), x_scale="jac", **tol)
        except ValueError:
            failed += 1
            continue
        nfev += sol.nfev
        if sol.cost < best_cost:
            best_cost, best_x = float(sol.cost), np.asarray(sol.x)
    n_best = sum(c <= best_cost * (1 + 1e-6) for c, _ in ends)
    return {"params": {p.name: float(best_x[i]) for i, p in enumerate(cls.PARAMS)},
            "cost": best_cost, "wall": time.perf_counter() - t0, "compile": t_compile,
            "nfev": nfev, "n_starts": len(u0s), "n_best": n_best, "failed": failed}


# --- brdffit -------------------------------------------------------------------------------
def run_brdffit(m, name: str, starts: int | None) -> dict:
    """brdffit's fit; with the default starts timed twice (cold, then warm), else once."""
    import brdffit as bf

    t0 = time.perf_counter()
    r = bf.fit(m, name, loss=LOSS, max_theta=MAX_THETA, starts=starts)
    cold = time.perf_counter() - t0
    warm = None
    if starts is None:
        t0 = time.perf_counter()
        r = bf.fit(m, name, loss=LOSS, max_theta=MAX_THETA, starts=starts)
        warm = time.perf_counter() - t0
    return {"params": {k: float(v) for k, v in r.params.items()}, "cost": float(r.cost),
            "n": r.n_samples, "converged": r.converged, "cold": cold, "warm": warm,
            "message": r.message}


# --- report --------------------------------------------------------------------------------
def fmt_time(s: float) -> str:
    return f"{s * 1e3:.0f} ms" if s < 1 else f"{s:.1f} s"


def fmt_params(p: dict) -> str:
    return ", ".join(f"{k} {v:.4g}" for k, v in p.items())


def machine() -> str:
    """The machine line of the report, as the speed benchmark writes it."""
    from fit_speed import machine as speed_machine  # benchmarks/ is the script's folder

    return speed_machine()


def model_names(only=None) -> list[str]:
    import brdffit as bf

    if only:
        return list(only)
    return ([n for n in MODEL_LIST if n in bf.MODELS]
            + [n for n in bf.MODELS if n not in MODEL_LIST] + list(COMPOSITIONS))


def fmt_rel(rel: float) -> str:
    s = f"{100 * rel:+.3f} %"
    return f"**{s}**" if rel > COST_TARGET else s


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--output", help="also write the Markdown report to this file")
    ap.add_argument("--starts", type=int, default=32,
                    help="Latin-hypercube starts of the scipy multistart (+ the defaults)")
    ap.add_argument("--models", nargs="*", help="only these models (default: all)")
    ap.add_argument("--files", nargs="*", help="only these dataset names")
    args = ap.parse_args(argv)
    if args.starts < 26:
        ap.error("--starts must be ≥ 26")
    import brdffit as bf

    t_start = time.perf_counter()
    load0 = os.getloadavg()
    names = model_names(args.models)
    if REFERENCE_MODEL not in names:
        names.insert(0, REFERENCE_MODEL)
    files = [f for f in FILES if not args.files or f[0] in args.files]
    variants = (("default (4)", None), (f"starts={BRDFFIT_STARTS}", BRDFFIT_STARTS))
    out = ["# Model zoo on real files: brdffit against a scipy multistart, and the gain over "
           "Cook–Torrance", "",
           f"`python benchmarks/model_zoo.py --starts {args.starts}`; {machine()}.", "",
           f"Metric and loss: `{LOSS}`, max_theta {MAX_THETA}°: r = ln(f_model + ε) − "
           "ln(f_meas + ε), ε = 1e-3 · median f_meas of the fitted samples, cost ½ Σ r².", ""]
    summary, misses, detail = [], {v: [] for v, _ in variants}, []
    worst = {v: (-math.inf, "") for v, _ in variants}
    for dataset, channel, label, target in files:
        m = load(dataset, channel)
        keep, eps = fitted_samples(m)
        keep2, eps2 = issue_samples(m)
        assert np.array_equal(keep, keep2), (label, int(keep.sum()), int(keep2.sum()))
        assert abs(eps - eps2) <= 1e-12 * eps, (label, eps, eps2)
        wi, wo, y = m.wi[keep], m.wo[keep], m.values[keep, 0]
        rows = []
        for name in names:
            cls = bf.model_class(name)
            fits = {v: run_brdffit(m, name, st) for v, st in variants}
            sp = run_scipy(cls, wi, wo, y, eps, args.starts)
            cs = cost(cls, sp["params"], wi, wo, y, eps)
            for v, b in fits.items():
                cb = cost(cls, b["params"], wi, wo, y, eps)
                assert b["n"] == len(y), (name, v, b["n"], len(y))
                assert abs(cb - b["cost"]) <= 1e-9 * max(cb, 1.0), (name, v, cb, b["cost"])
                b["c"], b["rel"] = cb, cb / cs - 1.0
                if b["rel"] > COST_TARGET:
                    misses[v].append(f"{label} {name} (+{100 * b['rel']:.2f} %)")
                if b["rel"] > worst[v][0]:
                    worst[v] = (b["rel"], f"{label} {name}")
            if max(b["rel"] for b in fits.values()) > COST_TARGET:
                detail.append(f"* {label}, {name}: "
                              + "; ".join(f"brdffit {v} {b['c']:.6g} ({fmt_rel(b['rel'])}): "
                                          f"{fmt_params(b['params'])}"
                                          for v, b in fits.items())
                              + f"; scipy {cs:.6g}: {fmt_params(sp['params'])}")
            rows.append((name, len(cls.PARAMS), fits, cs, sp))
            print(f"[{time.perf_counter() - t_start:6.0f} s] {label:18s} {name:40s} brdffit "
                  + " ".join(f"{b['c']:.6g} ({100 * b['rel']:+.3f} %)" for b in fits.values())
                  + f" scipy {cs:.6g}", file=sys.stderr, flush=True)
        ref = {v: next(r[2][v]["c"] for r in rows if r[0] == REFERENCE_MODEL) for v, _ in variants}
        ref_s = next(r[3] for r in rows if r[0] == REFERENCE_MODEL)
        v1, v2 = (v for v, _ in variants)
        out += [f"## {label} (`{dataset}`{', ' + channel if channel else ''}): "
                f"{len(y)} fitted samples (of {m.n_samples}), ε = {eps:.5g} 1/sr", "",
                f"| model | P | brdffit cost ({v1}) | brdffit cost ({v2}) | scipy cost | "
                f"brdffit/scipy − 1 ({v1}; {v2}) | ÷ brdffit's CT ({v1}; {v2}) | "
                f"brdffit {v1} ÷ scipy's CT | scipy ÷ scipy's CT | brdffit time ({v1} cold / "
                f"warm; {v2}) | scipy wall (compile; starts, nfev, starts at best) | "
                f"brdffit parameters ({v1}) | brdffit parameters ({v2}) | scipy parameters |",
                "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for name, n_p, fits, cs, sp in rows:
            b1, b2 = fits[v1], fits[v2]

            def c_str(b):
                return f"{b['c']:.6g}" + ("" if b["converged"] else " (not converged)")

            fails = sp["failed"]
            out.append(
                f"| {name} | {n_p} | {c_str(b1)} | {c_str(b2)} | {cs:.6g} | "
                f"{fmt_rel(b1['rel'])}; {fmt_rel(b2['rel'])} | "
                f"{b1['c'] / ref[v1]:.3f}; {b2['c'] / ref[v2]:.3f} | {b1['c'] / ref_s:.3f} | "
                f"{cs / ref_s:.3f} | {fmt_time(b1['cold'])} / {fmt_time(b1['warm'])}; "
                f"{fmt_time(b2['cold'])} | {fmt_time(sp['wall'])} "
                f"({fmt_time(sp['compile'])}; {sp['n_starts']}, {sp['nfev']}, {sp['n_best']}"
                f"{f', {fails} failed' if fails else ''}) | {fmt_params(b1['params'])} | "
                f"{fmt_params(b2['params'])} | {fmt_params(sp['params'])} |")
        out.append("")
        for scope, pool in (("registry", [r for r in rows if r[0] in bf.MODELS]),
                            ("incl. compositions", rows)):
            cells = []
            for v, _ in variants:
                best = min(pool, key=lambda r: r[2][v]["c"])
                ratio = best[2][v]["c"] / ref[v]
                how = "met" if ratio <= target else f"missed by {ratio - target:.3f}"
                cells.append(f"{best[0]}: {ratio:.3f} × ({how})")
            best = min(pool, key=lambda r: r[3])
            ratio = best[3] / ref_s
            how = "met" if ratio <= target else f"missed by {ratio - target:.3f}"
            cells.append(f"{best[0]}: {ratio:.3f} × ({how})")
            summary.append(f"| {label} | {scope} | ≤ {target:.2f} × | " + " | ".join(cells)
                           + " |")
    v1, v2 = (v for v, _ in variants)
    out += ["## Targets", "",
            f"| file | models | target | best, brdffit {v1} ÷ its CT | best, brdffit {v2} ÷ its "
            "CT | best, scipy ÷ scipy's CT |",
            "|---|---|---|---|---|---|", *summary, ""]
    for v, _ in variants:
        out.append(f"brdffit ({v}) within {100 * COST_TARGET:.0f} % of the scipy multistart "
                   "(same model, loss, samples): "
                   + ("met for every model and file" if not misses[v] else
                      f"missed for {len(misses[v])}: " + "; ".join(misses[v]))
                   + f"; worst brdffit/scipy − 1: {100 * worst[v][0]:+.3f} % ({worst[v][1]}).")
        out.append("")
    if detail:
        out += ["Fits more than 1 % above the multistart (either brdffit variant), with the "
                "parameters:", "", *detail, ""]
    out += [f"Wall {time.perf_counter() - t_start:.0f} s; load average "
            f"{load0[0]:.2f} at the start, {os.getloadavg()[0]:.2f} at the end.", ""]
    text = "\n".join(out)
    print(text)
    if args.output:
        pathlib.Path(args.output).write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
