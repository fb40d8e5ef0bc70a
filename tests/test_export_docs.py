"""docs/export.md is generated from the exporters' docstrings and must be current."""

import subprocess
import sys

from tests.helpers import REPO


def test_export_doc_is_current():
    res = subprocess.run([sys.executable, "docs/make_export_doc.py", "--check"], cwd=REPO,
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stderr + "\n(run: python docs/make_export_doc.py)"


def test_export_doc_has_every_target_table():
    text = (REPO / "docs" / "export.md").read_text(encoding="utf-8")
    for title in ("## Mitsuba 3", "## pbrt-v4"):
        assert title in text
    assert text.count("|---|") >= 2
