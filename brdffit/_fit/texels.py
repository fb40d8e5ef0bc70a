"""Texel batches: one model fitted to every texel of a texture capture, results as maps.

A spatially varying material measured under N light/view pairs shared by every texel (a
camera and a set of lights over a flat sample, the geometry in each texel's local frame) is
a stack of values (H, W, N, C) on one geometry. :func:`fit_texels` fits each texel as
:func:`~brdffit.fit_many` fits the items of a stacked batch — the same compiled program
(:func:`.batch._many_body`: the start grid for blocks of texels, the pool of vectorised
solver lanes, the classic covariance s²(JᵀJ)⁻¹) — but keeps only the per-texel numbers
(parameters, standard errors, cost, steps, result code), streams the texels through it in
chunks of a fixed size (one compile, memory bounded by the chunk, two chunks in flight on
two threads) and never builds a per-texel geometry, residual vector or
:class:`~brdffit.FitResult`. The result, :class:`TexelFit`, holds numpy maps and writes
them as one multi-channel OpenEXR image (:meth:`TexelFit.to_exr`, :func:`read_texel_fit`).
"""

import dataclasses
import json
import os
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import jax.numpy as jnp
import numpy as np

from .._losses import floor_of
from .._measurement import Measurement
from .._models import AbstractBRDF, suggest
from .._xla import filter_jit
from .batch import _many_body, _pooled
from .defaults import BATCH_STARTS, MAX_WORKERS, POOL_LANES
from .exchange import lobe_permutations
from .preparation import FIT_OPTIONS, prepare
from .scale import free_scale_for
from .solver import RESULT_MESSAGES

# Texels per call of the compiled program: one compile for any texel count; two chunks in
# flight hold ~2 × 4 × chunk × N × C float64 values. bench: benchmarks/README.md, "Texel batches"
TEXEL_CHUNK = 4096
NOT_FITTED = -1  # result code of a texel with too few valid values to fit (never solved)
# The per-texel outputs of the batch program that the maps need (the rest — model values,
# residuals, covariances — is never formed: XLA drops what the program does not return).
_OUTPUTS = ("x", "se", "cost", "steps", "result", "finite", "n_fitted")
# Options of fit that make no sense for a texel batch (each with the reason).
_REFUSED = {
    "per_channel": "split the channels first",
    "pad_to": "every texel has the same N",
    "groups": "it belongs to fit's robust errors",
    "resamples": "it belongs to fit's resampled errors",
    "seed": "it belongs to fit's resampled errors",
}
EXR_FORMAT = "brdffit-texel-fit"
EXR_FORMAT_VERSION = 1


@dataclasses.dataclass
class TexelFit:
    """One model fitted to every texel: parameter, standard-error and status maps.

    Every map has the texture's shape ``shape`` ((H, W), or (B,) for a flat batch), with a
    last axis of C for a per-channel parameter of a C > 1 channel fit (``kd``, ``ks``).
    Parameters are in their model units (``units``; f_r in 1/sr), standard errors the
    classic ones, s²(JᵀJ)⁻¹ with s² = 1 for ``chi2`` and Σr²/(n − P) otherwise (Press et al.,
    *Numerical Recipes*, 3rd ed., §15.5–15.6), inf where the data do not determine a
    parameter. ``result`` holds the solver's code per texel (0 converged,
    :data:`~.solver.RESULT_MESSAGES`; :data:`NOT_FITTED` = −1: fewer valid values than free
    parameters, never solved, its maps NaN); ``converged`` is result 0 with a finite cost.
    """

    model: str
    shape: tuple[int, ...]
    channels: tuple[str, ...]
    params: dict[str, np.ndarray]  # free parameters only
    stderr: dict[str, np.ndarray]
    fixed: dict[str, float | np.ndarray]
    units: dict[str, str]
    cost: np.ndarray  # ½ Σ r² per texel
    n_steps: np.ndarray  # solver steps (rejected ones included)
    result: np.ndarray  # int32 codes
    converged: np.ndarray  # bool
    n_fitted: np.ndarray  # valid values fitted per texel
    loss: str
    solver: str = "lm"
    wall_time_s: float = 0.0

    @property
    def param_names(self) -> list[str]:
        """The fitted (free) parameters, in the model's order."""
        return list(self.params)

    def params_map(self, name: str, channel: str | int | None = None) -> np.ndarray:
        """The map of parameter ``name`` (shape ``shape``, or ``shape + (C,)`` for a
        per-channel one); ``channel`` (a name or index) picks one channel's map."""
        return self._pick(self.params, name, channel)

    def stderr_map(self, name: str, channel: str | int | None = None) -> np.ndarray:
        """The standard-error map of parameter ``name`` (as :meth:`params_map`)."""
        return self._pick(self.stderr, name, channel)

    def _pick(self, maps: dict, name: str, channel) -> np.ndarray:
        if name not in maps:
            fixed = " (it was held fixed)" if name in self.fixed else ""
            raise ValueError(f"no map of parameter '{name}'{fixed}{suggest(name, list(maps))}; "
                             f"the fitted parameters are: {', '.join(maps)}")
        a = maps[name]
        if channel is None:
            return a
        if a.ndim == len(self.shape):
            raise ValueError(f"parameter '{name}' is shared by the channels: no channel to pick")
        if isinstance(channel, str):
            if channel not in self.channels:
                raise ValueError(f"unknown channel '{channel}'; the channels are: "
                                 + ", ".join(self.channels))
            channel = self.channels.index(channel)
        return a[..., int(channel)]

    def message(self, code: int) -> str:
        """The sentence for a result code of :attr:`result`."""
        if int(code) == NOT_FITTED:
            return "not fitted: fewer valid values than free parameters."
        return RESULT_MESSAGES.get(int(code), f"unknown solver result {int(code)}") or (
            "converged.")

    def summary(self) -> str:
        """A few lines: model, texels converged, the median of each parameter map."""
        n = int(np.prod(self.shape))
        lines = [f"{self.model} fitted to {n} texels ({' × '.join(map(str, self.shape))}), "
                 f"loss {self.loss}: {int(self.converged.sum())} converged, "
                 f"{int((self.result == NOT_FITTED).sum())} not fitted, "
                 f"{self.wall_time_s:.3g} s"]
        ok = self.converged
        for name, a in self.params.items():
            v = a[ok] if ok.any() else a.reshape((n,) + a.shape[len(self.shape):])
            with np.errstate(all="ignore"):
                med = np.nanmedian(v, axis=0) if v.size else np.nan
            lines.append(f"  {name} [{self.units.get(name, '')}]: median "
                         + np.array2string(np.atleast_1d(med), precision=4))
        return "\n".join(lines)

    # -- OpenEXR ---------------------------------------------------------------------------
    def exr_channels(self) -> dict[str, np.ndarray]:
        """The maps as EXR channels (2-D arrays): one per parameter and colour channel
        (``kd.R``, ``kd.G``, ``kd.B`` for channels r, g, b, else ``kd.<channel>``; ``m``,
        ``eta``), the same under ``stderr.``, then ``cost``, ``n_steps``, ``result`` (the
        code + 1, so that NOT_FITTED is 0 in an unsigned channel), ``converged`` and
        ``n_fitted``. A flat batch (B,) is one row of B pixels."""
        img = self.shape if len(self.shape) == 2 else (1, int(np.prod(self.shape)))
        names = _exr_channel_names(self.channels)
        out: dict[str, np.ndarray] = {}
        for prefix, maps in (("", self.params), ("stderr.", self.stderr)):
            for name, a in maps.items():
                if a.ndim == len(self.shape):
                    out[prefix + name] = a.reshape(img)
                else:
                    for j, ch in enumerate(names):
                        out[f"{prefix}{name}.{ch}"] = a[..., j].reshape(img)
        out["cost"] = self.cost.reshape(img)
        out["n_steps"] = self.n_steps.astype(np.uint32).reshape(img)
        out["result"] = (self.result + 1).astype(np.uint32).reshape(img)
        out["converged"] = self.converged.astype(np.uint32).reshape(img)
        out["n_fitted"] = self.n_fitted.astype(np.uint32).reshape(img)
        return out

    def to_exr(self, path, *, overwrite: bool = False) -> None:
        """Write the maps as one single-part OpenEXR image (:meth:`exr_channels`): values
        as FLOAT (float32: OpenEXR has no 64-bit float pixels, so parameters come back to
        float32 precision), counts and flags as UINT. The header holds the model, loss,
        solver, channels, units, the fixed values, the map shape and how ``result`` is
        stored (attributes ``brdffit_*``, JSON strings). Written atomically; an existing
        file is replaced only with ``overwrite``."""
        from .._io.exr import write_exr_image

        header = {
            "brdffit_format": EXR_FORMAT,
            "brdffit_format_version": str(EXR_FORMAT_VERSION),
            "brdffit_model": self.model, "brdffit_loss": self.loss,
            "brdffit_solver": self.solver,
            "brdffit_channels": list(self.channels),
            "brdffit_shape": list(self.shape),
            "brdffit_params": {k: ("per_channel" if a.ndim > len(self.shape) else "shared")
                               for k, a in self.params.items()},
            "brdffit_units": self.units,
            "brdffit_fixed": {k: np.asarray(v).tolist() for k, v in self.fixed.items()},
            "brdffit_pixel_type": "float32 (FLOAT) for parameters, stderr and cost; uint32 "
                                  "(UINT) for n_steps, result (code + 1; 0 = not fitted), "
                                  "converged, n_fitted",
            "brdffit_wall_time_s": str(self.wall_time_s),
        }
        write_exr_image(path, self.exr_channels(), header, overwrite=overwrite)


def _exr_channel_names(channels: tuple[str, ...]) -> list[str]:
    """EXR names of the colour channels: R, G, B for r, g, b (what viewers show as colour),
    otherwise the channel names themselves."""
    if [c.lower() for c in channels] == ["r", "g", "b"]:
        return ["R", "G", "B"]
    return list(channels)


def read_texel_fit(path) -> TexelFit:
    """Read a :class:`TexelFit` written by :meth:`TexelFit.to_exr` (maps as float64 arrays
    of the float32 values stored; counts and flags exactly)."""
    from .._io._common import FormatError
    from .._io.exr import read_exr_image

    chans, head = read_exr_image(path, with_header=True)
    if head.get("brdffit_format") != EXR_FORMAT:
        raise FormatError(f"not a brdffit texel fit (header brdffit_format is "
                          f"{head.get('brdffit_format')!r}, expected {EXR_FORMAT!r})", path)
    version = head.get("brdffit_format_version", "0")
    if not version.isdigit() or int(version) > EXR_FORMAT_VERSION:
        raise FormatError(f"brdffit_format_version {version} is newer than this brdffit", path)
    try:
        meta = {k: json.loads(head[f"brdffit_{k}"]) for k in
                ("channels", "shape", "params", "units", "fixed")}
    except (KeyError, json.JSONDecodeError) as e:
        raise FormatError(f"damaged brdffit texel-fit header ({e})", path) from None
    shape = tuple(int(s) for s in meta["shape"])
    channels = tuple(meta["channels"])
    names = _exr_channel_names(channels)

    def grab(name, dtype=np.float64):
        if name not in chans:
            raise FormatError(f"lacks the channel {name!r}", path)
        return np.asarray(chans[name]).astype(dtype).reshape(shape)

    params, stderr = {}, {}
    for prefix, maps in (("", params), ("stderr.", stderr)):
        for k, kind in meta["params"].items():
            maps[k] = (grab(prefix + k) if kind == "shared" else
                       np.stack([grab(f"{prefix}{k}.{ch}") for ch in names], axis=-1))
    fixed = {k: (float(v) if np.ndim(v) == 0 else np.asarray(v, float))
             for k, v in meta["fixed"].items()}
    return TexelFit(
        model=head["brdffit_model"], shape=shape, channels=channels, params=params,
        stderr=stderr, fixed=fixed, units=meta["units"], cost=grab("cost"),
        n_steps=grab("n_steps", np.int64).astype(np.int32),
        result=(grab("result", np.int64) - 1).astype(np.int32),
        converged=grab("converged", np.uint32) != 0,
        n_fitted=grab("n_fitted", np.int64).astype(np.int32),
        loss=head.get("brdffit_loss", ""), solver=head.get("brdffit_solver", "lm"),
        wall_time_s=float(head.get("brdffit_wall_time_s", "0") or 0.0))


# --- the program -------------------------------------------------------------------------
@filter_jit
def _program_texels(cfg, base, shared, y, sigma, mask, weight, grid_u, extra_u, lanes: int):
    """:func:`.batch._many_body` over one chunk of texels (y, mask (L, N, C); σ likewise or
    None; the shared weights (N, C)), returning only :data:`_OUTPUTS`."""
    batched = {"y": y, "sigma": jnp.ones_like(y) if sigma is None else sigma,
               "weight": jnp.broadcast_to(weight, y.shape), "mask": mask}
    out = _many_body(cfg, base, shared, batched, grid_u, extra_u, 1, lanes)
    return {k: out[k] for k in _OUTPUTS}


# --- the public function -----------------------------------------------------------------
def _geometry_of(geometry, n_channels: int, channels) -> Measurement:
    """The shared geometry as a Measurement (values 1: a placeholder the fit never reads)."""
    if isinstance(geometry, Measurement):
        if geometry.n_channels != n_channels:
            raise ValueError(f"values have {n_channels} channels but the geometry measurement "
                             f"has {geometry.n_channels} {geometry.channels}")
        return Measurement(wi=geometry.wi, wo=geometry.wo,
                           values=np.ones(geometry.values.shape), channels=geometry.channels,
                           mask=geometry.mask, metadata=geometry.metadata)
    try:
        wi, wo = (np.asarray(a, dtype=float) for a in geometry)
    except (TypeError, ValueError):
        raise ValueError("geometry must be a brdffit.Measurement or a pair (wi, wo) of (N, 3) "
                         f"unit vectors, got {type(geometry).__name__}") from None
    for name, w in (("wi", wi), ("wo", wo)):
        if w.ndim != 2 or w.shape[1] != 3 or w.shape != wi.shape:
            raise ValueError(f"geometry: {name} must have shape (N, 3) like wi, got {w.shape}")
        bad = ~np.all(np.isfinite(w), axis=1)
        if bad.any():
            raise ValueError(f"geometry: {name}[{int(np.argmax(bad))}] = "
                             f"{w[int(np.argmax(bad))]} is not finite")
    if channels is None:
        channels = (("r", "g", "b") if n_channels == 3 else ("brdf",) if n_channels == 1
                    else tuple(f"c{j}" for j in range(n_channels)))
    try:
        return Measurement(wi=wi, wo=wo, values=np.ones((wi.shape[0], n_channels)),
                           channels=tuple(channels))
    except ValueError as e:
        raise ValueError(f"geometry: {e}") from None


def _per_texel(name: str, a, shape: tuple, n: int, c: int, dtype) -> np.ndarray | None:
    """``a`` (None, or broadcastable to the texels' (B, N, C)) as (B, N, C); ValueError
    naming the argument otherwise."""
    if a is None:
        return None
    arr = np.asarray(a, dtype=dtype)
    try:
        return np.broadcast_to(arr, shape + (n, c)).reshape(-1, n, c)
    except ValueError:
        raise ValueError(f"{name} must be broadcastable to the values' shape "
                         f"{shape + (n, c)}, e.g. ({n}, {c}) shared by every texel; got "
                         f"{arr.shape}") from None


def fit_texels(geometry, values, model: str | AbstractBRDF = "cook-torrance", *,
               sigma=None, mask=None, channels=None, chunk: int = TEXEL_CHUNK,
               lanes: int = POOL_LANES, workers: int | None = None, **options) -> TexelFit:
    """Fit one model to every texel of a texture capture sharing one geometry.

    ``geometry``: the N direction pairs every texel was measured at, in the local frame
    (z = normal): a :class:`~brdffit.Measurement` (its directions, channels and mask; its
    values are not used) or a pair ``(wi, wo)`` of (N, 3) unit vectors (``channels`` then
    names the C channels; default r, g, b for C = 3). ``values``: f_r in 1/sr, shape
    (H, W, N, C) for a texture or (B, N, C) for a flat batch; ``sigma`` (optional) and
    ``mask`` (optional, True = fit) broadcast to the same shape, e.g. (N, C) for all texels.
    Non-finite values are not fitted (nor, for the log losses, values ≤ 0); a texel left
    with no more valid values than free parameters is not solved (result
    :data:`NOT_FITTED`, NaN maps).

    ``options`` are those of :func:`~brdffit.fit_many` (``loss``, ``fixed``, ``init``,
    ``starts`` (default 1, the best grid point), ``max_theta``, ``weights`` shared by all
    texels, ``solver``, ``rtol``, ``atol``, ``max_steps``, ``subsample``), and every texel is
    fitted exactly as ``fit_many(geometry, model, values=...)`` fits that item: the same
    compiled program, so the same parameters to rounding. The standard errors are the
    classic ones. The values must be f_r (``scale='known'``).

    Texels run through the program in chunks of ``chunk`` (the last padded by repeating a
    texel), each chunk's solves in a pool of ``lanes`` vectorised lanes; ``workers``
    threads (default: ``MAX_WORKERS`` or the CPUs, whichever is fewer) run chunks at once.
    One program is compiled per (model, options, N, C, chunk), whatever the texel count.
    Returns a :class:`TexelFit` of numpy maps.
    """
    t0 = time.perf_counter()
    if workers is None:
        workers = max(1, min(MAX_WORKERS, os.cpu_count() or 1))
    for name, value, least in (("chunk", chunk, 1), ("lanes", lanes, 1),
                               ("workers", workers, 1)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < least:
            raise ValueError(f"{name} must be a whole number ≥ {least}, got {value!r}")
    vals = np.asarray(values, dtype=float)
    if vals.ndim not in (3, 4) or 0 in vals.shape:
        raise ValueError("values must have shape (H, W, N, C) (a texture) or (B, N, C) (a "
                         f"flat batch of texels), got {vals.shape}")
    shape, (n, c) = vals.shape[:-2], vals.shape[-2:]
    geo = _geometry_of(geometry, c, channels)
    if geo.n_samples != n:
        raise ValueError(f"values have {n} direction pairs per texel (axis −2 of "
                         f"{vals.shape}) but the geometry has {geo.n_samples}")
    options = dict(options)
    for k, why in _REFUSED.items():
        if options.pop(k, None) not in (None, False):
            raise ValueError(f"fit_texels does not take {k}=...: {why}")
    errors = options.pop("errors", None)
    if errors is not None and str(errors).strip().lower() != "classic":
        raise ValueError(f"fit_texels reports classic errors only (errors='classic'), got "
                         f"errors={errors!r}")
    scale, albedo = options.pop("scale", "auto"), options.pop("albedo", None)
    if free_scale_for(geo, scale, albedo, model, options.get("fixed")):
        raise ValueError("fit_texels fits f_r values in 1/sr (scale='known'); a measurement "
                         "of unknown scale needs fit or fit_many")
    unknown = set(options) - FIT_OPTIONS
    if unknown:
        k = sorted(unknown)[0]
        raise ValueError(f"unknown fit option '{k}'{suggest(k, FIT_OPTIONS)}; the options are: "
                         + ", ".join(sorted(FIT_OPTIONS - set(_REFUSED))))
    if options.get("starts") is None and options.get("init") is None:
        options["starts"] = BATCH_STARTS
    flat = vals.reshape(-1, n, c)
    sig = _per_texel("sigma", sigma, shape, n, c, float)
    if sig is not None:
        ok = ~np.isfinite(flat) | (np.isfinite(sig) & (sig > 0))
        if not ok.all():
            i = int(np.argmax(~ok.reshape(flat.shape[0], -1).all(axis=1)))
            raise ValueError(f"sigma must be finite and > 0 where values are fitted (texel "
                             f"{np.unravel_index(i, shape)})")
    user_mask = _per_texel("mask", mask, shape, n, c, bool)

    # One problem from the shared geometry: the static configuration, the starts, the
    # shared weights and geometry (and every option checked as fit checks it).
    proto = Measurement(wi=geo.wi, wo=geo.wo, values=geo.values,
                        sigma=None if sig is None else np.ones((n, c)), channels=geo.channels,
                        mask=geo.mask, metadata=geo.metadata)
    prob = prepare(proto, model, **options)
    cfg = dataclasses.replace(prob.cfg, shared_geometry=True)
    shared_mask = np.asarray(prob.mask)  # the geometry's mask and max_theta
    loss = prob.loss
    weight = np.asarray(prob.data.weight)
    shared = {"g": prob.data.g, "cos_i": prob.data.cos_i}
    k_lanes = int(lanes)
    if not _pooled(cfg, k_lanes):
        raise ValueError(
            f"fit_texels solves texels whose starts run on all their values: N·C = {n * c} "
            f"exceeds subsample={cfg.n_sub}, or no parameter is free; use fit_many")

    def texel_mask(rows) -> np.ndarray:
        """The fitted values of the texels ``rows`` (a slice or index array) (k, N, C)."""
        m = np.isfinite(flat[rows]) & shared_mask
        if user_mask is not None:
            m &= user_mask[rows]
        if loss.positive_data:
            with np.errstate(invalid="ignore"):
                m &= flat[rows] > 0
        return m

    b = flat.shape[0]
    n_fit = np.empty(b, np.int64)
    step = 65536
    for i in range(0, b, step):  # the valid values per texel, without a (B, N, C) mask
        n_fit[i:i + step] = texel_mask(slice(i, i + step)).reshape(-1, n * c).sum(axis=1)
    todo = np.flatnonzero(n_fit > cfg.n_free)
    size = int(min(chunk, max(len(todo), 1)))
    parts = [todo[i:i + size] for i in range(0, len(todo), size)]

    def run(idx: np.ndarray) -> dict:
        pad = size - len(idx)
        rows = np.concatenate([idx, np.repeat(idx[-1:], pad)]) if pad else idx
        y, m = flat[rows], texel_mask(rows)
        if loss.floored:  # each texel's floor (log-floor) or scale (robust losses), as fit
            s = np.stack([np.broadcast_to(floor_of(v, k, loss, geo.wi, geo.wo), (n, c))
                          for v, k in zip(y, m, strict=True)])
        else:
            s = None if sig is None else np.where(m, sig[rows], 1.0)
        out = _program_texels(cfg, prob.base, shared, jnp.asarray(np.where(m, y, 1.0)),
                              None if s is None else jnp.asarray(s), jnp.asarray(m),
                              jnp.asarray(weight), prob.grid_u, prob.extra_u, k_lanes)
        return {k: np.asarray(v)[: len(idx)] for k, v in out.items()}

    p = cfg.n_free
    x = np.full((b, p), np.nan)
    se = np.full((b, p), np.nan)
    cost = np.full(b, np.nan)
    steps = np.zeros(b, np.int32)
    code = np.full(b, NOT_FITTED, np.int32)
    finite = np.zeros(b, bool)
    lock = threading.Lock()

    def run_into(idx):
        out = run(idx)
        with lock:
            x[idx], se[idx], cost[idx] = out["x"], out["se"], out["cost"]
            steps[idx], code[idx], finite[idx] = out["steps"], out["result"], out["finite"]

    if len(parts) == 1 or workers == 1:
        for idx in parts:
            run_into(idx)
    elif parts:  # concurrent first calls compile the program once (jax's compile cache)
        with ThreadPoolExecutor(max_workers=min(workers, len(parts))) as ex:
            list(ex.map(run_into, parts))
    perm = lobe_permutations(cfg, np.nan_to_num(x))
    if perm is not None:  # identical lobes listed narrowest first, as fit_many lists them
        rows_i = np.arange(b)[:, None]
        x, se = x[rows_i, perm], se[rows_i, perm]
    params, stderr = {}, {}
    for s in cfg.slots:
        seg = slice(s.start, s.start + s.size)
        tail = (c,) if s.channelled else ()
        params[s.name] = x[:, seg].reshape(shape + tail)
        stderr[s.name] = se[:, seg].reshape(shape + tail)
    fixed = {k: (float(v) if np.ndim(v) == 0 else np.asarray(v, float))
             for k, v in prob.fixed.items()}
    return TexelFit(
        model=cfg.cls.NAME, shape=tuple(shape), channels=prob.channels, params=params,
        stderr=stderr, fixed=fixed, units={pp.name: pp.unit for pp in cfg.cls.PARAMS},
        cost=cost.reshape(shape), n_steps=steps.reshape(shape), result=code.reshape(shape),
        converged=(finite & (code == 0)).reshape(shape),
        n_fitted=n_fit.astype(np.int32).reshape(shape), loss=loss.name, solver=cfg.solver,
        wall_time_s=time.perf_counter() - t0)
