"""Shared fixtures and the suite's order. Importing brdffit turns on float64 (jax_enable_x64).

``make test`` runs the suite on every core, up to 4 (pytest-xdist, ``--dist loadfile``: each
test file stays on one worker, so its module fixtures run once). Files are handed out in
collection order, so the files that take longest go first (longest-processing-time-first
scheduling): one of them started last would leave the other workers idle at the end.
"""

import brdffit  # noqa: F401  (x64 on before any test builds an array)

# The slowest files, slowest first (`pytest --durations=0`, 2-core EPYC VM, 2026-12-17):
# notebooks 128–188 s, solver 100–116 s, CLI 79–99 s, bench smoke 59–75 s, golden 59–76 s.
LONGEST_FIRST = (
    "test_notebooks.py",
    "test_fit_solver.py",
    "test_cli.py",
    "test_bench_smoke.py",
    "test_fit_golden.py",
    "test_fit_recovery.py",
    "test_fit_pool.py",
    "test_fit_noisy.py",
)


def pytest_collection_modifyitems(session, config, items):
    """Move the slowest files to the front, keeping the order of tests within each file."""
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable sort
