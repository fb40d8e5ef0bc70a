"""Honest model selection: cross-validation by incidence angle, compare(criterion=...), and
``brdffit fit FILE --model auto``.

Every fit here runs on one data shape (the small hemispherical session below, 245 direction
pairs) with the log loss (σ dropped), so that the few models used compile once each. The
pick rate over many seeds is benchmarks/model_selection.py's.
"""

import json
import types

import numpy as np
import pytest
from typer.testing import CliRunner

import brdffit
from brdffit._cli import app
from brdffit._fit import selection
from brdffit._fit.selection import (
    CV_TIE_SE,
    INCIDENCE_SPAN_DEG,
    N_BLOCKS,
    cross_validate,
    default_criterion,
    make_folds,
    rank,
)

PLAN = brdffit.hemispherical(theta_step_deg=20.0, phi_step_deg=30.0)  # θi 0, 20, …, 80°
THETA_I = (0.0, 20.0, 40.0, 60.0, 80.0)
TRUTH = brdffit.make_model("ggx", kd=0.3, ks=0.6, alpha=0.15, eta=1.6)
BIG = "oren-nayar+ggx:own-fresnel+ggx:own-fresnel"  # 8 parameters; ggx has 4
SEEDS = (0, 1, 2)
HAND_RTOL = 1e-6  # the fit's optimum (rtol 1e-8 on the parameter) against the closed form
NESTED_RTOL = 1e-9  # a model nesting another fits its training data at least as well


def session(seed: int, sigma: bool = False) -> brdffit.Measurement:
    """A simulated session of the ggx truth, noise as the presets (the default
    gonioreflectometer), σ dropped unless ``sigma``."""
    m = brdffit.simulate(TRUTH, PLAN, brdffit.Gonioreflectometer(), seed=seed)
    return m if sigma else m._replace(sigma=None)


@pytest.fixture(scope="module")
def sessions():
    return {s: session(s) for s in SEEDS}


def theta_i_deg(m):
    return np.degrees(np.arccos(np.clip(m.wi[:, 2], -1, 1)))


def fitted_rows(m, loss="log"):
    """Rows with a value the loss fits (valid and, for log, positive)."""
    ok = m.mask & (m.values > 0) if loss == "log" else m.mask
    return ok.any(axis=1)


# --- folds -----------------------------------------------------------------------------------
def test_folds_leave_one_incidence_angle_out(sessions):
    m = sessions[0]
    folds = make_folds(m)
    assert folds.kind == "incidence" and len(folds) == len(THETA_I)
    t = theta_i_deg(m)
    held = np.stack([f.held_out for f in folds])
    # a partition of the fitted samples: each exactly once, the others (masked) in none
    np.testing.assert_array_equal(held.sum(axis=0), fitted_rows(m).astype(int))
    for fold, nominal in zip(folds, THETA_I, strict=True):
        ti = t[fold.held_out]
        assert np.ptp(ti) <= INCIDENCE_SPAN_DEG and abs(np.median(ti) - nominal) < 0.5
        assert fold.label == f"θi = {nominal:.3g}°"
        assert fold.theta_i_deg == (ti.min(), ti.max())
        # every sample of that incidence angle is held out together (jitter included)
        assert np.all(fold.held_out[fitted_rows(m) & (np.abs(t - nominal) < 5)])
    d = folds.to_dict()
    json.dumps(d)
    assert [f["n_samples"] for f in d["folds"]] == [f.n_samples for f in folds]


def test_folds_are_blocks_when_theta_i_is_continuous():
    plan = brdffit.random_pairs(203, seed=4, theta_max_deg=80.0)
    m = brdffit.simulate(TRUTH, plan, brdffit.Gonioreflectometer().noise_free(), seed=0)
    m = m._replace(mask=m.mask & (np.arange(m.n_samples) % 10 != 3)[:, None])  # some masked
    folds = make_folds(m)
    assert folds.kind == "blocks" and len(folds) == N_BLOCKS
    fitted = fitted_rows(m)
    held = np.stack([f.held_out for f in folds])
    np.testing.assert_array_equal(held.sum(axis=0), fitted.astype(int))
    sizes = [f.n_samples for f in folds]
    assert max(sizes) - min(sizes) <= 1 and sum(sizes) == fitted.sum()
    t = theta_i_deg(m)
    for a, b in zip(folds.folds, folds.folds[1:], strict=False):  # contiguous bands of θi
        assert t[a.held_out].max() <= t[b.held_out].min()
    assert make_folds(m, folds=3).kind == "blocks" and len(make_folds(m, folds=3)) == 3
    with pytest.raises(ValueError, match="distinct incidence angles"):
        make_folds(m, folds="incidence")
    # fewer than three incidence angles: blocks too (within one θi: bands of θo)
    two = brdffit.simulate(TRUTH, brdffit.in_plane(theta_i_deg=(20.0, 50.0)),
                           brdffit.Gonioreflectometer().noise_free(), seed=0)
    assert make_folds(two).kind == "blocks"


def test_given_folds_and_bad_folds(sessions):
    m = sessions[0]
    n = m.n_samples
    given = make_folds(m, folds=[np.arange(0, n, 2), np.arange(n) % 2 == 1])
    assert given.kind == "given" and [f.n_samples for f in given] == [(n + 1) // 2, n // 2]
    with pytest.raises(ValueError, match="at least 2 folds"):
        make_folds(m, folds=[np.arange(n)])
    with pytest.raises(ValueError, match="bool mask needs shape"):
        make_folds(m, folds=[np.ones(3, bool), np.ones(3, bool)])
    with pytest.raises(ValueError, match="folds must be"):
        make_folds(m, folds="leave-one-out")
    tiny = m.subset(np.flatnonzero(fitted_rows(m))[:3])
    with pytest.raises(ValueError, match="at least 5 samples"):
        make_folds(tiny, folds="blocks")


# --- the held-out cost -------------------------------------------------------------------------
def test_held_out_cost_by_hand(sessions):
    """Lambert under the log loss has a closed-form fit, ln kd = mean ln(π y) over the
    training values; the held-out cost is ½ Σ (ln(kd/π) − ln y)² over the held-out ones."""
    m = sessions[1]
    cv = cross_validate(brdffit.fit, m, "lambert", loss="log")
    folds = make_folds(m, "log")
    ok = (m.mask & (m.values > 0))[:, 0]
    y = m.values[:, 0]
    total = 0.0
    for fold, score in zip(folds, cv.folds, strict=True):
        train, held = ok & ~fold.held_out, ok & fold.held_out
        kd = np.exp(np.mean(np.log(np.pi * y[train])))
        cost = 0.5 * np.sum((np.log(kd / np.pi) - np.log(y[held])) ** 2)
        assert score.cost == pytest.approx(cost, rel=HAND_RTOL)
        assert (score.n_train, score.n_held_out) == (train.sum(), held.sum())
        assert score.converged and score.error is None and score.label == fold.label
        total += cost
    assert cv.cost == pytest.approx(total, rel=HAND_RTOL) and cv.complete
    assert cv.model_name == "lambert" and cv.loss == "log" and cv.n_failed == 0
    assert np.nansum(cv.pointwise) == pytest.approx(cv.cost)
    assert np.isnan(cv.pointwise[~ok]).all() and np.isfinite(cv.pointwise[ok]).all()
    json.dumps(cv.to_dict())


@pytest.mark.parametrize("loss", ["log", "log-floor", "relative", "chi2"])
def test_held_out_residuals_are_the_fits_own(loss, sessions):
    """Predicting the values a fit was fitted to gives that fit's own residuals, for every
    kind of loss (σ-normalised, floored: the floor ε travels in the σ slot)."""
    from brdffit._fit.preparation import sample_weights
    from brdffit._fit.selection import fitted_values, held_out_residuals
    from brdffit._losses import get_loss

    m = session(0, sigma=True) if loss == "chi2" else sessions[0]
    res = brdffit.fit(m, "lambert", loss=loss)
    lo = get_loss(loss, m.sigma is not None)
    values = fitted_values(m, lo)
    w = sample_weights(None, m.metadata, lo, m.n_samples, m.n_samples, m.values.shape, values)
    r = held_out_residuals(res, m, lo, values, w)
    np.testing.assert_allclose(r[values], res.residuals[values], rtol=1e-9, atol=1e-12)
    assert 0.5 * np.sum(r**2) == pytest.approx(res.cost, rel=1e-9)


def test_a_fold_that_cannot_be_fitted_is_reported(sessions):
    """Training sets of two values: lambert (1 parameter) fits them, oren-nayar (2) cannot:
    its failed folds are reported, its total is None, and it ranks after lambert."""
    m = sessions[0]
    rows = np.flatnonzero(fitted_rows(m))
    folds = [rows[2:], rows[:2]]  # fold 1 leaves 2 values to train on
    cmp = brdffit.compare(m, ["oren-nayar", "lambert"], criterion="cv", folds=folds)
    assert [r.model_name for r in cmp.results] == ["lambert", "oren-nayar"]
    lam, on = cmp.held_out
    assert lam.complete and lam.folds[0].n_train == 2
    assert on.cost is None and on.n_failed == 1 and on.folds[1].cost is not None
    assert "too few values to fit" in on.folds[0].error and on.folds[0].cost is None
    row = cmp.rows()[1]
    assert row["held_out_cost"] is None and row["delta_held_out"] is None
    assert row["held_out_note"] == "1 of 2 folds failed"
    assert "| — (1 of 2 folds failed) | — |" in cmp.table()
    json.dumps(cmp.to_dict(), allow_nan=False)


# --- ranking -----------------------------------------------------------------------------------
def fake(name, n_params, cv, pointwise=None, converged=True):
    r = types.SimpleNamespace(model_name=name, n_params=n_params, converged=converged,
                              bic=np.inf if cv is None else cv)
    h = None if cv is None else types.SimpleNamespace(
        cost=cv, pointwise=np.asarray(pointwise, float))
    return r, h


def test_rank_one_standard_error_rule_and_order():
    # held-out costs pointwise: 'big' predicts better than 'small' by less than one SE
    small = fake("small", 2, 3.0, [1.0, 1.0, 1.0])
    big = fake("big", 5, 2.9, [0.5, 1.3, 1.1])
    far = fake("far", 1, 6.0, [2.0, 2.0, 2.0])
    broken = fake("broken", 1, None)
    lost = fake("lost", 1, 0.1, [0.0, 0.05, 0.05], converged=False)
    pairs = [far, broken, big, lost, small]
    res, held = rank([p[0] for p in pairs], [p[1] for p in pairs], "cv")
    assert [r.model_name for r in res] == ["small", "big", "far", "broken", "lost"]
    assert held[0].cost == 3.0
    # beyond one SE the better prediction wins
    clear = fake("big", 5, 1.5, [0.5, 0.5, 0.5])
    res, _ = rank([small[0], clear[0]], [small[1], clear[1]], "cv")
    assert res[0].model_name == "big" and CV_TIE_SE == 1.0
    # AIC and BIC: plain order, converged first
    res, held = rank([p[0] for p in pairs], None, "bic")
    assert [r.model_name for r in res][-1] == "lost" and held == [None] * len(pairs)


# --- compare -------------------------------------------------------------------------------------
def test_default_criterion():
    with_sigma = session(0, sigma=True)
    assert default_criterion(with_sigma) == "aic"
    assert default_criterion(with_sigma, "log") == "cv"
    assert default_criterion(with_sigma._replace(sigma=None)) == "cv"
    with pytest.raises(ValueError, match="unknown criterion"):
        brdffit.compare(with_sigma, ["lambert"], criterion="waic")
    with pytest.raises(ValueError, match="folds are for criterion='cv'"):
        brdffit.compare(with_sigma, ["lambert"], criterion="aic", folds="blocks")


def test_compare_aic_and_bic_without_held_out(sessions):
    m = sessions[0]
    for criterion, key in (("aic", "aic"), ("bic", "bic")):
        cmp = brdffit.compare(m, ["lambert", "ggx"], criterion=criterion)
        assert cmp.criterion == criterion and cmp.held_out is None and cmp.folds is None
        values = [getattr(r, key) for r in cmp.results]
        assert values == sorted(values) and cmp.best.model_name == "ggx"
        assert all(row["held_out_cost"] is None for row in cmp.rows())
        assert "held-out" not in cmp.table()
        d = cmp.to_dict()
        assert d["criterion"] == criterion and d["folds"] is None and "held_out" not in d


@pytest.mark.slow  # ~16 s: kept out of the default suite's 10 minutes
def test_overfitting_shows_and_loses(sessions):
    """The 8-parameter model nests ggx: it fits the training directions at least as well
    (better on most seeds), predicts the held-out incidence angles worse, and loses."""
    strictly_better_fit = 0
    for seed in SEEDS:
        cmp = brdffit.compare(sessions[seed], ["ggx", BIG])  # no σ: cv by default
        assert cmp.criterion == "cv" and cmp.folds.kind == "incidence"
        assert cmp.best.model_name == "ggx"
        row = {r["model"]: r for r in cmp.rows()}
        small, big = row["ggx"], row[BIG]
        assert big["n_params"] == 8 and small["n_params"] == 4
        assert big["cost"] <= small["cost"] * (1 + NESTED_RTOL)
        strictly_better_fit += big["cost"] < small["cost"]
        assert big["held_out_cost"] > small["held_out_cost"], seed
        assert big["delta_held_out"] > 0 and small["delta_held_out"] == 0
        # it loses on the held-out cost alone (not only by not converging)
        held = {h.model_name: h for h in cmp.held_out}
        converged = [types.SimpleNamespace(model_name=r.model_name, n_params=r.n_params,
                                           converged=True) for r in cmp.results]
        order, _ = rank(converged, [held[r.model_name] for r in converged], "cv")
        assert order[0].model_name == "ggx"
        lines = cmp.table().splitlines()
        assert "held-out cost" in lines[0] and lines[2].startswith("| 1 | ggx |")
        d = cmp.to_dict()
        json.dumps(d, allow_nan=False)
        assert d["folds"]["kind"] == "incidence" and len(d["held_out"]) == 2
        assert [len(h["folds"]) for h in d["held_out"]] == [len(THETA_I)] * 2
    assert strictly_better_fit >= len(SEEDS) - 1


# --- command line --------------------------------------------------------------------------------
runner = CliRunner()


def run(*args):
    res = runner.invoke(app, [str(a) for a in args])
    assert "Traceback" not in res.output, res.output
    if res.exception is not None and not isinstance(res.exception, SystemExit):
        raise res.exception
    return res


def flat(text: str) -> str:
    """Printed text with the terminal's line wrapping undone."""
    return " ".join(text.split())


@pytest.fixture
def cli_file(tmp_path, monkeypatch, sessions):
    blocker = tmp_path / "not-a-folder"
    blocker.write_text("")
    monkeypatch.setenv("BRDFFIT_CACHE_DIR", str(blocker / "jax"))  # no persistent cache
    monkeypatch.setattr(selection, "AUTO_MODELS", ("lambert", "ggx"))  # two compiles
    path = tmp_path / "ggx.csv"
    brdffit.write_measurement(path, sessions[2])
    return path


def test_cli_fit_model_auto(cli_file, tmp_path):
    res = run("fit", cli_file, "--model", "auto")
    assert res.exit_code == 0, res.output
    out = flat(res.output)
    assert "model comparison" in out and "held-out cost" in out and "ranked by held-out" in out
    assert "leave one incidence angle out" in out
    assert out.index("chosen: ggx") < out.index("ggx fitted to")  # ranking, then the fit
    assert "status:" in out and "alpha" in out
    target = tmp_path / "auto.json"
    res = run("fit", cli_file, "--model", "auto", "--json", "-o", target)
    assert res.exit_code == 0, res.output
    d = json.loads(res.stdout)
    assert json.loads(target.read_text()) == d
    assert d["model"] == "ggx" and d["converged"] and "params" in d
    sel = d["model_selection"]
    assert sel["criterion"] == "cv" and sel["best"] == "ggx"
    assert sel["candidates"] == ["lambert", "ggx"] and "results" not in sel
    assert [r["model"] for r in sel["table"]] == ["ggx", "lambert"]
    assert sel["folds"]["kind"] == "incidence"
    assert [len(h["folds"]) for h in sel["held_out"]] == [len(THETA_I)] * 2


def test_cli_fit_model_auto_criterion_and_exit_codes(cli_file, monkeypatch):
    assert selection.AUTO_CRITERION == "cv"  # with or without σ (the benchmark's reason)
    res = run("fit", cli_file, "--model", "auto", "--criterion", "aic", "--json")
    assert res.exit_code == 0, res.output
    sel = json.loads(res.stdout)["model_selection"]
    assert sel["criterion"] == "aic" and sel["folds"] is None and "held_out" not in sel
    res = run("fit", cli_file, "--model", "auto", "--fix", "kd=0.3")
    assert res.exit_code == 2 and "--fix cannot be used with --model auto" in flat(res.output)
    res = run("fit", cli_file.parent, "--model", "auto")
    assert res.exit_code == 2 and "--model auto fits one file" in flat(res.output)
    res = run("fit", cli_file, "--model", "ggx", "--criterion", "cv")
    assert res.exit_code == 2 and "--criterion ranks the candidates" in flat(res.output)
    res = run("fit", cli_file, "--model", "auto", "--criterion", "waic")
    assert res.exit_code == 2 and "--criterion must be aic, bic or cv" in flat(res.output)
    monkeypatch.setattr(selection, "AUTO_MODELS", ("ggx",))
    res = run("fit", cli_file, "--model", "auto", "--max-steps", "1")
    assert res.exit_code == 1 and "did not converge" in res.output


def test_cli_compare_criterion(cli_file):
    res = run("compare", cli_file, "--models", "lambert,ggx", "--criterion", "cv", "--json")
    assert res.exit_code == 0, res.output
    d = json.loads(res.stdout)
    assert d["criterion"] == "cv" and d["best"] == "ggx" and len(d["held_out"]) == 2
    assert all(r["held_out_cost"] is not None for r in d["table"])
    res = run("compare", cli_file, "--models", "lambert,ggx", "--criterion", "bic")
    assert res.exit_code == 0 and "ranked by BIC" in flat(res.output)
    assert "held-out" not in res.output
    res = run("compare", cli_file, "--models", "lambert", "--criterion", "loo")
    assert res.exit_code == 2 and "--criterion must be aic, bic or cv" in flat(res.output)
