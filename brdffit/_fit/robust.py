"""The sums the robust (sandwich, cluster) covariances need, at the optimum (used by
:mod:`.errors`, and formed inside a single fit's program when its errors will need them)."""

import jax
import jax.numpy as jnp

from .defaults import CR3_MAX_GROUPS, ROBUST_SUM_ENTRIES
from .fields import _with_geometry
from .normal import _dense_normal, _slot_scatter, _weighted_tangents
from .problem import _Config, _Data


def robust_layout(n_groups: int, n_rows: int, n_free: int) -> tuple[int, bool]:
    """(segments, per_cluster) of the sums for ``n_groups`` clusters of ``n_rows`` rows and
    ``n_free`` parameters: up to CR3_MAX_GROUPS clusters, at least as many segments as fit
    in ROBUST_SUM_ENTRIES entries of the per-cluster A_g (G × P × P) that CR3 needs, a
    power of two (so that files with 1, 7, 60 or 500 incidence directions share one compiled
    program: 2 048 segments for a one-channel Cook–Torrance fit, 256 for 31 channels);
    beyond, one segment per sample row and no A_g."""
    if n_groups > CR3_MAX_GROUPS:
        return int(n_rows), False
    top = 1 << (CR3_MAX_GROUPS - 1).bit_length()
    fit = 1 << max(0, (ROBUST_SUM_ENTRIES // max(1, n_free * n_free)).bit_length() - 1)
    return max(1 << max(0, int(n_groups) - 1).bit_length(), min(top, max(16, fit))), True


def _robust_sums(cfg: _Config, base, d: _Data, wi, wo, x, labels, n_segments: int,
                 per_cluster: bool) -> dict:
    """What the robust covariances need, as P × P (or G × P) sums, computed by XLA next to
    J (large host matrix products would leave numpy's BLAS to run them): A = JᵀJ, the HC
    meat Σᵢ sᵢsᵢᵀ (sᵢ = Jᵢ rᵢ, value i's score), the cluster scores S_g and, with
    ``per_cluster``, A_g = J_gᵀJ_g, over ``n_segments`` segments (labels −1, samples
    without a fitted value, are dropped).

    J by slot (:func:`~.normal._weighted_tangents`, closed form for lobe models): every sum
    is formed per channel over the K slots and scattered into the P × P layout
    (:func:`~.normal._slot_scatter`), as the solver's normal equations are: N·C·K² products
    rather than N·C·P² (a 31-channel fit: K = 4, P = 64)."""
    d = _with_geometry(d, wi, wo)
    J, r, _ = _weighted_tangents(cfg, base, d, x, jnp.ones_like(x))
    J = jnp.stack(J)  # (K, N, C)
    sv = J * r[None]  # each value's score, by slot
    seg = jnp.where(labels >= 0, labels, n_segments)  # out of range: dropped
    p = cfg.n_free
    ih, ig = _slot_scatter(cfg)
    no_g = jnp.zeros((cfg.n_channels, len(cfg.slots)), x.dtype)
    A, _ = _dense_normal(cfg, jnp.einsum("knc,lnc->ckl", J, J), no_g)
    meat, _ = _dense_normal(cfg, jnp.einsum("knc,lnc->ckl", sv, sv), no_g)
    Sg = jax.ops.segment_sum(jnp.transpose(sv, (1, 2, 0)), seg, n_segments)  # (G, C, K)
    S = jnp.zeros((n_segments, p), x.dtype).at[:, ig].add(Sg.reshape(n_segments, -1))
    out = {"A": A, "meat": meat, "S": S}
    if per_cluster:
        Gg = jax.ops.segment_sum(jnp.einsum("knc,lnc->nckl", J, J), seg, n_segments)
        out["Ag"] = jnp.zeros((n_segments, p * p), x.dtype).at[:, ih].add(
            Gg.reshape(n_segments, -1)).reshape(n_segments, p, p)
    return out


