"""Throughput of fits on Dask workers (:func:`brdffit.fit_files`,
:func:`brdffit.fit_many_distributed`) with 1 and 2 worker processes, against the same fits in
this process, and the scaling model fitted from the measurements.

Database: ``--files`` simulated Cook–Torrance sessions (random pairs, the default simulated
gonioreflectometer, one seed each) in ASTM files, of ``--sizes`` samples (the files of a
lab's database come from a few acquisition plans: a few shapes). Texture: ``--texels``
items × ``--texel-n`` shared direction pairs × 3 channels (2 % noise), split in chunks.

Each configuration runs first *cold* (the workers import brdffit and compile every program,
sharing one compilation cache folder as the command line's workers do), then *warm*
(``--rounds`` more runs, the fastest counts: the programs compiled, what every later item
costs); the warm runs of the three configurations alternate, round after round, since the
load of other users of the machine changes from second to second. The local cluster's
start-up is timed apart. The per-task scheduling overhead is measured directly, as the wall
time per task of ``client.map`` over empty tasks.

Scaling model (warm run of n items in T tasks on W workers):

    wall ≈ T · s + n · c / W

c: per-item cost of a fit on one worker (from the 1-worker warm run); s: scheduling
overhead per task (the empty tasks), which the scheduler pays one after another (a call's
fixed cost beyond its tasks is not measurable here). A cold run adds K per worker (import + compile
of each program the worker meets, paid in parallel by all workers), and the cluster's
start-up. The 2-worker run checks the model's prediction on this machine.

Usage: ``python benchmarks/distributed_fits.py [--files 48] [--sizes 400,1600] [--texels 2048]
[--texel-n 128] [--output FILE]``; prints a Markdown report (and writes it to FILE).
(Not named ``distributed.py``: run as a script, its folder comes first on ``sys.path``, and
``import distributed`` would import it instead of Dask's package.)
"""

import argparse
import contextlib
import math
import os
import pathlib
import platform
import sys
import tempfile
import time

import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

MODEL = "cook-torrance"
TRUTH = dict(kd=0.3, ks=0.5, m=0.25, eta=1.5)


def make_database(folder: pathlib.Path, n_files: int, sizes: list[int]) -> list[str]:
    """``n_files`` simulated sessions, sizes taken in turn from ``sizes``."""
    import brdffit as bf

    paths = []
    for k in range(n_files):
        n = sizes[k % len(sizes)]
        truth = bf.make_model(MODEL, **{**TRUTH, "m": 0.15 + 0.2 * (k % 7) / 6})
        m = bf.simulate(truth, bf.random_pairs(n, seed=k, theta_max_deg=80.0),
                        bf.Gonioreflectometer(), seed=k)
        p = folder / f"session-{k:03d}.astm"
        bf.write_measurement(p, m)
        paths.append(str(p))
    return paths


def make_texture(b: int, n: int, seed: int = 0):
    """A shared geometry of ``n`` pairs and ``b`` texels of 3-channel values (2 % noise)."""
    import brdffit as bf

    rng = np.random.default_rng(seed)
    base = bf.simulate(bf.make_model(MODEL, **TRUTH), bf.random_pairs(n, seed=seed,
                                                                       theta_max_deg=80.0),
                       bf.Gonioreflectometer(), seed=seed)
    geo = bf.Measurement(wi=base.wi, wo=base.wo, values=np.ones((n, 3)),
                         channels=("r", "g", "b"))
    vals = []
    for _ in range(b):
        truth = bf.make_model(MODEL, kd=rng.uniform(0.1, 0.6), ks=rng.uniform(0.2, 1.0),
                              m=rng.uniform(0.12, 0.45), eta=1.5)
        f = np.asarray(truth(geo.wi, geo.wo))[:, None] * rng.uniform(0.5, 1.0, 3)
        vals.append(f * (1.0 + 0.02 * rng.standard_normal(f.shape)))
    return geo, np.stack(vals)


def timed(fn, *args, **kwargs):
    t = time.perf_counter()
    out = fn(*args, **kwargs)
    dt = time.perf_counter() - t
    print(f"  {getattr(fn, '__name__', fn)}: {dt:.2f} s", file=sys.stderr, flush=True)
    return out, dt


def _noop(x):
    return x


def task_overhead(client, n: int = 400) -> float:
    """Wall seconds per task of ``client.map`` over ``n`` empty tasks (submit to result)."""
    client.gather(client.map(_noop, range(20), pure=False))  # warm the connections
    t = time.perf_counter()
    client.gather(client.map(_noop, range(n), pure=False))
    return (time.perf_counter() - t) / n


def max_rel_diff(got, ref) -> float:
    """Largest relative difference of any parameter or cost between two lists of results."""
    worst = 0.0
    for a, b in zip(got, ref, strict=True):
        assert a.params.keys() == b.params.keys()
        for x, y in [(a.cost, b.cost)] + [(a.params[k], b.params[k]) for k in a.params]:
            x, y = np.asarray(x, float), np.asarray(y, float)
            worst = max(worst, float(np.max(np.abs(x - y) / np.maximum(np.abs(y), 1e-300))))
    return worst


def run(args) -> str:
    import brdffit as bf
    from brdffit._distributed.cluster import client_for

    sizes = [int(s) for s in args.sizes.split(",")]
    lines = []
    say = lines.append
    with tempfile.TemporaryDirectory() as tmp:
        paths, t_make = timed(make_database, pathlib.Path(tmp), args.files, sizes)
        n = len(paths)

        def local_pass():
            return [bf.fit(bf.read_measurement(p), MODEL) for p in paths]

        geo, vals = make_texture(args.texels, args.texel_n)
        overhead, diff, db, tex = {}, {}, {}, {}
        with contextlib.ExitStack() as stack:
            # Both clusters live at once and the warm runs alternate between the three
            # configurations, round after round (minimum of each): the other users' load on
            # this machine changes from second to second.
            clients, starts = {}, {}
            for w in (1, 2):
                t = time.perf_counter()
                clients[w] = stack.enter_context(client_for(w, None))
                clients[w].wait_for_workers(w)
                starts[w] = time.perf_counter() - t
            caches = {w: str(pathlib.Path(tmp) / f"jax-cache-{w}") for w in (1, 2)}

            def files_run(w):
                if w == 0:
                    return local_pass()
                # the workers of one host share compiled programs (as the CLI's workers do)
                return bf.fit_files(paths, MODEL, scheduler=clients[w],
                                    compilation_cache=caches[w])

            def texels_run(w):
                if w == 0:
                    return bf.fit_many(geo, MODEL, values=vals)
                return bf.fit_many_distributed(geo, MODEL, values=vals, scheduler=clients[w],
                                               compilation_cache=caches[w])

            for name, fn, table in (("files", files_run, db), ("texels", texels_run, tex)):
                cold = {w: timed(fn, w) for w in (0, 1, 2)}
                warm = {w: [] for w in (0, 1, 2)}
                for _ in range(args.rounds):
                    for w in (0, 1, 2):
                        got, t = timed(fn, w)
                        warm[w].append(t)
                        if w:
                            diff[f"{name}, {w} worker(s)"] = max(
                                diff.get(f"{name}, {w} worker(s)", 0.0),
                                max_rel_diff(got, cold[0][0]), max_rel_diff(cold[w][0],
                                                                            cold[0][0]))
                for w in (0, 1, 2):
                    table[w] = (cold[w][1], min(warm[w]))
            for w in (1, 2):
                overhead[w] = task_overhead(clients[w])
        for w in (1, 2):
            db[w] = (starts[w], *db[w], math.ceil(n / max(1, math.ceil(n / (w * 4)))))
            tex[w] = (*tex[w], w * 4)
        t_local_cold, t_local_warm = db[0]
        t_tex_cold, t_tex_warm = tex[0]

    # -- the scaling model, from the database runs -------------------------------------------
    s = float(np.mean([overhead[1], overhead[2]]))
    _, _, warm1, tasks1 = db[1]
    c = (warm1 - tasks1 * s) / n
    _, _, warm2, tasks2 = db[2]
    pred2 = tasks2 * s + n * c / 2
    k1 = db[1][1] - db[1][2]
    k2 = db[2][1] - db[2][2]

    load = os.getloadavg()
    say(f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
        f"load average at the end {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f} (1 / 5 / 15 "
        f"min); Python {platform.python_version()}; command `python benchmarks/distributed_fits.py "
        f"--files {args.files} --sizes {args.sizes} --texels {args.texels} "
        f"--texel-n {args.texel_n} --rounds {args.rounds}`.")
    say("")
    say(f"Database: {n} ASTM files of {args.sizes} samples ({MODEL}, `bf.fit` defaults); "
        f"made in {t_make:.1f} s.")
    say("")
    say("Largest relative difference of a parameter or the cost from the in-process run: "
        + "; ".join(f"{k} {v:.1e}" for k, v in diff.items()) + ".")
    say("")
    say("| run | start-up (s) | cold wall (s) | warm wall (s) | warm items/s | tasks |")
    say("|---|---|---|---|---|---|")
    say(f"| this process, a loop over `bf.fit` | — | {t_local_cold:.2f} | {t_local_warm:.2f} "
        f"| {n / t_local_warm:.1f} | — |")
    for w in (1, 2):
        t_start, t_cold, t_warm, tasks = db[w]
        say(f"| `fit_files`, {w} worker{'s' if w > 1 else ''} | {t_start:.2f} | {t_cold:.2f} "
            f"| {t_warm:.2f} | {n / t_warm:.1f} | {tasks} |")
    say("")
    say(f"Texture: {args.texels} texels × {args.texel_n} shared pairs × 3 channels "
        "(`bf.fit_many` defaults).")
    say("")
    say("| run | cold wall (s) | warm wall (s) | warm texels/s | chunks |")
    say("|---|---|---|---|---|")
    say(f"| this process, one `bf.fit_many` | {t_tex_cold:.2f} | {t_tex_warm:.2f} | "
        f"{args.texels / t_tex_warm:.0f} | 1 |")
    for w in (1, 2):
        t_cold, t_warm, chunks = tex[w]
        say(f"| `fit_many_distributed`, {w} worker{'s' if w > 1 else ''} | {t_cold:.2f} | "
            f"{t_warm:.2f} | {args.texels / t_warm:.0f} | {chunks} |")
    say("")
    say("Scaling model (database, warm): wall ≈ T·s + n·c/W, fitted:")
    say("")
    say(f"- s, scheduling overhead per task (empty tasks): {overhead[1] * 1e3:.2f} ms "
        f"(1 worker), {overhead[2] * 1e3:.2f} ms (2 workers)")
    say(f"- c, per-item cost on one worker: {c * 1e3:.1f} ms (the in-process loop: "
        f"{t_local_warm / n * 1e3:.1f} ms per item)")
    say(f"- K, cold extra per worker (import, compile of the {len(sizes)} shapes): "
        f"{k1:.1f} s with 1 worker, {k2:.1f} s with 2 (in parallel)")
    say(f"- check on this machine: 2 workers predicted {pred2:.2f} s, measured {warm2:.2f} s")
    for label, workers, items, chunk in (("64 cores, one host", 64, 10_000, 8),
                                         ("4 hosts × 64 cores", 256, 100_000, 16)):
        tasks = math.ceil(items / chunk)
        wall = tasks * s + items * c / workers
        say(f"- prediction, {label} ({workers} workers), {items} items in chunks of {chunk}: "
            f"{wall:.1f} s warm (+ K ≈ {k1:.0f} s once per worker, in parallel), "
            f"{items / wall:.0f} items/s; the scheduler's share T·s = {tasks * s:.1f} s "
            f"(bound: {chunk / s:.0f} items/s at this item cost)")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--files", type=int, default=48)
    ap.add_argument("--sizes", default="400,1600")
    ap.add_argument("--texels", type=int, default=2048)
    ap.add_argument("--texel-n", type=int, default=128)
    ap.add_argument("--rounds", type=int, default=3, help="warm runs of each configuration")
    ap.add_argument("--output", default=None)
    args = ap.parse_args()
    report = run(args)
    print(report)
    if args.output:
        pathlib.Path(args.output).write_text(report + "\n", encoding="utf-8")


if __name__ == "__main__":
    main()
