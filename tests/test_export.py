"""Exports to Mitsuba 3 and pbrt-v4 (brdffit/_export), checked by the renderer where one is
installed and by independent transcriptions of the renderer's code otherwise.

* Mitsuba 3 (the ``mitsuba`` wheel of the test extra): every exported dict and XML is loaded
  by Mitsuba and ``bsdf.eval`` at ≥ 1 000 random pairs is compared with brdffit's evaluation
  of the exported material — ≤ 1e-4 relative (Mitsuba computes in float32; seen: < 1e-6).
  Exact mappings (the fitted model is Mitsuba's own) reproduce the fit itself to rounding;
  refits reach, evaluated by Mitsuba, the fidelity the exporter reported.
* pbrt-v4 (no Python package exists): the written scene text is parsed here and evaluated by
  a numpy transcription of pbrt-v4's ``TrowbridgeReitzDistribution`` (D, Λ, G),
  ``FrComplex``, ``ConductorBxDF::f``, ``DiffuseBxDF`` and ``MixMaterial`` (average of its
  random choice), written independently of brdffit's JAX code.
"""

import json
import re
import types

import jax.numpy as jnp
import numpy as np
import pytest

from brdffit._export import export, mitsuba, pbrt
from brdffit._export.refit import direction_set, material_function
from brdffit._export.verify import float32_pairs, mitsuba_eval
from brdffit._models.compose import compose
from tests.helpers import random_hemisphere_pairs

mi = pytest.importorskip("mitsuba")


def fake_result(spec, channels, **params):
    """The part of a FitResult an export reads: the fitted model and its channels."""
    model = compose(spec)(**{k: jnp.asarray(v, dtype=float) for k, v in params.items()})
    return types.SimpleNamespace(model=model, channels=tuple(channels), model_name=spec,
                                 params=params)


def pairs(n=1200, seed=3, float32=True):
    """Random pairs kept ≥ ~3° above the horizon; rounded to float32 as Mitsuba holds them
    (then no longer unit vectors to 1e-16: pbrt's transcription gets exact unit vectors)."""
    wi, wo = random_hemisphere_pairs(n, seed, lift=0.05)
    return float32_pairs(wi, wo) if float32 else (wi, wo)


def rel(a, b):
    return np.abs(a - b) / np.maximum(np.abs(b), 1e-6 * np.max(np.abs(b)))


RGB_GGX = fake_result("lambert+ggx:separable", "rgb", kd=[0.2, 0.3, 0.1], ks=[0.3, 0.2, 0.4],
                      alpha=0.15, eta=1.5)
SPECTRAL_COATED = fake_result("fresnel-diffuse+ggx:separable", ("450nm", "550nm", "650nm"),
                              kd=[0.1, 0.3, 0.5], ks=[0.2, 0.2, 0.3], alpha=0.2, eta=1.6)


@pytest.mark.parametrize("result", [RGB_GGX, SPECTRAL_COATED], ids=["rgb-ggx", "spectral-coated"])
def test_mitsuba_exact_mapping_is_the_fit_and_mitsuba_agrees(result):
    exp, files = mitsuba.export(result, renders=False)
    assert exp.fidelity.exact and exp.fidelity.rms_log < 1e-9, exp.fidelity
    wi, wo = pairs()
    ours = material_function(exp.material, exp.values)(wi, wo)
    fit = np.asarray(result.model(jnp.asarray(wi), jnp.asarray(wo)))
    # the material is the fitted BRDF: brdffit's isotropic forms (cos²θh, 1 − cos²θ) and the
    # exporter's component forms (hx² + hy², vx² + vy²) round differently near the normal
    assert np.max(rel(ours, fit)) < 1e-7
    for bsdf in (exp.parameters, files[".xml"]):  # the dict and the XML file
        theirs = mitsuba_eval(bsdf, exp.material.channels, wi, wo)
        assert np.max(rel(theirs, ours)) < 1e-4
    assert json.loads(files[".json"]) == json.loads(json.dumps(exp.parameters))


def test_mitsuba_refit_reaches_the_reported_fidelity_in_mitsuba():
    """Cook–Torrance (V-cavity masking, exact Beckmann) has no Mitsuba twin: refitted to a
    Beckmann roughconductor + diffuse blend; Mitsuba's own evaluation of the file is as far
    from the fit as the exporter said."""
    from brdffit._models import make_model

    model = make_model("cook-torrance", kd=0.25, ks=0.4, m=0.3, eta=1.5)
    result = types.SimpleNamespace(model=model, channels=("brdf",), model_name="cook-torrance")
    exp, files = mitsuba.export(result, renders=False)
    assert not exp.fidelity.exact and 0 < exp.fidelity.rms_log < 0.1, exp.fidelity
    assert exp.parameters["type"] == "blendbsdf"
    assert exp.parameters["bsdf_1"]["distribution"] == "beckmann"
    wi, wo = float32_pairs(*direction_set(0.3, seed=1))
    theirs = mitsuba_eval(exp.parameters, ("brdf",), wi, wo)
    ours = material_function(exp.material, exp.values)(wi, wo)
    ok = (wi[:, 2] > 0.02) & (wo[:, 2] > 0.02)
    assert np.max(rel(theirs[ok], ours[ok])) < 1e-4
    fit = np.asarray(model(jnp.asarray(wi), jnp.asarray(wo))).reshape(-1, 1)
    eps = 1e-3 * np.median(fit)
    d = np.log(theirs + eps) - np.log(fit + eps)
    w = (wi[:, 2] * wo[:, 2])[:, None] * np.ones_like(d)  # the fidelity's cosθi cosθo
    rms = np.sqrt(np.sum(w * d**2) / np.sum(w))
    assert rms == pytest.approx(exp.fidelity.rms_log, rel=1e-3)


# --- pbrt-v4, transcribed from its source (src/pbrt/util/scattering.h, bxdfs.h) -----------

def _tr_lambda(w, ax, ay):
    cos2 = w[:, 2] ** 2
    tan2 = (1 - cos2) / cos2
    sin2 = np.maximum(1 - cos2, 0)
    c2 = np.where(sin2 > 0, w[:, 0] ** 2 / np.where(sin2 > 0, sin2, 1), 1.0)
    s2 = np.where(sin2 > 0, w[:, 1] ** 2 / np.where(sin2 > 0, sin2, 1), 0.0)
    alpha2 = c2 * ax * ax + s2 * ay * ay
    return (np.sqrt(1 + alpha2 * tan2) - 1) / 2


def _tr_d(wm, ax, ay):
    cos2 = wm[:, 2] ** 2
    tan2 = (1 - cos2) / cos2
    sin2 = np.maximum(1 - cos2, 1e-300)
    e = tan2 * (wm[:, 0] ** 2 / sin2 / ax**2 + wm[:, 1] ** 2 / sin2 / ay**2)
    e = np.where(tan2 > 0, e, 0.0)
    return 1 / (np.pi * ax * ay * cos2 * cos2 * (1 + e) ** 2)


def _fr_complex(cos_i, eta):
    cos_i = np.clip(cos_i, 0, 1)
    sin2_i = 1 - cos_i**2
    sin2_t = sin2_i / eta**2
    cos_t = np.sqrt(1 - sin2_t + 0j)
    r_parl = (eta * cos_i - cos_t) / (eta * cos_i + cos_t)
    r_perp = (cos_i - eta * cos_t) / (cos_i + eta * cos_t)
    return (abs(r_parl) ** 2 + abs(r_perp) ** 2) / 2


def _spectrum(values):
    nums = [float(x) for x in values.split()]
    return nums


def pbrt_eval(text, wi, wo, channels):
    """(N, C) f_r of the ``NamedMaterial`` of a pbrt-v4 scene text, by pbrt's formulas."""
    mats = {}
    for name, body in re.findall(r'MakeNamedMaterial "([^"]+)"\n((?:    .*\n)+)', text):
        mats[name] = dict(re.findall(r'"(\w+ \w+)" \[? ?([^\]\n]*?) ?\]?$', body, re.M))
    top = re.search(r'^NamedMaterial "([^"]+)"', text, re.M).group(1)
    lam = np.array([float(c[:-2]) for c in channels]) if channels[0].endswith("nm") else None

    def spec(p):
        (kind, key), = [(k.split()[0], k) for k in p]
        v = _spectrum(p[key])
        if kind == "rgb":
            return np.array(v)
        pts = np.array(v).reshape(-1, 2)
        at = lam if lam is not None else np.full(len(channels), 550.0)
        return np.interp(at, pts[:, 0], pts[:, 1])

    def param(m, name):
        hits = {k: v for k, v in m.items() if k.split()[1] == name}
        return spec(hits)

    def f(name):
        m = mats[name]
        kind = m["string type"].strip('"')
        if kind == "mix":
            a, b = re.findall(r'"([^"]+)"', m["string materials"])
            t = float(m["float amount"])
            return (1 - t) * f(a) + t * f(b)  # the average of ChooseMaterial's choice
        if kind == "diffuse":
            r = np.clip(param(m, "reflectance"), 0, 1)
            return np.broadcast_to(r / np.pi, (len(wi), len(channels)))
        assert kind == "conductor" and m["bool remaproughness"] == "false"
        ax = ay = float(m.get("float roughness", 0))
        if "float uroughness" in m:
            ax, ay = float(m["float uroughness"]), float(m["float vroughness"])
        wm = wi + wo
        wm /= np.linalg.norm(wm, axis=1, keepdims=True)
        D = _tr_d(wm, ax, ay)
        G = 1 / (1 + _tr_lambda(wo, ax, ay) + _tr_lambda(wi, ax, ay))
        eta = param(m, "eta") + 1j * param(m, "k")
        F = _fr_complex(np.abs(np.sum(wo * wm, axis=1))[:, None], eta[None, :])
        return (D * G / (4 * wi[:, 2] * wo[:, 2]))[:, None] * F

    return f(top)


def test_pbrt_exact_mapping_and_the_transcription_agree():
    """Lambert + GGX with height-correlated Smith and one ks for all channels is pbrt-v4's
    diffuse/conductor mix exactly."""
    result = fake_result("lambert+ggx", "rgb", kd=[0.2, 0.3, 0.1], ks=0.3, alpha=0.2, eta=1.45)
    exp, files = pbrt.export(result, renders=False)
    assert exp.fidelity.exact, exp.fidelity
    text = files[".pbrt"]
    assert '"bool remaproughness" false' in text and '"string type" "mix"' in text
    wi, wo = pairs(float32=False)
    theirs = pbrt_eval(text, wi, wo, exp.material.channels)
    fit = np.asarray(result.model(jnp.asarray(wi), jnp.asarray(wo)))
    assert np.max(rel(theirs, fit)) < 1e-9


@pytest.mark.slow
def test_pbrt_refits_per_channel_ks_and_beckmann_with_eta_k_spectra():
    result = fake_result("fresnel-diffuse+beckmann", ("450nm", "550nm", "650nm"),
                         kd=[0.1, 0.3, 0.5], ks=[0.1, 0.3, 0.6], alpha=0.25, eta=1.5)
    exp, files = pbrt.export(result, renders=False)
    # Lambert cannot fall to 0 at grazing as the coat's transmittance does: RMS ≈ 0.14
    assert not exp.fidelity.exact and exp.fidelity.rms_log < 0.2
    assert any("Beckmann lobe replaced by GGX" in n for n in exp.notes)
    text = files[".pbrt"]
    assert '"spectrum reflectance" [ 450.0' in text
    wi, wo = pairs(400, float32=False)
    theirs = pbrt_eval(text, wi, wo, exp.material.channels)
    ours = material_function(exp.material, exp.values)(wi, wo)
    assert np.max(rel(theirs, ours)) < 1e-9


def test_export_writes_files_and_refuses_to_overwrite(tmp_path):
    out = tmp_path / "paint.xml"
    exp = export(RGB_GGX, "mitsuba", out, renders=False)
    names = sorted(p.split("/")[-1] for p in exp.files)
    assert names == ["paint.export.json", "paint.json", "paint.xml"]
    meta = json.loads((tmp_path / "paint.export.json").read_text())
    assert meta["target"] == "mitsuba" and meta["fidelity"]["exact"] is True
    before = (tmp_path / "paint.xml").read_bytes()
    with pytest.raises(FileExistsError, match="paint"):
        export(RGB_GGX, "mitsuba", out, renders=False)
    assert (tmp_path / "paint.xml").read_bytes() == before
    with pytest.raises(ValueError, match="unknown export target 'blender'"):
        export(RGB_GGX, "blender", out)


def test_cli_export_of_a_fit_json(tmp_path):
    """`brdffit fit -o` then `brdffit export --to pbrt` / `--to mitsuba --preview`; bad inputs
    are one line and exit 2."""
    from tests.helpers import SYNTHETIC
    from tests.test_cli import run

    fit_json = tmp_path / "fit.json"
    r = run("fit", SYNTHETIC / "red-plastic-hemispherical.csv", "--model", "ggx", "-o", fit_json)
    assert r.exit_code == 0, r.output
    r = run("export", fit_json, "--to", "mitsuba", "-o", tmp_path / "m", "--preview",
            tmp_path / "p.png", "--no-renders")
    assert r.exit_code == 0, r.output
    assert "ggx → mitsuba" in r.output and "RMS log difference" in r.output
    assert "rendered by Mitsuba 3" in r.output
    assert (tmp_path / "m.xml").exists() and (tmp_path / "p.png").stat().st_size > 1000
    d = json.loads((tmp_path / "m.json").read_text())
    assert d["type"] == "blendbsdf"
    r = run("export", fit_json, "--to", "blender", "-o", tmp_path / "x")
    assert r.exit_code == 2 and "unknown target 'blender'" in r.output
    bad = tmp_path / "bad.json"
    bad.write_text('{"a": 1}')
    r = run("export", bad, "--to", "pbrt", "-o", tmp_path / "x")
    assert r.exit_code == 2 and "not a fit result of brdffit" in r.output
    r = run("export", fit_json, "--to", "mitsuba", "-o", tmp_path / "m.xml")
    assert r.exit_code == 2 and "exists" in r.output
