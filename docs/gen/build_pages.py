"""mkdocs-gen-files script: writes the generated pages into the site at build time
(docs/gen/pages.py: models with their lobe plots, API reference, command line, formats) and
the tutorials (docs/gen/notebooks.py: the notebooks, executed). Nothing is written into the
repository."""

import concurrent.futures
import pathlib
import sys

import mkdocs_gen_files

ROOT = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from docs.gen import notebooks, pages  # noqa: E402

# MathJax 3 (its npm package, unpacked by `make docs` into build/mathjax): served from the
# site itself, so the equations render without network
MATHJAX = ROOT / "build" / "mathjax" / "package" / "es5"
if not (MATHJAX / "tex-chtml.js").exists():
    raise SystemExit(f"{MATHJAX / 'tex-chtml.js'} is missing: build the site with `make docs`, "
                     "which unpacks MathJax there")

# the notebooks run in their own kernels (the longest part of the build): start them first
with concurrent.futures.ThreadPoolExecutor(1) as pool:
    tutorials = pool.submit(notebooks.tutorials)

    for path, text in pages.text_pages().items():
        with mkdocs_gen_files.open(path, "w") as f:
            f.write(text)

    import brdffit

    for name in brdffit.MODELS:
        with mkdocs_gen_files.open(f"models/{name}.png", "wb") as f:
            f.write(pages.model_plot(name))

    for src in [MATHJAX / "tex-chtml.js", *sorted((MATHJAX / "output" / "chtml" / "fonts"
                                                   / "woff-v2").glob("*.woff"))]:
        with mkdocs_gen_files.open(f"javascripts/mathjax/{src.relative_to(MATHJAX).as_posix()}",
                                   "wb") as f:
            f.write(src.read_bytes())

    for name, data in tutorials.result().items():
        with mkdocs_gen_files.open(f"tutorials/{name}", "wb") as f:
            f.write(data)
