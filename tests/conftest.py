"""Shared fixtures and the suite's order. Importing brdffit turns on float64 (jax_enable_x64).

``make test`` runs the suite on every core, up to 4 (pytest-xdist, ``--dist loadfile``: each
test file stays on one worker, so its module fixtures run once). Files are handed out in
collection order, so the files that take longest go first (longest-processing-time-first
scheduling): one of them started last would leave the other workers idle at the end.
"""

import os
import subprocess
import sys

import pytest

LOOP_EMITTERS_FLAG = "--xla_cpu_use_fusion_emitters=false"


def _loop_emitters_for_eager_ops() -> None:
    """XLA_FLAGS with brdffit's CPU compiler option (``brdffit._xla``) for this run.

    brdffit's own programs get the option from ``brdffit._xla`` anyway; this gives it to the
    tests' eager reference computations too (every jnp call compiles on its own), which
    compile faster with it (test_models + test_fresnel: 48 → 35 s on the EPYC VM).
    Set once, in the first process (xdist workers and test subprocesses inherit it), and
    only after a subprocess showed this jaxlib accepts the flag: XLA aborts on unknown ones.
    ``BRDFFIT_XLA_DEFAULTS=1`` or a user's own setting of the flag leaves XLA_FLAGS alone.
    """
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_cpu_use_fusion_emitters" in flags or os.environ.get("BRDFFIT_XLA_DEFAULTS",
                                                                 "0") not in ("", "0"):
        return
    trial = dict(os.environ, XLA_FLAGS=f"{flags} {LOOP_EMITTERS_FLAG}".strip())
    probe = subprocess.run([sys.executable, "-c", "import jax; jax.jit(lambda x: x + 1)(1.0)"],
                           env=trial, capture_output=True, timeout=300)
    if probe.returncode == 0:
        os.environ["XLA_FLAGS"] = trial["XLA_FLAGS"]


_loop_emitters_for_eager_ops()

# The real measured files: through the data registry's mirror folder, the shared folder beside
# the repository when it is there (CI has it); a user's own BRDFFIT_DATA_DIR is kept.
_SHARED_REAL = os.path.join(os.path.dirname(__file__), "..", "..", "shared", "data", "real")
if "BRDFFIT_DATA_DIR" not in os.environ and os.path.isdir(_SHARED_REAL):
    os.environ["BRDFFIT_DATA_DIR"] = os.path.abspath(_SHARED_REAL)

import brdffit  # noqa: E402, F401  (x64 on before any test builds an array)

# The slowest files, slowest first (`pytest --durations=0`, 2-core EPYC VM, 2026-12-17):
# notebooks 128–188 s, solver 100–116 s, CLI 79–99 s, bench smoke 59–75 s, golden 59–76 s.
LONGEST_FIRST = (
    "test_notebooks.py",
    "test_fit_solver.py",
    "test_cli.py",
    "test_bench_smoke.py",
    "test_fit_golden.py",
    "test_docs_site.py",
    "test_distributed.py",
    "test_texels.py",
    "test_fit_structured.py",
    "test_fit_recovery.py",
    "test_fit_pool.py",
    "test_fit_noisy.py",
)


def pytest_collection_modifyitems(session, config, items):
    """Move the slowest files to the front, keeping the order of tests within each file."""
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable sort


@pytest.fixture(autouse=True)
def _no_persistent_jax_cache_in_process(monkeypatch):
    """Commands run in-process (typer's CliRunner) would turn on JAX's persistent
    compilation cache for the rest of the worker process, and every later test in it would
    then store its programs (an optimistix solver program cannot be serialised: a test of
    another file failed when it shared the worker). In-process commands skip it; the
    function itself, and commands in subprocesses, are unaffected."""
    for name, mod in list(sys.modules.items()):
        if (name.startswith("brdffit._cli.") and name != "brdffit._cli.common"
                and hasattr(mod, "enable_compilation_cache")):
            monkeypatch.setattr(mod, "enable_compilation_cache", lambda: None)
