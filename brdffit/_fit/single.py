"""A single fit's compiled programs, and running them: traced as one program, or with a cache
dir (the CLI) stored and loaded as two (starts, then solves; :mod:`.cache`) and compiled side
by side."""

import os
from concurrent.futures import ThreadPoolExecutor

import equinox as eqx
import jax
import numpy as np

from .._models import AbstractBRDF
from .._xla import compiler_options, filter_jit, jit
from .cache import EXPORTED, export_dir, export_key, load_or_export
from .defaults import PROGRAMS_KEPT
from .fields import _with_geometry
from .lru import LRU
from .preparation import Problem
from .problem import _Config, _Data
from .program import _program_body, _solves_body, _starts_body
from .statistics import _h_direct, _statistics


def _single_starts(cfg: _Config, base, d: _Data, grid_u, extra_u, wi, wo, sub_rows,
                   labels=None):
    """A single fit's first program: its starts (:func:`_starts_body`)."""
    return _starts_body(cfg, base, _with_geometry(d, wi, wo), grid_u, extra_u, sub_rows)


def _single_solves(cfg: _Config, base, d: _Data, u0, wi, wo, sub_rows, labels=None):
    """A single fit's second program: its solves and outputs (:func:`_solves_body`)."""
    return _solves_body(cfg, base, _with_geometry(d, wi, wo), u0, sub_rows,
                        host_fallback=True, loose_starts=True, labels=labels)


def _single_whole(cfg: _Config, base, d: _Data, grid_u, extra_u, wi, wo, sub_rows,
                  labels=None):
    """A single fit as one program: its starts, then its solves (:func:`_program_body`)."""
    return _program_body(cfg, base, _with_geometry(d, wi, wo), grid_u, extra_u,
                         sub_rows=sub_rows, host_fallback=True, loose_starts=True,
                         labels=labels)


class _SinglePrograms:
    """A single fit's compiled programs, as functions of the flat array leaves of
    (model, data, grid, given starts, wi, wo, subsample rows): ``treedef`` and ``static``
    (the non-array parts; None when every leaf is an array, as for brdffit's models: no
    ``eqx.partition`` per fit) are fixed per instance, one per distinct problem structure.

    ``whole`` (:func:`_single_whole`) is the fit as one program, what a fit runs without a
    cache dir: one call, the data transferred and a deferred geometry computed once, a
    little faster than the two programs below with the same results to the bit
    (tests/test_fit_export.py compares them). ``flat_starts`` (:func:`_single_starts`) and
    ``flat_solves`` (:func:`_single_solves`) are the same fit as two smaller programs, which
    a CLI run with a cache dir exports and compiles side by side (:func:`_exported_calls`),
    faster than compiling the one. Flat leaves and ``jax.jit``, not ``eqx.filter_jit``,
    whose per-call Python work every steady-state fit would pay. Timings:
    benchmarks/README.md, "Fit engine measurements".
    """

    def __init__(self, cfg: _Config, static, treedef):
        self.cfg, self.static, self.treedef = cfg, static, treedef
        self.whole = jit(self.flat_whole)
        self._keys: dict = {}  # leaf shapes/dtypes → their export_key

    def export_key(self, leaves) -> str:
        """:func:`export_key` of these programs at these leaves, hashed once per leaf
        signature (it hashes the config's and the model's reprs, too slow to repeat per
        fit; benchmarks/README.md, "Fit engine measurements")."""
        sig = tuple((a.shape, a.dtype) for a in leaves)
        key = self._keys.get(sig)
        if key is None:
            key = self._keys[sig] = export_key(self.cfg, self.static, self.treedef, leaves)
        return key

    def _args(self, xs):
        tree = jax.tree_util.tree_unflatten(self.treedef, xs)
        return tree if self.static is None else eqx.combine(tree, self.static)

    def flat_starts(self, *xs):
        return _single_starts(self.cfg, *self._args(xs))

    def flat_solves(self, *xs):  # the leaves, then the starts u0
        b, d, gu, eu, wi, wo, rows, labels = self._args(xs[:-1])
        return _single_solves(self.cfg, b, d, xs[-1], wi, wo, rows, labels)

    def flat_whole(self, *xs):
        return _single_whole(self.cfg, *self._args(xs))


_SINGLE = LRU(PROGRAMS_KEPT)  # (cfg, static, treedef) → its _SinglePrograms


def _single_programs(cfg: _Config, static, treedef) -> _SinglePrograms:
    key = (cfg, static, treedef)
    progs = _SINGLE.get(key)
    if progs is None:
        progs = _SINGLE.put(key, _SinglePrograms(cfg, static, treedef))
    return progs


def _direct_statistics(cfg: _Config, base: AbstractBRDF, d: _Data, wi, wo, x, cost,
                       n_fitted) -> dict:
    """:func:`_statistics` from JᵀJ evaluated directly at ``x`` (:func:`_h_direct`)."""
    H = _h_direct(cfg, base, _with_geometry(d, wi, wo), x)
    return _statistics(cfg, {"H": H, "cost": cost, "n_fitted": n_fitted, "x": x})


_direct_statistics_jit = filter_jit(_direct_statistics)


def _with_direct_statistics(prob: Problem, out: dict) -> dict:
    """A single fit's outputs ``out`` (its program run), with the statistics from JᵀJ
    evaluated directly when the solver's was not usable ("h_usable", :func:`_finish`)."""
    usable = out.pop("h_usable", None)
    if usable is None or bool(usable):
        return out
    return out | _direct_statistics_jit(prob.cfg, prob.base, prob.data, prob.wi, prob.wo,
                                        out["x"], out["cost"], out["n_fitted"])


def _run_program(prob: Problem) -> dict:
    """A single fit's program (:class:`_SinglePrograms`: the whole fit), or with a cache
    dir its serialised copies as two programs, starts then solves (skips tracing them).

    A process that fits one file (the CLI) spends much of its time tracing and compiling the
    programs; with jax's persistent compilation cache on, ``jax.export`` stores each traced
    program (StableHLO, geometry included) once under the cache dir, keyed by
    :func:`export_key`, and a later process deserialises them (their compiled code then
    comes from jax's cache), compiled side by side (:func:`_exported_calls`).
    Without a cache dir, for models defined outside brdffit (their sources are not in the
    key), the programs are traced as usual.
    """
    cfg, grid_u, extra_u = prob.cfg, prob.grid_u, prob.extra_u
    tree = (prob.base, prob.data, grid_u, extra_u, prob.wi, prob.wo, prob.sub_rows,
            prob.labels_robust)
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    static = None  # every leaf an array (brdffit's models): nothing to partition out
    if not all(eqx.is_array(a) for a in leaves):
        dyn, static = eqx.partition(tree, eqx.is_array)
        leaves, treedef = jax.tree_util.tree_flatten(dyn)
    progs = _single_programs(cfg, static, treedef)

    def traced() -> dict:
        return progs.whole(*leaves)

    folder = export_dir()
    if folder is None or not cfg.cls.__module__.startswith("brdffit."):
        return traced()
    key = progs.export_key(leaves)
    calls = EXPORTED.get(key)
    if calls is None:
        calls = EXPORTED.put(key, _exported_calls(
            progs, leaves, folder, key, None if extra_u is None else extra_u.shape[0],
            np.result_type(*[a for a in (grid_u, extra_u) if a is not None])))
    starts, solves = calls
    return solves(*leaves, starts(*leaves))


def _exported_calls(progs: _SinglePrograms, leaves, folder: str, key: str,
                    extra_u_rows: int | None, dtype):
    """The compiled calls of a single fit's two programs, deserialised from ``folder`` (or
    traced and stored there, :func:`load_or_export`), compiled side by side: the solves'
    program (the larger, ~2/3 of the time) in a worker thread while this one traces and
    compiles the starts' program (XLA compiles without holding the GIL)."""
    # The same compiler options as the traced programs: the same numbers with and without
    # the cache. (Not XLA's backend optimisation level 0, faster to compile: with the CPU
    # loop emitters it changed a golden fit's result; benchmarks/README.md, "Fit engine
    # measurements".)
    def lowered(exp, xs):
        return jax.jit(exp.call, compiler_options=compiler_options()).lower(*xs)

    cfg = progs.cfg
    n_starts = (0 if extra_u_rows is None else extra_u_rows) + cfg.n_grid_starts
    u0 = jax.ShapeDtypeStruct((n_starts, cfg.n_free), dtype)
    exp_solves = load_or_export(os.path.join(folder, key + "-solves.jaxexport"),
                                 progs.flat_solves, [*leaves, u0])
    # Lowered here: it is Python (and the first one initialises jax's LAPACK, importing
    # scipy); only the compile runs in the worker.
    low_solves = lowered(exp_solves, [*leaves, u0])
    with ThreadPoolExecutor(1) as pool:
        solves = pool.submit(low_solves.compile)
        exp_starts = load_or_export(os.path.join(folder, key + "-starts.jaxexport"),
                                     progs.flat_starts, leaves)
        out = exp_starts.out_avals[0]
        if (out.shape, out.dtype) != (u0.shape, u0.dtype):
            raise ValueError(f"starts {out} do not match the solves' program's {u0}")
        starts = lowered(exp_starts, leaves).compile()
        return starts, solves.result()

