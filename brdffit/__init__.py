"""brdffit — differentiable BRDF fitting in JAX.

Conventions (hold everywhere in the library):

* Local shading frame with ``z`` = surface normal.
* Directions are unit vectors pointing **away** from the surface: ``wi`` toward the light,
  ``wo`` toward the detector.
* A BRDF value is f_r in 1/sr **without** the cosine factor.
* Radians inside the library; degrees in files and on the command line (unless a file
  format itself defines radians).
* float64: brdffit turns on ``jax_enable_x64`` (via ``JAX_ENABLE_X64=1`` before jax is
  imported, or ``jax.config`` when jax is already loaded).

The public API is flat in this namespace and loaded lazily (PEP 562): ``import brdffit`` costs
milliseconds, and jax, colour-science or matplotlib are imported only when a name that needs
them is first used. That keeps ``brdffit --help`` and the CLI's cold start fast.
"""

import importlib
import os
import sys
from typing import TYPE_CHECKING

from ._version import __version__


def _enable_x64() -> None:
    """float64 everywhere: fitting and tests need it (jax defaults to float32)."""
    if "jax" in sys.modules:
        sys.modules["jax"].config.update("jax_enable_x64", True)
    else:
        os.environ["JAX_ENABLE_X64"] = "1"


_enable_x64()

# Public name -> defining private module, one block per part of the toolkit.
_EXPORTS: dict[str, str] = {}
# foundation: geometry, Fresnel, microfacets, models, properties
_EXPORTS.update(dict.fromkeys(["Param"], "_constraints"))
_EXPORTS.update(
    dict.fromkeys(
        [
            "f0_from_eta",
            "fresnel_conductor",
            "fresnel_dielectric",
            "fresnel_dielectric_sp",
            "fresnel_schlick",
        ],
        "_fresnel",
    )
)
_EXPORTS.update(
    dict.fromkeys(
        [
            "Geometry",
            "brewster_angle",
            "critical_angle",
            "direction_to_spherical",
            "from_half_diff",
            "geometry",
            "half_vector",
            "reflect",
            "refract",
            "rotate_z",
            "spherical_to_direction",
            "to_half_diff",
        ],
        "_geometry",
    )
)
_EXPORTS.update(
    dict.fromkeys(
        ["beckmann_d", "gaussian_d", "gaussian_normalization", "v_cavity_g"], "_microfacet"
    )
)
_EXPORTS.update(
    dict.fromkeys(
        [
            "MODELS",
            "AbstractBRDF",
            "AbstractLobeBRDF",
            "AbstractMicrofacetBRDF",
            "BlinnPhong",
            "CookTorrance",
            "Lambert",
            "Phong",
            "PhongClassic",
            "TorranceSparrow",
            "make_model",
            "model_class",
        ],
        "_models",
    )
)
_EXPORTS.update(
    dict.fromkeys(
        [
            "CheckResult",
            "albedo_curve",
            "check_energy_conservation",
            "check_isotropy",
            "check_reciprocity",
            "directional_albedo",
        ],
        "_properties",
    )
)
# measurements and file formats
_EXPORTS.update(dict.fromkeys(["Measurement"], "_measurement"))
_EXPORTS.update(
    dict.fromkeys(
        [
            "FORMATS",
            "FormatError",
            "FormatInfo",
            "MeasurementFileNotFoundError",
            "detect_format",
            "merl_angles",
            "merl_index",
            "merl_index_of_directions",
            "read_alta",
            "read_astm",
            "read_blacklab",
            "read_exr_capture",
            "read_exr_image",
            "read_measurement",
            "read_merl",
            "read_native_csv",
            "read_pabopto",
            "read_zemax",
            "write_alta",
            "write_astm",
            "write_exr_capture",
            "write_exr_image",
            "write_measurement",
            "write_merl",
            "write_native_csv",
            "zemax_scatter_angles",
        ],
        "_io",
    )
)
# simulator
_EXPORTS.update(
    dict.fromkeys(
        ["TRUTHS", "AnisotropicWard", "RetroReflective", "SumBRDF", "TwoLobe"], "_models.extra"
    )
)
_EXPORTS.update(
    dict.fromkeys(
        [
            "IMPERFECTIONS",
            "PLANS",
            "PRESETS",
            "Budget",
            "Gonioreflectometer",
            "Instrument",
            "Preset",
            "budget_of",
            "hemispherical",
            "image_based",
            "in_plane",
            "merl_grid",
            "pairs",
            "preset",
            "random_pairs",
            "simulate",
        ],
        "_simulate",
    )
)
# experimental design and adaptive acquisition
_EXPORTS.update(
    dict.fromkeys(
        [
            "AcquisitionResult",
            "DesignedPlan",
            "Device",
            "PLAN_COLUMNS",
            "SimulatedDevice",
            "Stop",
            "acquire",
            "design",
            "fisher_information",
            "predict_stderr",
            "read_plan",
            "write_plan",
        ],
        "_design",
    )
)
# measurement quality checks
_EXPORTS.update(dict.fromkeys(["Finding", "InspectionReport", "inspect"], "_inspect"))
_EXPORTS.update(dict.fromkeys(["exclude_grazing", "mask_outliers"], "_inspect.remedies"))
_EXPORTS.update(dict.fromkeys(["with_offset"], "_models.offset"))
# fitting
_EXPORTS.update(dict.fromkeys(["compare", "fit", "fit_many"], "_fit"))
_EXPORTS.update(dict.fromkeys(["TexelFit", "fit_texels", "read_texel_fit"], "_fit.texels"))
_EXPORTS.update(dict.fromkeys(["fit_files", "fit_many_devices", "fit_many_distributed"],
                              "_distributed"))
_EXPORTS.update(dict.fromkeys(["ChannelStack", "ScaledBRDF"], "_models"))
_EXPORTS.update(dict.fromkeys(["ScaleFactor"], "_scale"))
_EXPORTS.update(dict.fromkeys(["LOSSES"], "_losses"))
_EXPORTS.update(dict.fromkeys(["ComparisonResult", "FitResult"], "_result"))
# renderer export
_EXPORTS.update(dict.fromkeys(["export", "EXPORT_TARGETS"], "_export"))
# rendering, plots, reports
_EXPORTS.update(
    dict.fromkeys(
        [
            "plot_correlation",
            "plot_in_plane",
            "plot_residual_histogram",
            "plot_residual_image",
            "plot_residuals",
            "plot_sphere",
        ],
        "_plot",
    )
)
_EXPORTS.update(
    dict.fromkeys(
        [
            "DeltaE",
            "MeasuredBRDF",
            "PointLight",
            "SkyEnvironment",
            "SphereRender",
            "delta_e_2000",
            "render_difference",
            "render_sphere",
            "tone_map",
        ],
        "_render",
    )
)
_EXPORTS.update(dict.fromkeys(["Report", "write_report"], "_report"))

__all__ = sorted(_EXPORTS) + ["__version__"]


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'brdffit' has no attribute '{name}'")
    _enable_x64()
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value  # cache: later lookups skip __getattr__
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))


if TYPE_CHECKING:  # static analysers and IDEs see the real imports
    from ._constraints import Param
    from ._design import (
        PLAN_COLUMNS,
        AcquisitionResult,
        DesignedPlan,
        Device,
        SimulatedDevice,
        Stop,
        acquire,
        design,
        fisher_information,
        predict_stderr,
        read_plan,
        write_plan,
    )
    from ._distributed import fit_files, fit_many_devices, fit_many_distributed
    from ._export import EXPORT_TARGETS, export
    from ._fit import compare, fit, fit_many
    from ._fresnel import (
        f0_from_eta,
        fresnel_conductor,
        fresnel_dielectric,
        fresnel_dielectric_sp,
        fresnel_schlick,
    )
    from ._geometry import (
        Geometry,
        brewster_angle,
        critical_angle,
        direction_to_spherical,
        from_half_diff,
        geometry,
        half_vector,
        reflect,
        refract,
        rotate_z,
        spherical_to_direction,
        to_half_diff,
    )
    from ._inspect import Finding, InspectionReport, inspect
    from ._inspect.remedies import exclude_grazing, mask_outliers
    from ._io import (
        FORMATS,
        FormatError,
        FormatInfo,
        MeasurementFileNotFoundError,
        detect_format,
        merl_angles,
        merl_index,
        merl_index_of_directions,
        read_alta,
        read_astm,
        read_blacklab,
        read_exr_capture,
        read_exr_image,
        read_measurement,
        read_merl,
        read_native_csv,
        read_pabopto,
        read_zemax,
        write_alta,
        write_astm,
        write_exr_capture,
        write_exr_image,
        write_measurement,
        write_merl,
        write_native_csv,
        zemax_scatter_angles,
    )
    from ._losses import LOSSES
    from ._measurement import Measurement
    from ._microfacet import beckmann_d, gaussian_d, gaussian_normalization, v_cavity_g
    from ._models import (
        MODELS,
        AbstractBRDF,
        AbstractLobeBRDF,
        AbstractMicrofacetBRDF,
        BlinnPhong,
        ChannelStack,
        CookTorrance,
        Lambert,
        Phong,
        PhongClassic,
        ScaledBRDF,
        TorranceSparrow,
        make_model,
        model_class,
    )
    from ._models.extra import TRUTHS, AnisotropicWard, RetroReflective, SumBRDF, TwoLobe
    from ._models.offset import with_offset
    from ._plot import (
        plot_correlation,
        plot_in_plane,
        plot_residual_histogram,
        plot_residual_image,
        plot_residuals,
        plot_sphere,
    )
    from ._properties import (
        CheckResult,
        albedo_curve,
        check_energy_conservation,
        check_isotropy,
        check_reciprocity,
        directional_albedo,
    )
    from ._render import (
        DeltaE,
        MeasuredBRDF,
        PointLight,
        SkyEnvironment,
        SphereRender,
        delta_e_2000,
        render_difference,
        render_sphere,
        tone_map,
    )
    from ._report import Report, write_report
    from ._result import ComparisonResult, FitResult
    from ._scale import ScaleFactor
    from ._simulate import (
        IMPERFECTIONS,
        PLANS,
        PRESETS,
        Budget,
        Gonioreflectometer,
        Instrument,
        Preset,
        budget_of,
        hemispherical,
        image_based,
        in_plane,
        merl_grid,
        pairs,
        preset,
        random_pairs,
        simulate,
    )
