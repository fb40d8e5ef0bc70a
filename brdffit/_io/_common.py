"""Shared pieces of the file readers and writers: errors, atomic writes, metadata encoding.

Every reader fails on malformed input with one :class:`FormatError` (a ``ValueError``)
whose message names the file, the line (or byte offset / image part) and what was
expected. Every writer goes through :func:`atomic_write` (:mod:`brdffit._atomic`): it writes
to a temporary file beside the target and publishes it whole, so a crash never leaves a
half-written file, and never replaces an existing file unless asked (``overwrite=True``;
the CLI's ``--force``).
"""

import json
import os
import pathlib
from collections.abc import Callable
from typing import Any

import numpy as np

from .._atomic import check_target, write_atomic, write_bytes_atomic
from .._measurement import Measurement

PathLike = str | os.PathLike


class FormatError(ValueError):
    """A measurement file is malformed: the message names the file, line and what was expected.

    Attributes:
      path: the file (str), or None.
      line: 1-based line number where the problem is (None when the format has no lines).
    """

    def __init__(self, message: str, path: PathLike | None = None, line: int | None = None):
        prefix = ""
        if path is not None:
            prefix = f"{os.fspath(path)}: "
            if line is not None:
                prefix += f"line {line}: "
        super().__init__(prefix + message)
        self.path = None if path is None else os.fspath(path)
        self.line = line


class MeasurementFileNotFoundError(FormatError, FileNotFoundError):
    """The file to read does not exist (both a :class:`FormatError` and a ``FileNotFoundError``)."""


def check_readable(path: PathLike) -> pathlib.Path:
    """The path as a ``Path``; a clear error when it is missing, a folder or empty."""
    p = pathlib.Path(path)
    if not p.exists():
        raise MeasurementFileNotFoundError(f"no such file: {os.fspath(path)}")
    if p.is_dir():
        raise FormatError("is a folder, expected a measurement file", path)
    if p.stat().st_size == 0:
        raise FormatError("the file is empty", path)
    return p


UTF8_BOM = b"\xef\xbb\xbf"
UTF16_BOMS = (b"\xff\xfe", b"\xfe\xff")  # little-, big-endian


def read_text(path: pathlib.Path) -> str:
    """Whole file as text: UTF-8 (a leading byte-order mark dropped), else Latin-1.

    UTF-16 text (Windows' "Unicode" export) and binary files are a FormatError.
    """
    data = path.read_bytes()
    if data.startswith(UTF16_BOMS):
        raise FormatError("UTF-16 text; save the file as UTF-8 (or ASCII) text", path)
    data = data.removeprefix(UTF8_BOM)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        try:
            text = data.decode("latin-1")
        except UnicodeDecodeError:  # pragma: no cover - latin-1 decodes every byte
            raise FormatError(f"not a text file ({e})", path) from None
    if "\x00" in text:
        raise FormatError("contains NUL bytes: a binary file, not a text table", path)
    return text


def split_lines(text: str) -> list[str]:
    """The lines of ``text``, split at LF, CRLF or CR only.

    Not ``str.splitlines``: it also breaks at form feeds, U+0085, U+2028 and others, which
    may occur inside a line (a JSON metadata value) and would shift the line numbers that
    error messages give. The line ends are removed; a final line end gives a last "".
    """
    return text.replace("\r\n", "\n").replace("\r", "\n").split("\n")


class HandOver:
    """An array that :class:`Measurement` takes over: its first ``np.asarray`` returns the
    array and drops this reference, so a reader's array is freed as soon as Measurement has
    made its own copy. Reading a large file then peaks at one array more than it returns,
    not at all of them twice. The reader must hold no other reference (rebind its name)."""

    __slots__ = ("_array",)

    def __init__(self, array: np.ndarray):
        self._array = array

    def __array__(self, dtype=None, copy=None):
        array, self._array = self._array, None
        if array is None:
            raise RuntimeError("HandOver: the array was already taken")
        return array if dtype is None else array.astype(dtype, copy=False)


def build_measurement(path: PathLike, **fields) -> Measurement:
    """Construct a Measurement; its validation errors come back as one FormatError. Fields
    may be :class:`HandOver` arrays."""
    try:
        return Measurement(**fields)
    except FormatError:
        raise
    except ValueError as e:
        msg = str(e)
        src = os.fspath(path)
        raise FormatError(msg if msg.startswith(src) else f"{src}: {msg}") from None


def prepare_output(path: PathLike, overwrite: bool) -> pathlib.Path:
    """Check the target of a writer before any work is done."""
    p = pathlib.Path(path)
    if p.is_dir():
        raise FormatError("is a folder; give a file name to write", path)
    return check_target(p, overwrite, option="overwrite")


def atomic_write(path: PathLike, write: Callable[[str], None], overwrite: bool) -> pathlib.Path:
    """Run ``write(tmp_name)`` on a temporary file beside ``path``, then move it into place.

    The io layer's name for :func:`brdffit._atomic.write_atomic` (whose docstring lists the
    guarantees): an existing file is replaced only with ``overwrite=True``, and a failed
    write leaves neither a partial nor a temporary file.
    """
    p = prepare_output(path, overwrite)
    return write_atomic(p, write, force=overwrite, option="overwrite")


def complete_rows(m: Measurement, what: str) -> np.ndarray:
    """The samples a format without a missing-value marker writes (N,) bool: those with a
    value in every channel; a sample with only some channels masked is an error."""
    keep = m.mask.any(axis=1)
    partial = keep & ~m.mask.all(axis=1)
    if partial.any():
        i = int(np.argmax(partial))
        raise ValueError(
            f"sample {i} has some channels masked; {what} have no missing-value marker "
            "(select channels or drop the sample first)"
        )
    return keep


def write_text(path: PathLike, text: str, overwrite: bool) -> pathlib.Path:
    """Write ``text`` as UTF-8 with ``\n`` line ends, atomically (:func:`atomic_write`)."""
    p = prepare_output(path, overwrite)
    return write_bytes_atomic(p, text.encode("utf-8"), force=overwrite, option="overwrite")


# -- metadata as JSON --------------------------------------------------------------------
def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, (set, frozenset)):
        return sorted(obj)
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    if hasattr(obj, "__array__"):  # jax arrays
        return np.asarray(obj).tolist()
    raise TypeError(f"metadata value of type {type(obj).__name__} cannot be stored as JSON")


def to_json(value: Any, what: str = "metadata") -> str:
    """One-line JSON (floats by repr, so float64 round-trips exactly; NaN/inf allowed)."""
    try:
        return json.dumps(value, default=_json_default, ensure_ascii=False, allow_nan=True)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{what}: {e}") from None


def from_json(text: str) -> Any:
    """Parse JSON; text that is not JSON comes back as the stripped string itself."""
    s = text.strip()
    try:
        return json.loads(s)
    except (json.JSONDecodeError, ValueError):
        return s


def stored_metadata(m: Measurement) -> dict[str, Any]:
    """The metadata a writer stores: everything except ``source`` (the file read from)."""
    return {k: v for k, v in m.metadata.items() if k != "source"}


def parse_numbers(fields: list[str], columns, path, line_nos) -> np.ndarray:
    """float64 array of comma-split ``fields``; a non-number raises one FormatError naming
    the file, the line and the column (``columns`` cycles over the row's fields)."""
    k = len(columns)
    try:
        return np.array(fields, dtype=np.float64)
    except ValueError:
        for j, f in enumerate(fields):
            try:
                float(f)
            except ValueError:
                raise FormatError(
                    f"column {columns[j % k]}: {f.strip()!r} is not a number",
                    path,
                    line_nos[j // k],
                ) from None
        raise  # pragma: no cover - numpy and float() disagree


def parse_finite_table(fields: list[str], columns, path, line_nos) -> np.ndarray:
    """``fields`` (rows × len(columns) tokens, row-major) as a (rows, columns) float array
    (:func:`parse_numbers`); a non-finite value is an error naming its column and line."""
    k = len(columns)
    flat = parse_numbers(fields, columns, path, line_nos)
    bad = ~np.isfinite(flat)
    if bad.any():
        j = int(np.argmax(bad))
        raise FormatError(f"column {columns[j % k]}: {fields[j].strip()!r} is not a finite "
                          "number", path, line_nos[j // k])
    return flat.reshape(-1, k)
