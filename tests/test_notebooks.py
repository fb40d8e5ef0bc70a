"""The notebooks in notebooks/ are stored without outputs and must execute cleanly.

Each notebook is run top to bottom in a fresh kernel that is *this* interpreter (the
project's venv: a kernel spec written to a temporary folder points at ``sys.executable``),
with the working directory set to notebooks/ (so the relative paths to data/synthetic and
../shared/data/real work) and ``MPLBACKEND=Agg``. The three notebooks run concurrently
(one kernel process each) so that the whole file stays within its time budget on a 2-core
machine; each must finish in under two minutes alone (``benchmarks/notebook_time.py``
measures that; here only a hang-sized overrun fails).
"""

import ast
import asyncio
import json
import os
import sys
import time
import warnings

import nbformat
import pytest
from jupyter_client.kernelspec import KernelSpecManager
from jupyter_client.manager import AsyncKernelManager
from nbclient import NotebookClient
from nbclient.exceptions import CellExecutionError

from tests.helpers import REAL_DATA, REPO

NOTEBOOK_DIR = REPO / "notebooks"
NOTEBOOKS = ("01_brdf_basics.ipynb", "02_fit_residuals.ipynb", "03_real_measurements.ipynb",
             "04_model_zoo.ipynb", "05_experimental_design.ipynb", "06_data_quality.ipynb")
NOTEBOOK_BUDGET_S = 120.0  # the issue: each notebook runs in under two minutes on 2 cores
# tighter budgets of single notebooks (alone, on 2 cores; a concurrent overrun only warns)
NOTEBOOK_BUDGETS_S = {"05_experimental_design.ipynb": 40.0, "06_data_quality.ipynb": 40.0}
# executed with the slow tests (they keep the suite under its 10 minutes; the other three run
# concurrently); validity and imports of every notebook are checked by default
SLOW_NOTEBOOKS = {"04_model_zoo.ipynb", "05_experimental_design.ipynb",
                  "06_data_quality.ipynb"}
# The budget is measured by benchmarks/notebook_time.py (each notebook alone); here the three
# run concurrently on a machine of unknown speed, so only a hang-sized overrun fails and an
# overrun of the budget is a warning (measured: 163 s for 03 concurrently on a 2-core VM
# whose CPU runs this suite ~3.5× slower than the one the budget was first met on).
NOTEBOOK_HARD_LIMIT_S = 2.5 * NOTEBOOK_BUDGET_S
CELL_TIMEOUT_S = 300  # a single cell hung this long means something is broken
KERNEL_NAME = "brdffit-test-venv"
# Modules a notebook may import: the public API and the plotting/colour stack.
ALLOWED_IMPORTS = {"brdffit", "numpy", "matplotlib", "colour"}
# Appended to the in-memory copy only: proves which interpreter/backend/cwd the kernel had.
PROBE = (
    "import json as _j, os as _o, sys as _s, matplotlib as _m\n"
    "print('PROBE' + _j.dumps({'exe': _s.executable, 'cwd': _o.getcwd(),"
    " 'backend': _m.get_backend(), 'mpl_env': _o.environ.get('MPLBACKEND')}))"
)


def _read(name):
    return nbformat.read(NOTEBOOK_DIR / name, as_version=4)


def _code_cells(nb):
    return [c for c in nb.cells if c.cell_type == "code"]


# -- static checks (no kernel) ---------------------------------------------------------------


def stored_output_cells(nb) -> list[int]:
    """Indices of code cells that carry outputs or an execution count."""
    return [
        i for i, c in enumerate(nb.cells)
        if c.cell_type == "code" and (c.outputs or c.execution_count is not None)
    ]


def import_violations(nb) -> list[str]:
    """Imports outside ALLOWED_IMPORTS, private brdffit modules, and private ``bf._x`` names."""
    problems = []
    for i, cell in enumerate(_code_cells(nb)):
        for node in ast.walk(ast.parse(cell.source)):
            if isinstance(node, ast.Import):
                roots = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                roots = [node.module or ""]
                if node.level or (node.module or "").startswith("brdffit."):
                    problems.append(f"code cell {i}: imports the private module {node.module}")
            elif isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name):
                dunder = node.attr.startswith("__") and node.attr.endswith("__")
                if node.value.id == "bf" and node.attr.startswith("_") and not dunder:
                    problems.append(f"code cell {i}: uses the private name bf.{node.attr}")
                continue
            else:
                continue
            problems += [
                f"code cell {i}: imports {root}"
                for root in roots
                if root.split(".")[0] not in ALLOWED_IMPORTS
            ]
    return problems


def test_static_checks_catch_violations():
    """The two checkers below are not vacuous: they flag a notebook that breaks the rules."""
    bad = nbformat.v4.new_notebook()
    bad.cells = [
        nbformat.v4.new_code_cell("import brdffit as bf\nfrom brdffit._fit import fit\n"
                                  "import scipy"),
        nbformat.v4.new_code_cell("bf._render.tone_map\nprint(bf.__version__)"),
    ]
    bad.cells[1].outputs = [nbformat.v4.new_output("stream", text="0.1.0\n")]
    bad.cells[1].execution_count = 1
    assert stored_output_cells(bad) == [1]
    problems = import_violations(bad)
    assert len(problems) == 3, problems
    assert any("brdffit._fit" in p for p in problems)
    assert any("scipy" in p for p in problems)
    assert any("bf._render" in p for p in problems)


@pytest.mark.parametrize("name", NOTEBOOKS)
def test_notebook_is_valid_and_stored_without_outputs(name):
    nb = _read(name)
    nbformat.validate(nb)
    assert nb.metadata["kernelspec"]["name"] == "python3"
    stored = stored_output_cells(nb)
    assert not stored, f"{name}: cells {stored} have stored outputs (clear them before committing)"
    assert any(c.cell_type == "markdown" for c in nb.cells)


@pytest.mark.parametrize("name", NOTEBOOKS)
def test_notebook_imports_only_the_public_api(name):
    """Imports are limited to brdffit (its top-level names), numpy, matplotlib and colour."""
    problems = import_violations(_read(name))
    assert not problems, f"{name}: " + "; ".join(problems)


# -- execution ---------------------------------------------------------------------------------


async def _execute(nb, ksm, env):
    km = AsyncKernelManager(kernel_name=KERNEL_NAME, kernel_spec_manager=ksm)
    client = NotebookClient(
        nb,
        km=km,
        timeout=CELL_TIMEOUT_S,
        allow_errors=False,
        resources={"metadata": {"path": str(NOTEBOOK_DIR)}},
    )
    start = time.perf_counter()
    try:
        await client.async_execute(env=env)
    except Exception as exc:  # the first failing cell's traceback, kept for the assertion
        return nb, time.perf_counter() - start, exc
    return nb, time.perf_counter() - start, None


def _runnable(name) -> bool:
    """Notebooks 03, 04 and 06 need the real measured files beside the repository."""
    return REAL_DATA.exists() or not name.startswith(("03_", "04_", "06_"))


def _kernel_specs(folder) -> KernelSpecManager:
    """A kernel spec named KERNEL_NAME, written under ``folder``, that runs this interpreter."""
    spec_dir = folder / KERNEL_NAME
    spec_dir.mkdir(parents=True)
    spec = {
        "argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
        "display_name": "brdffit venv (tests)",
        "language": "python",
    }
    (spec_dir / "kernel.json").write_text(json.dumps(spec))
    return KernelSpecManager(kernel_dirs=[str(folder)])


@pytest.fixture(scope="module")
def executed(tmp_path_factory, request):
    """Run every selected notebook once (concurrently) and return name → (notebook, seconds,
    error); the notebooks of SLOW_NOTEBOOKS only when their test is selected (-m slow)."""
    ksm = _kernel_specs(tmp_path_factory.mktemp("kernels"))
    env = {**os.environ, "MPLBACKEND": "Agg"}
    wanted = {item.callspec.params["name"] for item in request.session.items
              if getattr(item, "originalname", "") == "test_notebook_executes"}
    notebooks = {name: _read(name) for name in NOTEBOOKS if _runnable(name) and name in wanted}
    for nb in notebooks.values():
        nb.cells.append(nbformat.v4.new_code_cell(PROBE))

    async def run_all():
        return await asyncio.gather(*(_execute(nb, ksm, env) for nb in notebooks.values()))

    results = asyncio.run(run_all())
    return dict(zip(notebooks, results, strict=True))


def _probe(nb):
    for out in nb.cells[-1].get("outputs", []):
        if out.get("output_type") == "stream" and out["text"].startswith("PROBE"):
            return json.loads(out["text"][len("PROBE"):])
    raise AssertionError("the probe cell printed nothing")


@pytest.mark.parametrize("name", [
    pytest.param(n, marks=pytest.mark.slow) if n in SLOW_NOTEBOOKS else n for n in NOTEBOOKS])
def test_notebook_executes(name, executed):
    if not _runnable(name):
        pytest.skip(f"real data folder not found: {REAL_DATA}")
    nb, seconds, error = executed[name]
    assert error is None, f"{name} failed:\n{error}"
    probe = _probe(nb)
    assert os.path.realpath(probe["exe"]) == os.path.realpath(sys.executable)
    assert os.path.realpath(probe["cwd"]) == os.path.realpath(NOTEBOOK_DIR)
    assert probe["mpl_env"] == "Agg" and probe["backend"].lower() == "agg"
    errors = [
        out["text"]
        for cell in nb.cells
        for out in cell.get("outputs", [])
        if out.get("output_type") == "stream" and out.get("name") == "stderr"
        and ("Traceback" in out["text"] or "Error" in out["text"])
    ]
    assert not errors, f"{name} wrote errors to stderr:\n{errors[0]}"
    assert seconds < NOTEBOOK_HARD_LIMIT_S, (
        f"{name} took {seconds:.0f} s (budget {NOTEBOOK_BUDGET_S:.0f} s, run concurrently)"
    )
    budget = NOTEBOOK_BUDGETS_S.get(name, NOTEBOOK_BUDGET_S)
    if seconds >= budget:
        warnings.warn(f"{name} took {seconds:.0f} s run concurrently with the others (budget "
                      f"{budget:.0f} s alone: python benchmarks/notebook_time.py)",
                      stacklevel=1)


def test_notebook_03_offline_stops_with_the_fetch_command(tmp_path):
    """No mirror, an empty download cache and a refused download address: notebook 03 stops
    in its first code cell with the data registry's instruction, not a traceback. (IPython
    shows a SystemExit as its message alone; nbclient reports it as the cell's error.)"""
    mirror, cache = tmp_path / "mirror", tmp_path / "cache"
    mirror.mkdir()
    cache.mkdir()
    env = {
        **os.environ,
        "MPLBACKEND": "Agg",
        "BRDFFIT_DATA_DIR": str(mirror),
        "BRDFFIT_DATA_CACHE": str(cache),
        "BRDFFIT_DATA_URL": "http://127.0.0.1:9",  # the discard port: connection refused
    }
    nb = _read("03_real_measurements.ipynb")
    nb, _, error = asyncio.run(_execute(nb, _kernel_specs(tmp_path / "kernels"), env))
    assert isinstance(error, CellExecutionError), f"expected the notebook to stop: {error!r}"
    assert error.ename == "SystemExit", f"stopped by {error.ename}: {error.evalue}"
    assert "brdffit data fetch" in error.evalue
    first, *later = _code_cells(nb)
    outputs = json.dumps(first.outputs, ensure_ascii=False)
    assert "brdffit data fetch" in outputs
    assert "Traceback" not in outputs, f"the first cell printed a traceback:\n{outputs}"
    assert all(c.execution_count is None and not c.outputs for c in later), (
        "cells after the first one ran"
    )
