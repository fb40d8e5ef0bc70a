"""Texel batches: ``fit_texels`` on a texture-sized batch against ``fit_many`` as it was
before texel batches, and against the floor (total solver steps / lanes × one batched
residual + normal-equation evaluation of ``lanes`` texels).

    python benchmarks/texels.py                       # 10⁵ texels × 128 pairs × 3 channels
    python benchmarks/texels.py --texels 20000 --many-texels 5000   # quicker
    python benchmarks/texels.py --json texels.json

The batch: N = 128 random direction pairs (θ ≤ 80°) shared by every texel, Cook–Torrance
with random per-texel kd, ks (per channel), m, η, 2 % log-normal noise, the default loss
(log). ``fit_many`` "before" is the package at ``--baseline`` (a git revision, default the
commit before texel batches), extracted with ``git archive`` and run in a subprocess on the
first ``--many-texels`` texels (its time scaled linearly to the whole batch when fewer);
``fit_many`` "now" runs in this process on the same texels. Each is timed twice: the first
call compiles.
"""

import argparse
import dataclasses
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

BASELINE = "262ece1"  # the commit before fit_texels and the batch start grid
NOISE = 0.02
SEED = 0


def pairs(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """n direction pairs, each uniform in solid angle over θ ≤ 80°."""
    rng = np.random.default_rng(seed)

    def dirs():
        c = rng.uniform(np.cos(np.radians(80.0)), 1.0, n)
        phi = rng.uniform(0.0, 2.0 * np.pi, n)
        s = np.sqrt(1.0 - c * c)
        return np.stack([s * np.cos(phi), s * np.sin(phi), c], axis=1)

    return dirs(), dirs()


def texture(b: int, n: int):
    """(wi, wo, values (b, n, 3), truth) of the benchmark batch."""
    import jax
    import jax.numpy as jnp

    import brdffit as bf

    wi, wo = pairs(n, SEED)
    rng = np.random.default_rng(SEED + 1)
    truth = {"kd": rng.uniform(0.05, 0.6, (b, 3)), "ks": rng.uniform(0.2, 1.0, (b, 3)),
             "m": rng.uniform(0.12, 0.45, b), "eta": rng.uniform(1.3, 2.0, b)}

    @jax.jit
    def values(kd, ks, m, eta):
        return jax.vmap(lambda *p: bf.make_model("cook-torrance", kd=p[0], ks=p[1], m=p[2],
                                                 eta=p[3])(wi, wo))(kd, ks, m, eta)

    out = np.empty((b, n, 3))
    step = 8192
    for i in range(0, b, step):
        j = min(b, i + step)
        blk = {k: jnp.asarray(np.resize(v[i:j], (step,) + v.shape[1:])) for k, v in
               truth.items()}
        out[i:j] = np.asarray(values(blk["kd"], blk["ks"], blk["m"], blk["eta"]))[: j - i]
    out *= np.exp(NOISE * rng.standard_normal(out.shape))
    return wi, wo, out, truth


def evaluation_time(geometry, values, lanes: int, repeats: int = 30) -> tuple[float, float]:
    """Median seconds (wall, CPU) of one jitted, batched evaluation of the LM step's
    quantities (JᵀJ, Jᵀr, rᵀr: one model evaluation with its tangents) for ``lanes``
    texels — what each vectorised step of the pool evaluates."""
    import jax
    import jax.numpy as jnp

    from brdffit._fit.normal import _NormalEquations
    from brdffit._fit.preparation import prepare
    from brdffit._fit.problem import _Data

    prob = prepare(geometry, "cook-torrance", starts=1)
    cfg, d = prob.cfg, prob.data
    y = jnp.asarray(values[:lanes])
    u = jnp.zeros((lanes, cfg.n_free))

    @jax.jit
    def ev(u, y):
        def one(u, y):
            dd = _Data(d.g, y, jnp.ones_like(y), d.cos_i, jnp.ones_like(y),
                       jnp.ones(y.shape, bool))
            return _NormalEquations(cfg, prob.base, dd)(u, with_cost=True)
        return jax.vmap(one)(u, y)

    jax.block_until_ready(ev(u, y))
    ts, cs = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        jax.block_until_ready(ev(u, y))
        ts.append(time.perf_counter() - t0)
        cs.append(time.process_time() - c0)
    return statistics.median(ts), statistics.median(cs)


def stage_times(geometry, values, lanes: int, repeats: int = 3) -> dict:
    """CPU seconds of the texel program's parts on one chunk of ``values`` (all valid):
    the whole program, its start stage (the batch start grid) and its solves (the pool),
    the rest being the finish (covariances); and that chunk's floor."""
    import jax
    import jax.numpy as jnp

    from brdffit._fit.batch_starts import _batch_starts
    from brdffit._fit.preparation import prepare
    from brdffit._fit.problem import _Data
    from brdffit._fit.solver import _solve_pool
    from brdffit._fit.start import _grid_columns, _grid_features
    from brdffit._fit.texels import _program_texels

    prob = prepare(geometry, "cook-torrance", starts=1)
    cfg = dataclasses.replace(prob.cfg, shared_geometry=True)
    sh = {"g": prob.data.g, "cos_i": prob.data.cos_i}
    y = jnp.asarray(values)
    ones = jnp.ones_like(y)
    mask = jnp.ones(y.shape, bool)
    batched = {"y": y, "sigma": ones, "weight": ones, "mask": mask}

    @jax.jit
    def starts(batched):
        cols = _grid_columns(cfg, prob.base, sh["g"], prob.grid_u, y.shape[1:])
        return _batch_starts(cfg, sh["g"], sh["cos_i"], batched, prob.grid_u, prob.extra_u,
                             _grid_features(cols), lanes)

    @jax.jit
    def pool(batched, u0):
        d = _Data(sh["g"], batched["y"], batched["sigma"], sh["cos_i"], batched["weight"],
                  batched["mask"])
        return _solve_pool(cfg, prob.base, d, u0[:, 0], lanes, per_item_geometry=False)

    def cpu(fn, *a):
        out = jax.block_until_ready(fn(*a))
        cs = []
        for _ in range(repeats):
            c0 = time.process_time()
            jax.block_until_ready(fn(*a))
            cs.append(time.process_time() - c0)
        return out, min(cs)

    out, t_all = cpu(lambda: _program_texels(cfg, prob.base, sh, y, None, mask,
                                             jnp.ones(y.shape[1:]), prob.grid_u,
                                             prob.extra_u, lanes))
    u0, t_starts = cpu(starts, batched)
    _, t_pool = cpu(pool, batched, u0)
    steps = int(np.asarray(out["steps"]).sum())
    _, c_eval = evaluation_time(geometry, values, lanes)
    b = y.shape[0]
    return {"chunk": b, "program_cpu_us": t_all / b * 1e6, "starts_cpu_us": t_starts / b * 1e6,
            "solves_cpu_us": t_pool / b * 1e6,
            "finish_cpu_us": (t_all - t_starts - t_pool) / b * 1e6,
            "floor_cpu_us": steps / lanes * c_eval / b * 1e6}


BASELINE_SCRIPT = r"""
import json, sys, time
import numpy as np
import brdffit as bf
d = np.load(sys.argv[1])
m = bf.Measurement(wi=d["wi"], wo=d["wo"], values=d["values"][0], channels=("r", "g", "b"))
walls, cpus = [], []
for _ in range(2):
    t0, c0 = time.perf_counter(), time.process_time()
    res = bf.fit_many(m, "cook-torrance", values=d["values"])
    walls.append(time.perf_counter() - t0)
    cpus.append(time.process_time() - c0)
print(json.dumps({"walls": walls, "cpus": cpus, "steps": int(sum(r.n_steps for r in res)),
                  "m": [r.params["m"] for r in res], "module": bf.__file__}))
"""


def baseline_fit_many(rev: str, wi, wo, values, tree: str | None = None) -> dict:
    """fit_many of the package at git revision ``rev`` (or in the folder ``tree`` holding
    that package), in a subprocess."""
    repo = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    with tempfile.TemporaryDirectory() as tmp:
        if tree is None:
            tree = os.path.join(tmp, "tree")
            os.makedirs(tree)
            archive = subprocess.run(["git", "-C", repo, "archive", rev, "brdffit"],
                                     check=True, capture_output=True).stdout
            subprocess.run(["tar", "-x", "-C", tree], input=archive, check=True)
        tree = os.path.abspath(tree)
        data = os.path.join(tmp, "batch.npz")
        np.savez(data, wi=wi, wo=wo, values=values)
        env = dict(os.environ, PYTHONPATH=tree)
        out = subprocess.run([sys.executable, "-c", BASELINE_SCRIPT, data], env=env,
                             check=True, capture_output=True, text=True, cwd=tmp).stdout
    res = json.loads(out.strip().splitlines()[-1])
    if not res["module"].startswith(tree):
        raise RuntimeError(f"the baseline imported {res['module']}, not the extracted tree")
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--texels", type=int, default=100_000)
    ap.add_argument("--pairs", type=int, default=128)
    ap.add_argument("--many-texels", type=int, default=10_000,
                    help="texels fit_many (before and now) is timed on; scaled linearly")
    ap.add_argument("--baseline", default=BASELINE, help="git revision of 'fit_many before'")
    ap.add_argument("--baseline-tree", help="a folder holding the baseline's brdffit package "
                    "(instead of extracting --baseline)")
    ap.add_argument("--no-baseline", action="store_true")
    ap.add_argument("--json", help="write the figures to this file")
    ap.add_argument("--stages", action="store_true",
                    help="only the program's parts on one chunk (CPU µs per texel)")
    args = ap.parse_args()

    import brdffit as bf
    from brdffit._fit.defaults import POOL_LANES

    b, n = args.texels, args.pairs
    t0 = time.perf_counter()
    wi, wo, vals, truth = texture(b, n)
    print(f"batch: {b} texels × {n} pairs × 3 channels, simulated in "
          f"{time.perf_counter() - t0:.1f} s", flush=True)
    geometry = bf.Measurement(wi=wi, wo=wo, values=vals[0], channels=("r", "g", "b"))
    if args.stages:
        from brdffit._fit.texels import TEXEL_CHUNK

        for key, v in stage_times(geometry, vals[:TEXEL_CHUNK], POOL_LANES).items():
            print(f"{key}: {v:.1f}")
        return
    load0 = os.getloadavg()
    walls, cpus, fit = [], [], None
    for _ in range(2):
        t0, c0 = time.perf_counter(), time.process_time()
        fit = bf.fit_texels(geometry, vals)
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
        print(f"fit_texels: {walls[-1]:.2f} s (CPU {cpus[-1]:.2f} s)", flush=True)
    steps = int(fit.n_steps.sum())
    t_eval, c_eval = evaluation_time(geometry, vals, POOL_LANES)
    floor = steps / POOL_LANES * t_eval
    m_err = float(np.median(np.abs(fit.params["m"] / truth["m"] - 1.0)))
    fig = {
        "texels": b, "pairs": n, "channels": 3, "lanes": POOL_LANES,
        "fit_texels_first_s": walls[0], "fit_texels_s": walls[1],
        "fit_texels_cpu_s": cpus[1], "eval_cpu_s": c_eval,
        "floor_cpu_s": steps / POOL_LANES * c_eval,
        "cpu_ratio_to_floor": cpus[1] / (steps / POOL_LANES * c_eval),
        "converged": int(fit.converged.sum()), "steps_total": steps,
        "steps_per_texel": steps / b, "eval_s": t_eval, "floor_s": floor,
        "ratio_to_floor": walls[1] / floor, "median_rel_err_m": m_err,
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs",
    }
    k = min(args.many_texels, b)
    sub = vals[:k]
    walls_now, cpus_now = [], []
    for _ in range(2):
        t0, c0 = time.perf_counter(), time.process_time()
        many = bf.fit_many(geometry, "cook-torrance", values=sub)
        walls_now.append(time.perf_counter() - t0)
        cpus_now.append(time.process_time() - c0)
    fig |= {"many_texels": k, "fit_many_now_first_s": walls_now[0],
            "fit_many_now_cpu_s": cpus_now[1],
            "fit_many_now_s": walls_now[1], "fit_many_now_scaled_s": walls_now[1] * b / k}
    same = np.max(np.abs(np.array([r.params["m"] for r in many]) / fit.params["m"][:k] - 1))
    fig["max_rel_diff_m_vs_fit_many_now"] = float(same)
    print(f"fit_many now on {k}: {walls_now}", flush=True)
    if not args.no_baseline:
        base = baseline_fit_many(args.baseline, wi, wo, sub, args.baseline_tree)
        fig |= {"baseline": args.baseline, "fit_many_before_first_s": base["walls"][0],
                "fit_many_before_s": base["walls"][1],
                "fit_many_before_cpu_s": base["cpus"][1],
                "cpu_speedup_vs_before": base["cpus"][1] * b / k / cpus[1],
                "fit_many_before_scaled_s": base["walls"][1] * b / k,
                "speedup_vs_before": base["walls"][1] * b / k / walls[1],
                "speedup_vs_before_first_calls": base["walls"][0] * b / k / walls[0],
                "max_rel_diff_m_vs_before": float(np.max(np.abs(
                    np.array(base["m"]) / fit.params["m"][:k] - 1)))}
        print(f"fit_many before on {k}: {base['walls']}", flush=True)
    fig["load_average"] = [load0, os.getloadavg()]
    for key, v in fig.items():
        print(f"{key}: {v}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(fig, f, indent=1)


if __name__ == "__main__":
    main()
