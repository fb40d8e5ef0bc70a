"""Standard errors when the model may not be the truth (brdffit/_fit/errors.py,
docs/physics.md P53–P57): each estimator against its definition, the default's choice,
reproducibility of the resampling refits, and the coverage of 95 % intervals on simulated
sessions — well-specified (all estimators agree with classic) and mismatched (single-lobe
Cook–Torrance fitted to two-lobe, retro-reflective and anisotropic truths).

A session: G random incidence directions (uniform in solid angle within THETA_MAX, random
azimuth), each with M random detector directions, measured with detector noise (shot and
read noise; σ reported). Under mismatch there is no true parameter; the target is what the
same model and loss reach on a different, much larger random set of incidence directions
from the same instrument (REF_G of them): the parameters a lab would get by measuring more
incidence angles. Parameters at a bound of their range in that reference fit have no
normal interval and are left out.
"""

import dataclasses
import json
import math

import jax
import numpy as np
import pytest
from typer.testing import CliRunner

import brdffit
from brdffit._cli import app
from brdffit._fit import prepare
from brdffit._fit.errors import incidence_groups, robust_covariance
from brdffit._report import _html
from tests.helpers import COVERAGE_95, FIT_PAD_MONO, Z_95

G, M = 16, 40  # incidence directions per session, detector directions per incidence
REF_G = 1000  # incidence directions of the reference fit (the mismatch's target)
REF_G_FAST = 100  # ... in the fast test: 4 000 samples, within the sessions' padding
THETA_MAX = 70.0  # degrees
DETECTOR = brdffit.Gonioreflectometer().only("shot-noise", "read-noise")
MODEL = "cook-torrance"
NAMES = ("kd", "ks", "m", "eta")
SEEDS_FAST = 10
SEEDS_SLOW = 100
SPEC = {"kd": 0.3, "ks": 0.5, "m": 0.25, "eta": 1.5}
# The simulator's truths outside the fitted family (docs/physics.md, "Microfacets").
MISMATCH = {
    "two-lobe": brdffit.TwoLobe(kd=0.3, ks1=0.3, m1=0.3, ks2=0.5, m2=0.08, eta=1.5),
    "retro-reflective": brdffit.SumBRDF((
        brdffit.make_model(MODEL, kd=0.2, ks=0.5, m=0.25, eta=1.5),
        brdffit.RetroReflective(kd=0.0, ks=0.3, n=40.0))),
    "anisotropic": brdffit.AnisotropicWard(kd=0.1, ks=0.8, alpha_x=0.08, alpha_y=0.3),
}
REL = 1e-6  # two computations of one covariance (round-off of P × P algebra)


def session_plan(seed: int, g: int = G, m: int = M):
    """The direction pairs of one session: g incidence directions × m detector directions."""
    rng = np.random.default_rng(seed)
    c0 = math.cos(math.radians(THETA_MAX))

    def directions(k):
        ct = rng.uniform(c0, 1.0, k)
        st = np.sqrt(1.0 - ct * ct)
        ph = rng.uniform(0.0, 2.0 * np.pi, k)
        return np.stack([st * np.cos(ph), st * np.sin(ph), ct], axis=1)

    return brdffit.pairs(np.repeat(directions(g), m, axis=0), directions(g * m))


def session(truth, seed: int, g: int = G) -> brdffit.Measurement:
    return brdffit.simulate(truth, session_plan(seed, g), DETECTOR, seed=seed)


def fit(meas, **kw) -> brdffit.FitResult:
    return brdffit.fit(meas, MODEL, pad_to=FIT_PAD_MONO, **kw)


@pytest.fixture(scope="module")
def specified():
    """One well-specified session and its classic fit."""
    meas = session(brdffit.make_model(MODEL, **SPEC), 3)
    return meas, fit(meas, errors="classic")


def reference(truth, g: int = REF_G) -> tuple[dict, list[str]]:
    """The target parameters (a fit to ``g`` incidence directions) and those not at a bound."""
    ref = brdffit.fit(session(truth, 10**6, g), MODEL, errors="classic",
                      pad_to=max(FIT_PAD_MONO, g * M))
    assert ref.converged, ref.message
    free = [k for k in NAMES if not any(f"{k} is at its" in w for w in ref.warnings)]
    return ref.params, free


def coverage(truth, seeds, estimators, ref_g: int = REF_G) -> dict[str, float]:
    """Fraction of (seed, parameter) pairs whose 95 % interval holds the reference value."""
    target, free = reference(truth, ref_g)
    inside = {e: [] for e in estimators}
    for s in seeds:
        meas = session(truth, s)
        for e in estimators:
            r = fit(meas, errors=None if e == "default" else e)
            inside[e] += [abs(r.params[k] - target[k]) <= Z_95 * r.stderr[k] for k in free]
    return {e: float(np.mean(v)) for e, v in inside.items()}


# --- definitions ---------------------------------------------------------------------------
def test_robust_estimators_follow_their_definitions(specified):
    meas, classic = specified
    prob = prepare(meas, MODEL, pad_to=FIT_PAD_MONO)
    x = np.array([classic.params[k] for k in NAMES])
    J = np.asarray(jax.jit(jax.jacfwd(prob.residuals_at_x))(x))  # plain autodiff (N, P)
    r = np.asarray(prob.residuals_at_x(x))
    n, p = meas.n_samples, len(NAMES)
    A_inv = np.linalg.inv(J.T @ J)
    np.testing.assert_allclose(classic.covariance, A_inv, rtol=1e-6)  # chi2: s² = 1
    s = J * r[:, None]
    hc1 = n / (n - p) * A_inv @ (s.T @ s) @ A_inv
    sandwich = fit(meas, errors="sandwich")
    assert sandwich.errors == "sandwich" and sandwich.errors_detail["correction"][:3] == "HC1"
    np.testing.assert_allclose(sandwich.covariance, hc1, rtol=REL)
    np.testing.assert_allclose(sandwich.stderr["m"], math.sqrt(hc1[2, 2]), rtol=REL)
    labels = incidence_groups(meas.wi)
    assert labels.max() + 1 == G
    S = np.stack([s[: n][labels == g].sum(axis=0) for g in range(G)])
    Jn = J[:n]
    cr3 = np.zeros((p, p))
    for g in range(G):
        Jg = Jn[labels == g]
        d = np.linalg.solve(J.T @ J - Jg.T @ Jg, S[g])
        cr3 += np.outer(d, d)
    cr3 *= (G - 1) / G
    cluster = fit(meas, errors="cluster")
    assert cluster.errors_detail["clusters"] == G
    assert cluster.errors_detail["grouping"] == "incidence direction"
    np.testing.assert_allclose(cluster.covariance, cr3, rtol=REL)
    cr1 = G / (G - 1) * (n - 1) / (n - p) * A_inv @ (S.T @ S) @ A_inv
    padded = np.concatenate([labels, np.full(FIT_PAD_MONO - n, -1)])
    np.testing.assert_allclose(robust_covariance(prob, x, "cluster", padded, G, "CR1")[0], cr1,
                               rtol=REL)
    np.testing.assert_allclose(np.diag(cluster.correlation), 1.0)


def test_jackknife_is_the_spread_of_leave_one_incidence_out_fits(specified):
    meas, classic = specified
    jack = fit(meas, errors="jackknife")
    assert jack.errors == "jackknife" and jack.errors_detail["resamples"] == G
    assert jack.errors_detail["failed"] == 0
    labels = incidence_groups(meas.wi)
    theta = []
    for g in range(G):
        left = dataclasses.replace(meas, mask=meas.mask & (labels != g)[:, None])
        theta.append([fit(left, errors="classic").params[k] for k in NAMES])
    theta = np.array(theta)
    dev = theta - theta.mean(axis=0)
    np.testing.assert_allclose(jack.covariance, (G - 1) / G * dev.T @ dev, rtol=1e-3)
    # the parameters are the full fit's: only the errors change
    assert all(jack.params[k] == classic.params[k] for k in NAMES)


def test_resampled_errors_are_reproducible_per_seed(specified):
    meas, _ = specified
    a = fit(meas, errors="bootstrap", resamples=24, seed=5)
    b = fit(meas, errors="bootstrap", resamples=24, seed=5)
    c = fit(meas, errors="bootstrap", resamples=24, seed=6)
    assert a.errors_detail["seed"] == 5 and a.errors_detail["resamples"] == 24
    assert np.array_equal(a.covariance, b.covariance)  # bit for bit
    assert not np.array_equal(a.covariance, c.covariance)
    j1, j2 = fit(meas, errors="jackknife"), fit(meas, errors="jackknife")
    assert np.array_equal(j1.covariance, j2.covariance)


def test_estimators_agree_with_classic_on_a_well_specified_session(specified):
    # one session: each robust error within its sampling error of classic (G = 16 clusters:
    # a variance estimated from 16 terms scatters by ~√(2/16) ≈ 35 %, its root by ~18 %)
    meas, classic = specified
    for e, kw in (("sandwich", {}), ("cluster", {}), ("jackknife", {}),
                  ("bootstrap", {"resamples": 48})):
        r = fit(meas, errors=e, **kw)
        ratio = np.array([r.stderr[k] / classic.stderr[k] for k in NAMES])
        assert np.all((ratio > 0.5) & (ratio < 1.8)), (e, ratio)


# --- the default ---------------------------------------------------------------------------
def test_the_default_is_classic_only_when_sigma_chi2_and_residuals_vouch_for_it(specified):
    meas, _ = specified
    good = fit(meas)
    assert good.errors == "classic" and "σ given" in good.errors_detail["reason"]
    # a Lambertian surface with 2 % noise and no σ: nothing to warn about but the missing σ
    rng = np.random.default_rng(0)
    flat = 0.4 / np.pi * (1.0 + 0.02 * rng.standard_normal(meas.values.shape))
    no_sigma = dataclasses.replace(meas, values=flat, sigma=None)
    r = brdffit.fit(no_sigma, "lambert", loss="relative", pad_to=FIT_PAD_MONO)
    assert r.errors == "cluster" and "no σ" in r.errors_detail["reason"]
    understated = dataclasses.replace(meas, sigma=0.5 * meas.sigma)
    r = fit(understated)
    assert r.errors == "cluster" and "χ²" in r.errors_detail["reason"], r.errors_detail
    mismatched = session(MISMATCH["two-lobe"], 3)
    r = fit(mismatched)
    assert r.errors == "cluster", r.errors_detail
    # one incidence direction: no clusters to speak of, the sandwich instead
    one = no_sigma.subset(np.flatnonzero(incidence_groups(meas.wi) == 0))
    r = brdffit.fit(one, "lambert", loss="relative", pad_to=FIT_PAD_MONO)
    assert r.errors == "sandwich" and "only 1 cluster" in r.errors_detail["reason"]
    with pytest.raises(ValueError, match="needs at least 2 clusters"):
        brdffit.fit(one, "lambert", loss="relative", pad_to=FIT_PAD_MONO, errors="jackknife")


def test_given_groups_replace_the_incidence_directions(specified):
    meas, _ = specified
    halves = (incidence_groups(meas.wi) % 8).astype(str)  # 8 clusters of two incidences
    r = fit(meas, errors="cluster", groups=halves)
    assert r.errors_detail["clusters"] == 8 and r.errors_detail["grouping"] == "the given groups"


# --- results and the command line ----------------------------------------------------------
def test_the_estimator_travels_with_the_result(specified, tmp_path):
    meas, classic = specified
    r = fit(meas, errors="jackknife")
    back = brdffit.FitResult.from_json(r.to_json())
    assert back.errors == "jackknife" and back.errors_detail == r.errors_detail
    np.testing.assert_array_equal(back.covariance, r.covariance)
    assert "errors: leave-one-cluster-out jackknife (16 clusters" in r.summary()
    old = json.loads(classic.to_json())
    del old["errors"], old["errors_detail"]  # a result written before the estimators existed
    assert brdffit.FitResult.from_dict(old).errors == "classic"
    page = _html(meas, r, None, {}, tmp_path)  # the report's page (without its renders)
    assert "± stderr (1σ, jackknife)" in page and "leave-one-cluster-out jackknife" in page


def test_cli_fit_names_the_estimator(specified, tmp_path, monkeypatch):
    meas, _ = specified
    blocker = tmp_path / "not-a-folder"
    blocker.write_text("")
    monkeypatch.setenv("BRDFFIT_CACHE_DIR", str(blocker / "jax"))  # no persistent JAX cache
    path = tmp_path / "session.csv"
    brdffit.write_measurement(path, meas)
    runner = CliRunner()
    # lambert: a small program to compile
    res = runner.invoke(app, ["fit", str(path), "-m", "lambert", "--errors", "cluster", "--json"])
    assert res.exit_code == 0, res.output
    data = json.loads(res.output)
    assert data["errors"] == "cluster" and data["errors_detail"]["clusters"] == G
    res = runner.invoke(app, ["fit", str(path), "-m", "lambert", "--errors", "cluster"])
    assert "± stderr (cluster)" in res.output and "errors: cluster-robust" in res.output
    bad = runner.invoke(app, ["fit", str(path), "--errors", "wild"])
    assert bad.exit_code == 2 and "--errors must be one of" in bad.output
    bad = runner.invoke(app, ["fit", str(path), "--seed", "3"])
    assert bad.exit_code == 2 and "--errors bootstrap" in bad.output


def test_bad_error_options_get_a_clear_message(specified):
    meas, _ = specified
    for kw, text in (({"errors": "robust"}, "errors: unknown estimator 'robust'"),
                     ({"groups": np.zeros(3)}, r"groups must hold one cluster label per "
                                               r"sample, shape \(640,\)"),
                     ({"errors": "bootstrap", "resamples": 1}, "resamples must be a whole"),
                     ({"errors": "bootstrap", "seed": -1}, "seed must be a whole number")):
        with pytest.raises(ValueError, match=text):
            fit(meas, **kw)
    with pytest.raises(ValueError, match="fit_many reports classic errors only"):
        brdffit.fit_many([meas], MODEL, errors="cluster")


# --- coverage ------------------------------------------------------------------------------
def test_coverage_fast():
    """A small version of the slow tests below: the default's intervals hold the two-lobe
    reference far more often than classic's, and a well-specified truth's (REF_G_FAST
    incidence directions: the reference's own scatter, √(G/REF_G_FAST) ≈ 0.4 of a
    session's, lowers the nominal 95 % to ≈ 93 %)."""
    seeds = range(SEEDS_FAST)
    mis = coverage(MISMATCH["two-lobe"], seeds, ("default", "classic"), REF_G_FAST)
    assert mis["default"] >= 0.8 and mis["classic"] <= 0.5, mis
    spec = coverage(brdffit.make_model(MODEL, **SPEC), seeds, ("default", "cluster"), REF_G_FAST)
    assert spec["default"] >= 0.8 and spec["cluster"] >= 0.8, spec


@pytest.mark.slow
@pytest.mark.parametrize("name", list(MISMATCH))
def test_default_errors_cover_the_mismatched_model(name):
    cov = coverage(MISMATCH[name], range(SEEDS_SLOW), ("default", "classic"))
    lo, hi = COVERAGE_95
    assert lo <= cov["default"] <= hi, cov
    assert cov["classic"] < lo, cov  # classic's intervals are far too narrow


@pytest.mark.slow
def test_every_estimator_covers_a_well_specified_truth():
    cov = coverage(brdffit.make_model(MODEL, **SPEC), range(SEEDS_SLOW),
                   ("default", "classic", "sandwich", "cluster", "jackknife"))
    lo, hi = COVERAGE_95
    assert all(lo <= v <= hi for v in cov.values()), cov
