"""Many fits at once (:func:`fit_many`): one compiled program for a batch, its small items
solved in a pool of vectorised lanes (:func:`.solver._solve_pool`)."""

import dataclasses
import math
import os
import time
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from .._losses import floor_of
from .._measurement import Measurement
from .._models import AbstractBRDF, suggest
from .._result import FitResult
from .._xla import filter_jit
from .batch_starts import _batch_starts
from .defaults import (
    BATCH_STARTS,
    CHUNK_SIZE,
    MAX_WORKERS,
    POOL_LANES,
)
from .fields import _geometry_fields, _geometry_jit
from .preparation import FIT_OPTIONS, Problem, _pad, prepare, sample_weights
from .problem import (
    _Config,
    _Data,
)
from .program import _best_start, _finish, _program_body, _start_points
from .results import _results_from
from .scale import free_scale_for, rescaled, signal_level, with_free_scale
from .solver import _solve_pool
from .start import (
    _grid_columns,
    _grid_features,
    _subsample_rows,
)
from .statistics import _h_direct, _with_statistics


def _pooled(cfg: _Config, lanes: int) -> bool:
    """Whether fit_many solves a batch in the pool of lanes: one-stage items (starts on all
    samples) with a free parameter, and lanes > 0."""
    return lanes > 0 and cfg.n_sub >= cfg.n_total and cfg.n_free > 0


def _many_body(cfg: _Config, base, shared, batched, grid_u, extra_u, chunk: int,
               lanes: int = 0):
    """The same program over a batch (traced by :func:`_program_many`, and by
    :func:`~brdffit.fit_texels`'s program, which keeps only the per-item numbers).

    One-stage problems (starts on all samples) with free parameters and ``lanes`` > 0:
    every item's starts (for a shared geometry a block of items at a time,
    :func:`.batch_starts._batch_starts`), then all items' solves in one pool of ``lanes``
    vectorised lanes (:func:`_solve_pool`), then every item's best start and final
    quantities. Otherwise ``lax.map`` over chunks of ``chunk`` vectorised fits of
    :func:`_program_body`.
    """
    columns = None
    if cfg.shared_geometry and cfg.n_grid_starts and cfg.n_sub >= cfg.n_total:
        # The start grid's model columns depend on the geometry only: once for the batch.
        columns = _grid_columns(cfg, base, shared["g"], grid_u, batched["y"].shape[1:])

    def item_data(item):
        g = shared["g"] if cfg.shared_geometry else item["g"]
        cos_i = shared["cos_i"] if cfg.shared_geometry else item["cos_i"]
        return _Data(g, item["y"], item["sigma"], cos_i, item["weight"], item["mask"])

    if not _pooled(cfg, lanes):
        def one(item):
            return _program_body(cfg, base, item_data(item), grid_u, extra_u, columns,
                                 item.get("rows"))

        # batch_size=None: a plain scan, one fit after another (each stops at its own step
        # count); chunk > 1 vectorises chunks (faster per fit on wide hardware).
        return jax.lax.map(one, batched, batch_size=None if chunk <= 1 else chunk)

    b = batched["y"].shape[0]
    if columns is not None:
        # Shared geometry: the grid's normal equations by matrix products over a block of
        # items, its costs with the samples on the last axis (benchmarks/README.md, "Fit
        # engine measurements" and "Texel batches").
        u0 = _batch_starts(cfg, shared["g"], shared["cos_i"], batched, grid_u, extra_u,
                           _grid_features(columns), lanes)
    else:
        u0 = jax.lax.map(lambda item: _start_points(cfg, base, item_data(item), grid_u,
                                                    extra_u, columns), batched,
                         batch_size=lanes)
    n_st, p = u0.shape[1:]
    pool = _Data(shared["g"] if cfg.shared_geometry else batched["g"], batched["y"],
                 batched["sigma"], shared["cos_i"] if cfg.shared_geometry else batched["cos_i"],
                 batched["weight"], batched["mask"])


    u, res, steps, jtj = _solve_pool(cfg, base, pool, u0.reshape(b * n_st, p), lanes,
                                     per_item_geometry=not cfg.shared_geometry, group=n_st)
    keep_jtj = cfg.solver == "lm"  # the pool has a free parameter (_pooled)

    def finish(a):
        item, u0_i, u_i, res_i, steps_i, jtj_i = a
        d = item_data(item)
        u_b, best, ok_b = _best_start(cfg, base, d, u0_i, u_i)
        return _finish(cfg, base, d, u_b, ok_b, jtj_i[best] if keep_jtj else None,
                       res_i[best], steps_i[best], jnp.zeros_like(steps_i[best]),
                       jnp.sum(steps_i), direct=not keep_jtj)

    def finish_chunk(a):
        # vmapped, a lax.cond per item would run both branches for every item (a
        # select): the direct JᵀJ pass runs only for chunks holding an item that needs it
        # (benchmarks/README.md, "Fit engine measurements").
        out = jax.vmap(finish)(a)
        if not keep_jtj:
            return out
        usable = out.pop("h_usable")

        def fill():
            h_d = jax.vmap(lambda item, x: _h_direct(cfg, base, item_data(item), x))(
                a[0], out["x"])
            return jnp.where(usable[:, None, None], out["H"], h_d)

        out["H"] = jax.lax.cond(jnp.all(usable), lambda: out["H"], fill)
        return _with_statistics(cfg, out)  # of the final H

    sols = (u.reshape(b, n_st, p), res.reshape(b, n_st), steps.reshape(b, n_st),
            jtj.reshape(b, n_st, p, p))
    return _map_chunks(finish_chunk, (batched, u0) + sols, lanes)


_program_many = filter_jit(_many_body)


def _map_chunks(fn, xs, size: int):
    """``fn`` (taking and returning pytrees with a leading batch axis) over chunks of
    ``size`` items of ``xs`` in a scan, the remainder as one smaller chunk: as
    ``lax.map(..., batch_size=size)``, but ``fn`` sees the whole chunk (it can branch on
    all of it, :func:`_program_many`'s finish)."""
    b = jax.tree_util.tree_leaves(xs)[0].shape[0]
    n, rest = divmod(b, size)
    outs = []
    if n:
        main = jax.tree_util.tree_map(
            lambda a: a[: n * size].reshape((n, size) + a.shape[1:]), xs)
        out = jax.lax.map(fn, main)
        outs.append(jax.tree_util.tree_map(lambda a: a.reshape((n * size,) + a.shape[2:]), out))
    if rest:
        outs.append(fn(jax.tree_util.tree_map(lambda a: a[n * size:], xs)))
    return outs[0] if len(outs) == 1 else jax.tree_util.tree_map(
        lambda *a: jnp.concatenate(a), *outs)


def fit_many(
    measurements: Sequence[Measurement] | Measurement,
    model: str | AbstractBRDF = "cook-torrance",
    *,
    values: np.ndarray | None = None,
    sigma: np.ndarray | None = None,
    chunk_size: int = CHUNK_SIZE,
    lanes: int = POOL_LANES,
    workers: int | None = None,
    **options,
) -> list[FitResult]:
    """Fit one model to many measurements at once: one compiled program, not a Python loop.

    Either a sequence of measurements (grouped by shape; one compile per shape), or one
    measurement giving the geometry (and mask) shared by a stacked batch ``values`` of shape
    (B, N, C) — the per-texel case — with optional ``sigma`` of the same shape.
    ``options`` are those of :func:`fit` (except ``per_channel``), applied to every item as
    :func:`fit` applies them to one: each item is fitted as ``fit(item, model, **options)``
    would fit it, with these differences: ``starts`` defaults to ``BATCH_STARTS`` (1: the
    best point of the start grid) rather than fit's 4, for throughput — pass ``starts=4``
    for fit's behaviour; ``weights`` is either one array shared by every item ((N,) or
    (N, C)) or a list of one such array per item; ``pad_to`` pads every item to that many
    samples, so that measurements of different sizes share one compiled program. The
    standard errors are the classic ones (``errors="classic"``, the only estimator fit_many
    takes), whatever :func:`fit`'s default would choose for an item.

    Items whose starts run on all their samples (at most ``subsample`` values, the
    per-texel case) are solved in a pool of ``lanes`` vectorised solves: a lane that
    finishes takes the next waiting solve, so the batch costs about its total number of
    steps / ``lanes`` vectorised steps and a hard item holds up no other. Larger items (or
    ``lanes=0``) run one after another through ``lax.map``, in vectorised chunks of
    ``chunk_size``. A pool batch of at least ``workers`` × ``lanes`` items is split into
    ``workers`` parts solved by as many threads at once (default: ``MAX_WORKERS`` or the
    number of CPUs, whichever is fewer; the results do not depend on it). Returns one
    FitResult per item, in order; ``wall_time_s`` of each is the batch's time divided by
    its size. For texture-sized stacked batches, :func:`~brdffit.fit_texels` fits the same
    items with the same program and returns parameter maps instead of FitResults.
    """
    if workers is None:
        workers = max(1, min(MAX_WORKERS, os.cpu_count() or 1))
    for name, value, least in (("lanes", lanes, 0), ("chunk_size", chunk_size, 1),
                               ("workers", workers, 1)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < least:
            raise ValueError(f"{name} must be a whole number ≥ {least}, got {value!r}")
    options = dict(options)  # the caller's dict is never changed; every group reads it whole
    if options.pop("per_channel", False):
        raise ValueError("fit_many does not take per_channel=True; split channels first")
    errors = options.pop("errors", None)
    if errors is not None and str(errors).strip().lower() != "classic":
        raise ValueError(f"fit_many reports classic errors only (errors='classic'), got "
                         f"errors={errors!r}: fit a measurement with fit(..., errors=...) for "
                         "robust or resampled errors")
    for k in ("groups", "resamples", "seed"):
        if options.pop(k, None) is not None:
            raise ValueError(f"fit_many does not take {k}=...: it belongs to fit's robust and "
                             "resampled errors")
    scale, albedo = options.pop("scale", "auto"), options.pop("albedo", None)
    unknown = set(options) - FIT_OPTIONS
    if unknown:
        k = sorted(unknown)[0]
        raise ValueError(f"unknown fit option '{k}'{suggest(k, FIT_OPTIONS)}; the options are: "
                         + ", ".join(sorted(FIT_OPTIONS)))
    if options.get("starts") is None and options.get("init") is None:
        options["starts"] = BATCH_STARTS
    pad_to = options.pop("pad_to", None)
    weights = options.pop("weights", None)
    if isinstance(measurements, Measurement) and values is None:
        measurements = [measurements]  # one measurement: a batch of one
    if isinstance(measurements, Measurement):
        m = measurements
        vals = np.asarray(values, dtype=float)
        if vals.ndim == 2:
            vals = vals[..., None]
        if vals.ndim != 3 or vals.shape[1:] != m.values.shape:
            raise ValueError(
                f"values must have shape (B, {m.n_samples}, {m.n_channels}) to share this "
                f"measurement's geometry, got {np.shape(values)}"
            )
        sig = None if sigma is None else np.broadcast_to(np.asarray(sigma, float), vals.shape)
        free = free_scale_for(m, scale, albedo, model, options.get("fixed"))
        if free:  # each item's level, as fit takes it (see .scale)
            s0 = np.stack([signal_level(dataclasses.replace(m, values=v)) for v in vals])
            vals = vals / s0[:, None, :]
            sig = None if sig is None else sig / s0[:, None, :]
        if isinstance(weights, (list, tuple)):
            raise ValueError("weights of a stacked batch are one array shared by every item")
        n_orig = m.n_samples
        if pad_to is not None and int(pad_to) > n_orig:
            k = int(pad_to) - n_orig
            m = _pad(m, int(pad_to))
            weights = _padded_weights(weights, int(pad_to))
            vals = np.concatenate([vals, np.ones((vals.shape[0], k, vals.shape[2]))], axis=1)
            sig = None if sig is None else np.concatenate(
                [sig, np.ones((sig.shape[0], k, sig.shape[2]))], axis=1)
        res = _fit_batch([m], vals, sig, model, True, chunk_size, lanes, options,
                         weights=[weights], n_orig=[n_orig], workers=workers)
        if free:
            res = [with_free_scale(r, measurements, s0[i], albedo) for i, r in enumerate(res)]
        return res
    ms = list(measurements)
    if not ms:
        return []
    for i, m in enumerate(ms):
        if not isinstance(m, Measurement):
            raise ValueError(f"measurements[{i}] is a {type(m).__name__}, not a Measurement")
    if isinstance(weights, (list, tuple)):
        if len(weights) != len(ms):
            raise ValueError(f"weights: a list of {len(weights)} arrays for {len(ms)} "
                             "measurements (give one per item, or one array for all)")
        item_weights = list(weights)
    else:
        item_weights = [weights] * len(ms)
    n_orig = [m.n_samples for m in ms]
    # items of unknown scale: fitted divided by their level, the scale profiled out after
    fixed = options.get("fixed")
    levels = [signal_level(m) if free_scale_for(m, scale, albedo, model, fixed) else None
              for m in ms]
    originals = list(ms)
    ms = [m if s0 is None else rescaled(m, s0) for m, s0 in zip(ms, levels, strict=True)]
    if pad_to is not None:
        ms = [_pad(m, int(pad_to)) if int(pad_to) > m.n_samples else m for m in ms]
        item_weights = [_padded_weights(w, int(pad_to)) for w in item_weights]
    groups: dict[tuple, list[int]] = {}
    for i, m in enumerate(ms):
        key = (m.n_samples, m.n_channels, m.sigma is not None, m.channels)
        groups.setdefault(key, []).append(i)
    out: list[FitResult | None] = [None] * len(ms)
    for idx in groups.values():
        group = [ms[i] for i in idx]
        first = group[0]
        same_geo = all(
            np.array_equal(g.wi, first.wi) and np.array_equal(g.wo, first.wo) for g in group
        )
        vals = np.stack([g.values for g in group])
        sig = None if first.sigma is None else np.stack([g.sigma for g in group])
        masks = np.stack([g.mask for g in group])
        res = _fit_batch(group, vals, sig, model, same_geo, chunk_size, lanes, options,
                         masks=masks, weights=[item_weights[i] for i in idx],
                         n_orig=[n_orig[i] for i in idx], workers=workers)
        for i, r in zip(idx, res, strict=True):
            out[i] = r if levels[i] is None else with_free_scale(r, originals[i], levels[i],
                                                                 albedo)
    return out  # type: ignore[return-value]


def _padded_weights(weights, n: int):
    """Weights (N₀,) or (N₀, C) extended by ones to ``n`` rows (the padding rows of pad_to)."""
    if weights is None:
        return None
    w = np.asarray(weights, dtype=float)
    if w.ndim == 0 or w.shape[0] >= n:
        return w
    return np.concatenate([w, np.ones((n - w.shape[0],) + w.shape[1:])])


def _run_many(cfg: _Config, prob: Problem, shared_d: dict, batched: dict, chunk: int,
              lanes: int, workers: int) -> dict:
    """:func:`_program_many` over the batch, its outputs as numpy arrays.

    A pool batch of at least ``workers`` × ``lanes`` items is cut into ``workers`` equal
    parts (the last padded by repeating its final item: one compiled program for all), run
    by that many threads at once. XLA runs one program's small loops on one core most of
    the time, so two programs keep both cores of a 2-core machine busy (benchmarks/README.md,
    "Fit engine constants" #workers). jax compiles the program once for concurrent first
    calls.
    """
    b = batched["y"].shape[0]
    parts = min(workers, b // lanes) if _pooled(cfg, lanes) else 1

    def run(part: dict) -> dict:
        out = _program_many(cfg, prob.base, shared_d, part, prob.grid_u, prob.extra_u,
                            chunk, lanes)
        return jax.tree_util.tree_map(np.asarray, out)

    if parts <= 1:
        return run(batched)
    size = -(-b // parts)
    pad = size * parts - b
    if pad:
        batched = jax.tree_util.tree_map(
            lambda a: jnp.concatenate([a, jnp.repeat(a[-1:], pad, axis=0)]), batched)
    pieces = [jax.tree_util.tree_map(lambda a, i=i: a[i * size:(i + 1) * size], batched)
              for i in range(parts)]
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max_workers=parts) as ex:
        outs = list(ex.map(run, pieces))
    return jax.tree_util.tree_map(lambda *a: np.concatenate(a)[:b], *outs)


def _fit_batch(ms: list[Measurement], vals, sig, model, shared, chunk, lanes, options,
               masks=None, weights=None, n_orig=None, workers=1) -> list[FitResult]:
    """Fit the B items ``vals`` (B, N, C) of one shape: ``ms`` their measurements (one, when
    ``shared``: the geometry all items share), ``weights``/``n_orig`` per measurement."""
    t0 = time.perf_counter()
    first = ms[0]
    b = vals.shape[0]
    if masks is None:
        masks = np.broadcast_to(first.mask, vals.shape)
    masks = masks & np.isfinite(vals)
    # One problem built from the first item fixes the static configuration (and checks the
    # options as fit does).
    proto = Measurement(
        wi=first.wi, wo=first.wo, values=np.where(masks[0], vals[0], 0.0),
        sigma=None if sig is None else np.where(masks[0], sig[0], 1.0),
        channels=first.channels, mask=masks[0], metadata=first.metadata,
    )
    prob = prepare(proto, model, weights=weights[0], **options)
    cfg = dataclasses.replace(prob.cfg, shared_geometry=shared)
    # Per-item masks, built as prepare built the prototype's (max_theta, positive data).
    item_masks = masks.copy()
    max_theta = options.get("max_theta")
    if max_theta is not None:
        c_max = math.cos(math.radians(float(max_theta))) - 1e-12
        for i in range(b):
            m = first if shared else ms[i]
            keep = (m.wi[:, 2] >= c_max) & (m.wo[:, 2] >= c_max)
            item_masks[i] &= keep[:, None]
    if prob.loss.positive_data:
        item_masks &= vals > 0
    n_items = item_masks.reshape(b, -1).sum(axis=1)
    if np.any(n_items <= cfg.n_free):
        i = int(np.argmax(n_items <= cfg.n_free))
        raise ValueError(f"batch item {i} has only {n_items[i]} valid values to fit")
    # Each item's weights as fit would build them (given, or its own solid angles for ngan).
    n = vals.shape[1]
    # per-item weights (a list of several arrays) are kept even when the geometry is shared
    own = len(weights) == b and any(w is not weights[0] for w in weights[1:])
    if shared and not own:
        w = np.broadcast_to(prob.data.weight, vals.shape)
    else:
        w = np.stack([
            sample_weights(weights[i], m.metadata, prob.loss, n, n_orig[i], vals.shape[1:],
                           item_masks[i])
            for i, m in ((i, ms[i] if len(ms) == b else first) for i in range(b))])
    batched = {
        "y": jnp.asarray(np.where(item_masks, vals, 1.0)),
        "sigma": jnp.asarray(
            np.stack([np.broadcast_to(floor_of(v, k, prob.loss, g.wi, g.wo), v.shape)
                      for v, k, g in zip(vals, item_masks, ms if len(ms) == b else [first] * b,
                                         strict=True)]) if prob.loss.floored  # as prepare
            else np.where(item_masks, sig, 1.0) if sig is not None else np.ones_like(vals)),
        "weight": jnp.asarray(w),
        "mask": jnp.asarray(item_masks),
    }
    if cfg.n_sub < cfg.n_total:  # each item's start-finding rows, as fit chooses them
        batched["rows"] = jnp.asarray(np.stack([_subsample_rows(m, cfg.n_sub)
                                                for m in item_masks]))
    shared_d = {}
    if shared:
        shared_d = {"g": prob.data.g, "cos_i": prob.data.cos_i}
    else:
        fields = _geometry_fields(prob.base)
        geos = [_geometry_jit(jnp.asarray(m.wi), jnp.asarray(m.wo), fields=fields) for m in ms]
        batched["g"] = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *geos)
        batched["cos_i"] = jnp.stack([jnp.asarray(m.wi[:, 2]) for m in ms])
    out = _run_many(cfg, prob, shared_d, batched, int(max(1, min(chunk, b))),
                    int(min(lanes, b)), workers)
    wall = (time.perf_counter() - t0) / b
    if shared:
        cos_i = np.broadcast_to(first.wi[:, 2], item_masks.shape[:2])
        cos_o = np.broadcast_to(first.wo[:, 2], item_masks.shape[:2])
    else:
        cos_i = np.stack([m.wi[:, 2] for m in ms])
        cos_o = np.stack([m.wo[:, 2] for m in ms])
    n_orig = n_orig * b if shared else n_orig
    return _results_from(dataclasses.replace(prob, cfg=cfg), out, wall, item_masks, vals, sig,
                         cos_i, cos_o, n_orig=n_orig,
                         wi=None if shared else np.stack([m.wi for m in ms]),
                         wo=None if shared else np.stack([m.wo for m in ms]))
