"""ALTA data files (text, and ALTA's binary variant): ``#DIM``, ``#PARAM_IN``, ``#PARAM_OUT``.

Layout (ALTA, Belcour, Pacanowski et al., the ``vertical_segment`` data loader:
``sources/core/data_storage.cpp`` of the repository belcour/alta)::

    #DIM 3 1
    #PARAM_IN  ISOTROPIC_TL_TV_PROJ_DPHI
    #PARAM_OUT INV_STERADIAN_COSINE_FACTOR
    #VS 0
    0.2618  -1.5708  0.0000  0.000732
    …

* Header lines are ``#KEY value``; other ``#`` lines (``# a comment``) and blank lines are
  skipped, anywhere. ``#DIM n m``: each row holds n input coordinates then m values.
  All header keys are kept, in order, as ``metadata["alta_header"]``.
* ``#VS k``: the rows end with a confidence interval ("vertical segment") on the
  **first** value only (ALTA reads none for the others): k = 0 none, k = 1 one
  half-width dt (the interval y ± dt), k = 2 the bounds ``y_min y_max``. For one value
  per row the reader stores the interval's half-width as ``sigma``; with several values
  the intervals are dropped (``metadata["alta"]["intervals_dropped"]``).
* ``#PARAM_IN``: the coordinates, in **radians** (cosines where named). ALTA converts
  every parametrisation to its CARTESIAN one, "the view vector first: [V.x, V.y, V.z,
  L.x, L.y, L.z]" (``params.h``), with ``params::to_cartesian`` (``params.cpp``); this
  reader does the same, formula for formula, and takes ωi = L (the light) and ωo = V
  (the view). The frame is x tangent, y binormal, z normal. Supported:

  ==========================  ======================================================
  RUSIN_TH_TD_PD              θh, θd, φd: half vector at φh = 0, V = the difference
                              vector (sin θd cos φd, sin θd sin φd, cos θd) turned by
                              θh about y, then φh about z; L = V mirrored about h
  RUSIN_TH_PH_TD_PD           θh, φh, θd, φd (the same, anisotropic)
  RUSIN_TH_PH_TD              θh, φh, θd (φd = 0)
  RUSIN_TH_TD                 θh, θd (2-D: ALTA fixes φd = 90°)
  COS_TH_TD                   cos θh, cos θd (2-D: ALTA fixes φd = 0)
  ISOTROPIC_TV_TL_DPHI        θv, θl, Δφ: V at φ = 0, L at φ = Δφ
  ISOTROPIC_TL_TV_PROJ_DPHI   θl, θv cos Δφ, θv sin Δφ: L = (sin θl, 0, cos θl), V at
                              azimuth Δφ, so Δφ = 0 is the **retro** direction
  ISOTROPIC_TV_PROJ_DPHI      θv cos Δφ, θv sin Δφ (2-D: L is the normal)
  SPHERICAL_TL_PL_TV_PV       θl, φl, θv, φv
  CARTESIAN                   V.x, V.y, V.z, L.x, L.y, L.z
  ==========================  ======================================================

  Directions below the horizon (ALTA's ``is_below_hemisphere``) are masked, not fitted.
* ``#PARAM_OUT``: ``INV_STERADIAN`` (f_r in 1/sr), ``RGB_COLOR`` (three channels
  ``r, g, b``, 1/sr), ``XYZ_COLOR`` (``X, Y, Z``) and ``INV_STERADIAN_COSINE_FACTOR``:
  "values in inverse steradian weighted by the cosine factor of the output direction"
  (``params.h``), i.e. the file holds f_r · cos θv, and the reader **divides by cos θv**
  (masked where cos θv < :data:`GRAZING_COS`). The definition is params.h's; ALTA's own
  uses differ (its diffuse start divides by cos θl · cos θv), but the real CEA
  retro-reflection file agrees with it: swapping light and view changes its values by
  cos θv / cos θl, and not at all once divided (``tests/test_io_alta.py``). Without
  ``#PARAM_OUT`` ALTA reads the values unconverted (``UNKNOWN_OUTPUT``), and so does this
  reader; it records that the units are unknown, and ``read_alta(path, param_out=…)``
  supplies the missing line. ``ENERGY`` is rejected.
* Channel names beyond these come from a ``#CHANNELS a b …`` line (written by
  :func:`write_alta`; ALTA skips header keys it does not know), else ``brdf`` for one
  value and ``c0, c1, …`` for several.
* The binary variant (``#FORMAT binary``, ``#VERSION 0``, ``#PRECISION ieee754-double``,
  ``#ENDIAN little|big``, ``#SAMPLE_COUNT n``, then ``#BEGIN_STREAM`` and the rows as
  float64, ALTA's ``save_data_as_binary``) is read too. Its rows hold an interval for
  every value, ALTA's default ±0.1 where the data had none, so they are not used.

The writer stores ``#DIM``, ``#PARAM_IN CARTESIAN`` (exact: the unit vectors themselves,
each float the shortest decimal that reads back to it, :mod:`._table`), ``#PARAM_OUT``
(``INV_STERADIAN``, or the colour spaces for ``r, g, b`` / ``X, Y, Z`` channels) and,
for one channel with sigma, ``#VS 1`` with dt = sigma. A sample with some channels
masked cannot be written (no missing-value marker); samples with none valid are dropped;
sigma of several channels is dropped.
"""

import dataclasses
import re
from collections.abc import Callable

import numpy as np

from .._measurement import HORIZON_TOL, Measurement
from ._common import (
    FormatError,
    PathLike,
    atomic_write,
    build_measurement,
    check_readable,
    complete_rows,
    parse_finite_table,
    read_text,
    split_lines,
    stored_metadata,
)
from ._table import format_rows, parse_rows, write_rows

GRAZING_COS = 1e-3  # cos θv below this (θv > 89.94°): f·cos θv / cos θv would amplify noise
ANGLE_SLACK = 1e-9  # rounding slack on the coordinate ranges below
_HEADER_KEY = re.compile(r"^#([A-Za-z_][A-Za-z0-9_]*)(?:[ \t]+(.*?))?\s*$")
STRUCTURAL = ("DIM", "PARAM_IN", "PARAM_OUT", "VS", "CHANNELS")
BINARY_KEYS = ("FORMAT", "VERSION", "PRECISION", "ENDIAN", "SAMPLE_COUNT")
BEGIN_STREAM = b"#BEGIN_STREAM\n"
END_STREAM = b"\n#END_STREAM"


# -- parametrisations: ALTA's params::to_cartesian --------------------------------------
def _unit(theta, phi):
    return np.stack(
        [np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], axis=-1
    )


def _half_to_cartesian(theta_h, phi_h, theta_d, phi_d):
    """ALTA's ``params::half_to_cartesian``: V is the difference vector turned by θh about
    the binormal (y), then by φh about the normal (z); L is V mirrored about h."""
    theta_h, phi_h, theta_d, phi_d = np.broadcast_arrays(theta_h, phi_h, theta_d, phi_d)
    d = _unit(theta_d, phi_d)
    ct, st = np.cos(theta_h), np.sin(theta_h)
    x = ct * d[..., 0] + st * d[..., 2]  # rotation about y by θh
    z = -st * d[..., 0] + ct * d[..., 2]
    y = d[..., 1]
    cp, sp = np.cos(phi_h), np.sin(phi_h)
    V = np.stack([cp * x - sp * y, sp * x + cp * y, z], axis=-1)  # about z by φh
    h = _unit(theta_h, phi_h)
    L = 2.0 * np.sum(V * h, axis=-1, keepdims=True) * h - V
    return V, L


def _projected(a, b):
    """A direction from ALTA's projected pair (θ cos φ, θ sin φ): θ = |(a, b)|, and the
    normal at θ = 0 (where the orientation does not matter, ``params.cpp``)."""
    theta = np.hypot(a, b)
    positive = theta > 0.0
    # sin θ / θ → 1 as θ → 0 (double where: no 0/0 anywhere)
    sinc = np.where(positive, np.sin(theta) / np.where(positive, theta, 1.0), 1.0)
    return np.stack([a * sinc, b * sinc, np.cos(theta)], axis=-1)


def _normal_like(x):
    return np.broadcast_to(np.array([0.0, 0.0, 1.0]), (*np.shape(x), 3))


@dataclasses.dataclass(frozen=True)
class Parametrisation:
    """One ALTA input parametrisation: its coordinates and ``(x → (V, L))``."""

    columns: tuple[str, ...]
    kinds: str  # per column: a angle (|x| ≤ 2π), p projected angle (|x| ≤ π), c cosine/vector
    to_cartesian: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]
    note: str = ""


def _p(columns: str, kinds: str, to_cartesian, note: str = "") -> Parametrisation:
    return Parametrisation(tuple(columns.split()), kinds, to_cartesian, note)


_half = _half_to_cartesian
PARAMETRISATIONS: dict[str, Parametrisation] = {
    "RUSIN_TH_TD_PD": _p(
        "theta_h theta_d phi_d", "aaa", lambda x: _half(x[:, 0], 0.0, x[:, 1], x[:, 2])
    ),
    "RUSIN_TH_PH_TD_PD": _p("theta_h phi_h theta_d phi_d", "aaaa", lambda x: _half(*x.T)),
    "RUSIN_TH_PH_TD": _p(
        "theta_h phi_h theta_d", "aaa", lambda x: _half(*x.T, 0.0), "ALTA sets phi_d = 0"
    ),
    "RUSIN_TH_TD": _p(
        "theta_h theta_d",
        "aa",
        lambda x: _half(x[:, 0], 0.0, x[:, 1], 0.5 * np.pi),
        "2-D: ALTA sets phi_d = 90 degrees",
    ),
    "COS_TH_TD": _p(
        "cos_theta_h cos_theta_d",
        "cc",
        lambda x: _half(np.arccos(x[:, 0]), 0.0, np.arccos(x[:, 1]), 0.0),
        "2-D: ALTA sets phi_d = 0",
    ),
    "ISOTROPIC_TV_TL_DPHI": _p(
        "theta_v theta_l delta_phi",
        "aaa",
        lambda x: (_unit(x[:, 0], 0.0 * x[:, 0]), _unit(x[:, 1], x[:, 2])),
    ),
    "ISOTROPIC_TL_TV_PROJ_DPHI": _p(
        "theta_l theta_v_cos_dphi theta_v_sin_dphi",
        "app",
        lambda x: (_projected(x[:, 1], x[:, 2]), _unit(x[:, 0], 0.0 * x[:, 0])),
    ),
    "ISOTROPIC_TV_PROJ_DPHI": _p(
        "theta_v_cos_dphi theta_v_sin_dphi",
        "pp",
        lambda x: (_projected(x[:, 0], x[:, 1]), _normal_like(x[:, 0])),
        "2-D: ALTA puts the light at the normal",
    ),
    "SPHERICAL_TL_PL_TV_PV": _p(
        "theta_l phi_l theta_v phi_v",
        "aaaa",
        lambda x: (_unit(x[:, 2], x[:, 3]), _unit(x[:, 0], x[:, 1])),
    ),
    "CARTESIAN": _p("v_x v_y v_z l_x l_y l_z", "cccccc", lambda x: (x[:, 0:3], x[:, 3:6])),
}
# ALTA names these too; brdffit does not convert them (say so instead of misreading).
UNSUPPORTED = tuple(
    "COS_TH COS_TK COS_TLV COS_TLR RUSIN_VH SCHLICK_VH SCHLICK_TL_TK_PROJ_DPHI "
    "RETRO_TL_TVL_PROJ_DPHI STARK_2D STARK_3D NEUMANN_2D NEUMANN_3D STEREOGRAPHIC".split()
)
# PARAM_OUT → (fixed channel names or None, divide by cos θv)
OUTPUTS: dict[str, tuple[tuple[str, ...] | None, bool]] = {
    "INV_STERADIAN": (None, False),
    "INV_STERADIAN_COSINE_FACTOR": (None, True),
    "RGB_COLOR": (("r", "g", "b"), False),
    "XYZ_COLOR": (("X", "Y", "Z"), False),
}
UNKNOWN_OUTPUT = "UNKNOWN_OUTPUT"
_KIND_LIMIT = {"a": 2.0 * np.pi, "p": np.pi, "c": 1.0}
_KIND_WANT = {"a": "|x| ≤ 2π (radians)", "p": "|x| ≤ π (radians)", "c": "−1 ≤ x ≤ 1"}


def is_alta(head: str) -> bool:
    """Content test: ``#DIM`` and ``#PARAM_IN`` header lines among the first lines."""
    keys = set()
    for line in head.splitlines()[:200]:
        m = _HEADER_KEY.match(line.strip())
        if m:
            keys.add(m.group(1).upper())
    return {"DIM", "PARAM_IN"} <= keys


def is_alta_binary(head: bytes) -> bool:
    """Content test for ALTA's binary data: a text header with ``#FORMAT binary`` before
    ``#BEGIN_STREAM``."""
    cut = head.find(BEGIN_STREAM)
    text = head[: cut if cut >= 0 else len(head)]
    return head.startswith(b"#") and b"#FORMAT binary" in text and b"#DIM" in text


# -- reading -----------------------------------------------------------------------------
def _header_line(line: str, header: dict, where: dict, n: int, path) -> None:
    m = _HEADER_KEY.match(line.strip())
    if not m:
        return  # a comment
    key, value = m.group(1), m.group(2) or ""
    if key in where and key in (*STRUCTURAL, *BINARY_KEYS):
        raise FormatError(f"#{key} appears twice (first on line {where[key]})", path, n)
    where.setdefault(key, n)
    header[key] = f"{header[key]}\n{value}" if key in header else value


def _dims(header: dict, where: dict, path) -> tuple[int, int]:
    if "DIM" not in header:
        raise FormatError("no #DIM line; expected '#DIM <inputs> <values>', e.g. '#DIM 3 1'", path)
    parts = header["DIM"].split()
    if len(parts) != 2 or not all(p.isdigit() for p in parts) or int(parts[1]) < 1:
        raise FormatError(
            f"#DIM {header['DIM']!r}: expected two counts, the input coordinates and the "
            "values per row (e.g. '#DIM 3 1')",
            path,
            where["DIM"],
        )
    return int(parts[0]), int(parts[1])


def _parametrisation(header: dict, where: dict, dim_in: int, path) -> tuple[str, Parametrisation]:
    name = header.get("PARAM_IN", "").strip()
    supported = ", ".join(PARAMETRISATIONS)
    if not name or name in ("UNKNOWN_INPUT", "UNKNOWN_PARAMETRIZATION"):
        raise FormatError(
            f"no input parametrisation (#PARAM_IN); expected one of {supported}",
            path,
            where.get("PARAM_IN"),
        )
    if name not in PARAMETRISATIONS:
        what = "ALTA's, not converted by brdffit" if name in UNSUPPORTED else "unknown"
        raise FormatError(
            f"#PARAM_IN {name}: {what}; expected one of {supported}", path, where["PARAM_IN"]
        )
    p = PARAMETRISATIONS[name]
    if len(p.columns) != dim_in:
        raise FormatError(
            f"#DIM declares {dim_in} input coordinates but {name} has {len(p.columns)} "
            f"({', '.join(p.columns)})",
            path,
            where["DIM"],
        )
    return name, p


def _output(header: dict, where: dict, dim_out: int, param_out: str | None, path):
    name = (param_out if param_out is not None else header.get("PARAM_OUT", "")).strip()
    line = None if param_out is not None else where.get("PARAM_OUT")
    if not name or name in (UNKNOWN_OUTPUT, "UNKNOWN_PARAMETRIZATION"):
        return UNKNOWN_OUTPUT, None, False
    if name not in OUTPUTS:
        why = "not a BRDF in 1/sr" if name == "ENERGY" else "unknown"
        raise FormatError(
            f"#PARAM_OUT {name}: {why}; expected one of {', '.join(OUTPUTS)}", path, line
        )
    fixed, cosine = OUTPUTS[name]
    if fixed is not None and len(fixed) != dim_out:
        raise FormatError(
            f"#PARAM_OUT {name} has {len(fixed)} values per row but #DIM declares {dim_out}",
            path,
            where["DIM"],
        )
    return name, fixed, cosine


def _channels(header: dict, where: dict, fixed, dim_out: int, path) -> tuple[str, ...]:
    if "CHANNELS" in header:
        names = tuple(header["CHANNELS"].split())
        if len(names) != dim_out or len(set(names)) != dim_out:
            raise FormatError(
                f"#CHANNELS names {list(names)}; expected {dim_out} distinct names (#DIM)",
                path,
                where["CHANNELS"],
            )
        return names
    return _default_channels(fixed, dim_out)


def _default_channels(fixed, n: int) -> tuple[str, ...]:
    """Names when the file gives none: the colour space's, else brdf / c0, c1, …"""
    if fixed is not None:
        return fixed
    return ("brdf",) if n == 1 else tuple(f"c{j}" for j in range(n))


def _vs(header: dict, where: dict, path) -> int:
    vs = header.get("VS", "0").strip() or "0"
    if vs not in ("0", "1", "2"):
        raise FormatError(
            f"#VS {vs!r}: expected 0 (no interval), 1 (± half-width) or 2 (lower and upper bound)",
            path,
            where["VS"],
        )
    return int(vs)


def _text_rows(lines: list[str], path) -> tuple[dict, dict, list[str], list[int]]:
    header: dict[str, str] = {}
    where: dict[str, int] = {}
    rows, line_nos = [], []
    for n, raw in enumerate(lines, start=1):
        line = raw.strip()
        if not line:
            continue
        if line.startswith("#"):
            if not rows:  # ALTA's header is the comment block above the data
                _header_line(line, header, where, n, path)
            continue
        rows.append(line)
        line_nos.append(n)
    return header, where, rows, line_nos


def _parse_text_rows(rows, line_nos, columns, path) -> np.ndarray:
    k = len(columns)
    fast = parse_rows(rows, k)  # compiled; None: the pass below names the bad line
    if fast is not None:
        return fast
    toks = [r.split() for r in rows]
    for i, t in enumerate(toks):
        if len(t) != k:
            raise FormatError(
                f"{len(t)} values, expected {k} ({' '.join(columns)})", path, line_nos[i]
            )
    fields = [f for t in toks for f in t]
    return parse_finite_table(fields, columns, path, line_nos)


def _binary_rows(data: bytes, header: dict, where: dict, k: int, path) -> np.ndarray:
    """The float64 rows of ALTA's binary data (``load_data_from_binary``)."""
    expected = {"VERSION": "0", "PRECISION": "ieee754-double"}
    for key, want in expected.items():
        got = header.get(key, "").strip()
        if got != want:
            raise FormatError(
                f"#{key} {got!r}: this reader knows ALTA binary data with #{key} {want}",
                path,
                where.get(key),
            )
    endian = header.get("ENDIAN", "").strip()
    if endian not in ("little", "big"):
        raise FormatError(f"#ENDIAN {endian!r}: expected little or big", path, where.get("ENDIAN"))
    count = header.get("SAMPLE_COUNT", "").strip()
    if not count.isdigit() or int(count) < 1:
        raise FormatError(
            f"#SAMPLE_COUNT {count!r}: expected the number of rows",
            path,
            where.get("SAMPLE_COUNT"),
        )
    start = data.find(BEGIN_STREAM)
    if start < 0:
        raise FormatError("binary ALTA data without #BEGIN_STREAM", path)
    start += len(BEGIN_STREAM)
    n_bytes = int(count) * k * 8
    stream = data[start : start + n_bytes]
    if len(stream) < n_bytes:
        raise FormatError(
            f"the stream holds {len(stream)} bytes; #SAMPLE_COUNT {count} × {k} float64 "
            f"need {n_bytes} (truncated file?)",
            path,
        )
    rest = data[start + n_bytes :]
    if rest.strip() and not rest.startswith(END_STREAM):
        raise FormatError(
            f"{len(rest)} bytes after the {count} rows, not #END_STREAM (wrong #DIM, #VS or "
            "#SAMPLE_COUNT?)",
            path,
        )
    rows = np.frombuffer(stream, dtype="<f8" if endian == "little" else ">f8")
    rows = rows.astype(np.float64).reshape(int(count), k)
    if not np.isfinite(rows).all():
        i, j = np.argwhere(~np.isfinite(rows))[0]
        raise FormatError(f"row {i + 1}, column {j + 1}: {rows[i, j]!r} is not finite", path)
    return rows


def _check_ranges(x: np.ndarray, p: Parametrisation, name: str, path, line_nos) -> None:
    for j, (col, kind) in enumerate(zip(p.columns, p.kinds, strict=True)):
        bad = np.abs(x[:, j]) > _KIND_LIMIT[kind] + ANGLE_SLACK
        if bad.any():
            i = int(np.argmax(bad))
            raise FormatError(
                f"column {col} = {float(x[i, j])!r} is out of range for {name}; expected "
                f"{_KIND_WANT[kind]}",
                path,
                None if line_nos is None else line_nos[i],
            )


def read_alta(path: PathLike, *, param_out: str | None = None) -> Measurement:
    """Read ALTA data (text or binary) into a :class:`Measurement`.

    ``param_out`` replaces (or supplies the missing) ``#PARAM_OUT`` line, e.g.
    ``"INV_STERADIAN_COSINE_FACTOR"`` for files known to hold f_r · cos θv.
    See the module docstring for the conventions.
    """
    p_ = check_readable(path)
    data = p_.read_bytes()
    cut = data.find(BEGIN_STREAM)
    binary = cut >= 0 and is_alta_binary(data[: cut + len(BEGIN_STREAM)])
    if binary:  # a text header, then the float64 stream
        lines = split_lines(data[:cut].decode("utf-8", errors="replace"))
    else:
        lines = split_lines(read_text(p_))
    header, where, rows, line_nos = _text_rows(lines, path)
    dim_in, dim_out = _dims(header, where, path)
    name, p = _parametrisation(header, where, dim_in, path)
    out_name, fixed, cosine = _output(header, where, dim_out, param_out, path)
    channels = _channels(header, where, fixed, dim_out, path)
    vs = _vs(header, where, path)
    columns = [*p.columns, *(channels if dim_out > 1 else ("value",))]
    if binary:
        if header.get("FORMAT", "").strip() != "binary":
            raise FormatError("expected '#FORMAT binary'", path, where.get("FORMAT"))
        # The stream is ALTA's in-memory matrix: an interval for every value (#VS 2: the
        # lower bounds, then the upper ones), ±0.1 unless the text it came from gave one.
        x = _binary_rows(data, header, where, len(columns) + vs * dim_out, path)
        lines_arr = None
    else:
        if not rows:
            raise FormatError("no data rows after the header (truncated file?)", path)
        columns += {0: [], 1: ["dt"], 2: ["y_min", "y_max"]}[vs]
        x = _parse_text_rows(rows, line_nos, columns, path)
        lines_arr = np.asarray(line_nos, dtype=np.int64)
    _check_ranges(x, p, name, path, line_nos if not binary else None)
    values = x[:, dim_in : dim_in + dim_out].copy()
    neg = values < 0
    if neg.any():
        i, j = np.argwhere(neg)[0]
        raise FormatError(
            f"column {columns[dim_in + j]}: negative value {float(values[i, j])!r} (a BRDF is ≥ 0)",
            path,
            None if binary else line_nos[i],
        )
    V, L = p.to_cartesian(x[:, :dim_in])
    V, L = np.ascontiguousarray(V, dtype=np.float64), np.ascontiguousarray(L, dtype=np.float64)
    above = (V[:, 2] >= -HORIZON_TOL) & (L[:, 2] >= -HORIZON_TOL)  # is_above_hemisphere
    mask = np.repeat(above[:, None], dim_out, axis=1)
    sigma = None
    alta_meta: dict = {
        "param_in": name,
        "param_out": None if out_name == UNKNOWN_OUTPUT else out_name,
    }
    if vs and binary:
        alta_meta["intervals_dropped"] = f"#VS {vs}: ALTA's stored intervals (±0.1 by default)"
    elif vs:
        tail = x[:, dim_in + dim_out :]
        half = tail[:, 0] if vs == 1 else 0.5 * (tail[:, 1] - tail[:, 0])
        if dim_out == 1:
            bad = mask[:, 0] & ~(half > 0)
            if bad.any():
                i = int(np.argmax(bad))
                raise FormatError(
                    f"confidence interval half-width {float(half[i])!r}; expected > 0 (#VS {vs})",
                    path,
                    None if binary else line_nos[i],
                )
            sigma = np.where(mask[:, 0], half, np.nan)[:, None]
            alta_meta["sigma"] = "half-width of the #VS confidence interval"
        else:
            alta_meta["intervals_dropped"] = (
                f"#VS {vs}: ALTA gives an interval for the first value only; not used"
            )
    if cosine:  # the file holds f_r · cos θv (params.h: the output direction's cosine)
        cos_v = V[:, 2]
        ok = cos_v >= GRAZING_COS
        mask &= ok[:, None]
        safe = np.where(ok, cos_v, 1.0)[:, None]
        values = np.where(ok[:, None], values / safe, values)  # masked: the file's number
        if sigma is not None:
            sigma = np.where(mask, sigma / safe, np.nan)
        alta_meta["values_converted"] = "f_r = value / cos(theta_v)"
    if p.note:
        alta_meta["note"] = p.note
    metadata = {
        "format": "alta",
        "source": str(path),
        "alta": alta_meta,
        "alta_header": {k: v for k, v in header.items() if k not in STRUCTURAL},
    }
    if out_name == UNKNOWN_OUTPUT:
        metadata["units"] = (
            "unknown: the file has no #PARAM_OUT (ALTA's UNKNOWN_OUTPUT); values read as "
            "they are, as ALTA does"
        )
    return build_measurement(
        path,
        wi=L,
        wo=V,
        values=values,
        sigma=sigma,
        mask=mask,
        channels=channels,
        metadata=metadata,
        lines=lines_arr,
    )


# -- writing -----------------------------------------------------------------------------
def _head_and_columns(m: Measurement) -> tuple[str, list[np.ndarray]]:
    """The header lines (each ending in a line end) and the columns of the rows."""
    for ch in m.channels:
        if not ch or re.search(r"\s", ch):
            raise ValueError(f"channel name {ch!r} cannot be an ALTA #CHANNELS name")
    keep = complete_rows(m, "ALTA data")
    if not keep.any():
        raise ValueError("no valid sample to write")
    c = m.n_channels
    out_name = next(
        (k for k, (fixed, _) in OUTPUTS.items() if fixed == m.channels), "INV_STERADIAN"
    )
    with_sigma = m.sigma is not None and c == 1
    meta = stored_metadata(m)
    old = meta.get("alta_header") if isinstance(meta.get("alta_header"), dict) else {}
    out = []
    for key, value in old.items():
        if key in (*STRUCTURAL, *BINARY_KEYS, "BEGIN_STREAM", "END_STREAM"):
            continue
        for v in str(value).split("\n"):
            out.append(f"#{key} {v}".rstrip())
    out += [
        f"#DIM 6 {c}",
        "#PARAM_IN CARTESIAN",
        f"#PARAM_OUT {out_name}",
        f"#VS {1 if with_sigma else 0}",
    ]
    default = OUTPUTS[out_name][0] or (
        ("brdf",) if c == 1 else tuple(f"c{j + 1}" for j in range(c))
    )
    if m.channels != default:
        out.append("#CHANNELS " + " ".join(m.channels))
    cols = [*m.wo[keep].T, *m.wi[keep].T, *m.values[keep].T]
    if with_sigma:
        cols.append(m.sigma[keep, 0])
    return "\n".join(out) + "\n", cols


def format_alta(m: Measurement) -> str:
    """The text :func:`write_alta` writes (CARTESIAN input, values in 1/sr)."""
    head, cols = _head_and_columns(m)
    return head + format_rows(cols, [None] * len(cols), separator="\t").decode("ascii")


def write_alta(path: PathLike, m: Measurement, *, overwrite: bool = False) -> None:
    """Write ``m`` as ALTA text data, atomically (see the module docstring)."""
    head, cols = _head_and_columns(m)

    def write(tmp: str) -> None:
        with open(tmp, "wb") as f:
            f.write(head.encode("utf-8"))
            write_rows(f, cols, [None] * len(cols), separator="\t")

    atomic_write(path, write, overwrite)
