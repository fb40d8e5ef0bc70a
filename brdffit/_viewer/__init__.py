"""The report's interactive BRDF viewer: one self-contained page, no network.

| module | owns |
|---|---|
| ``tables`` | dense tables of a model over (θh, θd, φd), the page's interpolation, its error |
| ``data`` | what the page shows as one dict: samples, tables, residual maps, parameters |
| ``page`` | the files of ``viewer/`` in a report folder and the HTML that embeds them |
| ``serve`` | :func:`view` (build a report for a file) and a local HTTP server for it |

``static/viewer.js`` and ``static/viewer.css`` are package data: the page's script only
interpolates brdffit's tables and draws; it holds no model formula.
"""

from .page import embed, write_viewer

__all__ = ["embed", "write_viewer"]
