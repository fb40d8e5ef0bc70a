"""The command line's help texts name the library's current defaults and choices (looked up
when the help is shown), and ``brdffit --help`` answers without importing jax."""

import subprocess
import sys

import pytest
from typer.testing import CliRunner

import brdffit
from brdffit._cli import app
from brdffit._cli.helptext import LOOKUPS
from brdffit._fit import defaults
from tests.helpers import REPO

runner = CliRunner()
COMMANDS = ("fit", "compare", "simulate", "report", "check", "models", "convert", "demo")


def help_text(*command: str) -> str:
    """The help of ``command``, unwrapped (wide enough that no name is split at a hyphen)."""
    res = runner.invoke(app, [*command, "--help"], terminal_width=1000, max_content_width=1000)
    assert res.exit_code == 0, res.output
    return " ".join(res.output.split())


def test_fit_help_names_the_library_defaults_and_choices():
    from brdffit._io import FORMATS
    from brdffit._losses import LOSSES

    text = help_text("fit")
    assert f"(default {defaults.N_STARTS})" in text
    assert f"(default {defaults.MAX_STEPS})" in text
    assert f"up to {defaults.ONE_OFF_SINGLE_STAGE_N} samples" in text
    assert f"residual definition: {', '.join(LOSSES)} " in text
    assert f"model name: {', '.join(brdffit.MODELS)} " in text
    assert f"input format: {', '.join(FORMATS)} " in text


def test_fit_help_follows_the_library(monkeypatch):
    from brdffit._losses import LOSSES

    monkeypatch.setattr(defaults, "N_STARTS", defaults.N_STARTS + 3)
    monkeypatch.setattr(defaults, "MAX_STEPS", 1234)
    monkeypatch.setitem(LOSSES, "test-only-loss", LOSSES["relative"])
    text = help_text("fit")
    assert f"(default {defaults.N_STARTS})" in text and "(default 1234)" in text
    assert ", cauchy, test-only-loss " in text
    monkeypatch.undo()
    text = help_text("fit")
    assert f"(default {defaults.N_STARTS})" in text and "test-only-loss" not in text


def test_write_formats_are_the_writable_ones():
    from brdffit._io import FORMATS

    writable = [n for n, f in FORMATS.items() if f.write is not None]
    assert 0 < len(writable) < len(FORMATS)
    assert f"--to <str> output format: {', '.join(writable)} " in help_text("convert")


@pytest.mark.parametrize("command", COMMANDS)
def test_every_placeholder_is_filled(command):
    text = help_text(command)
    assert not [key for key in LOOKUPS if f"{{{key}}}" in text]


def test_top_level_help_does_not_import_jax():
    script = ("import sys; sys.argv = ['brdffit', '--help']\n"
              "from brdffit._cli import app\n"
              "try:\n    app()\nexcept SystemExit:\n    pass\n"
              "print('jax imported' if 'jax' in sys.modules else 'no jax')")
    res = subprocess.run([sys.executable, "-c", script], cwd=REPO, capture_output=True,
                         text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    assert "fit" in res.stdout and res.stdout.strip().endswith("no jax"), res.stdout
