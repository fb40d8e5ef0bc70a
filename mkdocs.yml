# The documentation site: `make docs` builds it into site/ (MkDocs + Material, mkdocstrings,
# mkdocs-jupyter, mkdocs-gen-files, mkdocs-literate-nav; the `docs` extra of pyproject.toml).
# Generated pages (models, API, command line, formats, tutorials) are written at build time by
# docs/gen/build_pages.py; tests/test_docs_site.py checks them without building.
site_name: brdffit
site_description: Differentiable BRDF fitting in JAX — models, fits, uncertainties, reports
docs_dir: docs
site_dir: site
strict: true
use_directory_urls: false  # the site works opened from disk (file://), without a server
exclude_docs: |
  gen/
  *.py

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

theme:
  name: material
  font: false  # no web fonts: the site needs no network
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.arithmatex:
      generic: true
  - pymdownx.details
  - pymdownx.highlight
  - pymdownx.superfences

extra_javascript:
  - javascripts/mathjax-config.js
  - javascripts/mathjax/tex-chtml.js

plugins:
  - search
  - gen-files:
      scripts:
        - docs/gen/build_pages.py
  - literate-nav:
      nav_file: SUMMARY.md
  - mkdocs-jupyter:
      execute: false
      include: ["tutorials/*.ipynb"]
      include_source: true
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: null
            extensions:
              - docs/gen/griffe_rst.py:RstToMarkdown
            show_source: false
            show_root_full_path: true
            members_order: source
            filters: ["!^_"]
            show_signature_annotations: false
            separate_signature: true
            heading_level: 2

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Tutorials:
      - tutorials/01_brdf_basics.ipynb
      - tutorials/02_fit_residuals.ipynb
      - tutorials/03_real_measurements.ipynb
      - tutorials/04_model_zoo.ipynb
      - tutorials/05_experimental_design.ipynb
      - tutorials/06_data_quality.ipynb
  - The physics: physics.md
  - Models: models/
  - How-to:
      - Choose a model: howto/choose-a-model.md
      - Inspect data: howto/inspect-data.md
      - Design a measurement plan: howto/design-a-plan.md
      - Export to a renderer: howto/export.md
      - Fit on a cluster: howto/cluster.md
  - Reference:
      - Command line: reference/cli.md
      - File formats: reference/formats.md
      - Export mapping tables: export.md
      - API:
          - reference/api/index.md
          - reference/api/fit.md
          - reference/api/models.md
          - reference/api/files.md
          - reference/api/simulate.md
          - reference/api/design.md
          - reference/api/inspect.md
          - reference/api/export.md
          - reference/api/render.md
          - reference/api/physics.md
          - reference/api/other.md
