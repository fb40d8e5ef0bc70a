"""Fits of the shared real files (issue 26, items 1–3), side by side with a baseline revision.

1. Structured multi-channel fits: the 31-wavelength Cornell files (1 439 directions × 31
   channels, 64 free parameters of Cook–Torrance, log residuals) in steady state — the
   median of repeated ``bf.fit`` calls in one process after a first one — and the first fit
   of the process; the optimum (cost, parameters in units of their standard error) and the
   standard errors compared with the baseline's dense computation.
2. Shape-polymorphic programs: every shared real file fitted one after another with one
   model in one fresh process: XLA compilations counted (``jax.monitoring``'s backend
   compile events) and the loop's wall time including them.
3. The command line on real files: ``brdffit fit FILE`` as fresh processes with an empty
   cache dir and then warm, for every file (spectral files also at one wavelength).

The baseline is another revision of brdffit (default: the parent of the issue's first
commit, ``--baseline e8b535d``), unpacked from git into a temporary folder and run in
subprocesses with the same interpreter, so that both sides run on the same machine in the
same run. Run: ``.venv/bin/python benchmarks/real_files.py [--quick] [--skip-cli]``.
"""

import argparse
import json
import os
import pathlib
import statistics
import subprocess
import sys
import tempfile
import textwrap
import time

REPO = pathlib.Path(__file__).resolve().parents[1]
REAL = REPO.parent / "shared" / "data" / "real"
FILES = ["alta/retro-gray-tape.dat", "blacklab/spectralon_S7_vnir.txt",
         "cornell/acryl_blue.astm", "cornell/cayman.astm", "pab-opto/golden_paper.txt",
         "zemax/AnoBlackEC2onAlum.bsdf", "zemax/BrownVinyl.bsdf", "zemax/IMX455.bsdf"]
SPECTRAL = ["cornell/cayman.astm", "cornell/acryl_blue.astm"]
ONE_WAVELENGTH = {"cornell/cayman.astm": "550nm", "cornell/acryl_blue.astm": "550nm",
                  "blacklab/spectralon_S7_vnir.txt": None}


def baseline_tree(rev: str, dest: pathlib.Path) -> pathlib.Path | None:
    """brdffit at revision ``rev`` unpacked under ``dest`` (None without git or the rev)."""
    try:
        archive = subprocess.run(["git", "-C", str(REPO), "archive", rev, "brdffit"],
                                 capture_output=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return None
    subprocess.run(["tar", "-x", "-C", str(dest)], input=archive, check=True)
    return dest


def run_python(code: str, path: pathlib.Path | None, env_extra=None) -> dict:
    """``code`` in a fresh interpreter with brdffit from ``path`` (None: this checkout);
    its last stdout line is JSON."""
    env = dict(os.environ)
    env["PYTHONPATH"] = str(path or REPO)
    env.update(env_extra or {})
    p = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], env=env,
                       capture_output=True, text=True, cwd=path or REPO)
    if p.returncode != 0:
        raise RuntimeError(f"benchmark subprocess failed:\n{p.stderr[-3000:]}")
    return json.loads(p.stdout.strip().splitlines()[-1])


SPECTRAL_CODE = """
import json, statistics, time, numpy as np, brdffit as bf
out = {}
for name in %(files)r:
    m = bf.read_measurement(%(real)r + "/" + name)
    t = time.perf_counter(); r = bf.fit(m, "cook-torrance", loss="log"); first = time.perf_counter() - t
    times = []
    for _ in range(%(repeats)d):
        t = time.perf_counter(); r = bf.fit(m, "cook-torrance", loss="log")
        times.append(time.perf_counter() - t)
    out[name] = {"first": first, "steady": statistics.median(times), "all": times,
                 "cost": r.cost, "steps": r.n_steps, "steps_start": r.n_steps_start,
                 "converged": bool(r.converged),
                 "params": {k: np.atleast_1d(v).tolist() for k, v in r.params.items()},
                 "stderr": {k: np.atleast_1d(v).tolist() for k, v in r.stderr.items()},
                 "errors": r.errors}
print(json.dumps(out))
"""

LOOP_CODE = """
import json, time
t0 = time.perf_counter()
import jax, brdffit as bf
compiles = []
jax.monitoring.register_event_duration_secs_listener(
    lambda event, secs, **kw: compiles.append(secs)
    if event == "/jax/core/compile/backend_compile_duration" else None)
rows = []
for name in %(files)r:
    m = bf.read_measurement(%(real)r + "/" + name)
    n0, t = len(compiles), time.perf_counter()
    r = bf.fit(m, "cook-torrance", **%(opts)r)
    rows.append({"file": name, "n": m.n_samples, "c": m.n_channels,
                 "wall": time.perf_counter() - t, "compiles": len(compiles) - n0,
                 "compile_s": sum(compiles[n0:]), "converged": bool(r.converged)})
print(json.dumps({"rows": rows, "total": time.perf_counter() - t0,
                  "compiles": len(compiles), "compile_s": sum(compiles)}))
"""


def spectral(path, repeats):
    return run_python(SPECTRAL_CODE % {"files": SPECTRAL, "real": str(REAL),
                                       "repeats": repeats}, path)


def loop(path, opts):
    return run_python(LOOP_CODE % {"files": FILES, "real": str(REAL), "opts": opts}, path)


def cli(path, runs_warm: int) -> list[dict]:
    """`brdffit fit FILE` as fresh processes: an empty cache dir, then warm (median)."""
    rows = []
    with tempfile.TemporaryDirectory(prefix="brdffit-bench-cli-") as tmp:
        tmp = pathlib.Path(tmp)
        env = dict(os.environ, PYTHONPATH=str(path or REPO))
        cases = [(f, None) for f in FILES] + [(f, ch) for f, ch in ONE_WAVELENGTH.items() if ch]
        for i, (name, ch) in enumerate(cases):
            cmd = [sys.executable, "-m", "brdffit", "fit", str(REAL / name), "-o",
                   str(tmp / f"fit{i}.json"), "--force"] + (["--channels", ch] if ch else [])
            env["BRDFFIT_CACHE_DIR"] = str(tmp / f"cache{i}")

            def once():
                t = time.perf_counter()
                p = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=tmp)
                if p.returncode not in (0, 1):  # 1: ran, not converged
                    raise RuntimeError(f"{' '.join(cmd)} failed:\n{p.stderr[-2000:]}")
                return time.perf_counter() - t

            cold = once()
            warm = statistics.median(once() for _ in range(runs_warm))
            rows.append({"file": name + (f" --channels {ch}" if ch else ""), "cold": cold,
                         "warm": warm})
    return rows


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--baseline", default="e8b535d", help="git revision to compare with")
    ap.add_argument("--quick", action="store_true", help="fewer repeats")
    ap.add_argument("--skip-cli", action="store_true")
    ap.add_argument("--skip-baseline", action="store_true")
    args = ap.parse_args()
    repeats = 3 if args.quick else 7
    with tempfile.TemporaryDirectory(prefix="brdffit-baseline-") as tmp:
        base = None if args.skip_baseline else baseline_tree(args.baseline, pathlib.Path(tmp))
        print(f"# brdffit on the shared real files: this checkout vs {args.baseline}"
              f" ({'not available' if base is None else 'unpacked from git'})\n")
        print(f"load average at start: {os.getloadavg()[0]:.2f}, {os.cpu_count()} CPUs\n")
        new = spectral(None, repeats)
        old = spectral(base, max(2, repeats // 3)) if base else None
        print("## 1. 31-wavelength fits (cook-torrance, log residuals, default errors)\n")
        print("| file | first fit | steady state | baseline steady | speed-up | steps "
              "(refine/start) | cost rel. diff | max |Δparam|/σ | stderr ratio range |")
        print("|---|---|---|---|---|---|---|---|---|")
        for name in SPECTRAL:
            a = new[name]
            row = [name, f"{a['first']:.2f} s", f"{a['steady'] * 1e3:.0f} ms"]
            if old:
                b = old[name]
                dparam = max(abs(x - y) / s for k in a["params"]
                             for x, y, s in zip(a["params"][k], b["params"][k], b["stderr"][k])
                             if s and s == s and s != float("inf"))
                ratios = [x / y for k in a["stderr"] for x, y in
                          zip(a["stderr"][k], b["stderr"][k]) if y and y == y and
                          y != float("inf") and x == x]
                row += [f"{b['steady'] * 1e3:.0f} ms", f"{b['steady'] / a['steady']:.1f}×",
                        f"{a['steps']}/{a['steps_start']}",
                        f"{(a['cost'] - b['cost']) / b['cost']:+.1e}", f"{dparam:.2g}",
                        f"{min(ratios):.4f}–{max(ratios):.4f}"]
            else:
                row += ["–", "–", f"{a['steps']}/{a['steps_start']}", "–", "–", "–"]
            print("| " + " | ".join(row) + " |")
        print("\n## 2. Every shared file, one after another, one fresh process "
              "(cook-torrance, default options)\n")
        runs = [("this checkout", loop(None, {})),
                ("this checkout, pad_to=0 (no buckets)", loop(None, {"pad_to": 0}))]
        if base:
            runs.append((f"baseline {args.baseline}", loop(base, {})))
        print("| run | compilations | compile time | whole loop (with imports) |")
        print("|---|---|---|---|")
        for label, r in runs:
            print(f"| {label} | {r['compiles']} | {r['compile_s']:.1f} s | {r['total']:.1f} s |")
        print("\n| file | N × C | wall | compilations |")
        print("|---|---|---|---|")
        for row in runs[0][1]["rows"]:
            print(f"| {row['file']} | {row['n']} × {row['c']} | {row['wall']:.2f} s | "
                  f"{row['compiles']} |")
        if not args.skip_cli:
            print("\n## 3. `brdffit fit FILE` as fresh processes\n")
            rows = cli(None, 1 if args.quick else 3)
            old_rows = {r["file"]: r for r in cli(base, 1)} if base else {}
            print("| file | empty cache | warm cache | baseline empty | baseline warm |")
            print("|---|---|---|---|---|")
            for r in rows:
                b = old_rows.get(r["file"])
                print(f"| {r['file']} | {r['cold']:.2f} s | {r['warm']:.2f} s | "
                      + (f"{b['cold']:.2f} s | {b['warm']:.2f} s |" if b else "– | – |"))
        print(f"\nload average at end: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
