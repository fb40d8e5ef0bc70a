"""Export fitted materials to renderers: Mitsuba 3, pbrt-v4, glTF 2.0 and MaterialX.

``export(result, target, path)`` writes the material for ``target`` and returns an
:class:`~brdffit._export.common.Export` with the renderer's parameters and the fidelity
reached. Where the fitted model is the renderer's own (Lambert, GGX/Beckmann with the
renderer's masking, a Fresnel-transmitted diffuse for Mitsuba's ``plastic``), the mapping is
exact and checked to be; otherwise the renderer's model is refitted to the fitted BRDF
(:mod:`brdffit._export.refit`). One module per target holds its mapping table.
"""

import importlib
import json
from pathlib import Path

from .._atomic import write_text_atomic

TARGETS = {
    "mitsuba": "mitsuba",
    "pbrt": "pbrt",
    "gltf": "gltf",
    "materialx": "materialx",
}
EXPORT_TARGETS = tuple(TARGETS)  # the public name of the choices
# the file a target's main output goes to, by suffix (the others are written beside it)
MAIN_SUFFIX = {"mitsuba": ".xml", "pbrt": ".pbrt", "gltf": ".gltf", "materialx": ".mtlx"}


def target_module(target: str):
    """The exporter module of ``target`` (a clear error naming the choices otherwise)."""
    if target not in TARGETS:
        raise ValueError(f"unknown export target '{target}' (choose from "
                         f"{', '.join(TARGETS)})")
    return importlib.import_module(f".{TARGETS[target]}", __name__)


def export(result, target: str, path=None, *, force: bool = False, renders: bool = True):
    """Export a fit to a renderer: write ``path`` (its suffix is replaced by the target's:
    ``.xml`` + ``.json`` for Mitsuba, ``.pbrt``, ``.gltf``, ``.mtlx``) plus ``PATH.export.json``
    with the mapping's fidelity, and return the :class:`Export`. ``result``: a
    :class:`~brdffit.FitResult` or the path of a fit JSON. ``path`` None: nothing written.
    ``renders``: compute the ΔE of sphere renders (seconds); False gives the RMS log
    difference only. Existing files are refused unless ``force``."""
    from .source import load_result

    if isinstance(result, str | Path):
        result = load_result(result)
    mod = target_module(target)
    exp, texts = mod.export(result, renders=renders)
    if path is not None:
        base = Path(path)
        base = base.with_suffix("") if base.suffix else base
        outputs = {base.with_name(base.name + suffix): text for suffix, text in texts.items()}
        meta = base.with_name(base.name + ".export.json")
        outputs[meta] = json.dumps({"source_model": result.model_name,
                                    **exp.metadata()}, indent=2, default=float) + "\n"
        for p in outputs:
            if p.exists() and not force:
                raise FileExistsError(f"{p} exists (use force=True / --force to replace it)")
        for p, text in outputs.items():
            write_text_atomic(p, text, force=force)
        exp.files = [str(p) for p in outputs]
    return exp
