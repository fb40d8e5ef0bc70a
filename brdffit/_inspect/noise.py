"""Noise floor and quantisation of the values, per channel.

A file that prints values with a fixed number of decimals (Cornell's ASTM tables: 1e-6),
or an ADC of few bits, puts the values on a lattice q·k. Values within a few quanta of zero
carry a relative error of order q/f — far larger than the noise elsewhere — and the
exactly-zero ones are no measurement at all (a log residual cannot use them). Per channel:

* the quantum q: the smallest positive step between distinct values, confirmed when the
  values are multiples of it (``LATTICE_SHARE`` of them within 1 % of a multiple);
* the share of exact zeros and of values within ``FEW_QUANTA`` quanta of zero;
* the noise floor: the 5th percentile of the positive values.

A channel is reported (quantised) when its values are on a lattice and the share of zeros
plus values within ``FEW_QUANTA`` quanta exceeds ``LOW_SHARE``.
"""

import numpy as np

FEW_QUANTA = 10  # "within a few quanta of zero": values ≤ this many quanta
LOW_SHARE = 0.02  # a channel is reported when more than this share of its values is low
LATTICE_SHARE = 0.95  # share of values on the lattice q·k for q to be a quantum
LATTICE_TOL = 0.01  # a value is on the lattice when within this fraction of q of q·k
MIN_STEP_REL = 1e-9  # steps below this × the largest value are rounding, not a quantum


def channel_noise(v: np.ndarray) -> dict:
    """The statistics of one channel's valid values (see the module docstring)."""
    v = v[np.isfinite(v)]
    n = len(v)
    pos = v[v > 0]
    out = {"n": int(n), "zeros": float(np.mean(v == 0)) if n else 0.0, "quantum": None,
           "on_lattice": 0.0, "low": 0.0, "floor": float(np.percentile(pos, 5)) if len(pos)
           else None, "quantised": False}
    u = np.unique(v)
    if len(u) < 3:
        return out
    steps = np.diff(u)
    steps = steps[steps > MIN_STEP_REL * max(abs(u[-1]), 1e-300)]
    if len(steps) == 0:
        return out
    q = float(steps.min())
    k = v / q
    on = float(np.mean(np.abs(k - np.rint(k)) <= LATTICE_TOL))
    low = float(np.mean(v <= FEW_QUANTA * q * (1 + 1e-9)))
    out.update(quantum=q, on_lattice=on, low=low,
               quantised=bool(on >= LATTICE_SHARE and low > LOW_SHARE))
    return out


def noise_stats(values: np.ndarray, mask: np.ndarray, channels) -> list[dict]:
    """Per channel: ``channel_noise`` of the valid values, with the channel's name."""
    return [{"channel": ch, **channel_noise(values[mask[:, c], c])}
            for c, ch in enumerate(channels)]
