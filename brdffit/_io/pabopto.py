"""pab-opto pgII gonio-photometer "mountain" dumps (text, one incidence per file; read only).

Layout (pab advanced technologies Ltd, "pab data visualisation", pab-opto.de; the dumps
of the EPFL pgII as read by the Tekari viewer, rgl-epfl/tekari ``src/metadata.cpp``)::

    #pgII [uA] data read from database by pab Ltd "mountain"
    #sample_name<TAB>"Golden_glossy_paper"
    #intheta<TAB>26.8421
    #inphi<TAB>0
    #datapoints_in_file<TAB>127039
    #format: theta phi [uA]
    89.98829<TAB>44.44809<TAB>2.138e-06
    …

* ``#key<TAB>value`` comment lines carry the metadata (kept as strings, one surrounding
  pair of double quotes removed, in ``metadata["pabopto"]``); rows are ``θ φ value``
  separated by tabs or spaces.
* Angles are **degrees** in pab-opto's standard spherical frame (θ from the sample
  normal, φ from the x axis marked on the sample; ASTM E2387): ωo = (θ, φ) is the
  detector's direction. The light is at ωi = (``#intheta``, ``#inphi``), or
  ``#incident_angle θ φ`` (the keys Radiance's ``pabopto2bsdf`` reads, G. Ward); its
  specular direction is then near φ = ``inphi`` + 180°.
* ``#format:`` says what the values are (Radiance's ``pabopto2bsdf.c``): ``theta phi
  BSDF`` is f_r in 1/sr; ``theta phi DSF`` is f_r · cos θo, divided here by cos θo
  (masked where cos θo < :data:`GRAZING_COS`); and a unit in brackets, ``theta phi
  [uA]``, is the raw detector signal, "proportional to the incident power on the
  detector" (pab-opto) and only **up to an unknown scale** a BRDF. Those values are kept
  as they are and the measurement says so: ``metadata["units"] = "detector current
  (unknown scale)"`` (for µA; "detector signal [<unit>] (unknown scale)" otherwise),
  ``metadata["unknown_scale"] = True`` and ``metadata["signal_units"]`` the unit, so
  that a fit can carry a free overall scale factor.
* Negative values (detector noise around zero in the dark parts of the hemisphere) are
  masked, not fitted, and counted in ``metadata["negative_values_masked"]``; masked
  entries keep the number the file holds.
* ``#datapoints_in_file`` is kept but not enforced: published dumps are often thinned
  (the EPFL golden-paper file holds 49 297 of the 127 039 points its header declares).
* Reflection only: θ > 90° (light transmitted through the sample) and ``#intheta``
  ≥ 90° (the back side) are errors, as are multi-value ("spectral") dumps.
"""

import re

import numpy as np

from .._geometry import spherical_to_direction_np
from .._measurement import Measurement
from ._common import (
    FormatError,
    PathLike,
    build_measurement,
    check_readable,
    parse_numbers,
    read_text,
    split_lines,
)
from ._table import parse_rows

GRAZING_COS = 1e-3  # cos θo below this (θo > 89.94°): DSF / cos θo would amplify noise
ANGLE_SLACK_DEG = 1e-6  # the dumps round angles to 5 decimals
COLUMNS = ("theta", "phi", "value")
_FORMAT = re.compile(r"^#\s*format\s*:\s*(.*)$", re.IGNORECASE)
_KEY = re.compile(r"^#([A-Za-z_][A-Za-z0-9_\-]*)(?:\s+(.*?))?\s*$")
_UNIT = re.compile(r"^\[(.+)\]$")


def is_pabopto(head: str) -> bool:
    """Content test: a ``#format: theta phi …`` line and an incidence-angle key."""
    has_format = has_incidence = False
    for line in head.splitlines()[:200]:
        s = line.strip()
        m = _FORMAT.match(s)
        if m and m.group(1).split()[:2] == ["theta", "phi"]:
            has_format = True
        k = _KEY.match(s)
        if k and k.group(1) in ("intheta", "incident_angle", "theta_in"):
            has_incidence = True
    return has_format and has_incidence


def _unquote(value: str) -> str:
    v = value.strip()
    return v[1:-1] if len(v) >= 2 and v[0] == v[-1] == '"' else v


def _incidence(header: dict, where: dict, path) -> tuple[float, float]:
    """(θi, φi) in degrees from ``#intheta``/``#inphi`` or ``#incident_angle θ φ``."""

    def number(key: str, text: str) -> float:
        try:
            x = float(text)
        except ValueError:
            raise FormatError(f"#{key} {text!r} is not a number", path, where[key]) from None
        if not np.isfinite(x):
            raise FormatError(f"#{key} {text!r} is not a finite number", path, where[key])
        return x

    if "intheta" in header:
        theta = number("intheta", header["intheta"].split()[0] if header["intheta"] else "")
        phi = number("inphi", header["inphi"].split()[0]) if "inphi" in header else 0.0
    elif "incident_angle" in header:
        parts = header["incident_angle"].split()
        if len(parts) < 2:
            raise FormatError(
                "#incident_angle needs two angles, θ and φ", path, where["incident_angle"]
            )
        theta, phi = number("incident_angle", parts[0]), number("incident_angle", parts[1])
    else:
        raise FormatError(
            "no incidence angle; expected '#intheta <deg>' (and '#inphi <deg>') or "
            "'#incident_angle <θ> <φ>' in the header",
            path,
        )
    key = "intheta" if "intheta" in header else "incident_angle"
    if not 0.0 <= theta < 90.0:
        raise FormatError(
            f"incidence θ = {theta:g}°; expected 0 ≤ θ < 90° (a front-side reflection "
            "measurement; θ ≥ 90° lights the back of the sample)",
            path,
            where[key],
        )
    return theta, phi


def _value_kind(fmt: str | None, line: int | None, path) -> tuple[str, str | None]:
    """('bsdf' | 'dsf' | 'signal', unit) from the ``#format:`` line."""
    if fmt is None:
        raise FormatError(
            "no '#format: theta phi <quantity>' line; expected BSDF, DSF or a unit such as [uA]",
            path,
        )
    words = fmt.split()
    if len(words) == 3 and words[:2] == ["theta", "phi"]:
        q = words[2]
        if q.upper() in ("BSDF", "BRDF"):
            return "bsdf", None
        if q.upper() == "DSF":
            return "dsf", None
        unit = _UNIT.match(q)
        if unit:
            return "signal", unit.group(1)
    raise FormatError(
        f"#format: {fmt!r}; expected 'theta phi BSDF', 'theta phi DSF' or 'theta phi [<unit>]' "
        "(one value per row; multi-value spectral dumps are not read)",
        path,
        line,
    )


def read_pabopto(path: PathLike) -> Measurement:
    """Read a pab-opto "mountain" dump into a :class:`Measurement` (channel ``brdf``).

    See the module docstring for the frame, the ``#format:`` quantities and the metadata
    that marks raw detector signals (``units``, ``unknown_scale``, ``signal_units``).
    """
    p = check_readable(path)
    header: dict[str, str] = {}
    where: dict[str, int] = {}
    fmt, fmt_line = None, None
    rows, line_nos = [], []
    for n, raw in enumerate(split_lines(read_text(p)), start=1):
        line = raw.strip()
        if not line:
            continue
        if line.startswith("#"):
            m = _FORMAT.match(line)
            if m:
                fmt, fmt_line = m.group(1).strip(), n
                continue
            if line.lower().startswith("#spectral data generated by"):
                raise FormatError(
                    "a spectral (multi-value) pgII dump; only one value per direction is read",
                    path,
                    n,
                )
            k = _KEY.match(line)
            if k and k.group(1) not in header:
                header[k.group(1)] = _unquote(k.group(2) or "")
                where[k.group(1)] = n
            continue
        rows.append(line)
        line_nos.append(n)
    kind, unit = _value_kind(fmt, fmt_line, path)
    theta_i, phi_i = _incidence(header, where, path)
    if not rows:
        raise FormatError("no data rows after the header (truncated file?)", path)
    data = parse_rows(rows, 3)  # compiled; None: the pass below names the bad line
    if data is None:
        data = _parse_slow(rows, line_nos, path)
    theta, phi, values = data.T
    checks = (
        (0, theta < -ANGLE_SLACK_DEG, "0 ≤ θ ≤ 90°"),
        (
            0,
            theta > 90.0 + ANGLE_SLACK_DEG,
            "θ ≤ 90°; larger θ is light transmitted through "
            "the sample (a BTDF measurement), and brdffit fits reflectance",
        ),
        (1, np.abs(phi) > 360.0 + ANGLE_SLACK_DEG, "−360 ≤ φ ≤ 360°"),
    )
    for j, out, want in checks:
        if out.any():
            i = int(np.argmax(out))
            raise FormatError(f"{COLUMNS[j]} = {data[i, j]:g}; expected {want}", path, line_nos[i])
    theta = np.clip(theta, 0.0, 90.0)
    wo = spherical_to_direction_np(np.deg2rad(theta), np.deg2rad(phi))
    wi = np.broadcast_to(
        spherical_to_direction_np(np.deg2rad(theta_i), np.deg2rad(phi_i)), wo.shape
    )
    mask = values >= 0.0
    metadata: dict = {"format": "pabopto-mountain", "source": str(path), "pabopto": header}
    metadata["negative_values_masked"] = int((~mask).sum())
    if kind == "dsf":  # DSF = f_r · cos θo (Radiance's pabopto2bsdf divides it out)
        cos_o = wo[:, 2]
        ok = cos_o >= GRAZING_COS
        mask &= ok
        values = np.where(ok, values / np.where(ok, cos_o, 1.0), values)
        metadata["values_converted"] = "DSF / cos(theta_o)"
    if kind == "signal":
        metadata["units"] = (
            "detector current (unknown scale)"
            if unit in ("uA", "µA", "nA", "mA", "A", "pA")
            else f"detector signal [{unit}] (unknown scale)"
        )
        metadata["unknown_scale"] = True
        metadata["signal_units"] = unit
    declared = header.get("datapoints_in_file", "")
    if declared.isdigit() and int(declared) != len(rows):
        metadata["datapoints_in_file_declared"] = int(declared)
    return build_measurement(
        path,
        wi=wi,
        wo=wo,
        values=values,
        mask=mask,
        channels=("brdf",),
        metadata=metadata,
        lines=np.asarray(line_nos, dtype=np.int64),
    )


def _parse_slow(rows: list[str], line_nos: list[int], path) -> np.ndarray:
    """The rows as a (rows, 3) array, line by line; errors name the line and column."""
    toks = [r.split() for r in rows]
    for i, t in enumerate(toks):
        if len(t) != 3:
            raise FormatError(f"{len(t)} values, expected 3 (theta phi value)", path, line_nos[i])
    fields = [f for t in toks for f in t]
    data = parse_numbers(fields, COLUMNS, path, line_nos).reshape(len(rows), 3)
    bad = ~np.isfinite(data)
    if bad.any():
        i, j = np.argwhere(bad)[0]
        raise FormatError(
            f"column {COLUMNS[j]}: {toks[i][j]!r} is not a finite number", path, line_nos[i]
        )
    return data
