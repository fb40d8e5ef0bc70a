"""The model zoo on real files (the composed families against the card's Cook–Torrance):
with the issue's metric — log residuals with a floor ε = 10⁻³ median f_meas (the
``log-floor`` loss), samples with f_meas > 0 and both polar angles below 80° — the best
composition reaches a cost ≤ 0.40 × Cook–Torrance's on the blue acrylic (450 nm) and the
brown vinyl, ≤ 0.60 × on the cayman lacquer (470 nm). ``benchmarks/model_zoo.py`` measures
every family against a scipy multi-start."""

import numpy as np
import pytest

import brdffit
from tests.helpers import real_file

BELOW_80 = 79.999  # "both polar angles < 80°": the files' θ = 80° rows are left out
CASES = [  # file, channel, composition, the ceiling on cost / Cook–Torrance cost
    (("cornell", "acryl_blue.astm"), "450nm", "coated-2ggx", 0.40),
    (("zemax", "BrownVinyl.bsdf"), None, "lambert+gtr:own-fresnel+gtr:own-fresnel", 0.40),
    (("cornell", "cayman.astm"), "470nm", "ashikhmin-shirley", 0.60),
]


# ~15–18 s each (an 8-start fit of a 6–9-parameter composition): BrownVinyl's runs by
# default, the other two with the slow tests
@pytest.mark.parametrize("parts, channel, model, ceiling", [
    c if c[0][1] == "BrownVinyl.bsdf" else pytest.param(*c, marks=pytest.mark.slow)
    for c in CASES], ids=[c[0][1] for c in CASES])
def test_a_composition_beats_cook_torrance(parts, channel, model, ceiling):
    m = brdffit.read_measurement(real_file(*parts))
    if channel is not None:
        m = m.select_channels(channel)
    options = dict(loss="log-floor", max_theta=BELOW_80)
    ct = brdffit.fit(m, "cook-torrance", **options)
    best = brdffit.fit(m, model, starts=8, **options)
    assert ct.n_samples == best.n_samples
    assert np.isfinite(best.cost) and best.cost <= ceiling * ct.cost, (
        f"{model}: cost {best.cost:.4g} = {best.cost / ct.cost:.3f} × Cook–Torrance's "
        f"{ct.cost:.4g} (ceiling {ceiling})")
