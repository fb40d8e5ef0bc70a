"""Model comparison: compare() picks the generating family (by AIC with σ and chi2, else by
cross-validation)."""

import json

import numpy as np
import pytest

import brdffit
from tests.helpers import FIT_PAD_MONO, FIT_TRUTHS

N = 800
PLAN = brdffit.random_pairs(N, seed=11, theta_max_deg=80.0)
NOISY = brdffit.Gonioreflectometer().only("shot-noise", "read-noise")
CANDIDATES = ["lambert", "phong", "blinn-phong", "cook-torrance"]
N_SEEDS = 10
MIN_CORRECT = 9


def compare(meas):
    # The relative loss and one padded shape: the fits reuse the recovery tests' programs.
    return brdffit.compare(meas, CANDIDATES, loss="relative", pad_to=FIT_PAD_MONO)


@pytest.mark.parametrize("family", ["cook-torrance", "phong", "blinn-phong"])
def test_compare_picks_the_generating_family(family):
    truth = brdffit.make_model(family, **FIT_TRUTHS[family])
    picked = []
    for seed in range(N_SEEDS):
        cmp = compare(brdffit.simulate(truth, PLAN, NOISY, seed=100 + seed))
        picked.append(cmp.best.model_name)
    assert picked.count(family) >= MIN_CORRECT, picked


def test_comparison_result_table_and_ranking():
    truth = brdffit.make_model("cook-torrance", **FIT_TRUTHS["cook-torrance"])
    cmp = compare(brdffit.simulate(truth, PLAN, NOISY, seed=1))
    assert [r.model_name for r in cmp.results][0] == cmp.best.model_name
    aics = [r.aic for r in cmp.results if r.converged]
    assert aics == sorted(aics)
    table = cmp.table()
    lines = table.splitlines()
    assert lines[0].startswith("| rank | model |") and "AIC" in lines[0] and "BIC" in lines[0]
    assert len(lines) == 2 + len(CANDIDATES)
    assert f"| 1 | {cmp.best.model_name} |" in lines[2] and "| 0.00 |" in lines[2]
    d = cmp.to_dict()
    json.dumps(d, allow_nan=False)
    assert d["best"] == cmp.best.model_name and len(d["results"]) == len(CANDIDATES)
    assert [row["rank"] for row in d["table"]] == list(range(1, len(CANDIDATES) + 1))
    # BIC penalises parameters more than AIC (n > e²): ΔBIC − ΔAIC grows with n_params.
    row = {r["model"]: r for r in d["table"]}
    lam, ct = row["lambert"], row["cook-torrance"]
    assert (ct["bic"] - ct["aic"]) - (lam["bic"] - lam["aic"]) == pytest.approx(
        (ct["n_params"] - lam["n_params"]) * (np.log(N) - 2.0))
    with pytest.raises(ValueError, match="at least one model"):
        brdffit.compare(brdffit.simulate(truth, PLAN, NOISY, seed=1), [])
