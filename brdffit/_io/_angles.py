"""The writers' spherical angles, bit for bit those of
:func:`brdffit._geometry.direction_to_spherical_portable`, vectorised.

That function applies ``math.hypot`` (Python's own algorithm) and ``math.atan2`` (the C
library's) element by element, so that a file regenerates bit for bit on any CPU (numpy's
vectorised ``arctan2`` uses CPU-specific code whose last bit can differ); at ~0.2 µs per
value it costs about a second for a MERL-size file. Here:

* hypot is CPython's algorithm (``Modules/mathmodule.c``, ``vector_norm``: scaling by a
  power of two, exact squares and sums as double-length pairs, one square root and a
  differential correction) written in numpy additions, multiplications, divisions and
  square roots, which IEEE 754 defines exactly: the same bits on every CPU;
* atan2 is polars' ``arctan2``, which calls the C library's ``atan2`` element by element,
  as ``math.atan2`` does.

Elements the fast formulas do not cover (non-finite, or so small that their exponent is
below −1023) go through the element-by-element function.
"""

import numpy as np

from .._geometry import direction_to_spherical_portable
from ._table import FAST_MIN_ROWS, _polars, in_parallel

_VELTKAMP = 134217729.0  # 2**27 + 1: splits a float64 into two 26-bit halves (Dekker 1971)
_MIN_EXPONENT = -1023  # frexp exponent below which CPython rescales subnormals first
_BLOCK = 1 << 14  # rows per block: the temporaries of one block stay in the CPU cache


def _split(x):
    t = x * _VELTKAMP
    hi = t - (t - x)
    return hi, x - hi


def _exact_mul(x, y):
    """(hi, lo) with hi + lo = x·y exactly (Dekker's mul12)."""
    xh, xl = _split(x)
    yh, yl = _split(y)
    p = xh * yh
    q = xh * yl + xl * yh
    z = p + q
    return z, p - z + q + xl * yl


def _hypot_block(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``math.hypot(x, y)`` element by element, for finite x, y with max(|x|, |y|) ≥ 2⁻¹⁰²³
    or = 0 (the caller routes the rest elsewhere)."""
    ax, ay = np.abs(x), np.abs(y)
    big = np.maximum(ax, ay)
    _, e = np.frexp(big)
    scale = np.ldexp(1.0, -e)
    csum = np.ones_like(big)
    frac1 = np.zeros_like(big)
    frac2 = np.zeros_like(big)
    for v in (ax, ay):
        v = v * scale
        hi, lo = _exact_mul(v, v)
        s = csum + hi
        frac2 += hi - (s - csum)
        frac1 += lo
        csum = s
    h = np.sqrt(csum - 1.0 + (frac1 + frac2))
    hi, lo = _exact_mul(-h, h)
    s = csum + hi
    frac2 += hi - (s - csum)
    frac1 += lo
    csum = s
    with np.errstate(invalid="ignore", divide="ignore"):  # big = 0: h = 0, fixed below
        h = h + (csum - 1.0 + (frac1 + frac2)) / (2.0 * h)
        out = h / scale
    return np.where(big == 0.0, 0.0, out)


def _prepare(w: np.ndarray):
    """x, y, z as contiguous columns (zeroed where the fast formulas do not apply),
    hypot(x, y), and the indices of the rows left to the element-by-element function (None
    when there are none); block by block, in two threads for large arrays."""
    n = w.shape[0]
    x, y, z, h = (np.empty(n) for _ in range(4))
    ok = np.empty(n, dtype=bool)

    def block(a: int) -> None:
        b = slice(a, a + _BLOCK)
        xb, yb, zb = x[b], y[b], z[b]
        xb[:], yb[:], zb[:] = w[b, 0], w[b, 1], w[b, 2]
        with np.errstate(over="ignore", invalid="ignore"):
            okb = np.isfinite(xb) & np.isfinite(yb) & np.isfinite(zb)
            big = np.maximum(np.abs(xb), np.abs(yb))
            okb &= (big == 0.0) | (np.frexp(big)[1] >= _MIN_EXPONENT)
        if not okb.all():
            for c in (xb, yb, zb):
                c[~okb] = 0.0
        ok[b] = okb
        h[b] = _hypot_block(xb, yb)

    in_parallel([lambda a=a: block(a) for a in range(0, n, _BLOCK)], n)
    return x, y, z, h, (None if ok.all() else np.flatnonzero(~ok))


def spherical_angles(*ws) -> list[tuple[np.ndarray, np.ndarray]]:
    """(θ, φ) in radians of each (N, 3) array of directions in ``ws``: the bits of
    :func:`~brdffit._geometry.direction_to_spherical_portable`. The atan2 calls of all
    arrays run in one polars query, in parallel."""
    ws = [np.asarray(w, dtype=np.float64) for w in ws]
    if max(len(w) for w in ws) < FAST_MIN_ROWS:  # element by element: no polars import
        return [direction_to_spherical_portable(w) for w in ws]
    pl = _polars()
    parts = [_prepare(w) for w in ws]
    columns, fallbacks = {}, []
    for k, (x, y, z, h, rest) in enumerate(parts):
        columns |= {f"h{k}": h, f"z{k}": z, f"y{k}": y, f"x{k}": x}
        if rest is not None:
            fallbacks.append((k, rest, ws[k]))
    angles = pl.DataFrame(columns).select(
        expr
        for k in range(len(ws))
        for expr in (
            pl.arctan2(f"h{k}", f"z{k}").alias(f"theta{k}"),
            pl.arctan2(f"y{k}", f"x{k}").alias(f"phi{k}"),
        )
    )
    out = [
        (angles[f"theta{k}"].to_numpy(writable=True), angles[f"phi{k}"].to_numpy(writable=True))
        for k in range(len(ws))
    ]
    for k, rest, w in fallbacks:
        out[k][0][rest], out[k][1][rest] = direction_to_spherical_portable(w[rest])
    return out
