"""A columnar binary format for large measurements and databases: numpy ``.npz``.

An uncompressed zip of ``.npy`` arrays (numpy's own format, ``numpy.savez``; the ``.npy``
layout is specified in ``numpy.lib.format``), one member per field of the Measurement::

    format          "brdffit-npz"        (0-d unicode; the first member: the content test)
    format_version  1                    (0-d int64)
    wi, wo          (N, 3) float64       unit directions, stored as they are
    values          (N, C) float64       f_r in 1/sr
    mask            (N, C) bool
    sigma           (N, C) float64       only when the measurement has it
    channels        (C,) unicode
    metadata        0-d unicode          JSON, as the native CSV stores it (minus ``source``)

Every array round-trips bit for bit (directions too, unlike the text formats, which
store angles), and reading costs about what copying the arrays does (benchmarks/README.md,
"Text file reading and writing"). It needs nothing beyond numpy and is read with
``allow_pickle=False`` (no code in the file is ever run).
"""

import json
import zipfile

import numpy as np

from .._measurement import Measurement
from ._common import (
    FormatError,
    HandOver,
    PathLike,
    atomic_write,
    build_measurement,
    check_readable,
    stored_metadata,
    to_json,
)

FORMAT_NAME = "brdffit-npz"
FORMAT_VERSION = 1
_ZIP_MAGIC = b"PK\x03\x04"
_FIRST = b"format.npy"  # the first member's name, right after its zip local header
_KINDS = {np.floating: "float", np.bool_: "bool", np.str_: "unicode", np.integer: "integer"}


def is_npz(head: bytes) -> bool:
    """Content test: a zip whose first member is ``format.npy``."""
    return head.startswith(_ZIP_MAGIC) and head[30 : 30 + len(_FIRST)] == _FIRST


def _member(f, name: str, path, *, dtype, ndim: int, optional: bool = False):
    if name not in f.files:
        if optional:
            return None
        raise FormatError(f"no member {name!r}; expected the brdffit .npz members", path)
    try:
        a = f[name]
    except (ValueError, OSError, zipfile.BadZipFile, EOFError) as e:
        raise FormatError(f"member {name!r} cannot be read ({e})", path) from None
    if a.ndim != ndim or not np.issubdtype(a.dtype, dtype):
        raise FormatError(
            f"member {name!r} is {a.dtype}{list(a.shape)}; expected a {ndim}-d "
            f"{_KINDS[dtype]} array",
            path,
        )
    return a


def read_npz(path: PathLike) -> Measurement:
    """Read a brdffit ``.npz`` measurement (see the module docstring)."""
    p = check_readable(path)
    try:
        f = np.load(p, allow_pickle=False)
    except (ValueError, OSError, zipfile.BadZipFile, EOFError) as e:
        raise FormatError(f"not a readable .npz file ({e})", path) from None
    if not isinstance(f, np.lib.npyio.NpzFile):
        raise FormatError("a single .npy array, not a brdffit .npz", path)
    with f:
        name = str(_member(f, "format", path, dtype=np.str_, ndim=0))
        if name != FORMAT_NAME:
            raise FormatError(f"format {name!r}; expected {FORMAT_NAME!r}", path)
        version = int(_member(f, "format_version", path, dtype=np.integer, ndim=0))
        if version > FORMAT_VERSION:
            raise FormatError(
                f"format_version {version} is newer than this brdffit reads "
                f"({FORMAT_VERSION}); upgrade brdffit",
                path,
            )
        try:
            metadata = json.loads(str(_member(f, "metadata", path, dtype=np.str_, ndim=0)))
        except json.JSONDecodeError as e:
            raise FormatError(f"member 'metadata' is not JSON ({e})", path) from None
        if not isinstance(metadata, dict):
            raise FormatError("member 'metadata' is not a JSON object", path)
        channels = tuple(str(c) for c in _member(f, "channels", path, dtype=np.str_, ndim=1))
        fields = {}
        for key, dtype in (("wi", np.floating), ("wo", np.floating), ("values", np.floating),
                           ("mask", np.bool_), ("sigma", np.floating)):  # fmt: skip
            a = _member(f, key, path, dtype=dtype, ndim=2, optional=key == "sigma")
            fields[key] = None if a is None else HandOver(a)  # freed once copied
    metadata.setdefault("format", FORMAT_NAME)
    metadata["source"] = str(path)
    return build_measurement(path, channels=channels, metadata=metadata, **fields)


def write_npz(path: PathLike, m: Measurement, *, overwrite: bool = False) -> None:
    """Write ``m`` as a brdffit ``.npz``, atomically (temporary file, then rename)."""
    members = {
        "format": np.array(FORMAT_NAME),
        "format_version": np.array(FORMAT_VERSION, dtype=np.int64),
        "wi": m.wi,
        "wo": m.wo,
        "values": m.values,
        "mask": m.mask,
        **({} if m.sigma is None else {"sigma": m.sigma}),
        "channels": np.array(m.channels, dtype=np.str_),
        "metadata": np.array(to_json(stored_metadata(m))),
    }

    def write(tmp: str) -> None:
        with open(tmp, "wb") as f:
            np.savez(f, **members)

    atomic_write(path, write, overwrite)
