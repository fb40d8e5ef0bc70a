"""Shared test helpers and named tolerances (no literals scattered around the tests)."""

import pathlib

import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[1]
REAL_DATA = REPO.parent / "shared" / "data" / "real"
SYNTHETIC = REPO / "data" / "synthetic"

# Named tolerances.
EXACT = 1e-12  # identities that hold to round-off in float64
TIGHT = 1e-9  # identities through a few transcendental functions
QUADRATURE = 1e-7  # normalisation integrals by quadrature
ALBEDO = 1e-4  # directional albedo by the library's quadrature
RECOVERY_NOISE_FREE = 1e-5  # noise-free parameter recovery (relative)
# File formats (issue 3).
DIRECTION_ROUNDTRIP = 4e-15  # ω → angles in degrees (text) → ω: a few ulp
FLOAT32_REL = 1.2e-7  # float32 storage (EXR FLOAT channels): 2^-23 relative


def deg(x):
    return np.deg2rad(x)


def real_file(*parts) -> pathlib.Path:
    """A real measured file, through the data registry (``brdffit.datasets``): from the mirror
    ``BRDFFIT_DATA_DIR`` (tests/conftest.py points it at ../shared/data/real beside the repo
    when that folder exists) or the download cache, verified by sha256. Skips with the one
    command that gets the file when neither has it; never downloads."""
    import pytest

    import brdffit.datasets as ds

    rel = "/".join(parts)
    name = next((n for n in ds.names() if ds.info(n).file == rel), None)
    assert name is not None, f"{rel} is not in the data registry (brdffit/datasets.py)"
    p = ds.locate(name)
    if p is None:
        pytest.skip(f"real data file {rel} not available: get it with `brdffit data fetch "
                    f"{name}` (or set BRDFFIT_DATA_DIR to a mirror folder)")
    return p


# Rendering and reports (issue 6).
FURNACE_1024 = (
    2e-3  # white-furnace error of the 1024-direction Fibonacci quadrature (measured 5e-4)
)
SPECTRAL_WHITE = 0.01  # flat spectrum at 10 nm → sRGB white (band sampling of the CMFs; 3e-3)
INTERP_MEDIAN_REL = 0.05  # median relative error of MeasuredBRDF on dense noise-free data
# Fitting (issue 5).
GOLDEN = REPO / "tests" / "golden"
GOLDEN_PARAMS = 1e-6  # golden fits: parameters reproduced to this relative tolerance
# Fraction of (seed, parameter) pairs whose reported 95 % interval holds the truth.
COVERAGE_95 = (0.90, 0.99)
Z_95 = 1.959963984540054  # two-sided 95 % normal quantile
# brdffit's cost may exceed the scipy multi-start's by this relative amount.
REAL_COST_SLACK = 1e-6
# Truth parameters for every registered model (moderate lobes: well sampled by 800 random pairs).
FIT_TRUTHS = {
    "lambert": {"kd": 0.45},
    "phong": {"kd": 0.3, "ks": 0.4, "n": 40.0},
    "phong-classic": {"kd": 0.25, "ks": 0.3, "n": 25.0},
    "blinn-phong": {"kd": 0.25, "ks": 0.5, "n": 80.0},
    "torrance-sparrow": {"kd": 0.2, "ks": 0.6, "sigma": 0.2, "eta": 1.6},
    "cook-torrance": {"kd": 0.3, "ks": 0.5, "m": 0.25, "eta": 1.5},
    "ggx": {"kd": 0.3, "ks": 0.6, "alpha": 0.15, "eta": 1.6},
    "beckmann": {"kd": 0.3, "ks": 0.5, "alpha": 0.2, "eta": 1.5},
    "gtr": {"kd": 0.3, "ks": 0.6, "alpha": 0.15, "gamma": 1.6, "eta": 1.5},
    "ggx-aniso": {"kd": 0.2, "ks": 0.7, "alpha_x": 0.1, "alpha_y": 0.3, "eta": 1.5},
    "beckmann-aniso": {"kd": 0.2, "ks": 0.7, "alpha_x": 0.12, "alpha_y": 0.3, "eta": 1.5},
    "oren-nayar": {"kd": 0.6, "sigma_on": 0.4},
    "oren-nayar-ggx": {"kd": 0.5, "ks": 0.4, "sigma_on": 0.5, "alpha": 0.15, "eta": 1.5},
    "coated-ggx": {"kd": 0.4, "ks": 0.6, "eta": 1.5, "alpha": 0.12},
    "coated-2ggx": {"kd": 0.3, "ks1": 0.3, "ks2": 0.5, "eta": 1.5, "alpha1": 0.05,
                    "alpha2": 0.3},
    "ward": {"kd": 0.3, "ks": 0.5, "alpha": 0.15},
    "ward-aniso": {"kd": 0.25, "ks": 0.6, "alpha_x": 0.1, "alpha_y": 0.25},
    "ashikhmin-shirley": {"kd": 0.5, "ks": 1.0, "rs": 0.3, "nu": 80.0, "nv": 20.0},
    "lafortune": {"kd": 0.3, "ks": 0.5, "n": 30.0, "cxy": 0.9},
    "lafortune-retro": {"kd": 0.3, "ks1": 0.4, "n1": 40.0, "cxy1": 1.0, "ks2": 0.2,
                        "n2": 8.0, "cxy2": 0.8},
    "abc": {"kd": 0.3, "ks": 0.6, "b": 150.0, "c": 1.2, "eta": 1.5},
    "coated-diffuse": {"kd": 0.4, "ks": 0.5, "eta": 1.5, "alpha": 0.1, "gamma": 1.8},
    "car-paint": {"kd": 0.15, "ks1": 0.2, "ks2": 0.3, "ks3": 0.2, "eta": 1.5, "alpha1": 0.03,
                  "gamma1": 2.2, "alpha2": 0.12, "alpha3": 0.4},
    "coated-conductor": {"ks1": 0.3, "ks2": 0.6, "alpha1": 0.05, "eta": 1.5, "alpha2": 0.25},
}
# Layered models (a coat over refracted lobes, brdffit/_models/coat.py): their noise-free
# recovery fits compile for ~40 s each, so they run with the slow tests.
LAYERED_MODELS = ("car-paint", "coated-conductor")
# The card's hand-written families; the golden files and the scipy cross-check on real files
# cover these and a few composed ones (GOLDEN_MODELS, SCIPY_CHECKED_MODELS), the composed
# families' own tests the rest (a scipy multi-start over 4–6 shape parameters takes minutes;
# benchmarks/model_zoo.py compares every family on real files).
CARD_MODELS = ("lambert", "phong", "phong-classic", "blinn-phong", "torrance-sparrow",
               "cook-torrance")
GOLDEN_MODELS = CARD_MODELS + ("ggx", "coated-ggx", "ward")
SCIPY_CHECKED_MODELS = CARD_MODELS + ("ggx",)
# Fits in the tests share compiled programs: one data shape per channel count (masked
# padding, brdffit.fit(pad_to=...)) and the relative loss, usable on data with or without σ.
FIT_PAD_MONO = 4096
FIT_PAD_RGB = 8192


def random_hemisphere_pairs(n: int, seed: int, lift: float = 1e-3):
    """``n`` random (ωi, ωo) pairs over the upper hemisphere: Gaussian vectors with
    z = |z| + ``lift`` (0.2 keeps them within ~80° of the normal), normalised."""
    rng = np.random.default_rng(seed)

    def one():
        v = rng.standard_normal((n, 3))
        v[:, 2] = np.abs(v[:, 2]) + lift
        return v / np.linalg.norm(v, axis=1, keepdims=True)

    return one(), one()


def cook_torrance_batch(b: int, seed: int = 0, n: int = 200):
    """A shared-geometry batch for fit_many: ``b`` noisy (2 %) Cook–Torrance items of ``n``
    samples with random parameters → (base Measurement, values (b, n, 1))."""
    import brdffit

    rng = np.random.default_rng(seed)
    wi, wo = random_hemisphere_pairs(n, 3, lift=0.2)
    vals = []
    for _ in range(b):
        truth = brdffit.make_model("cook-torrance", kd=rng.uniform(0.1, 0.6),
                                   ks=rng.uniform(0.2, 1.0), m=rng.uniform(0.12, 0.45),
                                   eta=rng.uniform(1.3, 2.0))
        f = np.asarray(truth(wi, wo))
        vals.append(f * (1.0 + 0.02 * rng.standard_normal(f.shape)))
    base = brdffit.Measurement(wi=wi, wo=wo, values=vals[0][:, None])
    return base, np.stack(vals)[..., None]
