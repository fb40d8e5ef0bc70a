"""A database of measurement files fitted by Dask workers (:func:`fit_files`)."""

import inspect
import os
import uuid
from collections.abc import Callable, Sequence
from typing import Any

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

ON_ERROR = ("raise", "return")


def _fit_chunk(items, model, file_format, channels, options, options_for, cache_dir):
    """Worker side: fit ``items`` (``[(index, path), …]``) one after another, each as
    ``fit(read_measurement(path), model, **options)``; a file's bad input (ValueError,
    OSError) becomes that item's error record, as the command line's batch reports it."""
    enable_cache(cache_dir)
    from .._fit import fit
    from .._io import read_measurement

    out = []
    for i, path in items:
        try:
            m = read_measurement(path, format=file_format)
            if channels is not None:
                m = m.select_channels(list(channels))
            opts = options if options_for is None else options_for(m, options)
            out.append((i, ("ok", portable(fit(m, model, **opts)))))
        except (ValueError, OSError) as e:
            kind = "OSError" if isinstance(e, OSError) else "ValueError"
            out.append((i, ("error", kind, str(e))))
    return packed(out)


def _check_options(options: dict[str, Any]) -> None:
    """Unknown keyword → the ValueError :func:`brdffit.fit` would raise, before any work."""
    from .._fit import fit
    from .._models import suggest

    known = set(inspect.signature(fit).parameters) - {"measurement", "model"}
    for k in options:
        if k not in known:
            raise ValueError(f"unknown fit option '{k}'{suggest(k, sorted(known))}; the "
                             f"options are: {', '.join(sorted(known))}")


def _size(path: str) -> int:
    try:
        return os.stat(path).st_size
    except OSError:  # not visible here (a remote worker may see it); its worker reports it
        return 0


def fit_files(
    paths: Sequence[str | os.PathLike],
    model: Any = "cook-torrance",
    *,
    workers: int | None = None,
    scheduler: Any = None,
    format: str | None = None,  # noqa: A002 — read_measurement's own keyword
    channels: Sequence[str | int] | None = None,
    options_for: Callable[[Any, dict[str, Any]], dict[str, Any]] | None = None,
    chunk_size: int | None = None,
    retries: int = RETRIES,
    on_error: str = "raise",
    compilation_cache: str | None = None,
    progress: Callable[[int], None] | None = None,
    **options: Any,
) -> list[Any]:
    """Fit one model to many measurement files on Dask workers; each item comes back as
    ``fit(read_measurement(path, format=format), model, **options)`` gives it in one
    process.

    Arguments:
      paths: the files; each must be readable by the workers at that path (on several
        hosts: a shared file system).
      model: a registry name or a model instance, as :func:`brdffit.fit` takes it.
      workers: worker processes of the embedded local cluster (default 2; one thread each,
        on 127.0.0.1, no dashboard). Not with ``scheduler``.
      scheduler: a running Dask scheduler's address (``"tcp://10.0.0.5:8786"``) or a
        :class:`distributed.Client`: its workers run the fits.
      format, channels: how each file is read (:func:`brdffit.read_measurement`'s
        ``format``; the channels kept, by name or position).
      options_for: ``options_for(measurement, options)`` → the options for that file
        (run on the worker; picklable, e.g. a module-level function); default: ``options``.
      chunk_size: files per task (default: about 4 tasks per worker). Files are ordered by
        format and size first, so a chunk's files share their compiled programs.
      retries: reruns of a task that raised (a lost worker's tasks are rescheduled by the
        scheduler whatever this is, up to ``distributed.scheduler.allowed-failures``).
      on_error: ``"raise"`` the first bad file's error (ValueError or OSError, naming the
        file), or ``"return"`` it in that file's place.
      compilation_cache: a folder for JAX's persistent compilation cache in every worker
        (the workers of one host then compile each program once between them).
      progress: called with the number of files done after each task finishes.
      options: :func:`brdffit.fit`'s keyword options.

    Returns one :class:`brdffit.FitResult` per path, in input order (an exception in a bad
    file's place with ``on_error="return"``).
    """
    if on_error not in ON_ERROR:
        raise ValueError(f"on_error must be 'raise' or 'return', got {on_error!r}")
    if isinstance(retries, bool) or not isinstance(retries, int) or retries < 0:
        raise ValueError(f"retries must be a whole number ≥ 0, got {retries!r}")
    if isinstance(paths, (str, os.PathLike)):
        paths = [paths]
    paths = [os.path.abspath(os.fspath(p)) for p in paths]
    if isinstance(model, str):
        from .._models import model_class

        model_class(model)  # an unknown name fails here, not on every worker
    _check_options(options)
    local = check_workers(workers, scheduler)
    if not paths:
        return []
    order = sorted(range(len(paths)), key=lambda i: (os.path.splitext(paths[i])[1].lower(),
                                                     _size(paths[i]), i))
    channels = None if channels is None else list(channels)
    run = uuid.uuid4().hex[:12]
    with client_for(local, scheduler) as client:
        parts = chunks(order, local or n_workers(client), chunk_size)
        futures = [
            client.submit(_fit_chunk, [(i, paths[i]) for i in part], model, format, channels,
                          options, options_for, compilation_cache, retries=retries,
                          pure=False, key=f"brdffit-fit-files-{run}-{k}")
            for k, part in enumerate(parts)]
        records = gather_keyed(client, futures, len(paths), progress)
    results: list[Any] = []
    for record in records:
        if record[0] == "ok":
            results.append(record[1])
            continue
        err = (OSError if record[1] == "OSError" else ValueError)(record[2])
        if on_error == "raise":
            raise err
        results.append(err)
    return results
