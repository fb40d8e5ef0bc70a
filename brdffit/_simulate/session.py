"""``simulate``: measure a truth model with a plan on a (simulated, imperfect) instrument.

One session, in the order a real one runs (docs/physics.md, "Gonioreflectometer", (P46)–(P47)):

1. the plan's arm positions, each arm off by its encoder error (``jitter``);
2. the surface's value averaged over the source and detector cones (``apertures``), by a
   fixed quadrature — one jitted evaluation per truth-model class, in fixed-size chunks;
3. per arm position, an HDR bracket of exposures: photo-electrons (Poisson), dark signal,
   stray light, full-well clipping, read noise and the ADC; the longest unsaturated
   exposure of each channel is kept;
4. the value f = (electrons − dark)/(photon_rate·π·t·cosθi) times the session's
   calibration gain, and the σ the instrument reports from its noise model;
5. masks: the grazing band, the retro-reflection blind spot, saturated or missing samples;
6. the budget: shots, shutter life, time, raw bytes.

Randomness comes from ``numpy.random.Generator(PCG64)`` streams spawned from one
``SeedSequence(seed)`` — one independent stream per imperfection, so the same config and
seed give bit-identical results, and switching one imperfection off leaves the others'
noise unchanged.
"""

import dataclasses
from collections.abc import Callable
from typing import Any

import numpy as np

from .._measurement import Measurement
from .._models import AbstractBRDF
from .._version import __version__
from .._xla import filter_jit
from .instrument import (
    Budget,
    Gonioreflectometer,
    account,
    cone_directions,
    cone_weights,
    jitter_directions,
)
from .plans import PLACEHOLDER, AbstractPlan
from .plans import plan as plan_by_name
from .presets import Preset, preset, truth_dict

CHUNK = 2**15  # direction pairs per jitted truth evaluation: one shape, one compile per class
COS_MIN = 1e-6  # nominal cos θi below this: no irradiance to divide by (unmeasurable)
VAR_FLOOR_E2 = 1.0  # with shot noise, a zero count still carries ~1 e⁻ of uncertainty
_STREAMS = ("jitter", "calibration", "shot", "read", "outliers")  # appended: earlier kept


@filter_jit
def _evaluate(model: AbstractBRDF, wi, wo):
    """f_r of ``model`` at pairs (n, 3): jit-compiled once per model class and chunk shape."""
    return model(wi, wo)


def evaluate_truth(
    model: AbstractBRDF,
    wi: np.ndarray,
    wo: np.ndarray,
    n_channels: int,
    progress: Callable[[int, int], None] | None = None,
) -> np.ndarray:
    """f_r at (T, 3) pairs as (T, C) numpy, evaluated in padded chunks of one fixed size."""
    total = len(wi)
    out = np.empty((total, n_channels))
    size = CHUNK
    for start in range(0, total, size):
        stop = min(total, start + size)
        a = np.tile(PLACEHOLDER, (size, 1))
        b = a.copy()
        a[: stop - start], b[: stop - start] = wi[start:stop], wo[start:stop]
        f = np.asarray(_evaluate(model, a, b))[: stop - start]
        out[start:stop] = f.reshape(stop - start, -1)  # (n,) or (n, C); broadcast below
        if progress is not None:
            progress(stop, total)
    return out


def _channels_of(model: AbstractBRDF, instrument: Gonioreflectometer) -> tuple[str, ...]:
    c = model.n_channels if model.channelled else 1
    if instrument.channels is not None:
        names = instrument.channels
        if model.channelled and c != len(names):
            raise ValueError(
                f"the truth model '{model.NAME}' has {c} channels but the instrument records "
                f"{len(names)} ({', '.join(names)}); give per-channel parameters of length "
                f"{len(names)} or scalars"
            )
        return names
    if c == 1:
        return ("brdf",)
    if c == 3:
        return ("r", "g", "b")
    raise ValueError(
        f"the truth model '{model.NAME}' has {c} channels: name them with "
        "Gonioreflectometer(channels='450nm,550nm,…')"
    )


def _aperture_average(model, wi, wo, instrument, n_channels, progress) -> np.ndarray:
    """Mean of f_r over the source cone around ωi and the detector cone around ωo, (M, C).

    Rows are processed in blocks whose Q_s·Q_d quadrature pairs fill one evaluation chunk,
    so memory stays bounded for any plan size (a full MERL grid has 1.46 M rows).
    """
    alpha_s = np.deg2rad(instrument.source_aperture_deg)
    alpha_d = np.deg2rad(instrument.detector_aperture_deg)
    rule = instrument.aperture_rule
    m = len(wi)
    out = np.empty((m, n_channels))
    ws, wd = cone_weights(alpha_s, rule), cone_weights(alpha_d, rule)
    weights = np.outer(ws, wd).reshape(-1)
    qs, qd = len(ws), len(wd)
    block = max(1, CHUNK // (qs * qd))
    for start in range(0, m, block):
        stop = min(m, start + block)
        k = stop - start
        src, _ = cone_directions(wi[start:stop], alpha_s, rule)
        det, _ = cone_directions(wo[start:stop], alpha_d, rule)
        a = np.broadcast_to(src[:, :, None, :], (k, qs, qd, 3)).reshape(-1, 3)
        b = np.broadcast_to(det[:, None, :, :], (k, qs, qd, 3)).reshape(-1, 3)
        f = evaluate_truth(model, a, b, n_channels if model.channelled else 1)
        out[start:stop] = np.einsum("mqc,q->mc", f.reshape(k, qs * qd, -1), weights)
        if progress is not None:
            progress(stop, m)
    return out


def _detector_chain(f, cos_act, cos_nom, position, n_positions, inst, rngs):
    """HDR exposures of every measurable sample: values, σ, saturated mask, shots/position."""
    m, c = f.shape
    times = inst.exposures_s()
    gain = inst.adc_gain
    top = 2**inst.adc_bits - 1 if inst.adc_bits else np.inf
    values = np.full((m, c), np.nan)
    var_e = np.zeros((m, c))
    scale_kept = np.ones((m, c))
    resolved = np.zeros((m, c), dtype=bool)
    brackets = np.zeros(m, dtype=int)  # exposures taken at each sample's own position
    rate = inst.photon_rate * np.pi
    for t in times:
        todo = ~resolved.all(axis=1)
        if not todo.any():
            break
        brackets[todo] += 1
        idx = np.flatnonzero(todo)
        lam = (
            rate * t * (f[idx] * cos_act[idx, None] + inst.stray_light) + inst.dark_current_e_s * t
        )
        e = rngs["shot"].poisson(lam).astype(float) if inst.shot_noise else lam
        saturated = np.zeros_like(e, dtype=bool)
        if inst.saturation:
            saturated = e >= inst.full_well_e
            e = np.minimum(e, inst.full_well_e)
        if inst.read_noise_e > 0:
            e = e + inst.read_noise_e * rngs["read"].standard_normal(e.shape)
        if inst.adc_bits:
            dn = np.clip(
                np.rint(e / gain + inst.black_level_dn), 0.0, top if inst.saturation else np.inf
            )
            if inst.saturation:
                saturated |= dn >= top
            e = (dn - inst.black_level_dn) * gain
        ok = ~saturated & ~resolved[idx]
        scale = rate * t * cos_nom[idx, None]
        v = (e - inst.dark_current_e_s * t) / scale
        ve = inst.read_noise_e**2 + (gain**2 / 12.0 if inst.adc_bits else 0.0)
        if inst.shot_noise:
            ve = np.maximum(np.maximum(e, 0.0) + ve, VAR_FLOOR_E2)
        ve = np.broadcast_to(ve, e.shape)
        rows, cols = np.nonzero(ok)
        values[idx[rows], cols] = v[rows, cols]
        var_e[idx[rows], cols] = ve[rows, cols]
        scale_kept[idx[rows], cols] = np.broadcast_to(scale, e.shape)[rows, cols]
        resolved[idx[rows], cols] = True
    shots = np.zeros(n_positions, dtype=int)
    np.maximum.at(shots, position, brackets)
    sigma = np.sqrt(var_e) / scale_kept if inst.noisy else None
    return values, sigma, resolved, shots


def simulate(
    truth_model: AbstractBRDF | Preset | str,
    plan: AbstractPlan | str,
    instrument: Gonioreflectometer | None = None,
    seed: int = 0,
    *,
    progress: Callable[[int, int], None] | None = None,
) -> Measurement:
    """Simulate one measurement session of ``truth_model`` following ``plan``.

    Args:
      truth_model: any BRDF module (registry models, :data:`TRUTHS`, a ``SumBRDF``), a
        :class:`Preset` or a preset name (projected onto the instrument's channels).
      plan: an acquisition plan (``in_plane()``, ``hemispherical()``, …) or a plan name.
      instrument: the configuration; default ``Gonioreflectometer()`` (every imperfection
        on at its realistic size). ``Gonioreflectometer.noise_free()`` returns the truth
        exactly (values = truth_model(wi, wo), σ = None, nothing masked).
      seed: the noise seed (the same config and seed give bit-identical values).
      progress: optional ``callback(done, total)`` over the truth evaluations.

    Returns:
      A :class:`~brdffit.Measurement` with the *nominal* directions, the measured values
      and σ (NaN where masked), the mask, and metadata: source, provenance, instrument,
      truth, seed, plan, budget, brdffit_version (and ``image_shape`` for image plans).
    """
    inst = Gonioreflectometer() if instrument is None else instrument
    if not isinstance(inst, Gonioreflectometer):
        raise ValueError(f"instrument must be a Gonioreflectometer, got {type(inst).__name__}")
    if isinstance(plan, str):
        plan = plan_by_name(plan)
    if not isinstance(plan, AbstractPlan):
        raise ValueError(
            f"plan must be an acquisition plan or a plan name, got {type(plan).__name__}"
        )
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    seed = int(seed)

    preset_info = None
    if isinstance(truth_model, str):
        truth_model = preset(truth_model)
    if isinstance(truth_model, Preset):
        preset_info = truth_model.to_dict()
        truth_model = truth_model.truth(
            inst.channels or "mono", illuminant=inst.illuminant, camera=inst.camera
        )
    if not isinstance(truth_model, AbstractBRDF):
        raise ValueError(
            "truth_model must be a BRDF model, a Preset or a preset name, "
            f"got {type(truth_model).__name__}"
        )
    channels = _channels_of(truth_model, inst)
    n_ch = len(channels)

    streams = np.random.SeedSequence(seed).spawn(len(_STREAMS))
    rngs = {
        name: np.random.Generator(np.random.PCG64(s))
        for name, s in zip(_STREAMS, streams, strict=True)
    }

    # 1. geometry: nominal samples, jittered arms
    nominal = plan.samples()
    light, detector = plan.arms()
    sigma_j = inst.encoder_jitter_mrad * 1e-3
    if sigma_j > 0:
        wi_act, wo_act = plan.local(
            jitter_directions(light, sigma_j, rngs["jitter"]),
            jitter_directions(detector, sigma_j, rngs["jitter"]),
        )
    else:
        wi_act, wo_act = nominal.wi, nominal.wo

    # 5 (geometric part). what can be measured at all
    wi, wo = nominal.wi, nominal.wo
    measurable = nominal.valid.copy()
    if inst.grazing_limit_deg < 90.0:
        c = np.cos(np.deg2rad(inst.grazing_limit_deg))
        measurable &= (wi[:, 2] >= c) & (wo[:, 2] >= c)
    if inst.retro_blind_deg > 0.0:
        measurable &= np.sum(wi * wo, axis=1) < np.cos(np.deg2rad(inst.retro_blind_deg))
    if inst.photometric:
        measurable &= wi[:, 2] > COS_MIN
    rows = np.flatnonzero(measurable)

    # 2. the truth, averaged over the apertures
    f = _aperture_average(truth_model, wi_act[rows], wo_act[rows], inst, n_ch, progress)

    # 3–4. detector chain and calibration
    n = len(wi)
    values = np.full((n, n_ch), np.nan)
    sigma = np.full((n, n_ch), np.nan) if inst.noisy else None
    mask = np.zeros((n, n_ch), dtype=bool)
    n_positions = len(light)
    gain = 1.0 + inst.calibration_error * rngs["calibration"].standard_normal(n_ch)
    if inst.photometric:
        cos_act = np.maximum(wi_act[rows, 2], 0.0)
        v, s, ok, shots = _detector_chain(
            f, cos_act, wi[rows, 2], nominal.position[rows], n_positions, inst, rngs
        )
        values[rows] = np.where(ok, np.maximum(v, 0.0), np.nan) * gain  # the instrument clamps at 0
        if sigma is not None:
            sigma[rows] = np.where(ok, s, np.nan) * gain
        mask[rows] = ok
    else:
        values[rows] = f * gain if inst.calibration_error > 0 else f
        mask[rows] = True
        shots = np.zeros(n_positions, dtype=int)
        np.maximum.at(shots, nominal.position[rows], 1)

    # 4b. defects (off by default): a reciprocity break at grazing incidence, outliers,
    # the print quantum of a file
    defects: dict[str, Any] = {}
    if inst.grazing_gain != 1.0 or inst.grazing_offset != 0.0:
        rows_g = np.flatnonzero(mask.any(axis=1) & (wi[:, 2] <= np.cos(np.deg2rad(
            inst.grazing_defect_deg)) + 1e-12))
        values[rows_g] = np.maximum(values[rows_g] * inst.grazing_gain + inst.grazing_offset,
                                    0.0)
        defects["grazing_rows"] = rows_g.tolist()
    if inst.outlier_fraction > 0:
        measured = np.flatnonzero(mask.any(axis=1))
        rng = rngs["outliers"]
        bad = measured[rng.random(measured.size) < inst.outlier_fraction]
        u = rng.uniform(0.5, 1.0, bad.size) * rng.choice([-1.0, 1.0], bad.size)
        values[bad] *= (inst.outlier_factor ** u)[:, None]  # σ as for a good shot
        defects["outlier_rows"] = bad.tolist()
    if inst.print_quantum > 0:  # the file's print precision, last
        values = np.rint(values / inst.print_quantum) * inst.print_quantum

    # 6. budget
    budget = account(inst, light, detector, shots, inst.exposures_s())

    truth = truth_dict(truth_model)
    if preset_info is not None:
        truth["preset"] = preset_info
    metadata: dict[str, Any] = {
        "source": "brdffit.simulate",
        "provenance": (
            f"simulated by brdffit {__version__}: truth '{truth_model.NAME}'"
            + (f" (preset '{preset_info['name']}')" if preset_info else "")
            + f", plan '{plan.kind}', seed {seed}"
        ),
        "instrument": inst.to_dict(),
        "truth": truth,
        "seed": seed,
        "plan": plan.to_dict(),
        "budget": budget.to_dict(),
        "brdffit_version": __version__,
        **({"defects": defects} if defects else {}),
        **plan.metadata(),
    }
    return Measurement(
        wi=wi, wo=wo, values=values, sigma=sigma, channels=channels, mask=mask, metadata=metadata
    )


def budget_of(measurement: Measurement) -> Budget:
    """The :class:`Budget` stored in a simulated measurement's metadata."""
    try:
        d = dict(measurement.metadata["budget"])
    except (KeyError, TypeError):
        raise ValueError(
            "this measurement carries no simulation budget (metadata['budget'])"
        ) from None
    fields = {f.name for f in dataclasses.fields(Budget)}
    return Budget(**{k: v for k, v in d.items() if k in fields})
