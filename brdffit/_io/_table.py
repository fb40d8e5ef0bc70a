"""The bulk numbers of the text formats, parsed and formatted by compiled code.

Every text reader has two passes over the numbers:

* a **fast pass** (this module): polars' multi-threaded CSV reader for comma-separated
  tables (native CSV, plain lab CSV, ASTM) and for whitespace tables whose fields are
  separated by single tabs or spaces (ALTA text, pab-opto, Black Lab), ``numpy.fromstring``
  for other whitespace tables (Zemax parses each of its rows with numpy itself). It
  accepts a file only when the result is certainly what the line-by-line pass would give:
  every field a finite number (or, where the format allows it, empty), every line with
  exactly the expected number of fields, no blank or comment lines among the rows (so row
  ``i`` is file line ``first + i``);
* the **line-by-line pass** (each format's module), which runs only when the fast pass
  declines, and gives the error message naming file, line and column. Small files (below
  :data:`FAST_MIN_BYTES`) take it directly: it is faster than importing polars.

Floats are read correctly rounded (polars' parser, like ``float()``, gives the nearest
float64) and written as the shortest decimal that reads back to the same float64 (the
``repr`` rule; polars formats them so), so a write/read round trip is exact.

Measured against numpy's text paths (``np.loadtxt``, ``np.savetxt``) in
benchmarks/README.md, "Text file reading and writing".
"""

import io
import os
import pathlib
import sys
import warnings
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any, BinaryIO

import numpy as np

from ._common import UTF8_BOM, UTF16_BOMS

HEAD_BYTES = 1 << 20  # a file's head (metadata, header row) is read and parsed in Python
# Below these sizes the line-by-line passes are faster than importing polars (~0.2 s), so
# small files (most lab files) never import it.
FAST_MIN_BYTES = 1 << 20  # file size from which a reader tries the compiled pass
FAST_MIN_ROWS = 20_000  # rows from which a writer formats through polars
COUNT_CHUNK = 1 << 24  # bytes per read when counting separators
PARALLEL_MIN = 100_000  # rows from which the per-column numpy work runs in two threads
BLOCK = 1 << 16  # rows per block of that work (a multiple of every SIMD width)
_LF = ord("\n")
_IS_SPACE = np.zeros(256, dtype=bool)  # byte → is it whitespace (str.split()'s, in ASCII)
_IS_SPACE[list(b" \t\n\r\x0b\x0c")] = True


# polars' allocator (jemalloc) keeps freed pages for ~10 s by default; returned at once, a
# MERL-size 3-channel read peaks at 1.7x its arrays instead of 2.0x (benchmarks/README.md).
# Read by jemalloc when polars loads; set only for that import, only if the user has not.
_JEMALLOC_CONF = ("_RJEM_MALLOC_CONF", "dirty_decay_ms:0,muzzy_decay_ms:0")


def _polars():
    """polars, imported on first use (small files never need it)."""
    if "polars" not in sys.modules and _JEMALLOC_CONF[0] not in os.environ:
        os.environ[_JEMALLOC_CONF[0]] = _JEMALLOC_CONF[1]
        try:
            import polars
        finally:
            del os.environ[_JEMALLOC_CONF[0]]
    import polars

    return polars


def read_head(path: pathlib.Path) -> list[str] | None:
    """The complete lines of the first :data:`HEAD_BYTES` of ``path`` (line ends removed),
    or None when they cannot be split the way the fast pass counts lines (LF or CRLF line
    ends only, UTF-8 text without NUL bytes)."""
    with open(path, "rb") as f:
        data = f.read(HEAD_BYTES)
    if data.startswith(UTF16_BOMS) or b"\x00" in data:
        return None
    data = data.removeprefix(UTF8_BOM)
    data = data[: data.rfind(b"\n") + 1].replace(b"\r\n", b"\n")  # complete lines only
    if not data or b"\r" in data:  # a CR-only line end: lines counted differently
        return None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        return None
    return text.split("\n")[:-1]


def _count(path: pathlib.Path, byte: bytes, skip_lines: int) -> int:
    """How many times ``byte`` occurs in ``path`` after its first ``skip_lines`` lines."""
    total, skipping = 0, skip_lines
    with open(path, "rb") as f:
        while chunk := f.read(COUNT_CHUNK):
            start = 0
            while skipping and start < len(chunk):
                nl = chunk.find(b"\n", start)
                if nl < 0:
                    start = len(chunk)
                    break
                start, skipping = nl + 1, skipping - 1
            total += chunk.count(byte, start)
    return total


def read_csv_columns(
    path: pathlib.Path, skip_lines: int, n_fields: int, *, allow_empty: bool
) -> tuple[list[np.ndarray], list[np.ndarray] | None] | None:
    """The comma-separated rows of ``path`` after its first ``skip_lines`` lines, as
    ``n_fields`` float64 columns, and per column a bool array "the field was empty" (None
    when no field was). None when the fast pass declines (see the module docstring); an
    empty field declines too unless ``allow_empty``.

    Empty fields and short lines both come back from polars as nulls, so when there are
    nulls the separators are counted: ``rows × (n_fields − 1)`` commas means every line
    has exactly ``n_fields`` fields (longer lines are already an error in polars).
    """
    names = [f"c{j}" for j in range(n_fields)]
    pl = _polars()
    try:
        df = pl.read_csv(
            path,
            has_header=False,
            skip_lines=skip_lines,
            schema=dict.fromkeys(names, pl.Float64),
            quote_char=None,  # quotes are not part of a number in these formats
            raise_if_empty=True,
        )
    except Exception:  # any parse error: the line-by-line pass names it
        return None
    n = df.height
    if n == 0:
        return None
    any_null = any(df[c].null_count() for c in names)
    if any_null and (not allow_empty or _count(path, b",", skip_lines) != n * (n_fields - 1)):
        return None
    empty = [df[c].is_null().to_numpy() for c in names] if any_null else None
    cols = [df[c].to_numpy() for c in names]  # zero-copy without nulls; NaN at nulls
    del df
    for j, col in enumerate(cols):
        finite = np.isfinite(col)
        if empty is not None:
            finite |= empty[j]
        if not finite.all():
            return None
    return cols, empty


def _parse_separated(text: str, separator: str, n_rows: int, n_fields: int):
    """Rows of numbers separated by single ``separator`` characters, by polars; None when
    any field is not a finite number."""
    pl = _polars()
    try:
        df = pl.read_csv(
            io.BytesIO(text.encode("ascii")),
            has_header=False,
            separator=separator,
            schema={f"c{j}": pl.Float64 for j in range(n_fields)},
            quote_char=None,
        )
    except Exception:  # any parse error: numpy's pass below, then the line-by-line one
        return None
    if df.height != n_rows or any(df[c].null_count() for c in df.columns):
        return None
    out = df.to_numpy()
    return out if np.isfinite(out).all() else None


def parse_rows(rows: list[str], n_fields: int) -> np.ndarray | None:
    """Stripped text ``rows`` of whitespace-separated numbers as an (rows, n_fields) float64
    array, by polars when the fields are separated by single tabs or spaces, else by
    ``numpy.fromstring``; None unless every row holds exactly ``n_fields`` finite numbers
    (the caller's line-by-line pass then names the bad line)."""
    text = "\n".join(rows)
    if not text.isascii():
        return None
    b = np.frombuffer(text.encode("ascii"), dtype=np.uint8)
    space = _IS_SPACE[b]
    starts = ~space
    starts[1:] &= space[:-1]  # a field starts where a non-space follows a space
    row_of_field = np.searchsorted(np.flatnonzero(b == _LF), np.flatnonzero(starts))
    per_row = np.bincount(row_of_field, minlength=len(rows))
    if per_row.shape[0] != len(rows) or (per_row != n_fields).any():
        return None
    one_separator = "  " not in text and ("\t" not in text or " " not in text)
    if one_separator and len(text) >= FAST_MIN_BYTES:
        fast = _parse_separated(text, "\t" if "\t" in text else " ", len(rows), n_fields)
        if fast is not None:
            return fast
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)  # numpy warns at a non-number
        try:
            flat = np.fromstring(text, dtype=np.float64, sep=" ")
        except (ValueError, DeprecationWarning):
            return None
    if flat.size != len(rows) * n_fields or not np.isfinite(flat).all():
        return None
    return flat.reshape(len(rows), n_fields)


def write_rows(
    f: BinaryIO, columns: list[np.ndarray], valid: list[np.ndarray | None], separator: str = ","
) -> None:
    """Write the rows of float64 ``columns`` to the binary file ``f`` as ``\\n``-terminated
    lines, each float the shortest decimal that reads back to it (``repr`` below
    :data:`FAST_MIN_ROWS` rows, polars' writer from there: the same digits, the exponent
    form may differ, ``1e-05`` or ``0.00001``); a field is empty where its ``valid`` entry
    is False (``valid[j]`` None: all valid)."""
    n = len(columns[0]) if columns else 0
    if n < FAST_MIN_ROWS:
        text = []
        for col, ok in zip(columns, valid, strict=True):
            cells = [repr(x) for x in np.asarray(col, dtype=np.float64).tolist()]
            if ok is not None and not ok.all():
                for i in np.flatnonzero(~ok).tolist():
                    cells[i] = ""
            text.append(cells)
        f.write("".join(separator.join(r) + "\n" for r in zip(*text, strict=True)).encode())
        return
    pl = _polars()
    series = []
    for j, (col, ok) in enumerate(zip(columns, valid, strict=True)):
        s = pl.Series(f"c{j}", np.asarray(col, dtype=np.float64))
        if ok is not None and not ok.all():
            s = s.scatter(np.flatnonzero(~ok), None)
        series.append(s)
    pl.DataFrame(series).write_csv(
        f, include_header=False, separator=separator, quote_style="never", line_terminator="\n"
    )


def format_rows(
    columns: list[np.ndarray], valid: list[np.ndarray | None], separator: str = ","
) -> bytes:
    """The bytes :func:`write_rows` writes."""
    buf = io.BytesIO()
    write_rows(buf, columns, valid, separator)
    return buf.getvalue()


def in_parallel(jobs: list[Callable[[], Any]], n_rows: int) -> list[Any]:
    """The results of ``jobs``, run by two threads when there are ``n_rows`` ≥
    :data:`PARALLEL_MIN` (numpy releases the GIL in its array loops), else in turn."""
    if n_rows < PARALLEL_MIN or len(jobs) < 2:
        return [job() for job in jobs]
    with ThreadPoolExecutor(max_workers=2) as pool:
        return list(pool.map(lambda job: job(), jobs))


def directions(theta: np.ndarray, phi: np.ndarray, *, degrees: bool) -> np.ndarray:
    """(N, 3) unit vectors (sin θ cos φ, sin θ sin φ, cos θ): the bits of
    ``spherical_to_direction_np`` (the same numpy loops on contiguous blocks whose length is
    a multiple of any SIMD width), computed block by block in two threads: the temporaries
    stay small (peak memory) and in the cache."""
    n = theta.shape[0]
    out = np.empty((n, 3))

    def block(start: int) -> None:
        t, p = theta[start : start + BLOCK], phi[start : start + BLOCK]
        t = np.deg2rad(t) if degrees else np.array(t, dtype=np.float64)
        p = np.deg2rad(p) if degrees else np.array(p, dtype=np.float64)
        s, c = np.sin(t), np.cos(p)
        o = out[start : start + BLOCK]
        np.multiply(s, c, out=o[:, 0])
        np.sin(p, out=c)
        np.multiply(s, c, out=o[:, 1])
        np.cos(t, out=c)
        o[:, 2] = c

    in_parallel([lambda a=a: block(a) for a in range(0, n, BLOCK)], n)
    return out
