"""Read and write speed of brdffit's text formats against numpy's text paths, in one run.

``make bench`` runs it after the fit benchmark (``make bench-io`` alone); ``--smoke`` runs
the same code on 10³ rows in seconds (tests/test_io_speed_smoke.py keeps it working).

Data: N direction pairs uniform over the upper hemisphere (every angle a full-precision
float64, as a converted MERL table has), values log-normal, 1 or 3 channels (``brdf`` or
``r, g, b``), no sigma, every value valid. For each format and size the table gives the
best of ``--repeats`` wall times of

* write: ``brdffit.write_measurement`` (atomic, to a file in a temporary folder on the
  same disk); read-only formats (plain CSV, pab-opto, Black Lab, Zemax) are written once by
  this script, untimed;
* read: ``brdffit.read_measurement`` (format detection, parse, validation, the
  Measurement), the file in the page cache (just written or read).

Baselines in the same run, on the plain CSV's numbers (4 angles and the channels):
``np.savetxt(fmt="%.17g", delimiter=",")`` (exact, as brdffit's writers are) and
``np.loadtxt(delimiter=",", skiprows=1)``.

Memory (``--memory``): a fresh process reads the MERL-size 3-channel native CSV; its peak
resident set during the read (``VmHWM``, reset just before by ``/proc/self/clear_refs``)
minus its resident set before, against the bytes of the arrays the Measurement returns
(wi, wo, values, mask, lines). The peak of the anonymous memory alone (``RssAnon``,
sampled every millisecond; without the file pages polars maps) is given too.

CLI (``--cli``): ``brdffit fit FILE -o OUT`` on the MERL-size 1-channel native CSV, as a
fresh process with a warm program cache (``BRDFFIT_CACHE_DIR``, filled by one run before).
"""

import argparse
import json
import os
import pathlib
import platform
import re
import subprocess
import sys
import tempfile
import time

import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

MERL_N = 90 * 90 * 180  # 1 458 000: the MERL isotropic table
SIZES = (10_000, 100_000, MERL_N)
SMOKE_SIZES = (1_000,)
WRITABLE = ("csv", "astm", "alta", "npz")
READ_ONLY = ("plain-csv", "pabopto", "blacklab", "zemax")
SEED = 0


def measurement(n: int, channels: int, seed: int = SEED):
    import brdffit as bf

    rng = np.random.default_rng(seed)

    def directions():
        cos_t = rng.uniform(0.02, 1.0, n)  # θ < 88.9°
        phi = rng.uniform(-np.pi, np.pi, n)
        sin_t = np.sqrt(1.0 - cos_t**2)
        return np.stack([sin_t * np.cos(phi), sin_t * np.sin(phi), cos_t], axis=-1)

    names = ("brdf",) if channels == 1 else ("r", "g", "b")
    values = rng.lognormal(-2.0, 1.0, (n, channels))
    return bf.Measurement(wi=directions(), wo=directions(), values=values, channels=names)


def _angles_deg(m):
    from brdffit._io._angles import spherical_angles

    (ti, pi), (to, po) = spherical_angles(m.wi, m.wo)
    return [np.rad2deg(a) for a in (ti, pi, to, po)]


def write_read_only(fmt: str, m, path: pathlib.Path) -> None:
    """Files of the read-only formats holding ``m``'s numbers (written untimed)."""
    from brdffit._io._table import format_rows

    c = m.n_channels
    ti, pi, to, po = _angles_deg(m)
    vals = list(m.values.T)
    if fmt == "plain-csv":
        names = ["brdf"] if c == 1 else [f"brdf_{ch}" for ch in m.channels]
        head = ",".join(["theta_i", "phi_i", "theta_o", "phi_o", *names]) + "\n"
        path.write_bytes(head.encode() + format_rows([ti, pi, to, po, *vals], [None] * (4 + c)))
    elif fmt == "pabopto":  # one incidence per file: the rows are θo φo value
        head = "#pgII [uA] data\n#intheta\t30\n#inphi\t0\n#format: theta phi BSDF\n"
        path.write_bytes(head.encode() + format_rows([to, po, vals[0]], [None] * 3, "\t"))
    elif fmt == "blacklab":  # values are reflectance factors R = π f_r
        bands = [f"{400 + 50 * j}nm" for j in range(c)]
        head = "Black Lab test table\n" + "\t".join(["src_z", "src_a", "view_z", "view_a", *bands])
        cols = [ti, pi, to, po, *(np.pi * v for v in vals)]
        path.write_bytes((head + "\n").encode() + format_rows(cols, [None] * (4 + c), "\t"))
    elif fmt == "zemax":  # a grid: n_aoi sections of n_az rows of n_rad values
        n = m.n_samples
        n_aoi, n_az = 4, 100
        n_rad = max(1, n // (n_aoi * n_az))
        v = vals[0][: n_aoi * n_az * n_rad].reshape(n_aoi, n_az, n_rad)
        lines = [
            "Source  Measured",
            "Symmetry  Asymmetrical",
            "SpectralContent  Monochrome",
            "ScatterType  BRDF",
            "SampleRotation  1",
            "0",
            f"AngleOfIncidence  {n_aoi}",
            " ".join(repr(a) for a in np.linspace(0.0, 60.0, n_aoi).tolist()),
            f"ScatterAzimuth {n_az}",
            " ".join(repr(a) for a in np.linspace(0.0, 360.0, n_az, endpoint=False).tolist()),
            f"ScatterRadial {n_rad}",
            " ".join(repr(a) for a in np.linspace(0.0, 89.0, n_rad).tolist()),
            "",
            "Monochrome",
        ]
        out = "\n".join(lines) + "\n"
        parts = [out.encode(), b"DataBegin\n"]
        for k in range(n_aoi):
            parts.append(b"TIS 0.5\n")
            parts.append(format_rows(list(v[k].T), [None] * n_rad, " "))
        parts.append(b"DataEnd\n")
        path.write_bytes(b"".join(parts))
    else:  # pragma: no cover
        raise ValueError(fmt)


def best(f, repeats: int) -> tuple[float, float]:
    """(wall, CPU) seconds of the fastest of ``repeats`` calls; CPU counts all the
    process's threads (on a machine shared with other jobs, wall times vary with the load,
    CPU times much less)."""
    times = []
    for _ in range(repeats):
        c, t = time.process_time(), time.perf_counter()
        f()
        times.append((time.perf_counter() - t, time.process_time() - c))
    return min(times)


SUFFIX = {"csv": ".csv", "plain-csv": ".csv", "astm": ".astm", "alta": ".alta", "npz": ".npz",
          "pabopto": ".txt", "blacklab": ".txt", "zemax": ".bsdf"}  # fmt: skip


def run_sizes(sizes, channel_counts, formats, repeats_small: int, repeats_big: int, folder):
    import brdffit as bf

    rows = []
    for n in sizes:
        reps = repeats_small if n <= 100_000 else repeats_big
        for c in channel_counts:
            m = measurement(n, c)
            arr = np.column_stack([*_angles_deg(m), m.values])
            base = folder / f"baseline-{n}-{c}.csv"
            t_save = best(lambda b=base, a=arr: np.savetxt(b, a, fmt="%.17g", delimiter=","), reps)
            t_load = best(lambda b=base: np.loadtxt(b, delimiter=","), reps)
            rows.append(dict(format="numpy savetxt/loadtxt", n=n, c=c, write=t_save,
                             read=t_load, mb=base.stat().st_size / 1e6))  # fmt: skip
            base.unlink()
            for fmt in formats:
                if fmt in ("pabopto", "zemax") and c != 1:
                    continue  # single-value formats
                path = folder / f"{fmt}-{n}-{c}{SUFFIX[fmt]}"
                t_write = (None, None)
                if fmt in WRITABLE:
                    write = lambda p=path, m=m, f=fmt: bf.write_measurement(p, m, f, overwrite=True)  # noqa: E731, E501
                    t_write = best(write, reps)
                else:
                    write_read_only(fmt, m, path)
                t_read = best(lambda p=path: bf.read_measurement(p), reps)
                back = bf.read_measurement(path)
                if fmt in WRITABLE + ("plain-csv",):  # exact round trip of the values
                    assert np.array_equal(back.values, m.values), fmt
                rows.append(dict(format=fmt, n=n, c=c, write=t_write, read=t_read,
                                 mb=path.stat().st_size / 1e6))  # fmt: skip
                print(f"  {fmt:22s} N={n:>9,d} C={c}: write {t_write[0] or float('nan'):7.3f} s"
                      f"  read {t_read[0]:7.3f} s", file=sys.stderr, flush=True)  # fmt: skip
                path.unlink()
    return rows


_MEMORY_CHILD = r"""
import json, sys, threading, time
import numpy as np
import brdffit as bf
path = sys.argv[1]
bf.read_measurement(path)  # warm: imports, polars' thread pool, page cache
def status(key):
    for line in open("/proc/self/status"):
        if line.startswith(key):
            return int(line.split()[1]) * 1024
peak_anon = [0]
done = threading.Event()
def sample():
    while not done.is_set():
        peak_anon[0] = max(peak_anon[0], status("RssAnon:"))
        time.sleep(0.001)
m = None
import gc; gc.collect()
rss0, anon0 = status("VmRSS:"), status("RssAnon:")
open("/proc/self/clear_refs", "w").write("5")  # reset VmHWM to the current RSS
t = threading.Thread(target=sample); t.start()
m = bf.read_measurement(path)
done.set(); t.join()
hwm = status("VmHWM:")
arrays = [m.wi, m.wo, m.values, m.mask, m.lines] + ([m.sigma] if m.sigma is not None else [])
print(json.dumps(dict(returned=sum(a.nbytes for a in arrays), peak=hwm - rss0,
                      peak_anon=peak_anon[0] - anon0)))
"""


def run_memory(folder) -> dict:
    import brdffit as bf

    path = folder / "merl-rgb.csv"
    bf.write_measurement(path, measurement(MERL_N, 3), overwrite=True)
    out = subprocess.run([sys.executable, "-c", _MEMORY_CHILD, str(path)], check=True,
                         capture_output=True, text=True, cwd=REPO)  # fmt: skip
    path.unlink()
    return json.loads(out.stdout.strip().splitlines()[-1])


def run_cli(folder, n: int) -> dict:
    import brdffit as bf

    sys.path.insert(0, str(REPO / "benchmarks"))
    from fit_speed import make_data  # Cook–Torrance with 2 % noise, as the fit benchmark

    _, wi, wo, y = make_data(n)
    path = folder / "merl.csv"
    bf.write_measurement(path, bf.Measurement(wi=wi, wo=wo, values=y), overwrite=True)
    env = dict(os.environ, BRDFFIT_CACHE_DIR=str(folder / "cache"))
    cmd = [sys.executable, "-m", "brdffit", "fit", str(path), "-o", str(folder / "out.json")]
    times = []
    for _ in range(3):  # the first fills the program cache
        t = time.perf_counter()
        p = subprocess.run([*cmd, "--force"], env=env, capture_output=True, text=True, cwd=REPO)
        times.append(time.perf_counter() - t)
        if p.returncode not in (0, 1):  # 1: ran, did not converge
            raise RuntimeError(f"brdffit fit failed ({p.returncode}):\n{p.stderr}")
    fit_s = re.search(r"steps, ([0-9.]+) s", p.stdout)  # the fit's own time, as printed
    t_read = best(lambda: bf.read_measurement(path), 1)[0]
    path.unlink()
    return dict(cold=times[0], warm=min(times[1:]), fit=fit_s and float(fit_s.group(1)),
                read=t_read)


def report(rows, memory, cli, args) -> str:
    lines = [
        f"Text formats, read and write (best of {args.repeats} below 10⁵ rows, "
        f"{args.repeats_big} at 1.458·10⁶; {platform.processor() or platform.machine()}, "
        f"{os.cpu_count()} cores, 1-minute load average {args.load_start:.1f} at the start, "
        f"{os.getloadavg()[0]:.1f} at the end: other jobs share the machine)",
        "",
        "| format | rows | channels | file MB | write s (CPU s) | read s (CPU s) |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        (w, w_cpu), (rd, rd_cpu) = r["write"], r["read"]
        w = "—" if w is None else f"{w:.3f} ({w_cpu:.2f})"
        lines.append(f"| {r['format']} | {r['n']:,} | {r['c']} | {r['mb']:.1f} | {w} | "
                     f"{rd:.3f} ({rd_cpu:.2f}) |")  # fmt: skip
    if memory:
        lines += ["", f"Memory, reading the {MERL_N:,}-row 3-channel native CSV: returned "
                  f"arrays {memory['returned'] / 1e6:.1f} MB; peak RSS growth "
                  f"{memory['peak'] / 1e6:.1f} MB ({memory['peak'] / memory['returned']:.2f}×), "
                  f"of which anonymous {memory['peak_anon'] / 1e6:.1f} MB "
                  f"({memory['peak_anon'] / memory['returned']:.2f}×)."]  # fmt: skip
    if cli:
        lines += ["", f"`brdffit fit merl.csv` ({MERL_N:,} rows, 1 channel, Cook–Torrance data as "
                  f"benchmarks/fit_speed.py makes them): empty cache {cli['cold']:.2f} s, warm "
                  f"cache {cli['warm']:.2f} s wall; of the warm run the fit itself (as it "
                  f"prints) {cli['fit']} s; reading the file in this process "
                  f"{cli['read']:.2f} s."]  # fmt: skip
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--smoke", action="store_true", help="10³ rows only, no memory/CLI runs")
    ap.add_argument("--rows", type=int, nargs="*", help="sizes (default 1e4 1e5 1.458e6)")
    ap.add_argument("--channels", type=int, nargs="*", default=[1, 3])
    ap.add_argument("--formats", nargs="*", default=[*WRITABLE, *READ_ONLY])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--repeats-big", type=int, default=2)
    ap.add_argument("--memory", action=argparse.BooleanOptionalAction, default=None)
    ap.add_argument("--cli", action=argparse.BooleanOptionalAction, default=None)
    ap.add_argument("--output", type=pathlib.Path, help="also write the report here")
    args = ap.parse_args(argv)
    args.load_start = os.getloadavg()[0]
    sizes = SMOKE_SIZES if args.smoke else tuple(args.rows or SIZES)
    memory_on = (not args.smoke) if args.memory is None else args.memory
    cli_on = (not args.smoke) if args.cli is None else args.cli
    with tempfile.TemporaryDirectory(prefix="brdffit-io-bench-") as tmp:
        folder = pathlib.Path(tmp)
        rows = run_sizes(sizes, args.channels, args.formats, args.repeats, args.repeats_big,
                         folder)  # fmt: skip
        memory = run_memory(folder) if memory_on else None
        cli = run_cli(folder, MERL_N) if cli_on else None
    text = report(rows, memory, cli, args)
    print(text)
    if args.output:
        args.output.write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
