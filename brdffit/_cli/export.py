"""``brdffit export``: a fitted material written for a renderer, with its fidelity."""

import pathlib

import typer
from rich.markup import escape

from . import helptext
from .common import check_output, console, enable_compilation_cache, errors, fail, status

TARGET_CHOICES = ("mitsuba", "pbrt", "gltf", "materialx")


def export_cmd(
    result_json: str = typer.Argument(..., help="fit result JSON (from `brdffit fit -o`)",
                                      show_default=False),
    target: str = typer.Option(..., "--to", help="renderer: " + ", ".join(TARGET_CHOICES),
                               show_default=False),
    output: str = typer.Option(..., "--output", "-o", show_default=False,
                               help="output file (its suffix becomes the target's: .xml and "
                                    ".json for mitsuba, .pbrt, .gltf, .mtlx) — a "
                                    "OUT.export.json with the fidelity is written beside it"),
    preview: str | None = typer.Option(None, "--preview", show_default=False,
                                       help="also write a PNG: the fit and the export "
                                            "rendered side by side (Mitsuba renders a "
                                            "Mitsuba export when installed)"),
    no_renders: bool = typer.Option(False, "--no-renders",
                                    help="skip the ΔE of sphere renders in the fidelity "
                                         "(faster; the RMS log difference is always given)"),
    force: bool = typer.Option(False, "--force", help=helptext.FORCE),
) -> None:
    """Export a fit to a renderer's material; print the mapping and its fidelity."""
    if target not in TARGET_CHOICES:
        fail(f"unknown target '{escape(target)}' for --to (choose from "
             f"{', '.join(TARGET_CHOICES)})")
    rp = pathlib.Path(result_json)
    if not rp.is_file():
        fail(f"no such file: {escape(result_json)}")
    check_output(output, force)
    if preview is not None:
        check_output(preview, force)
    enable_compilation_cache()
    from .._export import export
    from .._export.source import load_result

    with errors():
        result = load_result(rp)
        with status(f"exporting to {target}"):
            exp = export(result, target, output, force=force, renders=not no_renders)
        who = None
        if preview is not None:
            from .._export.preview import write_preview

            who = write_preview(preview, result, exp, force=force)
    console.print(f"{result.model_name} → {target}: {exp.fidelity.summary()}",
                  highlight=False)
    for note in exp.notes:
        console.print(f"  note: {note}", highlight=False)
    for f in exp.files:
        console.print(f"wrote {f}", highlight=False)
    if preview is not None:
        console.print(f"wrote {preview} (right half rendered by {who})", highlight=False)
