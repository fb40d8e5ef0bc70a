"""The tutorials: the notebooks of notebooks/ (stored without outputs), executed at build
time so that the site shows their outputs.

Each notebook runs in a fresh kernel of this interpreter, from notebooks/ (its relative paths
to data/synthetic and the shared real files), with matplotlib's inline backend (so that the
figures become outputs), two at a time (the machine's cores). An executed copy is kept in
``build/docs-notebooks/`` under a key of the notebook's bytes and the sources of brdffit, so
a rebuild with nothing changed reuses it.

``DOCS_NOTEBOOKS`` chooses what runs: ``default`` (the default: every notebook except those
in :data:`NOT_EXECUTED_BY_DEFAULT`), ``all``, ``none``, or a comma-separated list of file
stems (``01_brdf_basics,02_fit_residuals``). A notebook that is not executed is shown with
its code and without outputs, under a note that says so. Run alone as
``python docs/gen/notebooks.py NAME.ipynb OUT.ipynb`` it executes one notebook.
"""

import concurrent.futures
import hashlib
import json
import os
import pathlib
import subprocess
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[2]
NOTEBOOK_DIR = ROOT / "notebooks"
CACHE_DIR = ROOT / "build" / "docs-notebooks"
# The two longest notebooks (each alone on the 2-core VM: 03 ≈ 100 s, 04 ≈ 100 s; the four
# others ≈ 40–65 s): executing all six keeps `make docs` over its 3-minute CI budget, so by
# default these two are shown without outputs (DOCS_NOTEBOOKS=all executes them too).
NOT_EXECUTED_BY_DEFAULT = ("03_real_measurements", "04_model_zoo")
CELL_TIMEOUT_S = 600
WORKERS = 2
# the shared real files (as the tests read them): a mirror folder beside the repository
REAL_DATA = ROOT.parent / "shared" / "data" / "real"
NEEDS_REAL_DATA = ("03_", "04_", "06_")
# no network at build time: a file missing from the mirror fails at once, never downloads
NO_DOWNLOAD_URL = "http://127.0.0.1:9"  # the discard port: connection refused


# what the key also depends on: this module's way of executing (bump to discard old copies)
EXECUTION = "inline-figures-1"
MPL_INLINE = "module://matplotlib_inline.backend_inline"


def _source_key(path: pathlib.Path) -> str:
    h = hashlib.sha256(EXECUTION.encode())
    h.update(path.read_bytes())
    for src in sorted((ROOT / "brdffit").rglob("*.py")):
        h.update(src.relative_to(ROOT).as_posix().encode())
        h.update(src.read_bytes())
    return h.hexdigest()[:16]


def _mirror() -> str | None:
    given = os.environ.get("BRDFFIT_DATA_DIR")
    if given:
        return given
    return str(REAL_DATA) if REAL_DATA.is_dir() else None


def selected(names: list[str]) -> set[str]:
    choice = os.environ.get("DOCS_NOTEBOOKS", "default").strip()
    if choice == "all":
        chosen = set(names)
    elif choice == "none":
        chosen = set()
    elif choice == "default":
        chosen = {n for n in names if n not in NOT_EXECUTED_BY_DEFAULT}
    else:
        chosen = {n.strip() for n in choice.split(",") if n.strip()}
    if _mirror() is None:  # without the real files these notebooks stop at their first cell
        chosen = {n for n in chosen if not n.startswith(NEEDS_REAL_DATA)}
    return chosen


def execute_one(src: pathlib.Path, out: pathlib.Path) -> None:
    """Execute ``src`` in a fresh kernel of this interpreter and write it to ``out``."""
    import nbformat
    from nbclient import NotebookClient

    nb = nbformat.read(src, as_version=4)
    client = NotebookClient(nb, timeout=CELL_TIMEOUT_S, kernel_name="python3",
                            resources={"metadata": {"path": str(NOTEBOOK_DIR)}})
    client.execute()
    tmp = out.with_suffix(".tmp")
    nbformat.write(nb, tmp)
    tmp.replace(out)


def _unexecuted(src: pathlib.Path) -> bytes:
    nb = json.loads(src.read_text(encoding="utf-8"))
    if src.stem.startswith(NEEDS_REAL_DATA) and _mirror() is None:
        why = ("the shared real measured files were not found when the site was built "
               "(set BRDFFIT_DATA_DIR to their folder)")
    else:
        why = ("it runs longer than the documentation build's budget allows; "
               "`make docs DOCS_NOTEBOOKS=all` executes it too")
    note = {"cell_type": "markdown", "id": "brdffit-docs-not-executed", "metadata": {},
            "source": [
        f"> **Shown without outputs.** This notebook was not executed for this build: {why}. "
        f"Run it yourself "
        f"(`jupyter lab notebooks/{src.name}`).\n"]}
    if nb.get("nbformat_minor", 0) < 5:  # cell ids arrived with nbformat 4.5
        note.pop("id")
    cells = nb["cells"]
    first = cells[0] if cells and cells[0]["cell_type"] == "markdown" else None
    source = "".join(first["source"]) if first else ""
    if source.startswith("# "):  # right under the title
        title, _, rest = source.partition("\n")
        first["source"] = title + "\n\n" + "".join(note["source"]) + "\n" + rest
    else:
        nb["cells"] = [note, *cells]
    return json.dumps(nb, indent=1).encode()


def tutorials() -> dict[str, bytes]:
    """``{file name: notebook bytes}`` for every notebook, executed where selected."""
    paths = sorted(NOTEBOOK_DIR.glob("*.ipynb"))
    run = selected([p.stem for p in paths])
    CACHE_DIR.mkdir(parents=True, exist_ok=True)
    todo, outs = [], {}
    for p in paths:
        if p.stem not in run:
            continue
        out = CACHE_DIR / f"{p.stem}-{_source_key(p)}.ipynb"
        outs[p.name] = out
        if not out.exists():
            todo.append((p, out))
    if todo:
        env = dict(os.environ, MPLBACKEND=MPL_INLINE, BRDFFIT_DATA_URL=NO_DOWNLOAD_URL,
                   BRDFFIT_DATA_DIR=_mirror() or "")
        t0 = time.perf_counter()

        def run_one(item):
            p, out = item
            t = time.perf_counter()
            res = subprocess.run([sys.executable, __file__, str(p), str(out)], env=env,
                                 capture_output=True, text=True, cwd=NOTEBOOK_DIR)
            if res.returncode:
                raise RuntimeError(f"notebook {p.name} failed:\n{res.stderr[-4000:]}")
            print(f"docs: executed {p.name} in {time.perf_counter() - t:.0f} s", file=sys.stderr)

        with concurrent.futures.ThreadPoolExecutor(WORKERS) as pool:
            list(pool.map(run_one, todo))
        print(f"docs: {len(todo)} notebooks executed in {time.perf_counter() - t0:.0f} s",
              file=sys.stderr)
    for p, out in outs.items():  # keep one executed copy per notebook
        for old in CACHE_DIR.glob(f"{pathlib.Path(p).stem}-*.ipynb"):
            if old != out:
                old.unlink()
    result = {}
    for p in paths:
        result[p.name] = outs[p.name].read_bytes() if p.name in outs else _unexecuted(p)
    return result


if __name__ == "__main__":
    execute_one(pathlib.Path(sys.argv[1]), pathlib.Path(sys.argv[2]))
