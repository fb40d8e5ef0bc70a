"""Lobes under a smooth dielectric coat: the first-order layered reflection of a base lobe
seen through the coat's interface (docs/physics.md, "Coated materials", P68).

Light from ωi crosses a smooth interface of relative index η into the coat (Fresnel
transmittance T(θi) = 1 − F(θi, η)), reaches the base along the refracted direction ωi'
(sinθi' = sinθi/η, same azimuth), is reflected by the base BRDF f_b toward ωo', and leaves
through the interface toward ωo. Radiance entering a medium of index η is multiplied by η²
T and the solid angle compressed by cosθi dωi = η² cosθi' dωi' (the radiance theorem), so
the irradiance at the base is T(θi) dE and, leaving, L = T(θo) L'/η²:

    f(ωi, ωo) = T(θi) T(θo) f_b(ωi', ωo') / η²

(Weidlich & Wilkie 2007, "Arbitrarily layered micro-facet surfaces", GRAPHITE, eq. 4 without
absorption and inter-reflection in the coat; Jakob, d'Eon, Jakob & Marschner 2014, "A
comprehensive framework for rendering layered materials", §2). Reciprocal (symmetric in
ωi, ωo) and energy-conserving when the base is: ∫ f cosθo dωo = T(θi) ∫ T(θo) f_b cosθo'
dωo' ≤ T(θi) ρ_b(ωi') ≤ 1. For η > 1 the refracted directions exist for every ωi (no total
internal reflection on entering); θ' ≤ asin(1/η), so a base lobe never sees grazing light.
"""

import jax.numpy as jnp

from .._fresnel import fresnel_dielectric
from .._geometry import Geometry, geometry


def refracted(g: Geometry, eta) -> tuple[Geometry, jnp.ndarray]:
    """(the geometry of the refracted pair (ωi', ωo'), T(θi) T(θo) / η²) for a coat of
    index ``eta``: ω' = (ωx/η, ωy/η, √(1 − (ωx² + ωy²)/η²))."""
    def inside(x, y):
        z2 = 1.0 - (x * x + y * y) / (eta * eta)
        return jnp.stack([x / eta, y / eta, jnp.sqrt(jnp.maximum(z2, 1e-18))], axis=-1)

    wi = inside(g.wi_x, g.wi_y)
    wo = inside(g.wo_x, g.wo_y)
    t_i = 1.0 - fresnel_dielectric(jnp.clip(g.cos_theta_i, 0.0, 1.0), eta)
    t_o = 1.0 - fresnel_dielectric(jnp.clip(g.cos_theta_o, 0.0, 1.0), eta)
    return geometry(wi, wo), t_i * t_o / (eta * eta)
