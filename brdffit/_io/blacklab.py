"""Whitespace tables of reflectance factors from the "Black Lab" goniometer (read only).

Layout: free-text lines (kept as ``metadata["description"]``), then a header
``src_z src_a view_z view_a <wavelength>nm …``, then one row per geometry. Angles are
degrees, normal-referenced: (src_z, src_a) the zenith/azimuth of the light, (view_z,
view_a) of the detector. Values are the **reflectance factor** R = π·f_r, so the reader
divides by π to give the BRDF in 1/sr. Channels are the wavelength names (``'385.65nm'``).
Fields are separated by any whitespace (the instrument's files use tabs); lines end in LF,
CRLF or CR.
"""

import numpy as np

from .._measurement import Measurement
from ._common import (
    FormatError,
    PathLike,
    build_measurement,
    check_readable,
    read_text,
    split_lines,
)
from ._table import parse_rows

HEADER = ("src_z", "src_a", "view_z", "view_a")
MAX_PREAMBLE_LINES = 50


def is_blacklab(head: str) -> bool:
    return any(
        ln.split()[:4] == list(HEADER)
        for ln in head.splitlines()[:MAX_PREAMBLE_LINES]
        if ln.split()
    )


def read_blacklab(path: PathLike) -> Measurement:
    """Read a Black Lab reflectance-factor table; values are converted to BRDF = R/π."""
    p = check_readable(path)
    lines = split_lines(read_text(p))
    start = next((i for i, ln in enumerate(lines) if ln.split()[:4] == list(HEADER)), None)
    if start is None:
        raise FormatError(f"no header row starting {' '.join(HEADER)}", path)
    names = lines[start].split()
    channels = tuple(names[4:])
    if not channels:
        raise FormatError("header names no wavelength columns", path, start + 1)
    rows, line_nos = [], []
    for n, ln in enumerate(lines[start + 1 :], start=start + 2):
        if ln.strip():
            rows.append(ln.strip())
            line_nos.append(n)
    if not rows:
        raise FormatError("no data rows after the header (truncated file?)", path, start + 1)
    data = parse_rows(rows, len(names))  # compiled; None: _parse_slow names the bad line
    if data is None:
        data = _parse_slow(rows, line_nos, len(names), path)
    for j in (0, 2):
        bad = (data[:, j] < 0) | (data[:, j] > 90)
        if bad.any():
            i = int(np.argmax(bad))
            raise FormatError(
                f"{names[j]} = {data[i, j]:g} out of range; expected 0–90 degrees",
                path,
                line_nos[i],
            )
    R = data[:, 4:]
    if (R < 0).any():
        i = int(np.argmax((R < 0).any(axis=1)))
        raise FormatError("negative reflectance factor", path, line_nos[i])

    def direction(z, a):
        t, p_ = np.deg2rad(z), np.deg2rad(a)
        return np.stack([np.sin(t) * np.cos(p_), np.sin(t) * np.sin(p_), np.cos(t)], axis=-1)

    return build_measurement(
        path,
        wi=direction(data[:, 0], data[:, 1]),
        wo=direction(data[:, 2], data[:, 3]),
        values=R / np.pi,
        channels=channels,
        metadata={
            "format": "blacklab",
            "source": str(path),
            "description": [ln.strip() for ln in lines[:start] if ln.strip()],
            "values_converted": "reflectance factor / pi",
        },
        lines=np.asarray(line_nos, dtype=np.int64),
    )


def _parse_slow(rows: list[str], line_nos: list[int], k: int, path) -> np.ndarray:
    """The rows as a (rows, k) array, line by line; errors name the line."""
    out = []
    for n, ln in zip(line_nos, rows, strict=True):
        toks = ln.split()
        if len(toks) != k:
            raise FormatError(f"{len(toks)} fields, expected {k}", path, n)
        try:
            vals = [float(t) for t in toks]
        except ValueError:
            bad = next(t for t in toks if not _is_float(t))
            raise FormatError(f"{bad!r} is not a number", path, n) from None
        if not np.all(np.isfinite(vals)):
            raise FormatError("NaN or infinite value", path, n)
        out.append(vals)
    return np.array(out)


def _is_float(tok: str) -> bool:
    try:
        float(tok)
    except ValueError:
        return False
    return True
