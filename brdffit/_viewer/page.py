"""The interactive viewer's files in a report folder, and the HTML that embeds it.

``viewer/`` beside ``index.html`` holds ``data.js`` (the page's data, one assignment),
``viewer.js`` and ``viewer.css`` (package data, copied as they are). Plain ``<script
src>`` tags load them, so the page works opened from the file system, with no network.
"""

import json
import pathlib
import shutil
from importlib import resources

from .._measurement import Measurement
from . import data

VIEWER_DIR = "viewer"
STATIC_FILES = ("viewer.js", "viewer.css")
DATA_FILE = "data.js"
MARKER = "<!-- brdffit interactive viewer -->"


def results_of(result, comparison) -> tuple[list, bool]:
    """(FitResults best first, whether they are a ranked comparison)."""
    if comparison is not None and getattr(comparison, "results", None):
        return list(comparison.results), True
    return [result], False


def write_viewer(measurement: Measurement, result, comparison, root, param_rows) -> str:
    """Write ``root/viewer/`` for ``result`` (and every model of ``comparison``) fitted to
    ``measurement``; return the HTML fragment that shows the viewer. ``param_rows(fit)``:
    the parameter table's (name, value, ± stderr, unit, fixed) rows, as the report's own
    table shows them (brdffit._report.param_rows; passed in, since the report imports
    this package)."""
    from .._result import _to_jsonable

    folder = pathlib.Path(root) / VIEWER_DIR
    folder.mkdir(exist_ok=True)
    results, ranked = results_of(result, comparison)
    meas = measurement
    names = list(results[0].channels)
    if names and tuple(names) != tuple(meas.channels):
        meas = meas.select_channels(names)
    payload = data.viewer_data(meas, results, ranked, param_rows)
    text = json.dumps(_to_jsonable(payload), ensure_ascii=False, allow_nan=False,
                      separators=(",", ":"))
    (folder / DATA_FILE).write_text(f"window.BRDFFIT_VIEWER = {text};\n", encoding="utf-8")
    static = resources.files(__package__) / "static"
    for name in STATIC_FILES:
        with resources.as_file(static / name) as src:
            shutil.copyfile(src, folder / name)
    return fragment()


def fragment() -> str:
    """The viewer's HTML: its containers and the three local scripts/styles."""
    v = VIEWER_DIR
    return f"""{MARKER}
<link rel="stylesheet" href="{v}/viewer.css">
<section id="brdf-viewer" class="brdf-viewer">
<h2>Interactive viewer</h2>
<div class="bv-controls">
 <label>model <select id="bv-model"></select></label>
 <label>channel <select id="bv-channel"></select></label>
 <label>θi <input id="bv-theta" type="range" min="0" max="89" step="0.5" value="30">
  <output id="bv-theta-out"></output>°</label>
 <label>φ <input id="bv-phi" type="range" min="0" max="180" step="1" value="0">
  <output id="bv-phi-out"></output>°</label>
 <label><input id="bv-log" type="checkbox" checked> log axis</label>
</div>
<div class="bv-row">
 <figure><canvas id="bv-inplane" width="560" height="340"></canvas>
  <figcaption>Plane through the normal at azimuth φ from the incidence plane: f_r against
  signed θo (+ on the φ + 180° side; at φ = 0 the specular side). Line: the model;
  points: measured samples within the tolerance of the plane
  (<span id="bv-tol"></span>), filled the nearer half.</figcaption></figure>
 <figure><canvas id="bv-polar" width="340" height="340"></canvas>
  <figcaption>The same plane as a polar plot: radius f_r (or its log), angle θo from
  the normal; the arrow is the light.</figcaption></figure>
</div>
<div class="bv-row">
 <figure><canvas id="bv-sphere-model" width="200" height="200"></canvas>
  <figcaption>fitted model (drag to move the light)</figcaption></figure>
 <figure><canvas id="bv-sphere-measured" width="200" height="200"></canvas>
  <figcaption>measured (interpolated; checkerboard: no data near)</figcaption></figure>
 <figure><canvas id="bv-residual" width="300" height="300"></canvas>
  <figcaption>Mean residual per (θh, θd) cell: <span id="bv-res-label"></span><br>
  <span id="bv-res-value">move the pointer over the map</span></figcaption></figure>
</div>
<p id="bv-light" class="bv-note"></p>
<h3>Parameters of <span id="bv-model-name"></span></h3>
<div id="bv-params"></div>
<div id="bv-warnings"></div>
<p id="bv-notes" class="bv-note"></p>
</section>
<script src="{v}/{DATA_FILE}"></script>
<script src="{v}/viewer.js"></script>
"""


def embed(page: str, html_fragment: str) -> str:
    """``page`` with the viewer inserted before its first section heading."""
    at = page.find("<h2")
    if at < 0:
        at = page.rfind("</body>")
    return page[:at] + html_fragment + page[at:]
