"""Where a sample sits in its file: its line (and column), or its angles when unknown.

Readers that keep one row per sample give ``Measurement.lines``. A Zemax/Radiant ``.bsdf``
table stores one azimuth per line and one radial angle per column, and its reader keeps
no line numbers, so they are found again here from the file's own layout: after
``DataBegin``, per block (sample rotation × angle of incidence) a ``TIS`` line and one line
per scatter azimuth. The file is only read.
"""

import numpy as np

from .._measurement import Measurement

ANGLE_TOL_DEG = 1e-3  # a sample's scatter angles match a file's grid within this


def _zemax_rows(path: str) -> list[list[int]] | None:
    """Per block of the first data section, the line numbers of its value rows."""
    try:
        with open(path, encoding="utf-8", errors="replace") as fh:
            text = fh.read().splitlines()
    except OSError:
        return None
    blocks: list[list[int]] = []
    started = False
    for n, line in enumerate(text, start=1):
        word = line.split()[0] if line.split() else ""
        if not word or word.startswith("#"):
            continue
        if word == "DataBegin":
            started = True
        elif not started:
            continue
        elif word == "DataEnd":
            break
        elif word == "TIS":
            blocks.append([])
        elif blocks:
            blocks[-1].append(n)
    return blocks or None


def zemax_positions(m: Measurement) -> tuple[np.ndarray, np.ndarray] | None:
    """(N,) file line and (N,) 1-based column of every sample of a single-rotation Zemax
    table (−1 where not found), or None when the layout cannot be matched."""
    from .._io.zemax import zemax_scatter_angles

    grid = m.metadata.get("zemax_angles_deg") or {}
    source = m.metadata.get("source")
    if not grid or not source or len(grid.get("sample_rotation", [])) != 1:
        return None
    blocks = _zemax_rows(str(source))
    aoi = np.asarray(grid["angle_of_incidence"], float)
    az = np.asarray(grid["scatter_azimuth"], float)
    rad = np.asarray(grid["scatter_radial"], float)
    if blocks is None or len(blocks) < len(aoi) or any(len(b) != len(az) for b in blocks):
        return None
    rho, alpha = zemax_scatter_angles(m)
    theta_i = np.rad2deg(np.arccos(np.clip(m.wi[:, 2], -1.0, 1.0)))
    # mirrored half of a plane-symmetric table: azimuth 360 − a is stored on row a
    alpha = np.where(alpha > az.max() + ANGLE_TOL_DEG, 360.0 - alpha, alpha)
    alpha = np.where(rho < ANGLE_TOL_DEG, 0.0, alpha)

    def index(x, grid_values):
        j = np.abs(x[:, None] - grid_values[None, :]).argmin(axis=1)
        return np.where(np.abs(grid_values[j] - x) < 0.05, j, -1)

    k, r, c = index(theta_i, aoi), index(alpha, az), index(rho, rad)
    found = (k >= 0) & (r >= 0) & (c >= 0)
    table = np.array(blocks)
    line = np.where(found, table[np.maximum(k, 0), np.maximum(r, 0)], -1)
    return line, np.where(found, c + 1, -1)


def sample_positions(m: Measurement) -> tuple[np.ndarray | None, np.ndarray | None]:
    """(lines, columns) of every sample: the reader's lines, or a Zemax table's line and
    column, or (None, None)."""
    if m.lines is not None:
        return np.asarray(m.lines), None
    if m.metadata.get("format") == "zemax-bsdf":
        pos = zemax_positions(m)
        if pos is not None:
            return pos
    return None, None


def describe(i: int, lines, columns, theta_i: float, theta_o: float, extra: str = "") -> str:
    """'line 27 column 11 (θi 15°, θo 78°)' or 'sample 90 (θi …)'."""
    if lines is not None and lines[i] >= 0:
        where = f"line {int(lines[i])}"
        if columns is not None and columns[i] >= 0:
            where += f" column {int(columns[i])}"
    else:
        where = f"sample {i}"
    return f"{where} (θi {theta_i:.1f}°, θo {theta_o:.1f}°{extra})"
