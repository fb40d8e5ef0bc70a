"""Figures of a measurement and its fit, for notebooks and reports (matplotlib, Agg canvas).

Every function returns a :class:`matplotlib.figure.Figure` built on the Agg canvas, without
pyplot: nothing here changes the user's backend or keeps figures alive in a global
registry (a notebook displays a returned figure; ``fig.savefig(path)`` writes it).
Angles are plotted in degrees, BRDF values in 1/sr.

``result`` arguments take a :class:`~brdffit.FitResult` (its ``model``, ``residuals``,
``loss``, ``correlation`` are used); ``plot_in_plane`` also takes a bare model.
"""

import functools
import math
from statistics import NormalDist

import numpy as np

from ._geometry import to_half_diff_np
from ._measurement import Measurement

IN_PLANE_TOL_DEG = 3.0  # |φo − φi − 180°| (or |φo − φi|) for a sample to count as in-plane
INCIDENCE_GROUP_DEG = 1.0  # incidence angles are grouped to this resolution
MIN_PANEL_SAMPLES = 3  # an incidence angle gets a panel with at least this many samples
NORMAL_VIEW_DEG = 0.5  # θo at most this: viewed along the normal, in every in-plane slice
QQ_POINTS = 2000  # at most this many quantiles in the QQ plot
_CHANNEL_COLOURS = {"r": "tab:red", "g": "tab:green", "b": "tab:blue"}


@functools.cache
def _notebook_figure_class():
    """A Figure subclass, made once (matplotlib is imported only when a plot is drawn)."""
    from matplotlib.figure import Figure

    class NotebookFigure(Figure):
        """A Figure that Jupyter displays as PNG even before pyplot set up its inline hook."""

        def _repr_png_(self) -> bytes:
            import io

            buf = io.BytesIO()
            self.savefig(buf, format="png")
            return buf.getvalue()

    return NotebookFigure


def _figure(width: float, height: float):
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    fig = _notebook_figure_class()(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _model_of(result):
    """What is drawn against the measured values: a result's signal model (its BRDF, times
    the fitted scale for data of unknown scale), or a model as given."""
    return getattr(result, "signal_model", getattr(result, "model", result))


def _channel_indices(channels, channel) -> list[int]:
    """Which channels to draw: all of ≤ 3, else the middle one; or the named/indexed one."""
    if channel is None:
        return list(range(len(channels))) if len(channels) <= 3 else [len(channels) // 2]
    if isinstance(channel, (int, np.integer)):
        if not 0 <= channel < len(channels):
            raise ValueError(f"channel index {channel} out of range 0..{len(channels) - 1}")
        return [int(channel)]
    if channel not in channels:
        raise ValueError(f"no channel '{channel}'; the channels are: {', '.join(channels)}")
    return [list(channels).index(channel)]


def _colour(name: str, k: int) -> str:
    return _CHANNEL_COLOURS.get(name.lower(), f"C{k}")


def _eval_model(model, wi, wo) -> np.ndarray:
    """(M, C) model values (jit-compiled for registry models, see ``_render.evaluator``)."""
    from ._render import evaluator

    evaluate, _ = evaluator(model)
    return evaluate(np.asarray(wi, dtype=float), np.asarray(wo, dtype=float))


def _half_diff(measurement: Measurement):
    """(θh, θd, φd) in radians, in numpy (no per-call JAX dispatch for a figure)."""
    return to_half_diff_np(measurement.wi, measurement.wo)


def residuals_of(measurement: Measurement, result) -> np.ndarray:
    """(N, C) fit residuals in the loss's units, NaN where masked.

    ``result.residuals`` when it matches the measurement's shape, otherwise recomputed
    from ``result.model`` and ``result.loss`` (unit sample weights).
    """
    r = getattr(result, "residuals", None)
    if r is not None and np.shape(r) == measurement.values.shape:
        return np.asarray(r, dtype=float)
    from ._losses import LOSSES

    loss = LOSSES[getattr(result, "loss", "relative")]
    f = _eval_model(_model_of(result), measurement.wi, measurement.wo)
    f = np.broadcast_to(f, measurement.values.shape)
    sigma = measurement.sigma if measurement.sigma is not None else np.ones_like(f)
    cos_i = np.broadcast_to(measurement.wi[:, 2:3], f.shape)
    r = np.asarray(loss.residual(f, measurement.values, sigma, cos_i, np.ones_like(f)))
    ok = measurement.mask & (measurement.values > 0 if loss.positive_data else True)
    return np.where(ok, r, np.nan)


def normalised_residuals(measurement: Measurement, result) -> np.ndarray:
    """Residuals in units of their noise: as is for a noise-normalised loss (chi2), else
    divided by the residual standard deviation s = √(Σ r² / (n − p))."""
    from ._losses import LOSSES

    r = residuals_of(measurement, result)
    loss = LOSSES.get(getattr(result, "loss", "relative"))
    if loss is not None and loss.noise_normalised:
        return r
    finite = r[np.isfinite(r)]
    dof = max(finite.size - int(getattr(result, "n_params", 0) or 0), 1)
    s = math.sqrt(float(np.sum(finite**2)) / dof) if finite.size else 1.0
    return r / (s if s > 0 else 1.0)


def _residual_label(result) -> str:
    from ._losses import LOSSES

    loss = LOSSES.get(getattr(result, "loss", ""))
    if loss is None:
        return "residual"
    unit = "σ" if loss.noise_normalised else ("1/sr" if loss.name == "absolute" else "1")
    return f"residual, {loss.name}: {loss.description} [{unit}]"


# -- in-plane slices -----------------------------------------------------------------------
def in_plane_groups(measurement: Measurement, tol_deg: float = IN_PLANE_TOL_DEG):
    """In-plane samples grouped by incidence angle.

    Returns a list of (θi° , φi (rad), sample indices, signed θo°) with θo > 0 on the
    specular side (φo ≈ φi + 180°) and < 0 on the light's side (φo ≈ φi).
    """
    ti, pi, to, po = measurement.spherical()
    dphi = np.angle(np.exp(1j * (po - pi)))  # wrapped to (−π, π]
    tol = np.deg2rad(tol_deg)
    forward = np.abs(np.abs(dphi) - math.pi) <= tol
    backward = np.abs(dphi) <= tol
    normal = to <= np.deg2rad(NORMAL_VIEW_DEG)  # θo ≈ 0: the azimuth is undefined
    keep = (forward | backward | normal) & measurement.mask.any(axis=1)
    signed = np.rad2deg(np.where(backward & ~forward, -to, to))
    key = np.round(np.rad2deg(ti) / INCIDENCE_GROUP_DEG) * INCIDENCE_GROUP_DEG
    groups = []
    for k in np.unique(key[keep]):
        idx = np.flatnonzero(keep & (key == k))
        if idx.size >= MIN_PANEL_SAMPLES:
            groups.append((float(k), float(np.median(pi[idx])), idx, signed[idx]))
    return groups


def plot_in_plane(
    measurement: Measurement,
    result=None,
    channel=None,
    max_panels: int = 9,
    tol_deg: float = IN_PLANE_TOL_DEG,
):
    """Specular-plane slices: measured f_r (± σ) against θo, with the fitted curve.

    One panel per incidence angle θi (at most ``max_panels``, evenly chosen). θo is signed:
    positive on the specular side, so the mirror peak sits at θo = +θi. ``result`` is a
    FitResult or any model ``f(wi, wo)`` (or None for data only).
    """
    from ._geometry import spherical_to_direction

    groups = in_plane_groups(measurement, tol_deg)
    chans = _channel_indices(measurement.channels, channel)
    model = _model_of(result) if result is not None else None
    if len(groups) > max_panels:
        pick = np.unique(np.round(np.linspace(0, len(groups) - 1, max_panels)).astype(int))
        groups = [groups[i] for i in pick]
    n = max(len(groups), 1)
    cols = min(n, 3)
    rows = math.ceil(n / cols)
    fig = _figure(4.0 * cols, 3.2 * rows)
    axes = fig.subplots(rows, cols, squeeze=False)
    if not groups:
        ax = axes[0, 0]
        ax.text(0.5, 0.5, "no in-plane samples in this measurement", ha="center", va="center",
                transform=ax.transAxes)
        ax.set_xlabel("θo (°), + on the specular side")
        ax.set_ylabel("f_r (1/sr)")
    positive = []
    for ax, (theta_i, phi_i, idx, signed) in zip(axes.ravel(), groups, strict=False):
        order = np.argsort(signed)
        idx, signed = idx[order], signed[order]
        for k, j in enumerate(chans):
            ok = measurement.mask[idx, j]
            y = measurement.values[idx, j]
            yerr = None if measurement.sigma is None else measurement.sigma[idx, j][ok]
            name = measurement.channels[j]
            ax.errorbar(signed[ok], y[ok], yerr=yerr, fmt="o", ms=3, capsize=2, lw=0.8,
                        color=_colour(name, k), alpha=0.8, label=f"measured {name}")
            positive.append(y[ok][y[ok] > 0])
        if model is not None:
            th = np.linspace(-89.0, 89.0, 357)
            wi = np.asarray(spherical_to_direction(np.full(th.shape, np.deg2rad(theta_i)),
                                                   np.full(th.shape, phi_i)))
            phi_o = np.where(th >= 0, phi_i + math.pi, phi_i)
            wo = np.asarray(spherical_to_direction(np.deg2rad(np.abs(th)), phi_o))
            f = _eval_model(model, wi, wo)
            for k, j in enumerate(chans):
                jj = j if f.shape[1] > 1 else 0
                label = f"fit {measurement.channels[j]}" if k == 0 or f.shape[1] > 1 else None
                ax.plot(th, f[:, jj], "-", lw=1.3, color=_colour(measurement.channels[j], k),
                        label=label)
                positive.append(f[:, jj][f[:, jj] > 0])
        ax.axvline(theta_i, color="0.6", lw=0.7, ls=":")
        ax.set_title(f"θi = {theta_i:g}°")
        ax.set_xlabel("θo (°), + on the specular side")
        ax.set_ylabel("f_r (1/sr)")
        ax.set_xlim(-90, 90)
    vals = np.concatenate(positive) if positive else np.array([])
    if vals.size and vals.max() / max(vals.min(), 1e-300) > 100:
        for ax in axes.ravel()[: len(groups)]:
            ax.set_yscale("log")
    for ax in axes.ravel()[len(groups):] if groups else axes.ravel()[1:]:
        ax.set_visible(False)
    if groups:
        axes[0, 0].legend(fontsize="small")
    fig.suptitle("in-plane (specular-plane) slices")
    return fig


# -- residuals --------------------------------------------------------------------------------
def plot_residuals(measurement: Measurement, result, channel=None):
    """Residuals against θh and θd (degrees), one colour per channel."""
    r = residuals_of(measurement, result)
    th, td, _ = _half_diff(measurement)
    chans = _channel_indices(measurement.channels, channel)
    fig = _figure(10.0, 3.8)
    axes = fig.subplots(1, 2, sharey=True)
    for ax, angle, label in ((axes[0], th, "θh (°)"), (axes[1], td, "θd (°)")):
        for k, j in enumerate(chans):
            ok = np.isfinite(r[:, j])
            ax.plot(np.rad2deg(angle[ok]), r[ok, j], ".", ms=2.5, alpha=0.5,
                    color=_colour(measurement.channels[j], k), label=measurement.channels[j])
        ax.axhline(0.0, color="k", lw=0.8)
        ax.set_xlabel(label)
    axes[0].set_ylabel(_residual_label(result))
    if len(chans) > 1:
        axes[1].legend(fontsize="small", markerscale=3)
    fig.suptitle("residuals against the half and difference angles")
    return fig


def plot_residual_image(measurement: Measurement, result, bins: int = 30, channel=None):
    """Mean residual over a θh × θd grid (degrees), diverging colours; empty bins blank."""
    r = residuals_of(measurement, result)
    th, td, _ = _half_diff(measurement)
    chans = _channel_indices(measurement.channels, channel)
    sub = r[:, chans]
    n_ok = np.isfinite(sub).sum(axis=1)
    rr = np.where(n_ok > 0, np.nansum(sub, axis=1) / np.maximum(n_ok, 1), np.nan)  # channel mean
    ok = np.isfinite(rr)
    edges = np.linspace(0.0, 90.0, bins + 1)
    s, _, _ = np.histogram2d(np.rad2deg(th[ok]), np.rad2deg(td[ok]), [edges, edges], weights=rr[ok])
    c, _, _ = np.histogram2d(np.rad2deg(th[ok]), np.rad2deg(td[ok]), [edges, edges])
    mean = np.where(c > 0, s / np.maximum(c, 1), np.nan)
    lim = float(np.nanmax(np.abs(mean))) if np.isfinite(mean).any() else 1.0
    fig = _figure(5.6, 4.6)
    ax = fig.subplots()
    im = ax.imshow(mean.T, origin="lower", extent=(0, 90, 0, 90), cmap="RdBu_r",
                   vmin=-lim, vmax=lim, aspect="auto", interpolation="nearest")
    ax.set_xlabel("θh (°)")
    ax.set_ylabel("θd (°)")
    names = ", ".join(measurement.channels[j] for j in chans)
    ax.set_title(f"mean residual per (θh, θd) bin ({names})")
    fig.colorbar(im, ax=ax, label=_residual_label(result))
    return fig


def plot_residual_histogram(measurement: Measurement, result):
    """Histogram of the normalised residuals with the N(0, 1) density, and a normal QQ plot."""
    z = normalised_residuals(measurement, result)
    z = z[np.isfinite(z)]
    fig = _figure(10.0, 3.8)
    ax_h, ax_q = fig.subplots(1, 2)
    nd = NormalDist()
    if z.size:
        lim = max(4.0, float(np.percentile(np.abs(z), 99.5)))
        ax_h.hist(np.clip(z, -lim, lim), bins=60, range=(-lim, lim), density=True,
                  color="0.6", label=f"residuals (n = {z.size})")
        x = np.linspace(-lim, lim, 400)
        ax_h.plot(x, np.exp(-0.5 * x * x) / math.sqrt(2 * math.pi), "k-", lw=1.2, label="N(0, 1)")
        zs = np.sort(z)
        if zs.size > QQ_POINTS:
            zs = zs[np.round(np.linspace(0, zs.size - 1, QQ_POINTS)).astype(int)]
            pos = np.linspace(0, z.size - 1, QQ_POINTS)
        else:
            pos = np.arange(zs.size)
        p = (pos + 0.5) / z.size
        q = np.array([nd.inv_cdf(float(v)) for v in p])
        ax_q.plot(q, zs, ".", ms=3)
        m = max(abs(q).max(), 1.0)
        ax_q.plot([-m, m], [-m, m], "k--", lw=1.0, label="y = x")
        ax_h.legend(fontsize="small")
        ax_q.legend(fontsize="small")
    ax_h.set_xlabel("normalised residual (σ)")
    ax_h.set_ylabel("density (1/σ)")
    ax_q.set_xlabel("normal quantile (σ)")
    ax_q.set_ylabel("residual quantile (σ)")
    ax_h.set_title("distribution of normalised residuals")
    ax_q.set_title("normal QQ plot")
    return fig


# -- parameters ---------------------------------------------------------------------------------
def plot_correlation(result):
    """The fitted parameters' correlation matrix (−1 … 1), annotated."""
    corr = np.asarray(result.correlation, dtype=float)
    labels = list(getattr(result, "param_labels", None) or [f"p{i}" for i in range(corr.shape[0])])
    p = corr.shape[0]
    size = max(3.6, 0.55 * p + 2.4)
    fig = _figure(size + 1.0, size)
    ax = fig.subplots()
    im = ax.imshow(corr, cmap="RdBu_r", vmin=-1, vmax=1)
    ax.set_xticks(range(p), labels, rotation=45, ha="right")
    ax.set_yticks(range(p), labels)
    if p <= 12:
        for i in range(p):
            for j in range(p):
                v = corr[i, j]
                if np.isfinite(v):
                    ax.text(j, i, f"{v:.2f}", ha="center", va="center", fontsize=8,
                            color="w" if abs(v) > 0.6 else "k")
    ax.set_xlabel("parameter")
    ax.set_ylabel("parameter")
    ax.set_title(f"parameter correlation ({getattr(result, 'model_name', '')})")
    fig.colorbar(im, ax=ax, label="correlation coefficient (1)")
    return fig


# -- renders -------------------------------------------------------------------------------------
def plot_sphere(renders, titles=None, delta_e=None, exposure: float = 1.0):
    """Sphere renders side by side (tone-mapped sRGB), optionally with ΔE2000 maps.

    ``renders``: a SphereRender, a sequence of them, or a mapping title → SphereRender.
    ``delta_e``: a DeltaE or a mapping title → DeltaE, drawn after the renders with a
    colour bar in ΔE00 units.
    """
    from ._render import DeltaE, SphereRender, percent_text, tone_map

    if isinstance(renders, SphereRender):
        renders = [renders]
    if isinstance(renders, dict):
        titles, renders = list(renders), list(renders.values())
    renders = list(renders)
    titles = list(titles) if titles is not None else [r.lighting for r in renders]
    if isinstance(delta_e, DeltaE):
        delta_e = {"ΔE00": delta_e}
    delta_e = dict(delta_e or {})
    n = len(renders) + len(delta_e)
    cols = min(n, 4)
    rows = math.ceil(n / cols)
    fig = _figure(3.2 * cols, 3.3 * rows)
    axes = fig.subplots(rows, cols, squeeze=False).ravel()
    for ax, r, t in zip(axes, renders, titles, strict=False):
        ax.imshow(tone_map(r, exposure), interpolation="nearest", extent=(-1, 1, -1, 1))
        cov = r.coverage()
        ax.set_title(t + ("" if cov >= 1 else f"\n({percent_text(cov)} of the sphere has data)"),
                     fontsize="small")
    for ax, (t, de) in zip(axes[len(renders):], delta_e.items(), strict=False):
        vmax = max(float(np.nanpercentile(de.image, 99)) if de.n_pixels else 1.0, 1.0)
        im = ax.imshow(de.image, cmap="magma", vmin=0, vmax=vmax, interpolation="nearest",
                       extent=(-1, 1, -1, 1))
        ax.set_title(f"{t}: mean {de.mean:.2f}, p95 {de.p95:.2f}", fontsize="small")
        fig.colorbar(im, ax=ax, label="ΔE00 (CIEDE2000)", shrink=0.8)
    for ax in axes[:n]:
        ax.set_xlabel("x (sphere radii)")
        ax.set_ylabel("y (sphere radii)")
    for ax in axes[n:]:
        ax.set_visible(False)
    return fig
