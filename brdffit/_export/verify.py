"""Checking an export with the renderer itself: Mitsuba 3's ``bsdf.eval`` of an exported
material at given direction pairs, as f_r (its f·cosθo divided by cosθo).

The pairs are evaluated one by one in a scalar variant (``scalar_spectral`` for spectral
materials, at each channel's wavelength; ``scalar_rgb`` otherwise): Mitsuba computes in
float32, so agreement is to ~1e-6 relative, and brdffit's side should get the directions
rounded to float32 (:func:`float32_pairs`).
"""

import numpy as np

from .common import channel_kind, wavelengths


def float32_pairs(wi: np.ndarray, wo: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The pairs as Mitsuba will hold them (rounded to float32), in float64."""
    return (np.asarray(wi, np.float32).astype(float), np.asarray(wo, np.float32).astype(float))


def mitsuba_eval(bsdf: dict | str, channels, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
    """(N, C) f_r of a Mitsuba BSDF (a ``load_dict`` dictionary, or scene-format XML text of
    one ``<bsdf>``) for directions in the local frame (z = normal)."""
    import mitsuba as mi

    spectral = channel_kind(channels) == "spectral"
    mi.set_variant("scalar_spectral" if spectral else "scalar_rgb")
    if isinstance(bsdf, str):  # the exporter's XML: one <bsdf> element after a comment
        body = bsdf[bsdf.index("<bsdf "):]
        bsdf_obj = mi.load_string(body.replace("<bsdf ", '<bsdf version="3.0.0" ', 1))
    else:
        bsdf_obj = mi.load_dict(bsdf)
    ctx = mi.BSDFContext()
    n_c = len(channels)
    out = np.zeros((len(wi), n_c))
    lams = wavelengths(channels) if spectral else None
    si = mi.SurfaceInteraction3f()
    si.sh_frame = mi.Frame3f(mi.Vector3f(0.0, 0.0, 1.0))
    for n, (a, b) in enumerate(zip(np.asarray(wi, float), np.asarray(wo, float), strict=True)):
        si.wi = mi.Vector3f(*a)
        w = mi.Vector3f(*b)
        if spectral:
            for c, lam in enumerate(lams):
                si.wavelengths = [lam] * 4
                out[n, c] = bsdf_obj.eval(ctx, si, w)[0]
        else:
            out[n] = np.array(bsdf_obj.eval(ctx, si, w))[:n_c] if n_c == 3 else \
                np.array(bsdf_obj.eval(ctx, si, w))[0]
    return out / np.asarray(wo, float)[:, 2:3]
