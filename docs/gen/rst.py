"""Docstrings as Markdown: brdffit's docstrings are written for reading in the source (RST
roles and literals, RST simple tables, ``Layout::`` literal blocks, Markdown tables in the
model classes). :func:`to_markdown` turns the RST parts into their Markdown equivalents so
that MkDocs renders every docstring without warnings and without editing it."""

import functools
import importlib.util
import pathlib
import re
import unicodedata

_ROOT = pathlib.Path(__file__).resolve().parents[2]
_spec = importlib.util.spec_from_file_location("_make_export_doc",
                                               _ROOT / "docs" / "make_export_doc.py")
_export_doc = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_export_doc)

# :func:`name`, :class:`~pkg.Name`, :data:`X` ... -> `name`
_ROLE = re.compile(r":(?:py:)?(?:func|class|data|meth|mod|attr|obj|exc|const|ref|term):`~?([^`]+)`")
# a paragraph that ends in "::" introduces a literal block in RST; Markdown needs ":" only
_LITERAL_INTRO = re.compile(r"(\S)::$", re.M)
_BARE_LITERAL = re.compile(r"^(\s*)::$", re.M)
# code-like indexing in prose, ``models[c](wi, wo)``, would read as a Markdown link
_INDEX_CALL = re.compile(r"(\w)\[([^\]\n]*)\]\(")
_CODE_SPAN = re.compile(r"(`+)(?:.|\n)*?\1")


def _escape_index_calls(text: str) -> str:
    out = []
    for line in text.split("\n"):
        if line.startswith("    "):  # an indented code block: verbatim
            out.append(line)
            continue
        pieces, last = [], 0
        for m in _CODE_SPAN.finditer(line):
            pieces.append(_INDEX_CALL.sub(r"\1\\[\2\\](", line[last:m.start()]))
            pieces.append(m[0])
            last = m.end()
        pieces.append(_INDEX_CALL.sub(r"\1\\[\2\\](", line[last:]))
        out.append("".join(pieces))
    return "\n".join(out)


_SECTION = re.compile(r"^(Arguments|Args|Attributes|Parameters|Fields|Keys|Raises):\s*$")
_ITEM = re.compile(r"^( +)([\w*][\w*, .\[\]()-]*?): (.*)$")


def _sections_as_lists(text: str) -> str:
    """``Arguments:`` blocks (an indented ``name: text`` per item, continuation lines
    indented further) as a bold title and a Markdown list, one item per name."""
    lines, out, i = text.split("\n"), [], 0
    while i < len(lines):
        m = _SECTION.match(lines[i])
        first = _ITEM.match(lines[i + 1]) if m and i + 1 < len(lines) else None
        if not first:
            out.append(lines[i])
            i += 1
            continue
        indent = len(first[1])
        out += ["", f"**{m[1]}**", ""]
        i += 1
        while i < len(lines):
            line = lines[i]
            item = _ITEM.match(line)
            if item and len(item[1]) == indent:
                out.append(f"- `{item[2]}`: {item[3]}")
            elif line.startswith(" " * (indent + 1)) and out[-1].startswith("- "):
                out[-1] += " " + line.strip()
            else:
                break
            i += 1
        out.append("")
    return "\n".join(out)


def slugify(heading: str) -> str:
    """Python-Markdown's toc anchor of a heading (its default ``slugify``)."""
    text = re.sub(r"`([^`]*)`", r"\1", heading).strip()
    text = unicodedata.normalize("NFKD", text).encode("ascii", "ignore").decode("ascii")
    text = re.sub(r"[^\w\s-]", "", text).strip().lower()
    return re.sub(r"[-\s]+", "-", text)


@functools.cache
def equation_sections() -> dict[str, str]:
    """``{"P15": "lambert", …}``: the section of docs/physics.md each equation is in."""
    out, slug = {}, ""
    for line in (_ROOT / "docs" / "physics.md").read_text(encoding="utf-8").splitlines():
        if line.startswith("## "):
            slug = slugify(line[3:])
        for tag in re.findall(r"\\tag\{(P\d+)\}", line):
            out.setdefault(tag, slug)
    return out


_EQUATION_REF = re.compile(r"\((?:docs/physics\.md )?(P\d+)\)")


def _link_equations(text: str, physics: str) -> str:
    """``(P15)`` and ``(docs/physics.md P15)`` as links to the physics page's section."""
    sections = equation_sections()

    def link(m):
        slug = sections.get(m[1])
        return f"[({m[1]})]({physics}#{slug})" if slug else m[0]

    out = []
    for line in text.split("\n"):
        if line.startswith("    "):
            out.append(line)
            continue
        pieces, last = [], 0
        for m in _CODE_SPAN.finditer(line):
            pieces.append(_EQUATION_REF.sub(link, line[last:m.start()]))
            pieces.append(m[0])
            last = m.end()
        pieces.append(_EQUATION_REF.sub(link, line[last:]))
        out.append("".join(pieces))
    return "\n".join(out)


def to_markdown(text: str, physics: str | None = None) -> str:
    """``text`` (a cleaned docstring) with RST roles as code spans, RST simple tables as
    Markdown tables and ``::`` literal-block markers as ``:``; with ``physics`` (the
    relative path of the physics page), equation citations ``(P15)`` become links to it."""
    text = _ROLE.sub(lambda m: f"`{m[1]}`", text)
    text = _sections_as_lists(text)
    text = _export_doc.rst_tables_to_markdown(text)
    text = _LITERAL_INTRO.sub(r"\1:", text)
    text = _BARE_LITERAL.sub("", text)
    text = _escape_index_calls(text)
    return _link_equations(text, physics) if physics else text
