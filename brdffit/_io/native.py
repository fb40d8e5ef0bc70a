"""The native brdffit CSV format (what ``brdffit simulate`` writes), and plain lab CSV files.

Layout::

    # brdffit measurement
    # format: "brdffit-csv"
    # format_version: 1
    # units: {"angles": "degree", "brdf": "1/sr", "sigma": "1/sr"}
    # channels: ["r", "g", "b"]
    # truth: {"model": "cook-torrance", "params": {...}}
    # <any key>: <JSON value>
    theta_i,phi_i,theta_o,phi_o,brdf_r,brdf_g,brdf_b,sigma_r,sigma_g,sigma_b
    30.0,0.0,30.0,180.0,0.12,0.08,0.05,0.001,0.001,0.001
    ...

* Comment lines start with ``#``. ``# key: value`` lines carry metadata, the value
  JSON-encoded on one line (dicts such as the true model, the instrument and the budget
  round-trip exactly; floats are written by ``repr``, so float64 is exact). A value that
  is not valid JSON is kept as a string. Other comment lines are collected, in order,
  into ``metadata["comments"]``. The first line ``# brdffit …`` marks the format.
* Columns: ``theta_i, phi_i, theta_o, phi_o`` in **degrees** (θ from the normal,
  φ from +x toward +y), then one value column per channel (f_r in 1/sr, no cosine), then
  optionally one sigma column per channel. One channel named ``brdf`` uses the columns
  ``brdf`` and ``sigma``; otherwise ``brdf_<channel>`` and ``sigma_<channel>``.
* An **empty field** marks a value that was not measured (mask False). NaN, inf, text
  and negative values are errors.
* A plain lab CSV with only the header ``theta_i,phi_i,theta_o,phi_o,brdf[,sigma]`` and
  numbers (no comments) is read the same way.
* Text: UTF-8 (a leading byte-order mark is dropped); lines end in LF, CRLF or CR;
  whitespace around fields and at line ends is ignored.

Numbers in the rows are written as the shortest decimal that reads back to the same
float64 (``repr``'s digits; the exponent form may differ: ``0.00001``, ``1e-7``), and read
correctly rounded, so a round trip is exact (:mod:`._table`). Large files are parsed by a
compiled, multi-threaded pass; the line-by-line pass runs only when it declines, and its
errors name the file, line and column.

Round trip: values, sigma, mask, channels and metadata come back bit for bit (metadata
minus ``source``, which the reader sets to the file read). Directions are stored as
angles in degrees (the format's definition), so ωi, ωo come back within a few ulp
(|Δω| ≲ 1e-15).
"""

import io
import re
from typing import Any

import numpy as np

from .._measurement import Measurement
from ._angles import spherical_angles
from ._common import (
    FormatError,
    HandOver,
    PathLike,
    atomic_write,
    build_measurement,
    check_readable,
    from_json,
    parse_numbers,
    read_text,
    split_lines,
    stored_metadata,
    to_json,
)
from ._table import FAST_MIN_BYTES, directions, read_csv_columns, read_head, write_rows

FORMAT_NAME = "brdffit-csv"
FORMAT_VERSION = 1
MAGIC = "# brdffit measurement"
ANGLE_COLUMNS = ("theta_i", "phi_i", "theta_o", "phi_o")
UNITS = {"angles": "degree", "brdf": "1/sr", "sigma": "1/sr"}
ANGLE_UNITS = {"deg", "degree", "degrees"}

THETA_MAX_DEG = 90.0  # valid samples lie in the upper hemisphere
THETA_LIMIT_DEG = 180.0  # any θ at all (an unmeasured row may sit below the horizon)
PHI_LIMIT_DEG = 360.0  # |φ| ≤ 360°
ANGLE_SLACK_DEG = 1e-9  # rounding slack on the limits above

_MAGIC_LINE = re.compile(r"#\s*brdffit", re.IGNORECASE)  # "# brdffit measurement"
_KEY_LINE = re.compile(r"^#\s*([A-Za-z_][A-Za-z0-9_.\-]*)\s*:\s?(.*)$")
_KEY = re.compile(r"^[A-Za-z_][A-Za-z0-9_.\-]*$")
_BAD_CHANNEL_CHARS = re.compile(r"[,\s#\"]")


def is_native_csv(head: str) -> bool:
    """Content test: a ``# brdffit`` first line, or a header row starting ``theta_i``."""
    for raw in head.splitlines():
        line = raw.strip()
        if not line:
            continue
        if line.startswith("#"):
            if _MAGIC_LINE.match(line):
                return True
            continue
        return re.sub(r"\s+", "", line).lower().startswith("theta_i,phi_i,theta_o,phi_o")
    return False


# -- reading -----------------------------------------------------------------------------
def _parse_header(cells: list[str], path, line_no: int) -> tuple[list[str], bool]:
    """Channel names and whether sigma columns are present, from the header row."""
    names = [c.strip() for c in cells]
    expected = "theta_i,phi_i,theta_o,phi_o,brdf[,sigma] or …,brdf_<ch>…[,sigma_<ch>…]"
    if len(names) < 5 or tuple(n.lower() for n in names[:4]) != ANGLE_COLUMNS:
        raise FormatError(
            f"header row is {','.join(names)!r}; expected comma-separated columns {expected}",
            path,
            line_no,
        )
    rest = names[4:]
    low = [n.lower() for n in rest]
    if low[0] == "brdf":  # one channel: brdf[,sigma]
        if low[1:] not in ([], ["sigma"]):
            raise FormatError(
                f"unknown column {rest[1]!r} after brdf; expected {expected}", path, line_no
            )
        return ["brdf"], len(rest) == 2
    values, sigmas = [], []
    for n in rest:
        if n.lower().startswith("brdf_") and len(n) > 5:
            if sigmas:
                raise FormatError(
                    f"value column {n!r} after sigma columns; expected all brdf_<ch> columns "
                    "first, then the sigma_<ch> columns",
                    path,
                    line_no,
                )
            values.append(n[5:])
        elif n.lower().startswith("sigma_") and len(n) > 6:
            sigmas.append(n[6:])
        else:
            raise FormatError(f"unknown column {n!r}; expected {expected}", path, line_no)
    if not values:
        raise FormatError(f"no BRDF value column; expected {expected}", path, line_no)
    if len(set(values)) != len(values):
        raise FormatError(f"duplicate channel columns {values}", path, line_no)
    if sigmas and sigmas != values:
        raise FormatError(
            f"sigma columns {['sigma_' + s for s in sigmas]} do not match the value columns "
            f"{['brdf_' + v for v in values]}; expected one sigma_<ch> per brdf_<ch>, same order",
            path,
            line_no,
        )
    return values, bool(sigmas)


def _parse_numbers(rows: list[str], line_nos: list[int], columns: list[str], path):
    """Per column a float array and an 'empty field' bool array (None when no field was
    empty): the line-by-line pass, whose errors name line and column."""
    k = len(columns)
    counts = [r.count(",") + 1 for r in rows]
    for i, c in enumerate(counts):
        if c != k:
            raise FormatError(f"{c} fields, expected {k} ({','.join(columns)})", path, line_nos[i])
    fields = ",".join(rows).split(",")
    empty = None
    if any(not f.strip() for f in fields):
        empty = np.array([not f.strip() for f in fields], dtype=bool)
        fields = [f if f.strip() else "nan" for f in fields]
    flat = parse_numbers(fields, columns, path, line_nos)
    bad = ~np.isfinite(flat)
    if empty is not None:
        bad &= ~empty
    if bad.any():
        j = int(np.argmax(bad))
        raise FormatError(
            f"column {columns[j % k]}: {fields[j].strip()!r} is not a finite number "
            "(leave the field empty for a value that was not measured)",
            path,
            line_nos[j // k],
        )
    data = flat.reshape(len(rows), k)
    return list(data.T), (None if empty is None else list(empty.reshape(len(rows), k).T))


def _check_angles(cols, empty, has_value, path, line_nos):
    for j, name in enumerate(ANGLE_COLUMNS):
        if empty is not None and empty[j].any():
            i = int(np.argmax(empty[j]))
            raise FormatError(
                f"column {name} is empty; every row needs its angles", path, line_nos[i]
            )
        a = cols[j]
        if name.startswith("theta"):
            lo, hi = 0.0, THETA_LIMIT_DEG
            out = (a < lo - ANGLE_SLACK_DEG) | (a > hi + ANGLE_SLACK_DEG)
            if has_value is None:
                out |= a > THETA_MAX_DEG + ANGLE_SLACK_DEG
            else:
                out |= has_value & (a > THETA_MAX_DEG + ANGLE_SLACK_DEG)
            want = "0 ≤ θ ≤ 90 degrees (the upper hemisphere)"
        else:
            out = np.abs(a) > PHI_LIMIT_DEG + ANGLE_SLACK_DEG
            want = "−360 ≤ φ ≤ 360 degrees"
        if out.any():
            i = int(np.argmax(out))
            raise FormatError(
                f"{name} = {float(a[i])!r} is out of range; expected {want}", path, line_nos[i]
            )


def _scan(lines: list[str], path, *, stop_at_row: bool):
    """Sort the lines into metadata, comments, the header row and data rows. With
    ``stop_at_row``, stop at the first data row: its index is the last value (else None)."""
    metadata: dict[str, Any] = {}
    comments: list[str] = []
    header: list[str] | None = None
    header_line = 0
    rows: list[str] = []
    line_nos: list[int] = []
    for n, raw in enumerate(lines, start=1):
        line = raw.strip()
        if not line:
            continue
        if line.startswith("#"):
            if n == 1 and _MAGIC_LINE.match(line):
                continue
            m = _KEY_LINE.match(line)
            if m:
                key, value = m.group(1), m.group(2)
                if key in metadata:
                    raise FormatError(f"metadata key {key!r} appears twice", path, n)
                metadata[key] = from_json(value)
            else:
                comments.append(line[1:].strip())
            continue
        if header is None:
            header = line.split(",")
            header_line = n
            continue
        if stop_at_row:
            return metadata, comments, header, header_line, rows, line_nos, n - 1
        rows.append(line)
        line_nos.append(n)
    return metadata, comments, header, header_line, rows, line_nos, None


def _head(metadata, comments, header, header_line, has_rows, path):
    """Channels, sigma columns and column names from the scanned head (errors as read)."""
    if header is None:
        raise FormatError(
            "no header row; expected a line theta_i,phi_i,theta_o,phi_o,brdf[,sigma]", path
        )
    if comments:
        if "comments" in metadata and isinstance(metadata["comments"], list):
            metadata["comments"] = list(metadata["comments"]) + comments
        elif "comments" not in metadata:
            metadata["comments"] = comments
    channels, has_sigma = _parse_header(header, path, header_line)
    if not has_rows:
        raise FormatError("header but no data rows (truncated file?)", path, header_line)
    _check_metadata(metadata, channels, path)
    return channels, has_sigma, [c.strip() for c in header]


def _read_fast(p) -> Measurement | None:
    """The compiled pass (:mod:`._table`); None when it declines or the file is bad (the
    line-by-line pass then gives the error)."""
    lines = read_head(p) if p.stat().st_size >= FAST_MIN_BYTES else None
    if lines is None:
        return None
    try:
        metadata, comments, header, header_line, _, _, first = _scan(lines, p, stop_at_row=True)
        if first is None:
            return None
        channels, has_sigma, columns = _head(metadata, comments, header, header_line, True, p)
        parsed = read_csv_columns(p, first, len(columns), allow_empty=True)
        if parsed is None:
            return None
        cols, empty = parsed
        lines_no = np.arange(first + 1, first + 1 + cols[0].shape[0], dtype=np.int64)
        return _measurement(cols, empty, columns, channels, has_sigma, metadata, lines_no, p)
    except FormatError:
        return None


def read_native_csv(path: PathLike) -> Measurement:
    """Read a native brdffit CSV (or a plain lab CSV) into a :class:`Measurement`.

    See the module docstring for the layout. ``metadata["source"]`` is set to ``path``;
    ``Measurement.lines`` holds the file line of every sample (for error messages).
    Raises :class:`FormatError` (a ValueError) naming file, line and column on bad input.
    """
    p = check_readable(path)
    fast = _read_fast(p)
    if fast is not None:
        return fast
    metadata, comments, header, header_line, rows, line_nos, _ = _scan(
        split_lines(read_text(p)), path, stop_at_row=False
    )
    channels, has_sigma, columns = _head(metadata, comments, header, header_line, bool(rows), path)
    cols, empty = _parse_numbers(rows, line_nos, columns, path)
    return _measurement(cols, empty, columns, channels, has_sigma, metadata, line_nos, path)


def _measurement(cols, empty, columns, channels, has_sigma, metadata, line_nos, path):
    """Validate the parsed columns and build the Measurement (errors name line and column)."""
    c = len(channels)
    values = np.column_stack(cols[4 : 4 + c])
    mask = None if empty is None else ~np.column_stack(empty[4 : 4 + c])
    if mask is not None and mask.all():
        mask = None
    _check_angles(cols, empty, None if mask is None else mask.any(axis=1), path, line_nos)
    neg = values < 0
    if mask is not None:
        neg &= mask
    if neg.any():
        i, j = np.argwhere(neg)[0]
        raise FormatError(
            f"column {columns[4 + j]}: negative BRDF value {float(values[i, j])!r} (a BRDF is ≥ 0; "
            "leave the field empty for a value that was not measured)",
            path,
            line_nos[i],
        )
    sigma = None
    if has_sigma:
        sigma = np.column_stack(cols[4 + c :])
        bad = ~(sigma > 0)
        if empty is not None:
            bad |= np.column_stack(empty[4 + c :])
        if mask is not None:
            bad &= mask
        if bad.any():
            i, j = np.argwhere(bad)[0]
            got = "empty" if empty is not None and empty[4 + c + j][i] else repr(float(sigma[i, j]))
            raise FormatError(
                f"column {columns[4 + c + j]}: sigma is {got}; expected a standard deviation "
                "> 0 for every measured value",
                path,
                line_nos[i],
            )
        if mask is not None:
            sigma = np.where(mask, sigma, np.nan)
    if mask is not None:
        values = np.where(mask, values, np.nan)
    metadata.setdefault("format", FORMAT_NAME)
    metadata["source"] = str(path)
    del empty, cols[4:]  # the columns are freed as they are used: peak memory
    wi = directions(cols[0], cols[1], degrees=True)
    cols[0] = cols[1] = None
    wo = directions(cols[2], cols[3], degrees=True)
    cols.clear()
    wi, wo, values = HandOver(wi), HandOver(wo), HandOver(values)
    sigma = None if sigma is None else HandOver(sigma)
    return build_measurement(
        path,
        wi=wi,
        wo=wo,
        values=values,
        sigma=sigma,
        channels=tuple(channels),
        mask=mask,
        metadata=metadata,
        lines=np.asarray(line_nos, dtype=np.int64),
    )


def _check_metadata(metadata: dict, channels: list[str], path) -> None:
    version = metadata.get("format_version")
    if version is not None:
        if not isinstance(version, int) or version < 1:
            raise FormatError(f"format_version {version!r}; expected a positive integer", path)
        if version > FORMAT_VERSION:
            raise FormatError(
                f"format_version {version} is newer than this brdffit reads "
                f"({FORMAT_VERSION}); upgrade brdffit",
                path,
            )
    units = metadata.get("units")
    if isinstance(units, dict) and "angles" in units:
        if str(units["angles"]).lower() not in ANGLE_UNITS:
            raise FormatError(
                f"units.angles is {units['angles']!r}; this format stores angles in degrees",
                path,
            )
    declared = metadata.get("channels")
    if declared is not None and list(declared) != list(channels):
        raise FormatError(
            f"metadata channels {declared} do not match the columns' channels {channels}", path
        )


# -- writing -----------------------------------------------------------------------------
def _columns(channels: tuple[str, ...], has_sigma: bool) -> list[str]:
    if channels == ("brdf",):
        return [*ANGLE_COLUMNS, "brdf", *(["sigma"] if has_sigma else [])]
    cols = [*ANGLE_COLUMNS, *(f"brdf_{c}" for c in channels)]
    if has_sigma:
        cols += [f"sigma_{c}" for c in channels]
    return cols


def _head_text(m: Measurement) -> str:
    """The comment lines and the header row of the file, each ending in a line end."""
    for ch in m.channels:
        if not ch or _BAD_CHANNEL_CHARS.search(ch):
            raise ValueError(
                f"channel name {ch!r} cannot be a CSV column (no commas, spaces, # or quotes)"
            )
    head = [MAGIC]
    meta = stored_metadata(m)
    fixed = {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "units": {**(meta["units"] if isinstance(meta.get("units"), dict) else {}), **UNITS},
        "channels": list(m.channels),
    }
    comments = meta.pop("comments", None)
    for key, value in {**fixed, **{k: v for k, v in meta.items() if k not in fixed}}.items():
        if not isinstance(key, str) or not _KEY.match(key):
            raise ValueError(
                f"metadata key {key!r} cannot be written: keys are letters, digits, _ . -"
            )
        head.append(f"# {key}: {to_json(value, f'metadata[{key!r}]')}")
    if comments is not None:
        head.append(f"# comments: {to_json(comments, 'metadata comments')}")
    head.append(",".join(_columns(m.channels, m.sigma is not None)))
    return "\n".join(head) + "\n"


def _write_rows(f, m: Measurement) -> None:
    """The data rows: angles, values and sigma, floats by the shortest exact decimal."""
    (ti, pi), (to, po) = spherical_angles(m.wi, m.wo)
    cols = [np.rad2deg(a) for a in (ti, pi, to, po)] + list(m.values.T)
    valid = [None] * 4 + list(m.mask.T)
    if m.sigma is not None:
        cols += list(m.sigma.T)
        valid += list(m.mask.T)
    write_rows(f, cols, valid)


def format_native_csv(m: Measurement) -> str:
    """The text :func:`write_native_csv` writes (deterministic: same input, same bytes)."""
    head = _head_text(m)
    buf = io.BytesIO()
    _write_rows(buf, m)
    return head + buf.getvalue().decode("ascii")


def write_native_csv(path: PathLike, m: Measurement, *, overwrite: bool = False) -> None:
    """Write ``m`` as a native brdffit CSV, atomically (temporary file, then rename).

    An existing file is replaced only with ``overwrite=True`` (else ``FileExistsError``).
    Masked values (and their sigma) are written as empty fields. Metadata keys must match
    ``[A-Za-z_][A-Za-z0-9_.-]*`` and values must be JSON-serialisable (numpy arrays and
    scalars are stored as lists and numbers).
    """
    head = _head_text(m)  # checks names and metadata before any file is touched

    def write(tmp: str) -> None:
        with open(tmp, "wb") as f:
            f.write(head.encode("utf-8"))
            _write_rows(f, m)

    atomic_write(path, write, overwrite)
