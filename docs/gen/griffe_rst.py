"""A griffe extension for mkdocstrings: every brdffit docstring read as Markdown
(:func:`docs.gen.rst.to_markdown`: RST roles as code spans, RST simple tables as Markdown
tables), so the API reference renders the docstrings as written in the source."""

import pathlib
import sys

import griffe

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[2]))
from docs.gen.rst import to_markdown  # noqa: E402


class RstToMarkdown(griffe.Extension):
    def on_object(self, *, obj, **kwargs) -> None:
        if obj.docstring is not None:
            # the API pages are reference/api/*.md
            obj.docstring.value = to_markdown(obj.docstring.value, physics="../../physics.md")
