"""Experimental design: designed plans respect the instrument, predict their errors, beat
chance, round-trip through plan files; the adaptive loop stops when it should.

One model and candidate-set size throughout (cook-torrance, 2 000 candidates, 4 prior draws)
so that the Fisher program compiles once; the many-seed statistics are in
benchmarks/design_eval.py."""

import numpy as np
import pytest
from typer.testing import CliRunner

import brdffit as bf
from brdffit._cli import app
from brdffit._design.acquire import combine_budgets
from brdffit._design.candidates import angle_deg, candidates, limits
from brdffit._design.fisher import fisher_rows
from brdffit._design.greedy import criterion_value, select
from brdffit._design.prior import make_prior
from brdffit._design.tour import move_times, path_time, tour
from tests.helpers import EXACT

N_CAND, DRAWS, K = 2000, 4, 12
FIT_PAD = 64  # every fit here and in acquire is padded to this: one compiled fit program
PRESET = "red-plastic"
# the design's predicted standard error vs the fit's own classic one, on one session
PREDICTED_VS_FIT = 0.25
# scatter of 8 seeds vs the prediction: the sample σ of 8 draws is within ±50 % at ~97 %
SCATTER_BAND = (0.5, 1.6)

runner = CliRunner()


@pytest.fixture(scope="module")
def quiet():
    """The default instrument without its session gain error (isolates the per-shot noise)."""
    return bf.Gonioreflectometer().without("calibration")


@pytest.fixture(scope="module")
def plan(quiet):
    return bf.design("cook-torrance", PRESET, quiet, n=K, n_candidates=N_CAND, draws=DRAWS)


def test_plan_respects_the_instrument(plan, quiet):
    theta_max, sep = limits(quiet)
    assert plan.n_pairs == K and np.all(plan.shots == 1)
    assert np.all(np.rad2deg(np.arccos(plan.wi[:, 2])) <= theta_max + 1e-9)
    assert np.all(np.rad2deg(np.arccos(plan.wo[:, 2])) <= theta_max + 1e-9)
    assert np.all(angle_deg(plan.wi, plan.wo) >= sep - 1e-9)  # off the retro blind spot
    travel = np.maximum(
        angle_deg(plan.wi[:, None], plan.wi[None]), angle_deg(plan.wo[:, None], plan.wo[None])
    )
    np.fill_diagonal(travel, np.inf)
    assert travel.min() >= 1.0 - 1e-9  # the minimum separation
    m = bf.simulate(PRESET, plan, quiet, seed=3)
    assert m.n_valid == K  # nothing masked, nothing saturated
    # the plan's budget estimate is what the simulated session costs
    b = bf.budget_of(m)
    assert b.shots == plan.budget.shots
    assert abs(b.session_time_s - plan.budget.session_time_s) < EXACT * 1e6


def test_predicted_errors_match_the_fit_and_the_scatter(plan, quiet):
    pred = plan.predicted_stderr()
    truth = bf.preset(PRESET).truth()
    at_truth = bf.predict_stderr(plan, truth, quiet)
    # the σ the instrument reports leaves the encoder jitter out, so does the fit's error
    reported = bf.predict_stderr(plan, truth, quiet.without("jitter"))
    est, fit_se = [], []
    for seed in range(8):
        r = bf.fit(
            bf.simulate(PRESET, plan, quiet, seed=seed),
            "cook-torrance",
            errors="classic",
            pad_to=FIT_PAD,
        )
        assert r.converged
        est.append([r.params[k] for k in plan.labels])
        fit_se.append([r.stderr[k] for k in plan.labels])
    scatter = np.std(est, axis=0, ddof=1)
    for j, k in enumerate(plan.labels):
        assert abs(np.median(np.array(fit_se)[:, j]) / reported[k] - 1) < PREDICTED_VS_FIT, k
        assert SCATTER_BAND[0] < scatter[j] / at_truth[k] < SCATTER_BAND[1], k
        assert 0.5 < pred[k] / at_truth[k] < 2.0, k  # the prior's centre is near the truth


def test_greedy_exchange_beats_random_and_tour_beats_random_order(quiet):
    pr = make_prior("cook-torrance", PRESET, draws=DRAWS)
    wi, wo = candidates(quiet, N_CAND, seed=0)
    X, *_ = fisher_rows(pr, quiet, wi, wo)
    idx, M, _, _ = select(X, pr.precision, wi, wo, K, exchange=False)
    idx2, M2, passes, _ = select(X, pr.precision, wi, wo, K, exchange=True)
    base = criterion_value(M + pr.precision, None)
    assert criterion_value(M2 + pr.precision, None) >= base - 1e-12 and passes >= 1
    rng = np.random.default_rng(0)
    for _ in range(20):
        r = rng.choice(len(wi), K, replace=False)
        Mr = np.einsum("snp,snq->spq", X[:, r], X[:, r]) + pr.precision
        assert criterion_value(Mr, None) < base
    L, D = wi[idx2], wo[idx2]
    T = move_times(L, D, quiet.arm_speed_deg_s, quiet.settle_s)
    o = tour(L, D, quiet.arm_speed_deg_s, quiet.settle_s)
    assert sorted(o.tolist()) == list(range(K))
    shuffled = [path_time(T, rng.permutation(K)) for _ in range(20)]
    assert path_time(T, o) < min(shuffled)


def test_targeted_design_lowers_its_target(quiet, plan):
    eta = bf.design(
        "cook-torrance", PRESET, quiet, n=K, n_candidates=N_CAND, draws=DRAWS, target=["eta"]
    )
    assert eta.criterion == "targeted"
    assert eta.predicted_stderr()["eta"] < plan.predicted_stderr()["eta"]
    a = bf.design(
        "cook-torrance", PRESET, quiet, n=K, n_candidates=N_CAND, draws=DRAWS, criterion="a"
    )
    values = bf.preset(PRESET).truth().params()

    def rel(p):  # the A-criterion at the prior's centre: the sum of relative variances
        return sum((v / values[k]) ** 2 for k, v in p.predicted_stderr().items())

    assert rel(a) <= rel(plan) * 1.05


def test_budget_design_stays_within_budget(quiet):
    p = bf.design(
        "cook-torrance",
        PRESET,
        quiet,
        budget={"seconds": 90, "shots": 60},
        n_candidates=N_CAND,
        draws=DRAWS,
    )
    assert p.budget.session_time_s <= 90 and p.budget.shots <= 60
    assert p.budget.shots >= 0.8 * 60 or p.budget.session_time_s >= 0.8 * 90  # budget used
    m = bf.simulate(PRESET, p, quiet, seed=0)
    assert bf.budget_of(m).shots == p.budget.shots


def test_prior_sources(plan, quiet):
    fit_like = bf.fit(
        bf.simulate(PRESET, plan, quiet, seed=1),
        "cook-torrance",
        errors="classic",
        pad_to=FIT_PAD,
    )
    pr = make_prior("cook-torrance", fit_like, draws=DRAWS)
    assert pr.labels == tuple(fit_like.param_labels)
    assert np.allclose(np.linalg.inv(pr.precision), fit_like.covariance, rtol=1e-6)
    box = make_prior("cook-torrance", {"m": (0.05, 0.3), "eta": (1.3, 2.0)}, draws=DRAWS)
    assert box.labels == ("m", "eta") and set(box.fixed) == {"kd", "ks"}
    assert np.all((box.draws[:, 0] >= 0.05) & (box.draws[:, 0] <= 0.3))
    with pytest.raises(ValueError, match="no parameter 'rough'"):
        make_prior("cook-torrance", {"rough": (0.1, 0.2)})
    with pytest.raises(ValueError, match="box for 'm'"):
        make_prior("cook-torrance", {"m": (0.3, 0.1)})
    with pytest.raises(ValueError, match="'phong' material"):
        make_prior("cook-torrance", "phong-plastic")


def test_plan_file_round_trip_and_errors(plan, quiet, tmp_path):
    path = tmp_path / "plan.csv"
    bf.write_plan(path, plan)
    back = bf.read_plan(path)
    assert np.allclose(back.wi, plan.wi, atol=1e-14) and np.allclose(back.wo, plan.wo, atol=1e-14)
    assert np.array_equal(back.shots, plan.shots)
    header = [ln for ln in path.read_text().splitlines() if not ln.startswith("#")][0]
    assert header.split(",") == list(bf.PLAN_COLUMNS)
    a = bf.simulate(PRESET, plan, quiet, seed=5)
    b = bf.simulate(PRESET, back, quiet, seed=5)
    assert np.allclose(a.values, b.values, rtol=1e-9)
    with pytest.raises(FileExistsError):
        bf.write_plan(path, plan)
    head = ",".join(bf.PLAN_COLUMNS) + "\n"
    bad = {
        "theta_i,phi_i,theta_o,shots,order\n1,2,3,1,1\n": "lacks column.*phi_o",
        head + "10,0,20,180,1,1\n10,0,x,180,1,2\n": "line 3: theta_o = 'x'",
        "# c\ntheta_i,phi_i,theta_o,phi_o,shots,order\n95,0,20,180,1,1\n": "line 3: theta_i = 95",
        "theta_i,phi_i,theta_o,phi_o,shots,order\n10,0,20,180,1.5,1\n": "shots = 1.5",
        head + "10,0,20,180,1,1\n20,0,20,180,1,1\n": "line 3: order 1 appears twice",
        "theta_i,phi_i,theta_o,phi_o,shots,order\n": "no plan rows",
    }
    for text, message in bad.items():
        f = tmp_path / "bad.csv"
        f.write_text(text)
        with pytest.raises(ValueError, match=message):
            bf.read_plan(f)


def test_acquire_stops_on_target(quiet):
    calls = []

    class Lab:  # a device driver by the documented protocol
        def __init__(self):
            self.sim = bf.SimulatedDevice(PRESET, quiet, seed=2)

        def measure(self, p):
            calls.append(len(p.arms()[0]))
            return self.sim.measure(p)

    assert isinstance(Lab(), bf.Device)
    stop = bf.Stop(target_stderr={"m": 0.002, "eta": 0.05}, max_rounds=4)
    res = bf.acquire(
        quiet, Lab(), "cook-torrance", PRESET, stop, batch=8, n_candidates=N_CAND, draws=DRAWS
    )
    assert res.reason == "every target standard error reached"
    assert calls and len(res.rounds) == len(calls)
    assert res.fit.stderr["m"] <= 0.002 and res.fit.stderr["eta"] <= 0.05
    assert res.measurement.n_samples == sum(calls)
    # one session of two batches: calibration and dark frames once, the rest adds up
    b = res.rounds[0].plan.budget
    two = combine_budgets(quiet, [b, b], extra_move_s=3.0)
    assert two.calibration_shots == b.calibration_shots and two.dark_frames == b.dark_frames
    assert two.positions == 2 * b.positions and two.exposures == 2 * b.exposures
    assert two.shots == 2 * b.exposures + b.dark_frames + b.calibration_shots
    assert abs(two.move_time_s - (2 * b.move_time_s + 3.0)) < 1e-9
    with pytest.raises(ValueError, match="does not pay for one batch"):
        bf.acquire(
            quiet,
            PRESET,
            "cook-torrance",
            PRESET,
            bf.Stop(max_shots=5),
            batch=8,
            n_candidates=N_CAND,
            draws=DRAWS,
        )
    with pytest.raises(ValueError, match="target 'rough'"):
        bf.acquire(quiet, PRESET, "cook-torrance", PRESET, bf.Stop(target_stderr={"rough": 1}))


@pytest.mark.slow
def test_acquire_stops_on_budget(quiet):
    again = bf.acquire(
        quiet,
        PRESET,
        "cook-torrance",
        PRESET,
        bf.Stop(target_stderr={"m": 1e-9}, max_shots=70),
        batch=8,
        n_candidates=N_CAND,
        draws=DRAWS,
        seed=2,
    )
    assert again.reason == "the next batch would overrun the budget"
    assert again.budget.shots <= 70 and len(again.rounds) >= 1
    # one session: calibration once, however many rounds
    assert again.budget.calibration_shots == quiet.calibration_shots


def run(*args):
    res = runner.invoke(app, [str(a) for a in args])
    assert "Traceback" not in res.output, res.output
    return res


def test_cli_plan_then_simulate(tmp_path):
    out = tmp_path / "plan.csv"
    res = run(
        "plan",
        "--preset",
        PRESET,
        "-n",
        K,
        "--candidates",
        N_CAND,
        "--instrument-opt",
        "calibration_error=0",
        "-o",
        out,
    )
    assert res.exit_code == 0, res.output
    assert "predicted stderr" in res.output and "shots" in res.output
    assert len(bf.read_plan(out).wi) == K
    m_out = tmp_path / "m.csv"
    res = run("simulate", "--preset", PRESET, "--plan", out, "-o", m_out)
    assert res.exit_code == 0, res.output
    assert bf.read_measurement(m_out).n_samples == K
    for args, message in (
        (("plan", "--preset", PRESET), "give -n PAIRS or a budget"),
        (("plan", "-n", 4), "give one prior"),
        (("plan", "--box", "m=abc", "-n", 4), "--box: 'm=abc' is not NAME=LO:HI"),
        (("plan", "--preset", PRESET, "-n", 4, "--target-stderr", "m=0.1"), "add --adaptive"),
        (("plan", "--preset", PRESET, "-n", 4, "--criterion", "e"), "unknown criterion 'e'"),
        (
            ("plan", "--adaptive", "--preset", PRESET, "--target-stderr", "m=x"),
            "'m=x' is not NAME=VALUE",
        ),
    ):
        res = run(*args)
        assert res.exit_code == 2 and message in " ".join(res.output.split()), res.output
    bad = tmp_path / "bad.csv"
    bad.write_text("theta_i,phi_i,theta_o,phi_o,shots,order\n10,0,20,180,0,1\n")
    res = run("simulate", "--preset", PRESET, "--plan", bad, "-o", tmp_path / "x.csv")
    assert res.exit_code == 2 and "line 2: shots = 0" in res.output
