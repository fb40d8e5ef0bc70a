"""The documentation site (mkdocs.yml, docs/), checked without building it.

`make docs` builds the site with MkDocs in strict mode (warnings are errors, which includes
every broken link and anchor); CI runs it after the suite. This file checks in seconds what
can drift between builds, without MkDocs installed:

* the generated pages (docs/gen/pages.py: models, API, command line, formats) are generated
  from the current code without error, every registry model has its page, every public name
  of ``brdffit.__all__`` has its API reference entry, every command of the CLI its section;
* every relative link of every page (hand-written and generated) names a page that exists,
  and an anchor, where it names one, that the target page has;
* every ``brdffit …`` command line on the pages names a command and options the CLI has;
* the how-to pages' Python examples run (each page's blocks in order, in one namespace, in
  a temporary folder that sees the repository's ``data/``); those of the cluster page (a
  local Dask cluster), the export page (a compiled GGX fit) and the getting-started page (a
  Cook–Torrance fit of a hemispherical session) run with the slow tests.
"""

import os
import pathlib
import re
import shlex

import pytest

from tests.helpers import REPO

DOCS = REPO / "docs"
pages_mod = pytest.importorskip("docs.gen.pages")

HOWTO_SLOW = {"cluster.md", "export.md"}
# pages of the site that are not Markdown files under docs/ (nav entries)
TUTORIALS = sorted(p.name for p in (REPO / "notebooks").glob("*.ipynb"))


@pytest.fixture(scope="module")
def generated() -> dict[str, str]:
    return pages_mod.text_pages()


@pytest.fixture(scope="module")
def site_pages(generated) -> dict[str, str]:
    """Every Markdown page of the site: docs/**/*.md plus the generated ones."""
    pages = {p.relative_to(DOCS).as_posix(): p.read_text(encoding="utf-8")
             for p in DOCS.rglob("*.md") if "gen" not in p.relative_to(DOCS).parts}
    pages.update(generated)
    return pages


# -- generated pages --------------------------------------------------------------------------

def test_every_model_has_a_page_with_its_domain_table(generated):
    import brdffit as bf

    for name, cls in bf.MODELS.items():
        page = generated[f"models/{name}.md"]
        assert f"# {name}" in page
        for p in cls.PARAMS:
            assert f"| `{p.name}` | {p.unit} | {p.range_text()} |" in page, (name, p.name)
        assert f"]({name}.md)" in generated["models/SUMMARY.md"]
        assert f"({name}.png)" in page


def test_model_page_shows_the_docstring(generated):
    import brdffit as bf

    first = bf.CookTorrance.__doc__.strip().split("\n")[0]
    assert first in generated["models/cook-torrance.md"]


def test_every_public_name_has_an_api_entry(generated):
    import brdffit as bf

    api = "\n".join(v for k, v in generated.items() if k.startswith("reference/api/"))
    entries = set(re.findall(r"\[\]\(\)\{ #brdffit\.(\w+) \}", api))
    missing = [n for n in bf.__all__ if n not in entries and n != "__version__"]
    assert not missing, f"public names without an API entry: {missing}"
    assert "#brdffit.version" in api
    directives = re.findall(r"^::: (\S+)$", api, flags=re.M)
    assert len(directives) == len(bf.__all__) - 1


def test_cli_page_has_every_command_and_option(generated):
    import click
    import typer.main

    from brdffit._cli import app

    page = generated["reference/cli.md"]
    root = typer.main.get_command(app)
    ctx = click.Context(root, info_name="brdffit")
    for name in root.list_commands(ctx):
        cmd = root.get_command(ctx, name)
        assert f"## brdffit {name}" in page
        for p in getattr(cmd, "params", []):
            for opt in p.opts:
                if opt.startswith("-"):
                    assert f"`{opt}`" in page, (name, opt)
    assert "Exit status" in page and "2 bad input" in page


def test_formats_page_lists_every_format_and_its_errors(generated):
    from brdffit._io import FORMATS

    page = generated["reference/formats.md"]
    for name, info in FORMATS.items():
        assert f"## {name}: {info.description}" in page
    assert page.count("### Error messages") == len(FORMATS)
    assert "NUM_POINTS" in page  # an ASTM reader message, read from its source


# -- links -----------------------------------------------------------------------------------

_LINK = re.compile(r"(?<!!)\[[^\]]*\]\(([^)\s]+)\)|!\[[^\]]*\]\(([^)\s]+)\)")
_FENCE = re.compile(r"^```.*?^```", re.S | re.M)


def _slug(heading: str) -> str:
    """Python-Markdown's toc slug (the default slugify), an attribute list removed."""
    from docs.gen.rst import slugify

    return slugify(re.sub(r"\{.*?\}\s*$", "", heading))


def _anchors(text: str) -> set[str]:
    body = _FENCE.sub("", text)
    found = {_slug(h) for h in re.findall(r"^#{1,6} (.+)$", body, flags=re.M)}
    found |= set(re.findall(r"\{ ?#([\w.-]+) ?\}", body))
    return found


def test_internal_links_resolve(site_pages):
    images = {f"models/{n}.png" for n in __import__("brdffit").MODELS}
    known = set(site_pages) | {f"tutorials/{t}" for t in TUTORIALS} | images
    problems = []
    for page, text in site_pages.items():
        body = _FENCE.sub("", text)
        for m in _LINK.finditer(body):
            target = m[1] or m[2]
            if re.match(r"^[a-z]+:", target) or target.startswith("#") and not target[1:]:
                continue
            path, _, anchor = target.partition("#")
            if not path:
                dest = page
            else:
                dest = os.path.normpath(os.path.join(os.path.dirname(page), path))
                dest = pathlib.PurePosixPath(dest).as_posix()
            if dest not in known:
                problems.append(f"{page}: {target} (no page {dest})")
            elif anchor and dest in site_pages and anchor not in _anchors(site_pages[dest]):
                problems.append(f"{page}: {target} (no anchor #{anchor} in {dest})")
    assert not problems, "\n".join(problems)


def test_nav_names_existing_pages(site_pages):
    text = (REPO / "mkdocs.yml").read_text(encoding="utf-8")
    nav = text[text.index("\nnav:"):]
    for target in re.findall(r"([\w/.-]+\.(?:md|ipynb))\s*$", nav, flags=re.M):
        assert target in site_pages or target in {f"tutorials/{t}" for t in TUTORIALS}, target


# -- command lines ----------------------------------------------------------------------------

def _command_lines(text: str) -> list[str]:
    lines = []
    for block in re.findall(r"^```(?:sh|bash)\n(.*?)^```", text, flags=re.S | re.M):
        for line in block.splitlines():
            line = line.split("  #")[0].strip()
            if line.startswith("brdffit "):
                lines.append(line)
    return lines


def test_command_lines_on_the_pages_exist(site_pages):
    import click
    import typer.main

    from brdffit._cli import app

    root = typer.main.get_command(app)
    problems, n = [], 0
    for page, text in site_pages.items():
        if page.startswith("reference/"):
            continue
        for line in _command_lines(text):
            n += 1
            words = shlex.split(line)[1:]
            cmd, ctx = root, click.Context(root, info_name="brdffit")
            # typer's commands are its own click classes: a group is what has subcommands
            while hasattr(cmd, "list_commands") and words and words[0] in cmd.list_commands(ctx):
                cmd = cmd.get_command(ctx, words.pop(0))
            if hasattr(cmd, "list_commands"):
                problems.append(f"{page}: {line} (no such command)")
                continue
            opts = {o for p in cmd.params for o in [*p.opts, *p.secondary_opts]}
            for w in words:
                if w.startswith("-") and w.split("=")[0] not in opts:
                    problems.append(f"{page}: {line} (no option {w})")
    assert n >= 10
    assert not problems, "\n".join(problems)


# -- how-to examples -----------------------------------------------------------------------------

def _python_blocks(text: str) -> list[str]:
    return re.findall(r"^```python\n(.*?)^```", text, flags=re.S | re.M)


HOWTOS = sorted(p.name for p in (DOCS / "howto").glob("*.md"))


def _run_howto(name: str, tmp_path, monkeypatch, folder: str = "howto") -> None:
    blocks = _python_blocks((DOCS / folder / name).read_text(encoding="utf-8"))
    assert blocks, f"{name} has no Python example"
    (tmp_path / "data").symlink_to(REPO / "data")
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MPLBACKEND", "Agg")
    namespace: dict = {"__name__": f"howto_{name}"}
    for block in blocks:
        exec(compile(block, f"docs/{folder}/{name}", "exec"), namespace)  # noqa: S102


@pytest.mark.parametrize("name", [n for n in HOWTOS if n not in HOWTO_SLOW])
def test_howto_example_runs(name, tmp_path, monkeypatch):
    _run_howto(name, tmp_path, monkeypatch)


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(HOWTO_SLOW))
def test_howto_example_runs_slow(name, tmp_path, monkeypatch):
    if name == "cluster.md":
        pytest.importorskip("distributed")
    _run_howto(name, tmp_path, monkeypatch)


@pytest.mark.slow
def test_getting_started_example_runs(tmp_path, monkeypatch):
    _run_howto("getting-started.md", tmp_path, monkeypatch, folder=".")


def test_every_howto_has_an_example():
    for name in HOWTOS:
        assert _python_blocks((DOCS / "howto" / name).read_text(encoding="utf-8")), name


def test_readme_links_to_the_site_pages():
    text = (REPO / "README.md").read_text(encoding="utf-8")
    section = text[text.index("## Documentation"):]
    section = section[:section.index("\n## ", 1)]
    links = re.findall(r"\]\(([^)#]+)\)", section)
    assert len(links) >= 8
    for link in links:
        assert (REPO / link).exists(), link


def test_site_builds_strict_and_offline():
    """`make docs` fails on any warning, and the pages load nothing from the network."""
    config = (REPO / "mkdocs.yml").read_text(encoding="utf-8")
    assert re.search(r"^strict: true", config, flags=re.M)
    assert "--strict" in (REPO / "Makefile").read_text(encoding="utf-8")
    assert "font: false" in config  # Material would load Google's web fonts
    scripts = re.findall(r"^extra_javascript:\n((?:  - .*\n)+)", config, flags=re.M)
    assert scripts and "http" not in scripts[0]
    assert "make docs" in (REPO / ".ci" / "run").read_text(encoding="utf-8")
