"""Fits beyond one process: a database of files, or a texture's stacked values, fitted by
worker processes on one machine or on many, under Dask distributed's scheduler; and a batch
split across the JAX devices of one process.

Why Dask distributed (and not Ray): its wheels (``dask``, ``distributed`` and their
dependencies) are pure Python, so it installs wherever brdffit does; a
:class:`distributed.LocalCluster` of worker processes starts inside the calling process in
about a second, with no separate daemon, and the same code connects to a real cluster by
its scheduler's address (``dask scheduler`` / ``dask worker`` on each host, or any of
Dask's deployments: SSH, Kubernetes, batch queues). It reschedules the tasks of a worker
that dies (``distributed.scheduler.allowed-failures``) and reruns a task that raised
(``retries``). Ray brings a compiled core and its own daemon (``ray start``) for what this
needs, a pool of processes running Python functions on numpy arrays.

How the work is laid out:

* **Files** (:func:`fit_files`): each item is fitted exactly as
  ``bf.fit(bf.read_measurement(path), model, **options)`` fits it in one process. Items are
  ordered by (format, file size), so files of one shape lie together, and cut into chunks,
  one task each; a worker fits its chunk one file after another, so every program it
  compiles serves every later file of that shape (jax's in-process cache; with
  ``compilation_cache`` the workers of one host also share compiled programs on disk).
* **Texels** (:func:`fit_many_distributed`): the shared geometry is sent to every worker
  once; the stacked values are cut into equal chunks (the last padded by repeating its last
  item), so a worker compiles ``bf.fit_many`` once and reuses it for every chunk.
* **Devices** (:func:`fit_many_devices`): one part of the batch per JAX device of this
  process, each run by its own thread under ``jax.default_device``.

Every result is keyed by its input index: a chunk whose worker died runs again elsewhere and
its results replace nothing, so every item comes back exactly once, in input order, as the
:class:`brdffit.FitResult` the single-process run gives: for files bit for bit (parameters,
statistics and residuals; ``wall_time_s`` is the worker's), for texels to round-off (an
item may be solved in another vectorised lane of its chunk than of the whole batch).
"""

from .devices import fit_many_devices
from .files import fit_files
from .texels import fit_many_distributed

__all__ = ["fit_files", "fit_many_devices", "fit_many_distributed"]
