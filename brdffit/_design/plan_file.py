"""Plan files: a designed (or any goniometer) plan as a CSV a lab can run.

Format (UTF-8 text; lines starting with ``#`` are comments, kept for people)::

    # brdffit plan: 16 pairs, 16 shots, criterion d, model cook-torrance
    # predicted stderr: kd 0.00196, ks 0.00526, m 0.000423, eta 0.00469
    theta_i,phi_i,theta_o,phi_o,shots,order
    40.1,0,38.7,179.2,1,1
    …

Columns (any order, these names; angles in degrees, the sample frame with z the normal,
ωi toward the source and ωo toward the detector, both pointing away from the surface):

* ``theta_i``, ``phi_i``: the source direction (polar 0–90°, azimuth any);
* ``theta_o``, ``phi_o``: the detector direction;
* ``shots``: exposures taken in a row at this position (an integer ≥ 1);
* ``order``: the visiting order, 1 first (integers, each once).

Angles are written with 17 significant digits: a plan read back has the same pairs to a few
ulp, and the same shots and order exactly.
"""

import os
from typing import Any

import numpy as np

from .._atomic import write_text_atomic
from .._geometry import direction_to_spherical_np
from .plan import DesignedPlan

COLUMNS = ("theta_i", "phi_i", "theta_o", "phi_o", "shots", "order")


def _fmt(x: float) -> str:
    return f"{float(x):.17g}"


def plan_text(plan: DesignedPlan, comment: str | None = None) -> str:
    """The CSV text of ``plan`` (rows in visiting order)."""
    ti, pi = (np.rad2deg(a) for a in direction_to_spherical_np(plan.wi))
    to, po = (np.rad2deg(a) for a in direction_to_spherical_np(plan.wo))
    head = [
        f"# brdffit plan: {plan.n_pairs} pairs, {int(plan.shots.sum())} shots"
        + (f", criterion {plan.criterion}" if plan.criterion else "")
        + (f", {comment}" if comment else "")
    ]
    if plan.predicted is not None and plan.labels is not None:
        head.append(
            "# predicted stderr: "
            + ", ".join(f"{k} {v:.4g}" for k, v in plan.predicted_stderr().items())
        )
    if plan.budget is not None:
        b = plan.budget
        head.append(
            f"# estimated session: {b.session_time_s:.0f} s, {b.shots} shots "
            f"(shutter actuations), {b.positions} arm positions"
        )
    rows = [",".join(COLUMNS)]
    for k in range(plan.n_pairs):
        rows.append(
            ",".join(
                [
                    _fmt(ti[k]),
                    _fmt(pi[k] % 360.0),
                    _fmt(to[k]),
                    _fmt(po[k] % 360.0),
                    str(int(plan.shots[k])),
                    str(k + 1),
                ]
            )
        )
    return "\n".join(head + rows) + "\n"


def write_plan(
    path: str | os.PathLike,
    plan: DesignedPlan,
    *,
    comment: str | None = None,
    overwrite: bool = False,
) -> None:
    """Write ``plan`` as a plan CSV (atomically; an existing file only with ``overwrite``)."""
    write_text_atomic(path, plan_text(plan, comment), force=overwrite)


def read_plan(path: str | os.PathLike) -> DesignedPlan:
    """Read a plan CSV (the module docstring's format) into a :class:`DesignedPlan`, rows in
    their ``order``. Errors name the file, the line and the column."""
    try:
        with open(path, encoding="utf-8") as fh:
            lines = fh.read().splitlines()
    except FileNotFoundError:
        raise ValueError(f"{path}: plan file not found") from None
    except UnicodeDecodeError:
        raise ValueError(f"{path}: not a text plan file (expected UTF-8 CSV)") from None
    header: list[str] | None = None
    rows: list[tuple[int, list[str]]] = []
    for no, line in enumerate(lines, start=1):
        text = line.strip()
        if not text or text.startswith("#"):
            continue
        cells = [c.strip() for c in text.split(",")]
        if header is None:
            header = [c.lower() for c in cells]
            missing = [c for c in COLUMNS if c not in header]
            if missing:
                raise ValueError(
                    f"{path}, line {no}: the header lacks column(s) {', '.join(missing)}; a plan "
                    f"file has the columns {','.join(COLUMNS)}"
                )
            continue
        if len(cells) != len(header):
            raise ValueError(
                f"{path}, line {no}: {len(cells)} values, but the header has {len(header)} columns"
            )
        rows.append((no, cells))
    if header is None or not rows:
        raise ValueError(f"{path}: no plan rows (expected a header {','.join(COLUMNS)} and rows)")
    data: dict[str, np.ndarray] = {}
    for c in COLUMNS:
        j = header.index(c)
        vals = []
        for no, cells in rows:
            try:
                v = float(cells[j])
            except ValueError:
                raise ValueError(f"{path}, line {no}: {c} = '{cells[j]}' is not a number") from None
            _check(path, no, c, v)
            vals.append(v)
        data[c] = np.array(vals)
    order = data["order"].astype(int)
    if len(set(order.tolist())) != len(order):
        dup = next(o for o in order if np.sum(order == o) > 1)
        no = rows[int(np.flatnonzero(order == dup)[1])][0]
        raise ValueError(f"{path}, line {no}: order {dup} appears twice (each row needs its own)")
    idx = np.argsort(order, kind="stable")
    wi = _dirs(data["theta_i"], data["phi_i"])[idx]
    wo = _dirs(data["theta_o"], data["phi_o"])[idx]
    return DesignedPlan(
        wi=wi, wo=wo, shots=data["shots"][idx].astype(int), info={"file": os.fspath(path)}
    )


def _check(path, no: int, column: str, v: float) -> None:
    def bad(expected: str):
        raise ValueError(f"{path}, line {no}: {column} = {v:g} is invalid; expected {expected}")

    if not np.isfinite(v):
        bad("a finite number")
    if column in ("theta_i", "theta_o") and not 0.0 <= v <= 90.0:
        bad("a polar angle in [0, 90] degrees")
    if column in ("shots", "order") and (v != round(v) or v < 1):
        bad("an integer ≥ 1")


def _dirs(theta_deg: np.ndarray, phi_deg: np.ndarray) -> np.ndarray:
    t, p = np.deg2rad(theta_deg), np.deg2rad(phi_deg)
    return np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], axis=-1)


def plan_rows(plan: DesignedPlan) -> list[dict[str, Any]]:
    """The plan's rows as dicts (the file's columns), in visiting order."""
    text = plan_text(plan).splitlines()
    body = [r for r in text if not r.startswith("#")][1:]
    return [dict(zip(COLUMNS, (float(x) for x in r.split(",")), strict=True)) for r in body]
