"""The building blocks of composed models: diffuse terms and lobes, and how a model name
is parsed into them.

A composed BRDF is a sum of terms, each an amplitude times a shape,

    f_r = Σ_t a_t · S_t(ωi, ωo; θ_t)      (docs/physics.md P4, P11: linear in a_t)

with a_t = kd for a diffuse term, ks (ks1, ks2, … with several lobes) for a lobe, and S_t
in 1/sr per unit amplitude. A name such as ``"fresnel-diffuse+ggx:schlick+ggx"`` lists the
terms, ``+`` between them and ``:option`` after a term (:func:`parse_spec`). Each term is a
:class:`Term`, built by its :class:`TermKind` from the options given.
"""

import dataclasses
import difflib
from collections.abc import Callable

from jaxtyping import Array

from .._constraints import Param
from .._geometry import Geometry

ShapeFn = Callable[[Geometry, dict[str, Array]], Array]


@dataclasses.dataclass(frozen=True, kw_only=True)
class Term:
    """One term of a composed model: its shape S(g; θ) per unit amplitude.

    ``params`` are the shape parameters under their local names (``alpha``, ``eta``);
    those in ``shared`` keep their name when several terms have them (one η for a
    coat and its diffuse base), the others are numbered per lobe (``alpha1``, ``alpha2``).
    ``shape(g, values)`` gets the local names."""

    key: str  # the term with its options, e.g. "ggx:schlick"
    kind: str  # "diffuse" or "lobe"
    params: tuple[Param, ...]
    shape: ShapeFn
    formula: str
    reference: str
    shared: frozenset[str] = frozenset()
    reciprocal: bool = True
    isotropic: bool = True


@dataclasses.dataclass(frozen=True, kw_only=True)
class TermKind:
    """A named building block: ``build(options)`` gives its :class:`Term`."""

    name: str
    kind: str
    summary: str
    options: tuple[str, ...]  # the options it accepts, e.g. ("schlick", "separable")
    build: Callable[[tuple[str, ...]], Term]


TERM_KINDS: dict[str, TermKind] = {}


def suggest(name: str, options) -> str:
    """' (did you mean 'x'?)' for the closest option, or ''."""
    close = difflib.get_close_matches(name, list(options), n=1, cutoff=0.5)
    return f" (did you mean '{close[0]}'?)" if close else ""


def register(kind: TermKind) -> TermKind:
    """Add a building block to :data:`TERM_KINDS` (names are unique)."""
    if kind.name in TERM_KINDS:
        raise ValueError(f"term '{kind.name}' is registered twice")
    TERM_KINDS[kind.name] = kind
    return kind


def exclusive(options: tuple[str, ...], group: tuple[str, ...], default: str, term: str
              ) -> str:
    """The one option of ``group`` given (or ``default``); two of them are an error."""
    chosen = [o for o in options if o in group]
    if len(chosen) > 1:
        raise ValueError(f"term '{term}': options {' and '.join(chosen)} exclude each other")
    return chosen[0] if chosen else default


def parse_spec(spec: str) -> list[tuple[str, tuple[str, ...]]]:
    """``"lambert+ggx:schlick"`` → [("lambert", ()), ("ggx", ("schlick",))], checked
    against :data:`TERM_KINDS` (a ValueError names the unknown term or option)."""
    parts = [p.strip() for p in spec.strip().lower().replace("_", "-").split("+")]
    if not parts or any(not p for p in parts):
        raise ValueError(f"model '{spec}': empty term (write terms joined by '+', e.g. "
                         "'lambert+ggx')")
    out = []
    for part in parts:
        name, *opts = [t.strip() for t in part.split(":")]
        kind = TERM_KINDS.get(name)
        if kind is None:
            raise ValueError(f"model '{spec}': unknown term '{name}'{suggest(name, TERM_KINDS)}"
                             f"; the terms are: {', '.join(TERM_KINDS)}")
        for o in opts:
            if o not in kind.options:
                allowed = ", ".join(kind.options) or "none"
                raise ValueError(f"model '{spec}': term '{name}' has no option '{o}'"
                                 f"{suggest(o, kind.options)} (its options: {allowed})")
        if len(set(opts)) != len(opts):
            raise ValueError(f"model '{spec}': term '{name}' repeats an option")
        out.append((name, tuple(opts)))
    if sum(TERM_KINDS[n].kind == "diffuse" for n, _ in out) > 1:
        raise ValueError(f"model '{spec}': at most one diffuse term (they would share kd)")
    return out


def canonical(spec: str) -> str:
    """The spelling of a parsed name: lower case, diffuse term first, options sorted."""
    parts = parse_spec(spec)
    parts.sort(key=lambda t: TERM_KINDS[t[0]].kind != "diffuse")  # stable for the lobes
    return "+".join(":".join((n, *sorted(o))) for n, o in parts)
