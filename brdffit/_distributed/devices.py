"""A stacked batch split across the JAX devices of this process (:func:`fit_many_devices`).

One part of the batch per device, each fitted by its own thread as
``fit_many(measurement, model, values=part)`` under ``jax.default_device(device)``: every
array the part's program makes is placed on that device, and its program is compiled for it.
This is chosen over one program with the item axis sharded by ``jax.sharding``
(``NamedSharding(mesh, P("items"))``) because fit_many's pool of lanes hands each freed lane
the next waiting item of the whole batch — a gather across the item axis that a
partitioned program would turn into traffic between the devices every step — and because
sharded solves inside one process have been reported to fail or hang with lineax/optimistix
on CPU (github.com/patrick-kidger/lineax, #185). Split parts keep each device's program
the one-device program, so each item's result is the one-device result, to the last bit
of a vectorised lane (see :func:`fit_many_distributed`; tested on a CPU forced to two devices with
``XLA_FLAGS=--xla_force_host_platform_device_count=2``). For devices on several hosts, or
one process per device, use :func:`fit_many_distributed` with one Dask worker per device.
"""

import threading
from collections.abc import Sequence
from typing import Any

import numpy as np

from .texels import equal_parts, padded


def _devices(devices) -> list[Any]:
    import jax

    if devices is None:
        return list(jax.devices())
    if isinstance(devices, (int, np.integer)) and not isinstance(devices, bool):
        available = jax.devices()
        if not 1 <= devices <= len(available):
            raise ValueError(f"devices={devices}: this process has {len(available)} JAX "
                             f"device(s) ({jax.default_backend()})")
        return list(available[:devices])
    out = list(devices)
    if not out or not all(isinstance(d, jax.Device) for d in out):
        raise ValueError("devices must be a number of devices or a list of jax.Device "
                         f"objects, got {devices!r}")
    return out


def fit_many_devices(
    measurement,
    model: Any = "cook-torrance",
    *,
    values: np.ndarray,
    sigma: np.ndarray | None = None,
    devices: int | Sequence[Any] | None = None,
    **options: Any,
) -> list[Any]:
    """:func:`brdffit.fit_many` of a stacked batch ``values`` (B, N, C) with ``measurement``'s
    shared geometry, split into one equal part per device (default: every device of
    ``jax.devices()``; an int: the first that many), each part fitted on its device by its
    own thread. Parts have equal sizes (the last padded by repeating its last item, whose
    extra results are dropped), so each device compiles one program. ``options`` are
    fit_many's. Returns one :class:`brdffit.FitResult` per item, in order, as one
    ``fit_many`` over the whole batch on one device gives them (to round-off).
    """
    import jax

    from .._fit import fit_many

    devs = _devices(devices)
    vals = np.asarray(values, dtype=float)
    if vals.ndim == 2:
        vals = vals[..., None]
    sig = None if sigma is None else np.broadcast_to(np.asarray(sigma, float), vals.shape)
    b = vals.shape[0]
    if len(devs) == 1 or b <= 1:
        with jax.default_device(devs[0]):
            return fit_many(measurement, model, values=vals, sigma=sig, **options)
    size = -(-b // len(devs))
    parts = equal_parts(b, size)
    out: list[Any] = [None] * len(parts)
    failed: list[BaseException] = []

    def run(k: int, s: int, e: int) -> None:
        try:
            with jax.default_device(devs[k]):
                res = fit_many(measurement, model, values=padded(vals[s:e], size),
                               sigma=padded(None if sig is None else sig[s:e], size),
                               **options)
            out[k] = res[:e - s]
        except BaseException as err:  # noqa: BLE001 — re-raised in the caller's thread
            failed.append(err)

    threads = [threading.Thread(target=run, args=(k, s, e), name=f"brdffit-device-{k}")
               for k, (s, e) in enumerate(parts)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    if failed:
        raise failed[0]
    return [r for part in out for r in part]
