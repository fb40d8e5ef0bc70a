"""Figures of an inspection: reciprocity ratios by θi, the (θh, θd) coverage, outliers."""

import pathlib

import numpy as np


def inspection_figures(report, measurement, folder) -> list[pathlib.Path]:
    """Write ``reciprocity.png``, ``coverage.png`` (and ``outliers.png`` when there are
    outliers) into ``folder`` (created); returns the paths written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = pathlib.Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    written = []

    fig, ax = plt.subplots(figsize=(6, 4))
    for ch in sorted({r["channel"] for r in report.reciprocity["bins"]}):
        rows = [r for r in report.reciprocity["bins"] if r["channel"] == ch]
        ax.plot([r["theta"] for r in rows], [r["median_ratio"] for r in rows], color="0.7",
                lw=0.8)
    pooled = report.reciprocity["pooled"]
    if pooled:
        t = [r["theta"] for r in pooled]
        ax.errorbar(t, [r["median_ratio"] for r in pooled],
                    yerr=[[r["median_ratio"] - r["p16"] for r in pooled],
                          [r["p84"] - r["median_ratio"] for r in pooled]],
                    color="C3", marker="o", capsize=3, label="all channels (p16–p84)")
        ax.legend()
    ax.axhline(1.0, color="k", lw=0.8)
    ax.set_yscale("log")
    ax.set_xlabel("θi of the pair's grazing side (deg)")
    ax.set_ylabel("f(θi, θo) / f(θo, θi)")
    ax.set_title("reciprocity of the data")
    fig.tight_layout()
    written.append(out / "reciprocity.png")
    fig.savefig(written[-1], dpi=110)
    plt.close(fig)

    th, td, _ = measurement.half_diff()
    valid = measurement.mask.any(axis=1)
    fig, ax = plt.subplots(figsize=(5, 4.5))
    ax.scatter(np.rad2deg(td[valid]), np.rad2deg(th[valid]), s=2, color="C0")
    if report.outliers:
        idx = [r["sample"] for r in report.outliers]
        ax.scatter(np.rad2deg(td[idx]), np.rad2deg(th[idx]), s=25, facecolor="none",
                   edgecolor="C3", label="outliers")
        ax.legend()
    ax.set_xlim(0, 90)
    ax.set_ylim(0, 90)
    ax.set_xlabel("θd (deg)")
    ax.set_ylabel("θh (deg)")
    ax.set_title(f"coverage: {100 * report.coverage['occupied']:.0f}% of the "
                 f"{report.coverage['bin_deg']:g}° squares")
    fig.tight_layout()
    written.append(out / "coverage.png")
    fig.savefig(written[-1], dpi=110)
    plt.close(fig)

    if report.outliers:
        fig, ax = plt.subplots(figsize=(6, 4))
        e = np.array([[r["expected"], r["value"]] for r in report.outliers])
        ax.loglog(e[:, 0], e[:, 1], "o", color="C3", ms=4)
        lim = [e.min() * 0.5, e.max() * 2]
        ax.plot(lim, lim, "k-", lw=0.8)
        ax.set_xlabel("predicted by the neighbours (1/sr)")
        ax.set_ylabel("measured (1/sr)")
        ax.set_title(f"{len(report.outliers)} outliers")
        fig.tight_layout()
        written.append(out / "outliers.png")
        fig.savefig(written[-1], dpi=110)
        plt.close(fig)
    return written
