"""A stacked batch (texels sharing one geometry) fitted by Dask workers
(:func:`fit_many_distributed`)."""

import uuid
from typing import Any

import numpy as np

from .cluster import (
    RETRIES,
    check_workers,
    chunks,
    client_for,
    enable_cache,
    gather_keyed,
    n_workers,
    packed,
    portable,
)


def equal_parts(b: int, size: int) -> list[tuple[int, int]]:
    """``(start, stop)`` of ``ceil(b / size)`` consecutive parts of ``size`` items; the last
    may be shorter (its caller pads it)."""
    return [(s, min(b, s + size)) for s in range(0, b, size)]


def padded(a: np.ndarray | None, size: int) -> np.ndarray | None:
    """``a`` (k, …) extended to ``size`` rows by repeating its last row: every part then has
    the shape the first one compiled for (a repeated item is a valid fit, discarded)."""
    if a is None or a.shape[0] == size:
        return a
    return np.concatenate([a, np.repeat(a[-1:], size - a.shape[0], axis=0)])


def _fit_values(start, n_real, geometry, model, values, sigma, options, cache_dir):
    """Worker side: ``fit_many(geometry, model, values=values, sigma=sigma, **options)``;
    the first ``n_real`` results, keyed ``start + k``."""
    enable_cache(cache_dir)
    from .._fit import fit_many

    res = fit_many(geometry, model, values=values, sigma=sigma, **options)
    return packed([(start + k, portable(r)) for k, r in enumerate(res[:n_real])])


def fit_many_distributed(
    measurement,
    model: Any = "cook-torrance",
    *,
    values: np.ndarray,
    sigma: np.ndarray | None = None,
    workers: int | None = None,
    scheduler: Any = None,
    chunk_size: int | None = None,
    threads: int | None = None,
    retries: int = RETRIES,
    compilation_cache: str | None = None,
    progress=None,
    **options: Any,
) -> list[Any]:
    """:func:`brdffit.fit_many` of a stacked batch on Dask workers: ``values`` (B, N, C)
    sharing ``measurement``'s geometry (and mask), cut into chunks of ``chunk_size`` items
    (default: about 4 per worker), each chunk fitted by
    ``fit_many(measurement, model, values=chunk, sigma=…, **options)`` on a worker.

    The geometry is sent to every worker once. Every chunk has the same size (the last is
    padded by repeating its last item, whose extra results are dropped), so each worker
    compiles one program and reuses it. The results are those of one ``fit_many`` over the
    whole batch to round-off: in a chunk an item may be solved in another vectorised lane,
    whose arithmetic can differ in the last bit (measured: at most 4e-16 relative, in one
    texel of 64).

    ``workers``, ``scheduler``, ``retries``, ``compilation_cache`` and ``progress`` are
    those of :func:`fit_files`; ``threads`` is fit_many's own ``workers`` (threads solving
    parts of a chunk at once inside one worker); ``options`` are fit_many's. Returns one
    :class:`brdffit.FitResult` per item, in order.
    """
    from .._measurement import Measurement

    if not isinstance(measurement, Measurement):
        raise ValueError(f"measurement must be a Measurement (the geometry every item "
                         f"shares), got {type(measurement).__name__}")
    vals = np.asarray(values, dtype=float)
    if vals.ndim == 2:
        vals = vals[..., None]
    if vals.ndim != 3 or vals.shape[1:] != measurement.values.shape:
        raise ValueError(f"values must have shape (B, {measurement.n_samples}, "
                         f"{measurement.n_channels}) to share this measurement's geometry, "
                         f"got {np.shape(values)}")
    sig = None if sigma is None else np.broadcast_to(np.asarray(sigma, float), vals.shape)
    if isinstance(retries, bool) or not isinstance(retries, int) or retries < 0:
        raise ValueError(f"retries must be a whole number ≥ 0, got {retries!r}")
    if threads is not None:
        options["workers"] = threads
    local = check_workers(workers, scheduler)
    b = vals.shape[0]
    if b == 0:
        return []
    run = uuid.uuid4().hex[:12]
    with client_for(local, scheduler) as client:
        n_work = local or n_workers(client)
        size = len(chunks(list(range(b)), n_work, chunk_size)[0])
        geometry = client.scatter(measurement, broadcast=True)
        futures = []
        for k, (s, e) in enumerate(equal_parts(b, size)):
            futures.append(client.submit(
                _fit_values, s, e - s, geometry, model, padded(vals[s:e], size),
                padded(None if sig is None else np.ascontiguousarray(sig[s:e]), size),
                options, compilation_cache, retries=retries, pure=False,
                key=f"brdffit-fit-many-{run}-{k}"))
        return gather_keyed(client, futures, b, progress)
