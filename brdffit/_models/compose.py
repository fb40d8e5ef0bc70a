"""Composed models: a diffuse term plus lobes, built from a name (:func:`compose`).

``compose("fresnel-diffuse+ggx+ggx")`` is a BRDF class like the hand-written ones — its
fields are its parameters (``kd, eta, ks1, alpha1, ks2, alpha2``), it goes through the same
registry checks, fit engine, start grid and standard errors — made once per canonical name
and cached, so that a name always gives the same class (and the same compiled programs).

Parameter names: the diffuse amplitude is ``kd``; a lobe's amplitude is ``ks``, and with
several lobes each lobe's parameters are numbered (``ks1, alpha1, ks2, alpha2``) except
those a term shares (η of a dielectric coat, between the lobes and a Fresnel diffuse
base; ``:own-fresnel`` numbers them too).
"""

import dataclasses
from typing import ClassVar

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array

from .._constraints import Param
from .._geometry import Geometry
from . import diffuse as _diffuse  # noqa: F401 — registers the diffuse terms
from . import lobes as _lobes  # noqa: F401 — registers the microfacet lobes
from . import lobes_other as _lobes_other  # noqa: F401 — registers the other lobes
from .base import AbstractBRDF, above_horizon, as_param
from .lambert import KD
from .phong import KS
from .terms import TERM_KINDS, Term, canonical, parse_spec


@dataclasses.dataclass(frozen=True)
class BoundTerm:
    """A term of one composed model with its parameters' names in that model."""

    term: Term
    amplitude: str  # "kd", "ks", "ks1", …
    names: tuple[tuple[str, str], ...]  # (local name, model's name) per shape parameter


class ComposedBRDF(AbstractBRDF):
    """Σ_t a_t · S_t(ωi, ωo): amplitudes a_t (kd, ks…) times term shapes (see
    :mod:`brdffit._models.terms`); 0 below the horizon. Subclasses are made by
    :func:`compose`; ``TERMS`` says which terms and names."""

    TERMS: ClassVar[tuple[BoundTerm, ...]] = ()
    SPEC: ClassVar[str] = ""
    # Lobes of one kind, each as (amplitude, its numbered shape parameters…): the same BRDF
    # with them exchanged, so fits report them ordered by the first shape parameter.
    EXCHANGEABLE: ClassVar[tuple[tuple[tuple[str, ...], ...], ...]] = ()
    # Default solver starts from the start grid, when the fit's default is not enough: a
    # coat with refracted flake lobes has optima the default 4 starts miss (cayman 470 nm:
    # 4 starts end at cost 84.4, 8 at 62.8 = a 128-start scipy fit's; benchmarks/README.md,
    # "Layered models").
    N_STARTS: ClassVar[int | None] = None

    def term_values(self, g: Geometry) -> list[Array]:
        """Each term's a_t · S_t (N,) or (N, C), not masked."""
        out = []
        for bt in self.TERMS:
            s = bt.term.shape(g, {local: getattr(self, name) for local, name in bt.names})
            s = jnp.broadcast_to(s, g.cos_theta_i.shape)
            out.append(getattr(self, bt.amplitude) * (s[..., None] if self.channelled else s))
        return out

    def evaluate(self, g: Geometry) -> Array:
        mask = above_horizon(g)
        f = sum(self.term_values(g))
        return jnp.where(mask[..., None] if self.channelled else mask, f, 0.0)


_CLASSES: dict[str, type[ComposedBRDF]] = {}
LAYERED_STARTS = 8  # see ComposedBRDF.N_STARTS


def _bind(spec: str) -> tuple[tuple[BoundTerm, ...], tuple[Param, ...]]:
    parts = parse_spec(spec)
    terms = [TERM_KINDS[n].build(o) for n, o in parts]
    n_lobes = sum(t.kind == "lobe" for t in terms)
    params: dict[str, Param] = {}
    owner: dict[str, str] = {}
    bound, i_lobe = [], 0

    def add(p: Param, name: str, term: Term, lobe: int | None = None) -> None:
        p = p.replace(name=name, description=p.description if lobe is None
                      else f"{p.description} (lobe {lobe}: {term.key})")
        if name in params and params[name] != p:
            raise ValueError(
                f"model '{spec}': parameter '{name}' means different things in "
                f"'{owner[name]}' and '{term.key}' ({params[name].description}; "
                f"{p.description}); number it per lobe with ':own-fresnel'")
        params.setdefault(name, p)
        owner.setdefault(name, term.key)

    for t in terms:
        if t.kind == "lobe":
            i_lobe += 1
        suffix = str(i_lobe) if (t.kind == "lobe" and n_lobes > 1) else ""
        amp = "kd" if t.kind == "diffuse" else f"ks{suffix}"
        lobe = i_lobe if suffix else None
        add(KD if t.kind == "diffuse" else KS, amp, t, lobe)
        names = []
        for p in t.params:
            shared = p.name in t.shared
            name = p.name if shared else f"{p.name}{suffix}"
            add(p, name, t, None if shared else lobe)
            names.append((p.name, name))
        bound.append(BoundTerm(term=t, amplitude=amp, names=tuple(names)))
    # amplitudes first (kd, ks…), then the shape parameters, in order of appearance
    order = sorted(params.values(), key=lambda p: not p.per_channel)
    return tuple(bound), tuple(order)


def _exchangeable(bound) -> tuple:
    by_key: dict[str, list] = {}
    for bt in bound:
        numbered = tuple(name for local, name in bt.names if local not in bt.term.shared)
        if bt.term.kind == "lobe" and numbered:
            by_key.setdefault(bt.term.key, []).append((bt.amplitude, *numbered))
    return tuple(tuple(lobes) for lobes in by_key.values() if len(lobes) > 1)


def compose(spec: str, name: str | None = None) -> type[ComposedBRDF]:
    """The BRDF class of a composed model name (cached per canonical name); ``name`` gives
    a registry name to a combination (``"ggx"`` for ``"lambert+ggx"``)."""
    key = canonical(spec)
    cls = _CLASSES.get(key)
    if cls is not None:
        return cls
    bound, params = _bind(key)
    annotations = {p.name: Array for p in params}
    namespace = {p.name: eqx.field(converter=as_param) for p in params}
    formula = " + ".join(bt.term.formula.replace("ks ", f"{bt.amplitude} ") for bt in bound)
    namespace.update(
        __annotations__=annotations, __module__=__name__,
        __doc__=f"Composed model {key}: f_r = {formula}.\n\nTerms: "
        + "; ".join(f"{bt.term.key} ({bt.term.reference})" for bt in bound),
        NAME=name or key, SPEC=key, PARAMS=params, TERMS=bound,
        REFERENCE="; ".join(dict.fromkeys(bt.term.reference for bt in bound)),
        RECIPROCAL=all(bt.term.reciprocal for bt in bound),
        EXCHANGEABLE=_exchangeable(bound),
        N_STARTS=LAYERED_STARTS if any("refracted" in bt.term.key for bt in bound) else None,
    )
    cls = type(f"ComposedBRDF[{key}]", (ComposedBRDF,), namespace)
    _CLASSES[key] = cls
    return cls


def is_isotropic(cls: type[AbstractBRDF]) -> bool:
    """Whether a model class is isotropic (composed: all its terms are)."""
    return all(bt.term.isotropic for bt in getattr(cls, "TERMS", ()))
