"""What is exported: a fitted BRDF read as renderer building blocks (a diffuse base, a
coated diffuse base, microfacet lobes), with the values an exporter starts from.

:func:`pieces` reads a fitted model term by term. Terms that *are* a renderer block
(Lambert; the Fresnel-transmitted diffuse; GGX and Beckmann lobes with a dielectric,
conductor or no Fresnel term) map with their own numbers; the others (Phong-like, Ward,
Ashikhmin–Shirley, Lafortune, GTR, Oren–Nayar…) map to the nearest block with a standard
conversion — a Phong exponent n to α = √(2/(n + 2)) (Walter et al. 2007 §5.2), a Gaussian
width σ to a Beckmann slope σ, Schlick's F0 to η = (1 + √F0)/(1 − √F0) — which is only a
start: the exporter then refits (:mod:`brdffit._export.refit`) and reports the fidelity.
"""

import dataclasses
import json
import math
from pathlib import Path

import numpy as np

from .._result import FitResult


@dataclasses.dataclass
class Piece:
    """One term of the fitted BRDF in renderer vocabulary (see the module docstring).

    ``kind``: "diffuse", "plastic" (diffuse under a dielectric coat of index ``eta``:
    a (1 − F_i)(1 − F_o)/π) or "lobe"; ``amplitude`` (C,); for lobes ``dist`` ("ggx",
    "beckmann"), ``alpha`` (αx, αy), ``fresnel`` ("dielectric", "conductor", "none"),
    ``eta``/``k`` (C,), ``height_correlated``; ``source`` the fitted term it came from;
    ``same_form``: True when the term is this block exactly (not a conversion)."""

    kind: str
    amplitude: np.ndarray
    source: str
    same_form: bool = True
    dist: str = "ggx"
    alpha: tuple[float, float] = (0.2, 0.2)
    anisotropic: bool = False
    fresnel: str = "dielectric"
    eta: np.ndarray | None = None
    k: np.ndarray | None = None
    height_correlated: bool = True


def load_result(path) -> FitResult:
    """A :class:`FitResult` from a fit JSON (``brdffit fit -o FIT.json``), with a clear error
    naming the file when it is not one."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as e:
        raise ValueError(f"{p}: cannot read the fit result ({e.strerror or e})") from None
    try:
        d = json.loads(text)
    except json.JSONDecodeError as e:
        raise ValueError(f"{p}: not a fit result (JSON error at line {e.lineno}: {e.msg})") \
            from None
    if not isinstance(d, dict) or "model_name" not in d or "params" not in d:
        raise ValueError(f"{p}: not a fit result of brdffit (no 'model_name' and 'params'; "
                         "write one with `brdffit fit FILE -o FIT.json`)")
    try:
        return FitResult.from_dict(d)
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(f"{p}: fit result cannot be read: {e}") from None


def _channel_array(x, n: int) -> np.ndarray:
    return np.broadcast_to(np.asarray(x, dtype=float).reshape(-1), (n,)).copy() \
        if np.size(x) in (1, n) else np.full(n, float(np.mean(x)))


def _scalar(x) -> float:
    """A renderer float from a fitted value (the channel mean of a per-channel one)."""
    return float(np.mean(np.asarray(x, dtype=float)))


def _phong_alpha(n) -> float:
    return math.sqrt(2.0 / (max(_scalar(n), 0.0) + 2.0))


def _eta_from_f0(f0) -> np.ndarray:
    r = np.sqrt(np.clip(np.asarray(f0, dtype=float), 0.0, 0.9))
    return (1.0 + r) / (1.0 - r)


def options_fresnel(options) -> bool:
    """Whether a lobe's options name a Fresnel choice."""
    return bool({"dielectric", "schlick", "conductor", "no-fresnel"} & set(options))


def pieces(result: FitResult) -> list[Piece]:
    """The fitted model of ``result`` as renderer blocks (see the module docstring)."""
    model = result.model
    n = len(result.channels)
    v = {p.name: np.asarray(getattr(model, p.name), dtype=float) for p in model.PARAMS}
    ch = lambda x: _channel_array(x, n)  # noqa: E731 — per-channel view of a value
    terms = getattr(type(model), "TERMS", None)
    if terms:
        return [_term_piece(bt, v, ch) for bt in terms]
    return _hand_written(type(model).NAME, v, ch)


def _hand_written(name: str, v: dict, ch) -> list[Piece]:
    out = [Piece("diffuse", ch(v["kd"]), "lambert")]
    if name == "lambert":
        return out
    if name == "cook-torrance":
        a = _scalar(v["m"])
        out.append(Piece("lobe", ch(v["ks"]), "beckmann:v-cavity", same_form=False,
                         dist="beckmann", alpha=(a, a), eta=ch(v["eta"])))
    elif name == "torrance-sparrow":
        a = _scalar(v["sigma"])
        out.append(Piece("lobe", ch(v["ks"]), "gaussian:v-cavity", same_form=False,
                         dist="beckmann", alpha=(a, a), eta=ch(v["eta"])))
    else:  # phong, phong-classic, blinn-phong: one cosine-power lobe
        a = _phong_alpha(v["n"])
        out.append(Piece("lobe", ch(v["ks"]), name, same_form=False, alpha=(a, a),
                         fresnel="none"))
    return out


def _term_piece(bt, v: dict, ch) -> Piece:
    key = bt.term.key
    base, *options = key.split(":")
    local = {loc: v[name] for loc, name in bt.names}
    amp = ch(v[bt.amplitude])
    if bt.term.kind == "diffuse":
        if base == "fresnel-diffuse":
            from .._models.diffuse import fresnel_transmittance_mean

            tbar = float(fresnel_transmittance_mean(_scalar(local["eta"])))
            return Piece("plastic", amp / tbar**2, key, eta=ch(local["eta"]))
        return Piece("diffuse", amp, key, same_form=base == "lambert")
    if base in ("ggx", "beckmann", "ggx-aniso", "beckmann-aniso"):
        aniso = base.endswith("-aniso")
        alpha = ((_scalar(local["alpha_x"]), _scalar(local["alpha_y"])) if aniso
                 else (_scalar(local["alpha"]),) * 2)
        fresnel, eta, k = "dielectric", None, None
        if "conductor" in options:
            metal = local.get("eta_base", local.get("eta"))  # under a coat: its own index
            fresnel, eta, k = "conductor", ch(metal), ch(local["kappa"])
        elif "no-fresnel" in options or ("refracted" in options and not options_fresnel(options)):
            fresnel = "none"
        elif "schlick" in options:
            eta = ch(_eta_from_f0(local["f0"]))
        else:
            eta = ch(local["eta"])
        same = not {"schlick", "v-cavity", "tangent", "refracted"} & set(options)
        return Piece("lobe", amp, key, same_form=same, dist=base.removesuffix("-aniso"),
                     alpha=alpha, anisotropic=aniso, fresnel=fresnel, eta=eta, k=k,
                     height_correlated="separable" not in options)
    # the other lobes: the nearest microfacet lobe, with a standard width conversion
    if base == "gtr":
        a = _scalar(local["alpha"])
        return Piece("lobe", amp, key, same_form=False, alpha=(a, a), eta=ch(local["eta"]))
    if base in ("ward", "ward-aniso"):
        ax = _scalar(local.get("alpha", local.get("alpha_x", 0.2)))
        ay = _scalar(local.get("alpha", local.get("alpha_y", 0.2)))
        return Piece("lobe", amp, key, same_form=False, dist="beckmann", alpha=(ax, ay),
                     anisotropic=ax != ay, fresnel="none")
    if base == "ashikhmin-shirley":
        alpha = (_phong_alpha(local["nu"]), _phong_alpha(local["nv"]))
        return Piece("lobe", amp, key, same_form=False, alpha=alpha,
                     anisotropic=alpha[0] != alpha[1], eta=ch(_eta_from_f0(local["rs"])))
    if base == "lafortune":
        a = _phong_alpha(local["n"])
        return Piece("lobe", amp, key, same_form=False, alpha=(a, a), fresnel="none")
    # abc and anything else: a medium GGX lobe, left to the refit
    return Piece("lobe", amp, key, same_form=False, fresnel="none")
