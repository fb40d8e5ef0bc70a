"""Option help texts that name the library's current defaults and choices.

A help text names a library value as ``{key}`` (a key of :data:`LOOKUPS`): the default
number of starts and step limit (``brdffit._fit.defaults``), the models (``brdffit.MODELS``),
the losses (``brdffit._losses.LOSSES``), the file formats (``brdffit._io.FORMATS``), the
acquisition plans (``brdffit._simulate.PLANS``), and the candidates of ``fit --model auto``
and the cross-validation blocks (``brdffit._fit.selection``). :class:`LibraryHelpCommand`
fills the keys in each time it shows a command's help, so the help follows the library.

The lookups run then and only then: the registries import jax (most of a second), which
``brdffit --help``, the other commands' help and the commands themselves should not pay
for. ``brdffit fit --help`` does pay it.
"""

import re
from collections.abc import Callable

from typer.core import TyperCommand


def _default(name: str) -> Callable[[], str]:
    def lookup() -> str:
        from .._fit import defaults  # pure Python: no jax

        return str(getattr(defaults, name))

    return lookup


def _models() -> str:
    from .._models import MODELS

    return ", ".join(MODELS)


def _losses() -> str:
    from .._losses import LOSSES

    return ", ".join(LOSSES)


def _default_loss(has_sigma: bool) -> Callable[[], str]:
    def lookup() -> str:
        from .._losses import get_loss

        return get_loss(None, has_sigma).name

    return lookup


def _formats(writable: bool) -> Callable[[], str]:
    def lookup() -> str:
        from .._io import FORMATS

        return ", ".join(n for n, f in FORMATS.items() if not writable or f.write is not None)

    return lookup


def _write_suffixes() -> str:
    from .._io import FORMATS

    return ", ".join(x for f in FORMATS.values() if f.write is not None for x in f.suffixes)


def _plans() -> str:
    from .._simulate import PLANS

    return ", ".join(PLANS)


def _auto_models() -> str:
    from .._fit.selection import AUTO_MODELS

    return ", ".join(AUTO_MODELS)


def _auto_criterion() -> str:
    from .._fit.selection import AUTO_CRITERION

    return AUTO_CRITERION


def _n_blocks() -> str:
    from .._fit.selection import N_BLOCKS

    return str(N_BLOCKS)


LOOKUPS: dict[str, Callable[[], str]] = {
    "n_starts": _default("N_STARTS"),
    "max_steps": _default("MAX_STEPS"),
    "one_off_n": _default("ONE_OFF_SINGLE_STAGE_N"),
    "subsample": _default("SUBSAMPLE"),
    "models": _models,
    "losses": _losses,
    "loss_with_sigma": _default_loss(has_sigma=True),
    "loss_without_sigma": _default_loss(has_sigma=False),
    "formats": _formats(writable=False),
    "write_formats": _formats(writable=True),
    "write_suffixes": _write_suffixes,
    "plans": _plans,
    "auto_models": _auto_models,
    "n_blocks": _n_blocks,
    "auto_criterion": _auto_criterion,
    "bootstrap_resamples": _default("BOOTSTRAP_RESAMPLES"),
    "bootstrap_seed": _default("BOOTSTRAP_SEED"),
}
_KEY = re.compile(r"\{(\w+)\}")


def fill(text: str | None) -> str | None:
    """``text`` with every ``{key}`` of :data:`LOOKUPS` replaced by the library's value."""
    if not text:
        return text
    return _KEY.sub(lambda m: LOOKUPS[m[1]]() if m[1] in LOOKUPS else m[0], text)


class LibraryHelpCommand(TyperCommand):
    """A typer command whose help text and option help texts are :func:`fill`-ed when shown."""

    def format_help(self, ctx, formatter) -> None:
        templates = self.__dict__.setdefault(
            "_help_templates", (self.help, {p.name: getattr(p, "help", None) for p in self.params})
        )
        self.help = fill(templates[0])
        for p in self.params:
            if templates[1].get(p.name):
                p.help = fill(templates[1][p.name])
        super().format_help(ctx, formatter)


# Options several commands share.
MODEL = "model name: {models} (see `brdffit models`)"
LOSS = ("residual definition: {losses} (default: {loss_with_sigma} when the file has σ, "
        "else {loss_without_sigma}, which weighs every decade of the BRDF alike; relative "
        "residuals undershoot the diffuse level of real data)")
FIX = "hold a parameter fixed, NAME=VALUE (per channel: NAME=V1,V2,V3); repeatable"
MAX_THETA = "ignore samples with θi or θo beyond this angle (degrees)"
EXCLUDE_GRAZING = ("ignore the incidence rows at θi ≥ this angle (degrees), where `brdffit "
                   "inspect` finds the data break reciprocity")
MASK_OUTLIERS = "ignore the values `brdffit inspect` lists as outliers (file lines)"
OFFSET = ("add a stray-light background b/cos θi per channel to the model (fitted with its "
          "error; the model MODEL+offset)")
CHANNELS = "fit only these channels, comma separated (e.g. r,g,b or 550nm)"
READ_FORMAT = "input format: {formats} (default: detected from the file)"
WRITE_FORMAT = "output format: {write_formats} (default: from the extension)"
FORCE = "overwrite existing outputs"
SCALE = ("overall scale of the values: free (a signal in arbitrary units: the scale is "
         "fitted and reported, the BRDF normalised to --albedo), known (f_r in 1/sr), or auto "
         "(free when the file says its units are unknown, e.g. pab-opto detector current)")
ALBEDO = ("with a free scale: the directional albedo (0, 1] the fitted BRDF is normalised to "
          "at the measured incidence (default 1; per channel: V1,V2,V3)")
FIT_MODEL = ("model name: {models} (see `brdffit models`), or auto: fit the candidates "
             "{auto_models}, rank them by --criterion, print the ranking and the best one's "
             "fit (one file only; no --fix)")
CRITERION = ("ranking criterion: aic, bic, or cv (each model fitted without one incidence "
             "angle at a time, or one of {n_blocks} blocks of directions when θi is continuous, "
             "predicts it: the held-out cost; within one standard error of the lowest, fewer "
             "parameters rank first); default aic when the residuals are in units of σ (a "
             "file with σ and the chi2 loss), else cv")
AUTO_CRITERION = ("with --model auto: rank the candidates by aic, bic or cv (as `brdffit "
                  "compare --criterion`; default {auto_criterion}, with or without σ: on "
                  "simulated sessions with σ, AIC picks a family nesting the true one, e.g. "
                  "gtr for ggx, in 25–40 % of them)")
ERRORS = ("standard errors: classic (s²(JᵀJ)⁻¹), sandwich (heteroscedasticity-robust), "
          "cluster (cluster-robust by incidence direction), jackknife (leave one incidence "
          "direction out), bootstrap (cluster bootstrap); default: classic when the file has σ "
          "and the fit passes the χ² and residual checks, else cluster")
RESAMPLES = "with --errors bootstrap: the number of refits (default {bootstrap_resamples})"
SEED = "with --errors bootstrap: the random seed (default {bootstrap_seed}; same seed, same errors)"
