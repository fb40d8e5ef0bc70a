"""The single-fit programs (starts, solves), serialised (``jax.export``) next to jax's
compilation cache.

A process that fits one file (the CLI) spends much of its time tracing the fit programs;
with jax's persistent compilation cache on, each traced program is stored once under
``<cache dir>/brdffit-programs/`` (``<key>-starts.jaxexport``, ``<key>-solves.jaxexport``)
and later processes deserialise them. ``_fit._run_program`` uses these helpers."""

import contextlib
from typing import Any

import jax

from ._fit_problem import _Config

EXPORT_SUBDIR = "brdffit-programs"  # under jax's compilation cache dir
_EXPORTED: dict[str, Any] = {}  # key -> jitted call of the deserialised program (per process)
_SOURCES_DIGEST: list[str] = []  # hash of brdffit's sources, computed once per process


def _export_dir() -> str | None:
    """Where serialised fit programs live: a subfolder of jax's persistent cache (when on)."""
    import os

    root = jax.config.jax_compilation_cache_dir
    if not root:
        return None
    return os.path.join(root, EXPORT_SUBDIR)


def _sources_digest() -> str:
    """sha256 of every brdffit source file: any change of the code gives new keys."""
    if not _SOURCES_DIGEST:
        import hashlib
        import pathlib

        h = hashlib.sha256()
        for f in sorted(pathlib.Path(__file__).parent.rglob("*.py")):
            h.update(f.as_posix().encode())
            h.update(f.read_bytes())
        _SOURCES_DIGEST.append(h.hexdigest())
    return _SOURCES_DIGEST[0]


def _export_key(cfg: _Config, static, treedef, leaves) -> str:
    """Hash of everything the traced program depends on: config, static model fields, the
    pytree structure, leaf shapes/dtypes, brdffit's sources and the jax version/backend."""
    import hashlib

    h = hashlib.sha256()
    for part in (repr(cfg), repr(static), repr(treedef), jax.__version__,
                 jax.default_backend(), str(jax.config.jax_enable_x64), _sources_digest()):
        h.update(part.encode())
        h.update(b"\0")
    for a in leaves:
        h.update(f"{a.shape}{a.dtype};".encode())
    return h.hexdigest()[:32]


def _load_or_export(path: str, flat, leaves):
    """The exported program at ``path``, else export it (trace once) and store it there."""
    import os

    if os.path.exists(path):
        try:
            with open(path, "rb") as fh:
                return jax.export.deserialize(bytearray(fh.read()))
        except Exception:  # noqa: BLE001 — unreadable or stale: export it again
            pass
    exp = jax.export.export(jax.jit(flat))(*leaves)
    tmp = f"{path}.{os.getpid()}.tmp"
    try:
        os.makedirs(os.path.dirname(path), exist_ok=True)
        with open(tmp, "wb") as fh:
            fh.write(exp.serialize())
        os.replace(tmp, path)  # atomic: concurrent processes never read half a file
    except Exception:  # noqa: BLE001 — a read-only cache (or no flatbuffers): run it unsaved
        with contextlib.suppress(OSError):
            os.remove(tmp)
    return exp
