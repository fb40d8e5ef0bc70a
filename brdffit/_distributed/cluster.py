"""The Dask client the distributed fits run on: an embedded local cluster of worker
processes, or a connection to a running scheduler; and what crosses between them (a fit
result, pickled, its model rebuilt from its parameters on first use)."""

import contextlib
import logging
import math
import pickle
from collections.abc import Iterator
from typing import Any

import numpy as np

DEFAULT_WORKERS = 2  # local cluster size when neither workers nor a scheduler is given
RETRIES = 2  # reruns of a task that raised (a lost worker's tasks are rescheduled anyway)
CONNECT_TIMEOUT_S = 10.0  # how long to wait for a scheduler given by address
CHUNKS_PER_WORKER = 4  # tasks per worker: finer balances load, coarser schedules less


class DistributedError(RuntimeError):
    """The Dask cluster failed the fits (not a measurement's fault)."""


class SchedulerError(DistributedError, ConnectionError):
    """The Dask scheduler named by address could not be reached."""


class ClusterStartError(DistributedError):
    """The embedded local cluster did not start."""


class LostWorkerError(DistributedError):
    """A task's workers died more often than the scheduler allows
    (``distributed.scheduler.allowed-failures``): its items were not fitted."""


def _import_distributed():
    try:
        import distributed
    except ImportError:
        raise ImportError(
            "distributed fits need Dask distributed: pip install 'brdffit[distributed]' "
            "(or pip install dask distributed)") from None
    return distributed


def check_workers(workers: Any, scheduler: Any) -> int | None:
    """``workers`` as a whole number ≥ 1 for a local cluster (default ``DEFAULT_WORKERS``);
    None with a scheduler, whose own workers run the fits."""
    if scheduler is not None:
        if workers is not None:
            raise ValueError("workers= sets the size of the local cluster; with scheduler= "
                             "the cluster's own workers run the fits (leave workers out)")
        return None
    if workers is None:
        return DEFAULT_WORKERS
    if isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 1:
        raise ValueError(f"workers must be a whole number ≥ 1, got {workers!r}")
    return int(workers)


@contextlib.contextmanager
def client_for(workers: int | None, scheduler: Any) -> Iterator[Any]:
    """A :class:`distributed.Client`: ``scheduler`` itself when it is one; connected to
    ``scheduler`` when it is an address (``"tcp://host:8786"``); else on a new local cluster
    of ``workers`` processes (one thread each, bound to 127.0.0.1, no dashboard), closed on
    exit."""
    distributed = _import_distributed()
    if isinstance(scheduler, distributed.Client):
        yield scheduler
        return
    if scheduler is not None:
        if not isinstance(scheduler, str) or not scheduler.strip():
            raise ValueError(f"scheduler must be an address such as 'tcp://10.0.0.5:8786' or "
                             f"a distributed.Client, got {scheduler!r}")
        try:
            client = distributed.Client(scheduler.strip(), timeout=CONNECT_TIMEOUT_S,
                                        set_as_default=False)
        except (OSError, TimeoutError, ValueError) as e:
            raise SchedulerError(
                f"cannot reach the Dask scheduler at {scheduler!r} within "
                f"{CONNECT_TIMEOUT_S:g} s ({type(e).__name__}: {e}); start one with "
                "`dask scheduler` and workers with `dask worker ADDRESS`, or leave the "
                "scheduler out for a local cluster") from None
        try:
            yield client
        finally:
            client.close()
        return
    # dashboard off; the scheduler's own HTTP endpoints (health, metrics) on a free port of
    # 127.0.0.1, not on the default 8787 another cluster may hold
    try:
        cluster = distributed.LocalCluster(
            n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
            dashboard_address=None, silence_logs=logging.ERROR,
            scheduler_kwargs={"dashboard": False, "dashboard_address": "127.0.0.1:0"})
    except (RuntimeError, OSError, TimeoutError) as e:
        raise ClusterStartError(
            f"the local Dask cluster of {workers} worker processes did not start "
            f"({type(e).__name__}: {e}); worker processes are started by re-importing the "
            "calling script, which must be a file whose work runs under `if __name__ == "
            "'__main__':`") from None
    try:
        with distributed.Client(cluster, set_as_default=False) as client:
            yield client
    finally:
        cluster.close()


def n_workers(client) -> int:
    """Worker threads the scheduler knows now (at least 1)."""
    return max(1, sum(client.nthreads().values()))


def chunks(order: list[int], n_work: int, chunk_size: int | None) -> list[list[int]]:
    """``order`` cut into consecutive chunks: ``chunk_size`` items each, default so that each
    of ``n_work`` workers gets about ``CHUNKS_PER_WORKER`` of them."""
    if chunk_size is None:
        chunk_size = max(1, math.ceil(len(order) / (n_work * CHUNKS_PER_WORKER)))
    elif isinstance(chunk_size, bool) or not isinstance(chunk_size, (int, np.integer)) \
            or chunk_size < 1:
        raise ValueError(f"chunk_size must be a whole number ≥ 1, got {chunk_size!r}")
    return [order[i:i + chunk_size] for i in range(0, len(order), chunk_size)]


def packed(part: list[tuple[int, Any]]) -> bytes:
    """A task's ``[(index, value), …]`` as one pickle: Dask would serialise a list of
    results element by element (0.29 s for 512 texel results, against 0.04 s as one
    pickle)."""
    return pickle.dumps(part, protocol=pickle.HIGHEST_PROTOCOL)


def gather_keyed(client, futures, n: int, progress=None) -> list[Any]:
    """Every chunk's :func:`packed` ``[(index, value), …]``, as each finishes, into one list
    of ``n`` slots;
    raises when a slot is missing or filled twice (never expected: Dask gives one result per
    task)."""
    distributed = _import_distributed()
    out: list[Any] = [None] * n
    seen = np.zeros(n, dtype=int)
    done = 0
    for future in distributed.as_completed(futures, loop=client.loop):
        try:
            part = future.result()
        except distributed.KilledWorker as e:
            raise LostWorkerError(
                f"task {e.task!r} was lost with its worker more than {e.allowed_failures} "
                "times (distributed.scheduler.allowed-failures): its items were not fitted; a "
                "worker usually dies of memory (give each more, or fewer items per task with "
                "chunk_size)") from None
        part = pickle.loads(part)
        for i, value in part:
            seen[i] += 1
            out[i] = value
        done += len(part)
        if progress is not None:
            progress(done)
    if not np.all(seen == 1):
        bad = np.flatnonzero(seen != 1)
        raise RuntimeError(f"distributed fit: items {bad[:10].tolist()} came back "
                           f"{seen[bad[:10]].tolist()} times (expected once each)")
    return out


# -- what crosses between worker and client ---------------------------------------------------
def portable(result):
    """``result`` with its model replaced by a :class:`Deferred` rebuild from its parameters
    (as :meth:`FitResult.from_dict` rebuilds it), so that it pickles whatever the model's
    class (a composed model's class is made at run time) and the client builds only the
    models it reads. Every other field crosses as it is: the same floats and arrays, the
    residuals included."""
    import functools

    from .._models.stack import rebuild_model
    from .._result import Deferred

    result.model = Deferred(functools.partial(rebuild_model, result.model_name,
                                              result.params, len(result.channels),
                                              result.per_channel))
    return result


def enable_cache(cache_dir: str | None) -> None:
    """JAX's persistent compilation cache at ``cache_dir`` in this (worker) process, every
    program stored however quick its compile (as the command line sets it); None: leave the
    process's setting."""
    if not cache_dir:
        return
    import jax

    jax.config.update("jax_compilation_cache_dir", cache_dir)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
