"""Cost and coverage of the error estimators (``fit(..., errors=...)``), for
benchmarks/README.md, section "Error estimators".

    BRDFFIT_DATA_DIR=../shared/data/real .venv/bin/python benchmarks/error_estimators.py

Part 1 times each estimator on the Cornell Cayman file at 550 nm (1 439 samples; the log
loss fits the 1 032 positive values): the first call in the process (compiles included)
and the median of 5 calls after it. The full fit is included in every time; the
estimator's own cost is the difference to ``classic``.
"""

import statistics
import time

import numpy as np

import brdffit
import brdffit.datasets


def timed(fn, repeats: int = 5) -> tuple[float, float]:
    t = time.perf_counter()
    fn()
    first = time.perf_counter() - t
    steady = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        steady.append(time.perf_counter() - t)
    return first, statistics.median(steady)


def main() -> None:
    m = brdffit.datasets.load("cornell-cayman").select_channels("550nm")
    print(f"Cayman, 550 nm: {m.n_samples} samples, cook-torrance, loss log")
    print("| errors | first call (s) | steady state (s) | over classic (s) |")
    print("|---|---|---|---|")
    base = None
    for e, kw in (("classic", {}), ("sandwich", {}), ("cluster", {}), ("jackknife", {}),
                  ("bootstrap", {"resamples": 200})):
        first, steady = timed(lambda e=e, kw=kw: brdffit.fit(m, "cook-torrance", loss="log",
                                                             errors=e, **kw))
        base = steady if base is None else base
        print(f"| {e} | {first:.2f} | {steady:.3f} | {steady - base:+.3f} |")
    full = brdffit.datasets.load("cornell-cayman")
    first, steady = timed(lambda: brdffit.fit(full, "cook-torrance", loss="log",
                                              errors="classic"), 2)
    first_c, steady_c = timed(lambda: brdffit.fit(full, "cook-torrance", loss="log",
                                                  errors="cluster"), 2)
    print(f"all 31 bands (P = 64): classic {steady:.3f} s, cluster {steady_c:.3f} s "
          f"(first calls {first:.1f} s, {first_c:.1f} s)")
    np.set_printoptions(precision=3)


if __name__ == "__main__":
    main()
