"""FitResult.warnings: a fit says when it is poor.

Systematic residuals are warned for the simulator's truths that cook-torrance cannot represent
(two lobes, retro-reflection, anisotropy) and rarely for sessions of cook-torrance itself, with
σ (chi2) and without; strongly correlated parameters and a solve ending above its start's cost
are warned; the warnings survive JSON and appear in the summary and the report.

The sessions share one plan (one geometry shape): each fit_many call below is one compile.
"""

import json
import re

import numpy as np
import pytest

import brdffit
from brdffit._fit import api, diagnostics
from brdffit._geometry import to_half_diff_np
from tests.helpers import FIT_TRUTHS

PLAN = brdffit.in_plane()  # 356 directions: θi 0, 20, 40, 60°, θo in 2° steps
SEEDS = range(40)  # well-specified sessions per case
# two-lobe, retro, anisotropic, layered (a clear coat over flakes)
MISMATCHED = ("glossy-paint", "retroreflector", "brushed-metal", "car-paint")
# Well-specified sessions free of a systematic-residual warning: at least this fraction.
QUIET_RATE = 0.95


def _systematic(result) -> list[str]:
    return [w for w in result.warnings if w.startswith("systematic residuals")]


def _without_sigma(m: brdffit.Measurement) -> brdffit.Measurement:
    return brdffit.Measurement(wi=m.wi, wo=m.wo, values=m.values, channels=m.channels,
                               mask=m.mask, metadata=m.metadata)


@pytest.fixture(scope="module")
def sessions():
    """40 cook-torrance sessions, one of each mismatched preset, and one cook-torrance
    session seen only near the mirror direction (θd < 15°: ks and eta confounded)."""
    truth = brdffit.make_model("cook-torrance", **FIT_TRUTHS["cook-torrance"])
    instrument = brdffit.Gonioreflectometer()
    well = [brdffit.simulate(truth, PLAN, instrument, seed=s) for s in SEEDS]
    mismatched = [brdffit.simulate(p, PLAN, instrument, seed=0) for p in MISMATCHED]
    m = well[0]
    _, theta_d, _ = to_half_diff_np(m.wi, m.wo)
    near = brdffit.Measurement(wi=m.wi, wo=m.wo, values=m.values, sigma=m.sigma,
                               channels=m.channels, metadata=m.metadata,
                               mask=m.mask & (np.degrees(theta_d) < 15.0)[:, None])
    noise_free = brdffit.simulate(truth, PLAN, brdffit.Gonioreflectometer.noise_free())
    return {"well": well, "mismatched": mismatched, "near": near, "noise_free": noise_free}


@pytest.fixture(scope="module")
def with_sigma(sessions):
    """fit_many with σ (the chi2 loss): well-specified, mismatched, the confounded one."""
    res = brdffit.fit_many(sessions["well"] + sessions["mismatched"] + [sessions["near"]],
                           "cook-torrance")
    assert res[0].loss == "chi2"
    n = len(SEEDS)
    return {"well": res[:n], "mismatched": res[n : n + len(MISMATCHED)], "near": res[-1]}


@pytest.fixture(scope="module")
def without_sigma(sessions):
    """fit_many without σ (the default loss then): well-specified, mismatched, noise-free."""
    items = [_without_sigma(m) for m in sessions["well"] + sessions["mismatched"]]
    res = brdffit.fit_many(items + [sessions["noise_free"]], "cook-torrance")
    assert res[0].loss != "chi2"
    n = len(SEEDS)
    return {"well": res[:n], "mismatched": res[n : n + len(MISMATCHED)],
            "noise_free": res[-1]}


@pytest.mark.parametrize("case", ["with_sigma", "without_sigma"])
def test_mismatched_truths_warn_systematic_residuals(case, request):
    fits = request.getfixturevalue(case)["mismatched"]
    for name, r in zip(MISMATCHED, fits, strict=True):
        print(f"{case}: {name}: {_systematic(r)}")
        assert _systematic(r), f"{name} fitted by cook-torrance ({r.loss}): no warning"
        assert len(_systematic(r)) <= diagnostics.RESIDUAL_REGIONS
        assert all(w in r.message for w in r.warnings)  # the message carries them too


def test_retroreflection_is_named_where_it_is(without_sigma):
    # The back-scatter lobe lies at ωo ≈ ωi, i.e. θd ≈ 0, where cook-torrance is too dark.
    text = " ".join(_systematic(without_sigma["mismatched"][1]))
    found = re.search(r"too dark at θd (\d+)–(\d+)° \(mean residual −[\d.]+ over \d+ values, "
                      r"[\d.]+ standard errors\)", text)
    assert found and int(found[1]) <= 2 and int(found[2]) <= 15, text


@pytest.mark.parametrize("case", ["with_sigma", "without_sigma"])
def test_well_specified_sessions_rarely_warn(case, request):
    fits = request.getfixturevalue(case)["well"]
    warned = [s for s, r in zip(SEEDS, fits, strict=True) if _systematic(r)]
    rate = 1.0 - len(warned) / len(fits)
    print(f"{case}: {len(warned)} of {len(fits)} well-specified sessions warned "
          f"(seeds {warned}); loss {fits[0].loss}")
    assert rate >= QUIET_RATE, [(s, _systematic(fits[s])) for s in warned]


def test_noise_free_fit_does_not_warn(without_sigma):
    r = without_sigma["noise_free"]
    assert r.rmse < 1e-6 and r.warnings == [], r.warnings


def test_strongly_correlated_parameters_are_named(with_sigma):
    # Near the mirror direction the Fresnel factor hardly varies: ks and eta enter as ks·F0.
    r = with_sigma["near"]
    i, j = r.param_labels.index("ks"), r.param_labels.index("eta")
    assert abs(r.correlation[i, j]) > diagnostics.CORRELATION_MAX
    assert any("nearly singular" in w and "ks and eta" in w for w in r.warnings), r.warnings
    assert not any("nearly singular" in w for r in with_sigma["well"] for w in r.warnings)


def test_strong_correlations_of_a_constructed_batch():
    corr = np.stack([np.eye(3), np.eye(3)])
    corr[1, 0, 2] = corr[1, 2, 0] = -0.995
    out = diagnostics.strong_correlations(corr, ["kd", "ks", "n"])
    assert out[0] == [] and len(out[1]) == 1 and "kd and n (−0.9950)" in out[1][0]


def test_cost_above_the_start_cost_is_warned(sessions, monkeypatch):
    seen = {}
    real = api._run_program

    def record(prob):
        out = real(prob)
        seen["cost"], seen["cost_start"] = float(out["cost"]), float(out["cost_start"])
        return out

    monkeypatch.setattr(api, "_run_program", record)
    m = sessions["well"][1]
    ok = brdffit.fit(m, "cook-torrance")
    # a one-stage fit: the start cost is the winning solve's own, the final cost no higher
    assert seen["cost"] <= seen["cost_start"] * (1 + diagnostics.COST_INCREASE_RTOL)
    assert not any("worse" in w for w in ok.warnings)

    def worse_start(prob):  # as if the solve had ended above the cost of its start
        out = dict(real(prob))
        out["cost_start"] = 0.5 * out["cost"]
        return out

    monkeypatch.setattr(api, "_run_program", worse_start)
    bad = brdffit.fit(m, "cook-torrance")
    assert any("the solver made the fit worse" in w for w in bad.warnings), bad.warnings
    assert "the solver made the fit worse" in bad.message


def test_cost_increases_of_a_constructed_batch():
    out = diagnostics.cost_increases(np.array([1.0, 1.0 + 1e-12, 2.0, np.nan]),
                                     np.array([1.0, 1.0, 1.0, 1.0]))
    assert [bool(w) for w in out] == [False, False, True, False]


def test_warnings_in_json_summary_and_report(with_sigma, sessions, tmp_path):
    from brdffit import _report

    r = with_sigma["mismatched"][1]
    assert r.warnings
    d = json.loads(r.to_json())
    assert d["warnings"] == r.warnings
    back = brdffit.FitResult.from_json(r.to_json())
    assert back.warnings == r.warnings and back.message == r.message
    assert back.status == r.status and r.status in r.message and "note:" not in r.status
    lines = r.summary().splitlines()
    assert lines[0] == f"cook-torrance: {r.status}"
    assert [ln for ln in lines if ln.startswith("  warning: ")] == [
        f"  warning: {w}" for w in r.warnings]
    # JSON written before warnings existed still loads, with none
    del d["warnings"]
    assert brdffit.FitResult.from_dict(d).warnings == []
    d["warnings"] = "not a list"
    with pytest.raises(ValueError, match="'warnings' must be a list of strings"):
        brdffit.FitResult.from_dict(d)
    page = _report._html(sessions["mismatched"][1], r, None, {}, tmp_path)
    assert f"Warnings ({len(r.warnings)})" in page
    assert all(f"<li>{w}</li>" in page for w in r.warnings)  # no character to escape here
    quiet = _report._html(sessions["well"][0], with_sigma["well"][0], None, {}, tmp_path)
    assert "Warnings (" not in quiet


# -- the residual check itself, on constructed residuals (numpy only) ----------------------
def _angles(n: int, seed: int = 0) -> dict[str, np.ndarray]:
    from tests.helpers import random_hemisphere_pairs

    wi, wo = random_hemisphere_pairs(n, seed, lift=0.2)
    theta_h, theta_d, _ = to_half_diff_np(wi, wo)
    return {"θi": np.degrees(np.arccos(wi[:, 2])), "θh": np.degrees(theta_h),
            "θd": np.degrees(theta_d)}


@pytest.mark.parametrize("noise_normalised", [True, False])
def test_pure_noise_rarely_warns_and_a_planted_bias_is_found(noise_normalised):
    b, n = 512, 600
    angles = _angles(n)
    rng = np.random.default_rng(1)
    scale = 1.0 if noise_normalised else 0.03
    r = rng.standard_normal((b, n, 1)) * scale
    theta_d = angles["θd"]
    hi = theta_d > np.quantile(theta_d, 0.8)  # the top fifth of θd
    r[0, hi, 0] -= 0.8 * scale  # item 0: the model too dark there
    r[1, :40, 0] = np.nan  # item 1: values not fitted
    out = diagnostics.systematic_residuals(r, angles, noise_normalised)
    false_alarms = sum(bool(w) for w in out[1:])
    # Bonferroni at RESIDUAL_ALPHA: about 0.5 false alarm expected in 511 items
    assert false_alarms <= 3, [w for w in out[1:] if w]
    assert out[0] and len(out[0]) <= diagnostics.RESIDUAL_REGIONS
    assert any(w.startswith("systematic residuals: the model is too dark at θd ") for w in
               out[0]), out[0]
    # Adjacent flagged bins merge: one θd region, not one per bin.
    assert sum("at θd" in w for w in out[0]) == 1


def test_excess_scatter_of_a_few_values_is_found_with_sigma():
    # A feature only 8 samples hit, missed by 100 σ: it inflates its bin's own scatter, so
    # the mean test alone would not see it; the χ² test does.
    b, n = 2, 600
    angles = _angles(n)
    r = np.random.default_rng(2).standard_normal((b, n, 1))
    peak = np.argsort(angles["θh"])[:8]
    r[0, peak, 0] -= 100.0
    out = diagnostics.systematic_residuals(r, angles, True)
    assert out[1] == []
    assert any("misses the data at θh" in w for w in out[0]), out[0]


def test_per_channel_regions_name_their_channel():
    b, n = 1, 600
    angles = _angles(n)
    r = np.random.default_rng(3).standard_normal((b, n, 3))
    r[0, angles["θi"] > np.quantile(angles["θi"], 0.7), 2] += 1.0
    out = diagnostics.systematic_residuals(r, angles, True, ("r", "g", "b"))
    assert out[0] and all("in channel b" in w and "too bright" in w for w in out[0])


def test_noise_free_residuals_are_not_model_error():
    b, n = 1, 600
    angles = _angles(n)
    y = np.random.default_rng(4).random((b, n, 1)) + 0.5
    r = np.where(angles["θd"][None, :, None] > 40.0, 1e-13, -1e-13)  # structured, rounding-sized
    assert diagnostics.systematic_residuals(r, angles, False)[0]  # without the values: flagged
    assert diagnostics.systematic_residuals(r, angles, False, (), y * (1 + r), y)[0] == []
