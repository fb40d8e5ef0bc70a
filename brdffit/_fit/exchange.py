"""Identical lobes reported in a fixed order: a model with two lobes of one kind
(``fresnel-diffuse+ggx+ggx``) is the same BRDF with the lobes exchanged, so a fit could
return either labelling; the results list them narrowest first (by the lobe's first
numbered shape parameter, e.g. α1 ≤ α2), with their covariance rows permuted alike."""

import numpy as np

from .problem import _Config

PER_PARAMETER = ("x", "ident", "se", "at_lo", "at_hi")  # (B, P) program outputs
PER_PAIR = ("cov", "corr")  # (B, P, P)


def lobe_permutations(cfg: _Config, x: np.ndarray) -> np.ndarray | None:
    """(B, P) index arrays putting each item's exchangeable lobes in canonical order, or
    None when the model has none (or one of their parameters is held fixed)."""
    groups = getattr(cfg.cls, "EXCHANGEABLE", ())
    if not groups:
        return None
    slots = {s.name: s for s in cfg.slots}
    perm = np.tile(np.arange(x.shape[1]), (x.shape[0], 1))
    changed = False
    for group in groups:
        if not all(n in slots for lobe in group for n in lobe):
            continue  # a fixed parameter breaks the symmetry: the labels are the user's
        blocks = [np.concatenate([np.arange(slots[n].start, slots[n].start + slots[n].size)
                                  for n in lobe]) for lobe in group]
        key = np.stack([x[:, slots[lobe[1]].start] for lobe in group], axis=1)  # (B, L)
        order = np.argsort(key, axis=1, kind="stable")
        stacked = np.stack(blocks)  # (L, q): the lobes' flat positions, in declared order
        for j, block in enumerate(blocks):
            perm[:, block] = stacked[order[:, j]]  # position j takes the j-th narrowest lobe
        changed = changed or bool(np.any(order != np.arange(len(group))))
    return perm if changed else None


def in_canonical_order(cfg: _Config, out: dict) -> dict:
    """The program outputs ``out`` (leading batch axis) with exchangeable lobes ordered."""
    x = np.asarray(out["x"], dtype=float).reshape(np.shape(out["x"])[0], -1)
    perm = lobe_permutations(cfg, x)
    if perm is None:
        return out
    rows = np.arange(x.shape[0])[:, None]
    out = dict(out)
    for k in PER_PARAMETER:
        a = np.asarray(out[k])
        out[k] = a.reshape(x.shape)[rows, perm].reshape(a.shape)
    for k in PER_PAIR:
        a = np.asarray(out[k]).reshape(x.shape[0], x.shape[1], x.shape[1])
        out[k] = a[rows[:, :, None], perm[:, :, None], perm[:, None, :]]
    return out
