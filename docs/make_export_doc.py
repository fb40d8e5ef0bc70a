"""Write docs/export.md from the exporters' own docstrings (their mapping tables), so the
document cannot drift from the code: ``python docs/make_export_doc.py`` writes it,
``--check`` fails when the file differs (tests/test_export_docs.py runs the check)."""

import importlib
import pathlib
import sys

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
OUT = ROOT / "docs" / "export.md"
SECTIONS = (("Mitsuba 3", "mitsuba"), ("pbrt-v4", "pbrt"), ("glTF 2.0", "gltf"),
            ("MaterialX", "materialx"))

INTRO = """# Exporting fits to renderers

`brdffit export FIT.json --to mitsuba|pbrt|gltf|materialx -o OUT [--preview PNG]` and
`brdffit.export(result, target, path)` write a fitted material in a renderer's own terms and
say how close it is to the fit. This page is generated from the exporters' docstrings by
`python docs/make_export_doc.py` (the test suite checks it is current).

**Exact where possible, refit where not.** Each fitted term is read as a renderer building
block (`brdffit/_export/source.py`). When the blocks are the renderer's own (for example a
Lambert + GGX lobe with Mitsuba's separable Smith masking), the numbers map exactly and the
exporter checks that the renderer's model reproduces the fit (RMS log difference < 1e-6).
Otherwise the renderer's model, as brdffit evaluates it (`brdffit/_export/material.py`, and
the glTF and MaterialX modules), is fitted to the fitted BRDF by least squares
(`brdffit/_export/refit.py`): log differences with a floor of 10⁻³ × the median, weighted by
cosθi cosθo (how a render weighs a direction pair), over 6 144 direction pairs, half of them
around the mirror direction of the narrowest lobe.

**Fidelity** (printed, in `OUT.export.json`, in the preview): the weighted RMS log
difference on an independent direction set (0.01 ≈ 1 % everywhere), its maximum, and the
CIEDE2000 ΔE (mean, 95th percentile) of sphere renders of the fit and of the export under a
point light and a sky environment. The Mitsuba export is also checked by Mitsuba itself in
the tests: `bsdf.eval` agrees with brdffit's evaluation of the exported material to ≤ 1e-4
(float32). `benchmarks/export_fidelity.py` exports every shared real file to every target.
"""


def rst_tables_to_markdown(text: str) -> str:
    """RST simple tables (``====  ====`` borders, continuation lines with an empty first
    column) as Markdown tables; ``double backquotes`` as `code`."""
    lines, out, i = text.split("\n"), [], 0
    while i < len(lines):
        line = lines[i]
        if line.startswith("==") and set(line) <= {"=", " "}:
            spans, start = [], None
            for k, ch in enumerate(line + " "):
                if ch == "=" and start is None:
                    start = k
                elif ch != "=" and start is not None:
                    spans.append((start, k))
                    start = None
            bounds = [a for a, _ in spans] + [None]
            rows, i = [], i + 1
            while i < len(lines) and not (lines[i].startswith("==") and i > 0 and rows
                                          and set(lines[i]) <= {"=", " "} and len(rows) > 1):
                cur = lines[i]
                if cur.startswith("==") and set(cur) <= {"=", " "}:  # the header's rule
                    i += 1
                    continue
                cells = [cur[bounds[c]:bounds[c + 1]].strip() for c in range(len(spans))]
                if rows and not cells[0]:
                    rows[-1] = [f"{a} {b}".strip() for a, b in zip(rows[-1], cells, strict=True)]
                else:
                    rows.append(cells)
                i += 1
            i += 1  # the closing rule
            out.append("| " + " | ".join(map(_cell, rows[0])) + " |")
            out.append("|" + "---|" * len(spans))
            out += ["| " + " | ".join(map(_cell, r)) + " |" for r in rows[1:]]
            continue
        out.append(line)
        i += 1
    return "\n".join(out).replace("``", "`")


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def render() -> str:
    parts = [INTRO]
    for title, name in SECTIONS:
        try:
            mod = importlib.import_module(f"brdffit._export.{name}")
        except ImportError:
            continue
        doc = (mod.__doc__ or "").strip()
        first, _, rest = doc.partition("\n\n")
        parts.append(f"## {title}\n\n{rst_tables_to_markdown(first)}\n\n"
                     f"{rst_tables_to_markdown(rest)}\n")
    return "\n".join(parts)


def main() -> int:
    text = render()
    if "--check" in sys.argv:
        current = OUT.read_text(encoding="utf-8") if OUT.exists() else ""
        if current != text:
            print(f"{OUT} is out of date: run python docs/make_export_doc.py", file=sys.stderr)
            return 1
        return 0
    OUT.write_text(text, encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
