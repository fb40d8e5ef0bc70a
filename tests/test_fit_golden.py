"""Golden fits (issue 5, item 3): every file of data/synthetic/ × every golden model
(tests/helpers.GOLDEN_MODELS) matches the
frozen results in tests/golden/ (determined parameters to GOLDEN_PARAMS relative).

The goldens are regenerated only deliberately, by ``make golden``
(tests/regenerate_golden.py, which documents when and how).
"""

import pytest

import brdffit
from tests.helpers import GOLDEN_MODELS, SYNTHETIC
from tests.regenerate_golden import differences, fit_file, golden_path, synthetic_files

FILES = synthetic_files() if SYNTHETIC.exists() else []
# Three of the six files run with the slow tests (`make test-slow`), to keep the suite under
# its 10 minutes; the default three cover an in-plane and a grid session (one channel) and an
# EXR sphere (three channels).
SLOW_FILES = {"red-plastic-hemispherical.csv", "glossy-paint-rgb.csv",
              "retroreflector-in-plane.csv"}
FILE_PARAMS = [pytest.param(f, id=f.name, marks=[pytest.mark.slow] if f.name in SLOW_FILES
                            else []) for f in FILES]


def test_synthetic_files_and_goldens_exist():
    assert FILES, f"no measurement files in {SYNTHETIC}: run `make synthetic`, then `make golden`"
    missing = [golden_path(f, m).name for f in FILES for m in GOLDEN_MODELS
               if not golden_path(f, m).exists()]
    assert not missing, f"golden fits missing (run `make golden`): {missing}"


@pytest.mark.parametrize("data_file", FILE_PARAMS)
def test_golden_fits(data_file):
    bad = {}
    for model in GOLDEN_MODELS:
        path = golden_path(data_file, model)
        assert path.exists(), f"{path} is missing: run `make golden`"
        golden = brdffit.FitResult.from_json(path.read_text(encoding="utf-8"))
        res = fit_file(data_file, model)
        assert res.model_name == golden.model_name == model
        diff = differences(golden, res)
        if diff:
            bad[model] = diff
    assert not bad, f"{data_file.name}: fits differ from tests/golden/: {bad}"


def test_golden_comparison_detects_a_change():
    path = golden_path(FILES[0], "cook-torrance") if FILES else None
    assert path is not None and path.exists(), "run `make synthetic` and `make golden`"
    golden = brdffit.FitResult.from_json(path.read_text(encoding="utf-8"))
    assert differences(golden, golden) == []
    changed = brdffit.FitResult.from_json(path.read_text(encoding="utf-8"))
    changed.params["m"] = golden.params["m"] * (1 + 1e-5)
    changed.cost = golden.cost * (1 + 1e-5)
    diff = differences(golden, changed)
    assert any(d.startswith("cost") for d in diff) and any(d.startswith("m ") for d in diff)
