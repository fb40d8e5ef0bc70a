"""Two sections of the report folder beside the fit: the measurement's inspection (its own
defects, before any fit: :func:`brdffit.inspect`) and the renderer exports of the fit with
their fidelity (:func:`brdffit.export`)."""

import html
import json
import pathlib


def write_inspection(measurement, root: pathlib.Path):
    """Inspect ``measurement``; write ``inspection.json`` into ``root``; return the report
    (or the reason it could not be made, a string)."""
    from ._inspect import inspect

    try:
        report = inspect(measurement)
    except ValueError as e:  # data the checks cannot read (e.g. too few samples)
        return str(e)
    (root / "inspection.json").write_text(
        json.dumps(report.to_dict(), indent=2, ensure_ascii=False, allow_nan=False),
        encoding="utf-8")
    return report


def inspection_html(report) -> str:
    e = html.escape
    if isinstance(report, str):
        return f"<h2>Data quality</h2><p>Not inspected: {e(report)}</p>"
    head = ("<h2>Data quality (<code>brdffit inspect</code>)</h2>"
            "<p>The measurement's own defects, found before any fit "
            "(<a href='inspection.json'>inspection.json</a>).</p>")
    if not report.findings:
        return head + "<p class='ok'>No defect found.</p>"
    rows = "".join(f"<li><b>{e(f.kind)}</b>: {e(f.message)}<br><i>what to do:</i> "
                   f"{e(f.advice)}</li>" for f in report.findings)
    return head + f"<ul class='warnings'>{rows}</ul>"


def write_exports(result, targets, root: pathlib.Path) -> list:
    """Export ``result`` to each target into ``root/exports/`` (ΔE renders included);
    return the exports."""
    if not targets:
        return []
    from ._export import export

    folder = root / "exports"
    folder.mkdir()
    return [export(result, t, folder / f"material-{t}") for t in targets]


def exports_html(exports) -> str:
    if not exports:
        return ""
    e = html.escape
    rows = []
    for x in exports:
        f = x.fidelity
        files = ", ".join(f"<a href='exports/{e(pathlib.Path(p).name)}'>"
                          f"{e(pathlib.Path(p).name)}</a>" for p in x.files)
        rows.append(
            f"<tr><td>{e(x.target)}</td><td>{'exact' if f.exact else 'refit'}</td>"
            f"<td>{f.rms_log:.3g}</td><td>{f.delta_e_point[0]:.2f} / "
            f"{f.delta_e_point[1]:.2f}</td><td>{f.delta_e_environment[0]:.2f} / "
            f"{f.delta_e_environment[1]:.2f}</td><td>{files}</td></tr>")
    notes = sorted({n for x in exports for n in x.notes})
    return ("<h2>Renderer exports</h2><p>The fit written as each renderer's material "
            "(docs/export.md): exact where the fitted model is the renderer's, otherwise "
            "refitted; fidelity = weighted RMS of ln-differences and the CIEDE2000 ΔE of "
            "sphere renders (mean / 95th percentile).</p><table><tr><th>target</th>"
            "<th>mapping</th><th>RMS log difference</th><th>ΔE point light</th>"
            "<th>ΔE environment</th><th>files</th></tr>" + "".join(rows) + "</table>"
            + ("<ul>" + "".join(f"<li>{e(n)}</li>" for n in notes) + "</ul>" if notes else ""))
