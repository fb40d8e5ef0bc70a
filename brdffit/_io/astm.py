"""ASTM E1392 BRDF tables as written by the Cornell/Kodak gonioreflectometer (``.astm``).

Layout::

    LAB_NAME Cornell University, Program of Computer Graphics
    SAMPLE_NAME Cayman Metallic
    NUM_POINTS 1439
    VARS theta_i,phi_i,theta_s,phi_s,400nm,410nm,…

    0.872665,0.000000,0.573513,0.000000,0.000874,…

* ``KEY value`` header lines (kept, in order, as ``metadata["astm_header"]``), ending
  with ``VARS`` naming the comma-separated columns;
* columns ``theta_i, phi_i, theta_s, phi_s`` in **radians**, normal-referenced
  (θ from the normal, φ from +x), then one column per channel (``R,G,B``, ``400nm``, …)
  holding the BRDF in 1/sr (no cosine);
* ``NUM_POINTS``, when present, must equal the number of rows (catches truncation).

A header key is separated from its value by spaces or tabs; whitespace around fields and
at line ends is ignored; lines end in LF, CRLF or CR; a UTF-8 byte-order mark is dropped.

Zeros are measured values (the instrument's floor), not missing data. The writer puts
back the stored header, sets ``NUM_POINTS``/``VARS``, writes every float as the shortest
decimal that reads back to it (exact float64, :mod:`._table`) and drops samples with no
valid channel; a sample with some channels masked cannot be represented and is an error.
"""

import io
import re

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
    complete_rows,
    parse_finite_table,
    read_text,
    split_lines,
)
from ._table import FAST_MIN_BYTES, directions, read_csv_columns, read_head, write_rows

ANGLES = ("theta_i", "phi_i", "theta_s", "phi_s")
THETA_MAX = np.pi / 2  # upper hemisphere
PHI_MAX = 2 * np.pi
ANGLE_SLACK = 1e-6  # the Cornell files round angles to 6 decimals
_KEY = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)(?:\s+(.*))?$")


def is_astm(head: str) -> bool:
    """Content test: a ``VARS theta_i,…`` line among the first lines."""
    for line in head.splitlines()[:200]:
        words = line.split(None, 1)
        if len(words) == 2 and words[0].upper() == "VARS" and "theta" in words[1].lower():
            return True
    return False


def _header(lines: list[str], path):
    """The ``KEY value`` header, the VARS column names, the channels and the VARS line."""
    header: dict[str, str] = {}
    vars_line = None
    value = ""
    for n, raw in enumerate(lines, start=1):
        line = raw.strip()
        if not line:
            continue
        if line.startswith("#"):
            continue
        m = _KEY.match(line)
        if not m:
            raise FormatError(
                f"{line[:40]!r} is not a header line; expected 'KEY value' lines ending with "
                "'VARS theta_i,phi_i,theta_s,phi_s,<channels>'",
                path,
                n,
            )
        key, value = m.group(1), (m.group(2) or "").strip()
        if key.upper() == "VARS":
            vars_line = n
            break
        header[key] = value
    if vars_line is None:
        raise FormatError("no VARS line; expected 'VARS theta_i,phi_i,theta_s,phi_s,…'", path)
    names = [v.strip() for v in value.split(",")]
    if len(names) < 5 or [v.lower() for v in names[:4]] != list(ANGLES):
        raise FormatError(
            f"VARS {value!r}; expected theta_i,phi_i,theta_s,phi_s followed by channel names",
            path,
            vars_line,
        )
    channels = tuple(names[4:])
    if len(set(channels)) != len(channels) or any(not c for c in channels):
        raise FormatError(
            f"VARS channel names {list(channels)} must be unique and non-empty", path, vars_line
        )
    return header, names, channels, vars_line


def _check_count(header: dict, n_rows: int, path) -> None:
    expected = header.get("NUM_POINTS")
    if expected is not None:
        if not expected.isdigit():
            raise FormatError(f"NUM_POINTS {expected!r} is not a count", path)
        if int(expected) != n_rows:
            raise FormatError(
                f"NUM_POINTS is {expected} but the file has {n_rows} data rows "
                f"({'truncated' if n_rows < int(expected) else 'extra rows'})",
                path,
            )


def _read_fast(p) -> Measurement | None:
    """The compiled pass (:mod:`._table`); None when it declines or the file is bad (the
    line-by-line pass then gives the error)."""
    lines = read_head(p) if p.stat().st_size >= FAST_MIN_BYTES else None
    if lines is None:
        return None
    try:
        header, names, channels, vars_line = _header(lines, p)
        first = next(
            (
                i
                for i in range(vars_line, len(lines))
                if lines[i].strip() and not lines[i].lstrip().startswith("#")
            ),
            None,
        )
        if first is None:
            return None
        parsed = read_csv_columns(p, first, len(names), allow_empty=False)
        if parsed is None:
            return None
        cols = parsed[0]
        _check_count(header, cols[0].shape[0], p)
        line_nos = np.arange(first + 1, first + 1 + cols[0].shape[0], dtype=np.int64)
        return _measurement(cols, names, channels, header, line_nos, p)
    except FormatError:
        return None


def read_astm(path: PathLike) -> Measurement:
    """Read an ASTM E1392 table into a :class:`Measurement` (channels from ``VARS``)."""
    p = check_readable(path)
    fast = _read_fast(p)
    if fast is not None:
        return fast
    lines = split_lines(read_text(p))
    header, names, channels, vars_line = _header(lines, path)
    rows, line_nos = [], []
    for n, raw in enumerate(lines[vars_line:], start=vars_line + 1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        rows.append(line)
        line_nos.append(n)
    if not rows:
        raise FormatError("no data rows after VARS (truncated file?)", path, vars_line)
    _check_count(header, len(rows), path)
    data = _parse(rows, line_nos, names, path)
    return _measurement(list(data.T), names, channels, header, line_nos, path)


def _measurement(cols, names, channels, header, line_nos, path) -> Measurement:
    """Validate the parsed columns and build the Measurement (errors name the line)."""
    _check_angles(cols, names, line_nos, path)
    values = np.column_stack(cols[4:])
    neg = values < 0
    if neg.any():
        i, j = np.argwhere(neg)[0]
        raise FormatError(
            f"column {channels[j]}: negative BRDF value {float(values[i, j])!r} (a BRDF is ≥ 0)",
            path,
            line_nos[i],
        )
    # the columns are freed as they are used, the arrays handed over: peak memory
    del cols[4:]
    wi = directions(cols[0], cols[1], degrees=False)
    cols[0] = cols[1] = None
    wo = directions(cols[2], cols[3], degrees=False)
    cols.clear()
    wi, wo, values = HandOver(wi), HandOver(wo), HandOver(values)
    return build_measurement(
        path,
        wi=wi,
        wo=wo,
        values=values,
        channels=channels,
        metadata={"format": "astm", "source": str(path), "astm_header": header},
        lines=np.asarray(line_nos, dtype=np.int64),
    )


def _check_angles(cols, names, line_nos, path) -> None:
    """θ in [0, π/2] and |φ| ≤ 2π (radians); the error names the first bad θ, then φ."""
    theta = np.column_stack([cols[0], cols[2]])
    bad = (theta < -ANGLE_SLACK) | (theta > THETA_MAX + ANGLE_SLACK)
    bad_phi = np.abs(np.column_stack([cols[1], cols[3]])) > PHI_MAX + ANGLE_SLACK
    for b, idx, want in (
        (bad, (0, 2), "0 ≤ θ ≤ π/2 radians"),
        (bad_phi, (1, 3), "−2π ≤ φ ≤ 2π radians"),
    ):
        if b.any():
            i, j = np.argwhere(b)[0]
            raise FormatError(
                f"{names[idx[j]]} = {float(cols[idx[j]][i])!r} is out of range; expected {want} "
                "(ASTM angles are radians)",
                path,
                line_nos[i],
            )


def _parse(rows, line_nos, names, path) -> np.ndarray:
    k = len(names)
    for i, r in enumerate(rows):
        c = r.count(",") + 1
        if c != k:
            raise FormatError(f"{c} fields, expected {k} (the VARS columns)", path, line_nos[i])
    fields = ",".join(rows).split(",")
    return parse_finite_table(fields, names, path, line_nos)


def _head_text(m: Measurement, keep: np.ndarray) -> str:
    """The header lines, ``NUM_POINTS``, ``VARS`` and the blank line before the rows."""
    for ch in m.channels:
        if not ch or re.search(r"[,\s]", ch):
            raise ValueError(f"channel name {ch!r} cannot be an ASTM VARS name")
    header = dict(m.metadata.get("astm_header") or {})
    header.pop("NUM_POINTS", None)
    header.pop("VARS", None)
    if not header:
        header = {"SOURCE": "brdffit", "MEAS_NAME": "BRDF"}
    out = [f"{k} {v}".rstrip() for k, v in header.items()]
    out.append(f"NUM_POINTS {int(keep.sum())}")
    out.append("VARS " + ",".join([*ANGLES, *m.channels]))
    return "\n".join(out) + "\n\n"


def _write_rows(f, m: Measurement, keep: np.ndarray) -> None:
    """The rows: angles in radians and the values, floats by the shortest exact decimal."""
    all_kept = keep.all()
    (ti, pi), (to, po) = spherical_angles(
        m.wi if all_kept else m.wi[keep], m.wo if all_kept else m.wo[keep]
    )
    values = m.values if all_kept else m.values[keep]
    write_rows(f, [ti, pi, to, po, *values.T], [None] * (4 + m.n_channels))


def format_astm(m: Measurement) -> str:
    """The text :func:`write_astm` writes."""
    keep = complete_rows(m, "ASTM tables")
    head = _head_text(m, keep)
    buf = io.BytesIO()
    _write_rows(buf, m, keep)
    return head + buf.getvalue().decode("ascii")


def write_astm(path: PathLike, m: Measurement, *, overwrite: bool = False) -> None:
    """Write ``m`` as an ASTM E1392 table, atomically (see the module docstring)."""
    keep = complete_rows(m, "ASTM tables")
    head = _head_text(m, keep)

    def write(tmp: str) -> None:
        with open(tmp, "wb") as f:
            f.write(head.encode("utf-8"))
            _write_rows(f, m, keep)

    atomic_write(path, write, overwrite)
