"""A preview of an export: a sphere under brdffit's point light, rendered from the fit by
brdffit and from the exported material — by Mitsuba 3 itself for a Mitsuba export when
Mitsuba is installed, by brdffit's evaluation of the target's model otherwise — side by
side in one PNG.

The Mitsuba scene matches brdffit's render (``brdffit._render.sphere``): a unit sphere, an
orthographic camera looking down −z covering [−1, 1]², a point light at brdffit's default
position with radiant intensity π |P|² (so a white Lambertian facing it reflects L ≈ 1), the
``direct`` integrator (the point light only), linear sRGB output.
"""

import io

import numpy as np

from .._atomic import write_bytes_atomic
from .._render.colour import srgb_encode
from .._render.lighting import PointLight
from .._render.sphere import render_sphere
from .refit import material_function

PREVIEW_RESOLUTION = 128
MITSUBA_SPP = 64  # samples per pixel of the Mitsuba render (pixel antialiasing only)


def mitsuba_available() -> bool:
    try:
        import mitsuba  # noqa: F401
    except ImportError:
        return False
    return True


def render_mitsuba(bsdf: dict, resolution: int = PREVIEW_RESOLUTION) -> np.ndarray:
    """(H, W, 3) linear sRGB of the brdffit preview scene with ``bsdf`` (a load_dict dict),
    rendered by Mitsuba 3's ``scalar_rgb`` variant; NaN outside the sphere."""
    import mitsuba as mi

    mi.set_variant("scalar_rgb")
    light = PointLight()
    scene = mi.load_dict({
        "type": "scene",
        "integrator": {"type": "direct"},
        "sensor": {"type": "orthographic",
                   "to_world": mi.ScalarTransform4f().look_at(origin=[0, 0, 5], target=[0, 0, 0],
                                                             up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": resolution, "height": resolution,
                            "rfilter": {"type": "box"}, "pixel_format": "rgb"},
                   "sampler": {"type": "independent", "sample_count": MITSUBA_SPP}},
        "shape": {"type": "sphere", "radius": 1.0, "bsdf": bsdf},
        "light": {"type": "point", "position": list(light.position),
                  "intensity": {"type": "rgb", "value": [light.radiant_intensity()] * 3}},
    })
    image = np.array(mi.render(scene), dtype=float)[..., :3]
    y, x = np.mgrid[0:resolution, 0:resolution]
    u = (x + 0.5) / resolution * 2 - 1
    v = 1 - (y + 0.5) / resolution * 2
    image[u * u + v * v > 1.0] = np.nan
    return image


def _display(rgb: np.ndarray) -> np.ndarray:
    """sRGB-encoded 8-bit image of linear radiance (white Lambertian facing the light → 1);
    outside the sphere a dark grey."""
    out = np.where(np.isfinite(rgb), np.clip(srgb_encode(np.clip(np.nan_to_num(rgb), 0, 1)),
                                             0, 1), 0.12)
    return (out * 255 + 0.5).astype(np.uint8)


def write_preview(path, result, exp, force: bool = False) -> str:
    """Write the side-by-side PNG; returns what rendered the right half."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    fit_render = render_sphere(result.model, "point", PREVIEW_RESOLUTION,
                               channels=result.channels).rgb()
    if exp.target == "mitsuba" and mitsuba_available():
        right, who = render_mitsuba(exp.parameters), "Mitsuba 3 (scalar_rgb)"
    else:
        right = render_sphere(material_function(exp.material, exp.values), "point",
                              PREVIEW_RESOLUTION, channels=exp.material.channels).rgb()
        who = f"brdffit's evaluation of the {exp.target} material"
        if exp.target == "mitsuba":
            who += " (Mitsuba is not installed: pip install mitsuba)"
    fig, axes = plt.subplots(1, 2, figsize=(6.4, 3.5), dpi=100)
    for ax, img, title in zip(axes, (fit_render, right),
                              ("the fit (brdffit)", f"the export ({exp.target})"), strict=True):
        ax.imshow(_display(img), interpolation="nearest")
        ax.set_title(title, fontsize=9)
        ax.axis("off")
    fig.suptitle(f"right: rendered by {who}", fontsize=7, y=0.04)
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    write_bytes_atomic(path, buf.getvalue(), force=force)
    return who
