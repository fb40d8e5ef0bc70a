"""The fit engine: a BRDF model fitted to a measurement by nonlinear least squares.

The problem: find the parameters p of a model f_r(ωi → ωo; p) minimising ½ Σ r(f_model, f_meas)²
for a residual r chosen from :data:`brdffit.LOSSES`. Data flow through the modules:

``api`` (:func:`fit`, :func:`compare`) and ``batch`` (:func:`fit_many`)
  → ``preparation`` (:func:`prepare`: validation, the flat free parameters, starts, host buffers)
  → ``program`` (the compiled bodies; ``cache`` stores them for the CLI)
      → ``start`` (grid starts: best amplitudes by linear least squares per shape grid point)
      → ``solver`` (Levenberg–Marquardt on the normal equations of ``normal``)
      → ``statistics`` (covariance, identifiability, bounds: in the program)
  → ``results`` (diagnostics and :class:`~brdffit.FitResult`).

``problem`` holds the static description of a problem (:class:`~.problem._Config`) and the
maps between the unconstrained vector u the solver moves and the physical parameters x;
``defaults`` every tolerance and size.

1. **Geometry once.** Cosines and half vectors of every sample are computed once per
   measurement, only the fields the model reads; each solver step evaluates
   ``model.evaluate(geometry)``.
2. **Flat, unconstrained parameters.** Each free parameter is mapped into its physical range by
   its :class:`~brdffit.Param` bijection (exp for [lo, ∞), sigmoid for [lo, hi]).
3. **Starts without a guess.** The amplitudes (kd, ks) enter every registered model linearly:
   for each point of a grid over the shape parameters (n, m, σ, η) the best amplitudes follow
   from a small bounded linear least-squares problem (variable projection for the start only,
   Golub & Pereyra 1973). Data larger than ``SUBSAMPLE`` find their starts on a strided
   subsample; the ``N_STARTS`` best grid points are solved and the best is refined on all data.
4. **Solver.** Levenberg–Marquardt with exact (forward-mode) JᵀJ and Jᵀr assembled from one
   tangent per parameter slot and streamed over blocks of samples (:mod:`.solver`).
5. **Compiled once** per (model, data shape, options); :func:`fit_many` compiles one program
   for a whole batch.

Uncertainties: Cov = s² (JᵀJ)⁻¹ (:mod:`.statistics`). Model selection: AIC = Σr² + 2P and
BIC = Σr² + P ln n for residuals in units of σ, else (variance profiled out)
AIC = n ln(Σr²/n) + 2P, BIC = n ln(Σr²/n) + P ln n (Burnham & Anderson 2002, §2.2); and, the
default of :func:`compare` without σ, the held-out cost of cross-validation by incidence
angle (``selection``).

The seam for tests and tools below the public API: :func:`prepare` (a problem from a
measurement and fit options) and :func:`solve` (one solve of a prepared problem from a start).
"""

import importlib

# The public names and the module holding each, imported on first use: importing
# ``brdffit._fit.defaults`` (the command line's help texts) does not import jax.
_NAMES = {
    "compare": "api", "fit": "api", "fit_many": "batch", "MAX_STEPS": "defaults",
    "N_STARTS": "defaults", "SOLVERS": "defaults", "SUBSAMPLE": "defaults",
    "Problem": "preparation", "prepare": "preparation", "solve": "seam",
    "AUTO_MODELS": "selection", "CRITERIA": "selection", "cross_validate": "selection",
    "make_folds": "selection",
    "TexelFit": "texels", "fit_texels": "texels", "read_texel_fit": "texels",
}
__all__ = sorted(_NAMES)


def __getattr__(name: str):
    module = _NAMES.get(name)
    if module is None:
        raise AttributeError(f"module 'brdffit._fit' has no attribute '{name}'")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value
    return value
