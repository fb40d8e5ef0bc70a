"""The I/O benchmark (benchmarks/io_speed.py, ``make bench-io``) on 10³ rows, so that it
cannot rot: every format is written (or made) and read back, and the report has every
row. Timings are not checked."""

import importlib.util

from tests.helpers import REPO

BENCH = REPO / "benchmarks" / "io_speed.py"


def test_io_benchmark_smoke(tmp_path):
    spec = importlib.util.spec_from_file_location("io_speed", BENCH)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    out = tmp_path / "report.md"
    assert bench.main(["--smoke", "--repeats", "1", "--output", str(out)]) == 0
    text = out.read_text()
    for fmt in ("numpy savetxt/loadtxt", *bench.WRITABLE, *bench.READ_ONLY):
        assert f"| {fmt} | 1,000 | 1 |" in text, fmt
    assert "| csv | 1,000 | 3 |" in text and "| zemax | 1,000 | 3 |" not in text
