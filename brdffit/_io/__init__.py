"""Measurement files: one module per format, each a read/write pair, and format detection.

=========  ===========================  ==================  ======  =====
name       what                         suffixes            read    write
=========  ===========================  ==================  ======  =====
csv        native brdffit CSV / lab CSV ``.csv``            yes     yes
merl       MERL ``.binary``             ``.binary``         yes     yes
exr        OpenEXR image capture        ``.exr``            yes     yes
astm       ASTM E1392 (Cornell)         ``.astm``           yes     yes
zemax      Zemax/Radiant tabular BSDF   ``.bsdf``           yes     no
alta       ALTA data (text or binary)   ``.alta``           yes     yes
pabopto    pab-opto pgII "mountain"     (content only)      yes     no
blacklab   Black Lab reflectance table  (content only)      yes     no
npz        brdffit binary (numpy .npz)  ``.npz``            yes     yes
=========  ===========================  ==================  ======  =====

:func:`read_measurement` detects the format from the content first (EXR magic bytes,
MERL header and size, ALTA's binary header, the ``.npz`` zip's first member, an ASTM
``VARS`` line, Zemax keywords, ALTA ``#DIM``/``#PARAM_IN`` lines, a pab-opto ``#format:
theta phi …`` line with its incidence angle, the Black Lab header, a ``# brdffit`` comment
or a ``theta_i,…`` header row), then from the suffix. ALTA files are often named ``.dat``
and pab-opto dumps ``.txt``; those suffixes say nothing, so both are found by their content.
:func:`write_measurement` picks the format from ``format=`` or the suffix, and writes
the native CSV for any other suffix. Writers are atomic (temporary file, then rename)
and never replace an existing file unless ``overwrite=True``.
"""

import dataclasses
import os
import pathlib
from collections.abc import Callable

from .._measurement import Measurement
from ._common import FormatError, MeasurementFileNotFoundError, PathLike, check_readable
from .alta import is_alta, is_alta_binary, read_alta, write_alta
from .astm import is_astm, read_astm, write_astm
from .blacklab import is_blacklab, read_blacklab
from .exr import (
    is_exr,
    read_exr_capture,
    read_exr_image,
    write_exr_capture,
    write_exr_image,
)
from .merl import (
    is_merl,
    merl_angles,
    merl_index,
    merl_index_of_directions,
    read_merl,
    write_merl,
)
from .native import is_native_csv, read_native_csv, write_native_csv
from .npz import is_npz, read_npz, write_npz
from .pabopto import is_pabopto, read_pabopto
from .zemax import is_zemax, read_zemax, scatter_to_directions, zemax_scatter_angles

HEAD_BYTES = 16384  # how much of a file the content tests look at


@dataclasses.dataclass(frozen=True)
class FormatInfo:
    """One file format: its name, suffixes and reader/writer (None where not supported)."""

    name: str
    description: str
    suffixes: tuple[str, ...]
    read: Callable[[PathLike], Measurement]
    write: Callable[..., None] | None


FORMATS: dict[str, FormatInfo] = {
    "csv": FormatInfo(
        "csv",
        "native brdffit CSV (also plain lab CSV)",
        (".csv",),
        read_native_csv,
        write_native_csv,
    ),
    "merl": FormatInfo("merl", "MERL BRDF database .binary", (".binary",), read_merl, write_merl),
    "exr": FormatInfo(
        "exr",
        "OpenEXR image-based capture (one part per light)",
        (".exr",),
        read_exr_capture,
        write_exr_capture,
    ),
    "astm": FormatInfo("astm", "ASTM E1392 table (Cornell)", (".astm",), read_astm, write_astm),
    "zemax": FormatInfo(
        "zemax", "Zemax / Radiant tabular BSDF (BRDF, ASCII)", (".bsdf",), read_zemax, None
    ),
    "alta": FormatInfo(
        "alta", "ALTA data (#DIM, #PARAM_IN; text or binary)", (".alta",), read_alta, write_alta
    ),
    "pabopto": FormatInfo(
        "pabopto", 'pab-opto pgII "mountain" dump (one incidence)', (), read_pabopto, None
    ),
    "blacklab": FormatInfo(
        "blacklab", "Black Lab reflectance-factor table", (), read_blacklab, None
    ),
    "npz": FormatInfo(
        "npz", "brdffit binary arrays (numpy .npz, exact)", (".npz",), read_npz, write_npz
    ),
}
_ALIASES = {
    "native": "csv",
    "brdffit-csv": "csv",
    "binary": "merl",
    "openexr": "exr",
    "bsdf": "zemax",
    "zemax-bsdf": "zemax",
    "radiant": "zemax",
    "e1392": "astm",
    "pab-opto": "pabopto",
    "mountain": "pabopto",
    "pgii": "pabopto",
}


def _format_name(format: str, path: PathLike) -> str:
    name = _ALIASES.get(format.lower(), format.lower())
    if name not in FORMATS:
        raise FormatError(f"unknown format {format!r}; expected one of {', '.join(FORMATS)}", path)
    return name


def _by_suffix(path: PathLike) -> str | None:
    suffix = pathlib.Path(path).suffix.lower()
    for name, info in FORMATS.items():
        if suffix in info.suffixes:
            return name
    return None


def detect_format(path: PathLike) -> str:
    """Name of the format of an existing file (content first, then suffix)."""
    p = check_readable(path)
    size = p.stat().st_size
    with open(p, "rb") as f:
        head = f.read(HEAD_BYTES)
    if is_exr(head):
        return "exr"
    if is_merl(p, head, size):
        return "merl"
    if is_alta_binary(head):
        return "alta"
    if is_npz(head):
        return "npz"
    if b"\x00" not in head:
        text = head.decode("utf-8-sig", errors="replace")
        if size > HEAD_BYTES:  # drop a possibly cut last line (lines end in LF, CRLF or CR)
            cut = max(text.rfind("\n"), text.rfind("\r"))
            text = text[:cut] if cut >= 0 else text
        for name, test in (
            ("astm", is_astm),
            ("zemax", is_zemax),
            ("alta", is_alta),
            ("pabopto", is_pabopto),
            ("blacklab", is_blacklab),
            ("csv", is_native_csv),
        ):
            if test(text):
                return name
    by_suffix = _by_suffix(p)
    if by_suffix is not None:
        return by_suffix
    raise FormatError(
        "cannot tell the file format from its content or suffix; expected one of "
        + ", ".join(f"{n} ({i.description})" for n, i in FORMATS.items())
        + "; pass format=… to choose",
        path,
    )


def read_measurement(path: PathLike, format: str | None = None) -> Measurement:
    """Read a measurement file of any supported format (see :data:`FORMATS`).

    ``format``: a name from :data:`FORMATS` (or an alias such as ``"native"``), else
    detected by :func:`detect_format`. Raises :class:`FormatError` (a ``ValueError``)
    naming file, line and what was expected; a missing file raises
    :class:`MeasurementFileNotFoundError` (both a FormatError and a FileNotFoundError).
    """
    name = detect_format(path) if format is None else _format_name(format, path)
    return FORMATS[name].read(path)


def write_measurement(
    path: PathLike, m: Measurement, format: str | None = None, *, overwrite: bool = False
) -> pathlib.Path:
    """Write ``m`` to ``path`` atomically; returns the path written.

    ``format``: a name from :data:`FORMATS`; default from the suffix (``.binary`` MERL,
    ``.exr`` EXR capture, ``.astm`` ASTM, ``.alta`` ALTA, ``.npz`` binary arrays), the
    native CSV otherwise. An
    existing file is replaced only with ``overwrite=True`` (otherwise ``FileExistsError``).
    """
    if not isinstance(m, Measurement):
        raise TypeError(f"expected a Measurement, got {type(m).__name__}")
    name = (_by_suffix(path) or "csv") if format is None else _format_name(format, path)
    info = FORMATS[name]
    if info.write is None:
        writable = [n for n, i in FORMATS.items() if i.write is not None]
        raise ValueError(
            f"{os.fspath(path)}: the {name} format is read-only here; write one of "
            + ", ".join(writable)
        )
    info.write(path, m, overwrite=overwrite)
    return pathlib.Path(path)


__all__ = [
    "FORMATS",
    "FormatError",
    "FormatInfo",
    "MeasurementFileNotFoundError",
    "detect_format",
    "merl_angles",
    "merl_index",
    "merl_index_of_directions",
    "read_alta",
    "read_astm",
    "read_blacklab",
    "read_exr_capture",
    "read_exr_image",
    "read_measurement",
    "read_merl",
    "read_native_csv",
    "read_npz",
    "read_pabopto",
    "read_zemax",
    "scatter_to_directions",
    "write_alta",
    "write_astm",
    "write_exr_capture",
    "write_exr_image",
    "write_measurement",
    "write_merl",
    "write_native_csv",
    "write_npz",
    "zemax_scatter_angles",
]
