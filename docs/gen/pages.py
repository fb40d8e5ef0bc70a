"""The documentation site's generated pages, written from the code itself so that they cannot
drift from it: the models (the registry: ``Param`` declarations, docstrings, a plot of each
lobe), the API reference (every name of ``brdffit.__all__``), the command line (the typer
app: every command, option, default and the exit codes) and the file formats (``FORMATS``,
each module's docstring, the files it was tested on, its error messages).

:func:`text_pages` returns ``{path: Markdown}`` and needs neither MkDocs nor a plot: the
test suite checks these pages (tests/test_docs_site.py). ``docs/gen/build_pages.py`` writes
them into the site at build time (mkdocs-gen-files), with :func:`model_plot` for each model.
Nothing here is committed as output.
"""

import ast
import inspect
import io
import pathlib
import re

from docs.gen.rst import to_markdown

ROOT = pathlib.Path(__file__).resolve().parents[2]

# -- API reference ------------------------------------------------------------------------------

# defining private module (brdffit._EXPORTS) -> (page, section title); a module not listed
# here lands on the "other" page, so a new public name always gets an entry
API_SECTIONS: dict[str, tuple[str, str]] = {
    "_constraints": ("models", "Models and their parameters"),
    "_models": ("models", "Models and their parameters"),
    "_models.extra": ("models", "Models and their parameters"),
    "_models.offset": ("models", "Models and their parameters"),
    "_geometry": ("physics", "Geometry, Fresnel, microfacets, properties"),
    "_fresnel": ("physics", "Geometry, Fresnel, microfacets, properties"),
    "_microfacet": ("physics", "Geometry, Fresnel, microfacets, properties"),
    "_properties": ("physics", "Geometry, Fresnel, microfacets, properties"),
    "_measurement": ("files", "Measurements and files"),
    "_io": ("files", "Measurements and files"),
    "_simulate": ("simulate", "Simulator"),
    "_design": ("design", "Experimental design"),
    "_inspect": ("inspect", "Inspection of measurements"),
    "_inspect.remedies": ("inspect", "Inspection of measurements"),
    "_fit": ("fit", "Fitting and results"),
    "_scale": ("fit", "Fitting and results"),
    "_losses": ("fit", "Fitting and results"),
    "_result": ("fit", "Fitting and results"),
    "_distributed": ("fit", "Fitting and results"),
    "_export": ("export", "Renderer export"),
    "_plot": ("render", "Rendering, plots and reports"),
    "_render": ("render", "Rendering, plots and reports"),
    "_report": ("render", "Rendering, plots and reports"),
}
API_PAGE_ORDER = ("fit", "models", "files", "simulate", "design", "inspect", "export", "render",
                  "physics", "other")


def api_page_of(module: str) -> str:
    """The API page of a name defined in ``brdffit.<module>`` (by the longest listed prefix:
    ``_distributed.x`` goes where ``_distributed`` goes); "other" when none is listed."""
    parts = module.split(".")
    for k in range(len(parts), 0, -1):
        key = ".".join(parts[:k])
        if key in API_SECTIONS:
            return API_SECTIONS[key][0]
    return "other"


def public_names() -> list[str]:
    import brdffit

    return list(brdffit.__all__)


def exports() -> dict[str, str]:
    import brdffit

    return dict(brdffit._EXPORTS)


def api_anchor(name: str) -> str:
    """The HTML id of a public name's entry (mkdocstrings' heading id)."""
    return f"brdffit.{name}"


def _identifier(name: str, module: str) -> str:
    """The object's path where it is defined (mkdocstrings reads the source statically)."""
    import brdffit

    obj = getattr(brdffit, name)
    mod = getattr(obj, "__module__", None)
    qual = getattr(obj, "__qualname__", None)
    if (inspect.isclass(obj) or inspect.isfunction(obj)) and mod and qual and "<" not in qual \
            and mod.startswith("brdffit") and getattr(__import__(mod, fromlist=["_"]),
                                                      qual, None) is obj:
        return f"{mod}.{qual}"
    return f"brdffit.{module}.{name}"


def api_pages() -> dict[str, str]:
    groups: dict[str, list[str]] = {}
    titles = {page: title for page, title in API_SECTIONS.values()}
    titles["other"] = "Other names"
    for name, module in sorted(exports().items()):
        page = api_page_of(module)
        groups.setdefault(page, []).append(name)
    pages = {}
    index = ["# API reference", "",
             "Every public name of `brdffit` (`brdffit.__all__`), generated from its docstring. "
             "The namespace is flat: `import brdffit as bf; bf.fit(...)`. Conventions are those "
             "of the [physics page](../../physics.md); the docstrings cite its equations as "
             "(P…).", ""]
    for page in API_PAGE_ORDER:
        names = groups.get(page, [])
        lines = [f"# {titles[page]}", ""]
        if page == "other":
            lines.append("Public names whose module `docs/gen/pages.py` (`API_SECTIONS`) does "
                         "not group yet: " + ("none." if not names else "") + "\n")
        for name in names:
            # the entry is read where the object is defined (the public namespace is lazy, so
            # a static reader cannot follow it); the anchor is the public name
            lines += [f"[](){{ #{api_anchor(name)} }}", "",
                      f"::: {_identifier(name, exports()[name])}", "    options:",
                      f"      heading: brdffit.{name}", "      show_root_heading: true",
                      f"      toc_label: {name}", ""]
        if page == "fit":
            lines += ["[](){ #brdffit.version }", "", "## brdffit.\\_\\_version\\_\\_", "",
                      "The package version, a string (`brdffit --version` prints it).", ""]
        pages[f"reference/api/{page}.md"] = "\n".join(lines)
        listed = ", ".join(f"[`{n}`]({page}.md#{api_anchor(n)})" for n in names)
        if page == "fit":
            listed += ", [`__version__`](fit.md#brdffit.version)"
        index.append(f"- **[{titles[page]}]({page}.md)**: {listed}")
    pages["reference/api/index.md"] = "\n".join(index) + "\n"
    return pages


# -- models ---------------------------------------------------------------------------------------

CARD = ("lambert", "phong", "phong-classic", "blinn-phong", "torrance-sparrow", "cook-torrance")


def model_groups() -> dict[str, list[str]]:
    from brdffit._models.registry import COMBINATIONS, MODELS

    groups = {"The card's models": [], "Composed models": [], "Coated and layered models": []}
    for name in MODELS:
        spec = COMBINATIONS.get(name, "")
        if name in CARD:
            groups["The card's models"].append(name)
        elif "fresnel-diffuse" in spec or ":refracted" in spec:
            groups["Coated and layered models"].append(name)
        else:
            groups["Composed models"].append(name)
    return groups


def _param_table(cls) -> list[str]:
    rows = ["| parameter | unit | range | default | per channel | meaning |",
            "|---|---|---|---|---|---|"]
    for p in cls.PARAMS:
        rows.append(f"| `{p.name}` | {p.unit} | {p.range_text()} | {p.default:g} | "
                    f"{'yes' if p.per_channel else 'no'} | {p.description} |")
    return rows


def model_page(name: str) -> str:
    from brdffit._models.registry import COMBINATIONS, MODELS

    cls = MODELS[name]
    doc = to_markdown(inspect.cleandoc(cls.__doc__ or "(no docstring)"), physics="../physics.md")
    spec = COMBINATIONS.get(name)
    example = ", ".join(f"{p.name}={p.default:g}" for p in cls.PARAMS)
    lines = [f"# {name}", ""]
    if spec:
        lines += [f"A named combination of building blocks: `{spec}` (class "
                  f"`{cls.__name__}`).", ""]
    else:
        lines += [f"Class [`brdffit.{cls.__name__}`](../reference/api/models.md#"
                  f"{api_anchor(cls.__name__)}).", ""]
    lines += ["## Formula, variant and reference", "",
              "From the class docstring:", "", doc, "",
              "## Parameters", "",
              "From the model's `Param` declarations (the fitter optimises through their "
              "bijections, so a fit stays inside these ranges):", "", *_param_table(cls), ""]
    reciprocal = getattr(cls, "RECIPROCAL", True)
    verdict = "yes" if reciprocal else "no — reported as such by `brdffit check`"
    lines += [f"**Reciprocal** (P5): {verdict}."]
    ref = getattr(cls, "REFERENCE", None)
    if ref:
        lines += ["", f"**Reference**: {ref}"]
    lines += ["", "## Lobe", "",
              f"![{name}: f_r in the plane of incidence]({name}.png)", "",
              "f_r (1/sr, log scale) in the plane of incidence at θi = 0°, 30° and 60°, with "
              "every parameter at its default (above); negative θo is the incidence side. "
              "Drawn at build time from the model itself.", "",
              "## Use", "", "```sh",
              f"brdffit fit FILE --model {name} -o fit.json",
              f"brdffit check --model {name}", "```", "", "```python",
              f'model = bf.make_model("{name}", {example})', "```", ""]
    return "\n".join(lines)


def model_index() -> str:
    from brdffit._models.registry import MODELS

    lines = ["# Models", "",
             "One page per model of the registry (`brdffit.MODELS`, `brdffit models`), "
             "generated from the class: its docstring gives the formula, the variant and the "
             "reference, its `Param` declarations the domain table, and the lobe is drawn "
             "from the model at build time. Any composition of building blocks is a model "
             "too (`lambert+ggx+ggx`, see [Composed models](../physics.md#composed-models)); "
             "[Choose a model](../howto/choose-a-model.md) says how to pick one.", ""]
    for group, names in model_groups().items():
        lines += [f"## {group}", "", "| model | parameters | summary |", "|---|---|---|"]
        for n in names:
            cls = MODELS[n]
            first = (cls.__doc__ or "").strip().split("\n")[0]
            first = to_markdown(first, physics="../physics.md").replace("|", "\\|")
            if len(first) > 140:
                first = first[:137] + "…"
            params = ", ".join(p.name for p in cls.PARAMS)
            lines.append(f"| [{n}]({n}.md) | {params} | {first} |")
        lines.append("")
    return "\n".join(lines)


def model_nav() -> str:
    """models/SUMMARY.md: the section's navigation (mkdocs-literate-nav)."""
    lines = ["- [Overview](index.md)"]
    for group, names in model_groups().items():
        lines.append(f"- {group}")
        lines += [f"    - [{n}]({n}.md)" for n in names]
    return "\n".join(lines) + "\n"


def model_pages() -> dict[str, str]:
    from brdffit._models.registry import MODELS

    pages = {"models/index.md": model_index(), "models/SUMMARY.md": model_nav()}
    pages.update({f"models/{n}.md": model_page(n) for n in MODELS})
    return pages


def model_plot(name: str) -> bytes:
    """PNG of the model's in-plane lobe at default parameters."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    import brdffit as bf

    cls = bf.MODELS[name]
    model = bf.make_model(name, **{p.name: p.default for p in cls.PARAMS})
    theta_o = np.radians(np.linspace(-89.0, 89.0, 357))
    fig, ax = plt.subplots(figsize=(6.0, 3.2), dpi=90)
    for deg in (0.0, 30.0, 60.0):
        ti = np.radians(deg)
        wi = np.stack([-np.sin(ti) * np.ones_like(theta_o), np.zeros_like(theta_o),
                       np.cos(ti) * np.ones_like(theta_o)], axis=-1)
        wo = np.stack([np.sin(theta_o), np.zeros_like(theta_o), np.cos(theta_o)], axis=-1)
        f = np.asarray(model(wi, wo))
        f = f.reshape(f.shape[0], -1)[:, 0] if f.ndim > 1 else f
        ax.semilogy(np.degrees(theta_o), np.maximum(f, 1e-6), label=f"θi = {deg:g}°")
    ax.set_xlabel("θo (degrees, in the plane of incidence)")
    ax.set_ylabel("f_r (1/sr)")
    ax.set_title(name)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return buf.getvalue()


# -- command line ---------------------------------------------------------------------------------

def _cli_doc_paragraph(doc: str, start: str) -> str:
    for para in doc.split("\n\n"):
        if para.strip().startswith(start):
            return " ".join(para.split())
    return ""


def _option_row(p, fill) -> str:
    names = ", ".join(f"`{o}`" for o in [*p.opts, *p.secondary_opts])
    if p.param_type_name == "argument":
        names = f"`{p.name.upper()}`" + (" …" if p.nargs == -1 else "")
    kind = "flag" if getattr(p, "is_flag", False) else p.type.name.lower()
    if getattr(p, "multiple", False):
        kind += ", repeatable"
    if getattr(p, "is_flag", False) or p.default is None or p.required:
        default = "required" if p.required else ""
        if getattr(p, "is_flag", False) and p.default not in (None, False):
            default = f"`{p.default}`"
    else:
        d = p.default
        default = f"`{', '.join(map(str, d)) if isinstance(d, (list, tuple)) else d}`"
    help_text = " ".join((fill(getattr(p, "help", None)) or "").split()).replace("|", "\\|")
    return f"| {names} | {kind} | {default} | {help_text} |"


def cli_page() -> str:
    import click
    import typer.main

    import brdffit._cli as cli
    from brdffit._cli.helptext import fill

    root = typer.main.get_command(cli.app)
    doc = cli.__doc__ or ""
    lines = ["# Command line", "",
             "Generated from the `brdffit` command itself (its typer app), with the library's "
             "current defaults and choices filled into the help texts, as `brdffit COMMAND "
             "--help` shows them.", "",
             f"{root.help}", "",
             "## Exit status", "", _cli_doc_paragraph(doc, "Exit status:"), "",
             _cli_doc_paragraph(doc, "Outputs are written"), "",
             "## Environment", "",
             "- `BRDFFIT_CACHE_DIR`: folder of JAX's persistent compilation cache and the "
             "stored fit programs.",
             f"- `{cli.FAST_EXIT_SWITCH}=1`: end the process through the interpreter's normal "
             "teardown instead of `os._exit`.",
             "- `BRDFFIT_DATA_DIR`, `BRDFFIT_DATA_CACHE`: where `brdffit data` looks for and "
             "stores the public measured files.", ""]

    def walk(cmd, path):
        out = []
        ctx = click.Context(cmd, info_name=path[-1])
        usage = " ".join(cmd.collect_usage_pieces(ctx))
        title = " ".join(path)
        out += [f"## {title}" if len(path) == 2 else f"### {title}", "", "```text",
                f"{title} {usage}", "```", ""]
        help_text = fill(cmd.help) or ""
        out += [inspect.cleandoc(help_text).replace("\b\n", ""), ""]
        if hasattr(cmd, "list_commands"):  # a group (typer's own click classes: duck-typed)
            for name in cmd.list_commands(ctx):
                out += walk(cmd.get_command(ctx, name), [*path, name])
            return out
        params = [p for p in cmd.params if not getattr(p, "hidden", False)]
        if params:
            out += ["| argument / option | type | default | meaning |", "|---|---|---|---|"]
            out += [_option_row(p, fill) for p in params]
            out.append("")
        return out

    ctx = click.Context(root, info_name="brdffit")
    for name in root.list_commands(ctx):
        lines += walk(root.get_command(ctx, name), ["brdffit", name])
    return "\n".join(lines) + "\n"


# -- file formats ---------------------------------------------------------------------------------

def _message_text(node: ast.expr) -> str | None:
    """A string or f-string literal as text, placeholders shown as ‹…›."""
    if isinstance(node, ast.Constant) and isinstance(node.value, str):
        return node.value
    if isinstance(node, ast.JoinedStr):
        parts = []
        for v in node.values:
            if isinstance(v, ast.Constant):
                parts.append(str(v.value))
            else:
                parts.append("‹" + ast.unparse(v.value) + "›")
        return "".join(parts)
    if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Add):
        a, b = _message_text(node.left), _message_text(node.right)
        return a + b if a is not None and b is not None else None
    return None


def error_messages(module_file: pathlib.Path) -> list[str]:
    """The messages of every ``FormatError(...)`` the module raises, in source order."""
    tree = ast.parse(module_file.read_text(encoding="utf-8"))
    out = []
    for node in ast.walk(tree):
        if (isinstance(node, ast.Call) and isinstance(node.func, ast.Name)
                and node.func.id in ("FormatError", "MeasurementFileNotFoundError")
                and node.args):
            text = _message_text(node.args[0])
            if text is not None:
                out.append((node.lineno, " ".join(text.split())))
    return [t for _, t in sorted(set(out))]


def formats_page() -> str:
    import brdffit.datasets as datasets
    from brdffit._io import FORMATS

    io_doc = to_markdown(inspect.cleandoc(__import__("brdffit._io", fromlist=["_"]).__doc__))
    common = ROOT / "brdffit" / "_io" / "_common.py"
    lines = ["# File formats", "",
             "Generated from `brdffit._io`: the format table, each module's docstring (its "
             "layout and conventions), the files each reader is tested on, and every error "
             "message its reader can give. Every reader fails on malformed input with one "
             "[`FormatError`](api/files.md#brdffit.FormatError) (a `ValueError`) whose "
             "message starts with the file and line; ‹…› below stands for the value filled in.",
             "", io_doc, "",
             "## Errors every reader shares", ""]
    lines += [f"- {_md_escape(m)}" for m in error_messages(common)]
    lines.append("")
    synthetic = sorted((ROOT / "data" / "synthetic").glob("*"))
    for name, info in FORMATS.items():
        mod = info.read.__module__
        path = ROOT / (mod.replace(".", "/") + ".py")
        doc = to_markdown(inspect.cleandoc(__import__(mod, fromlist=["_"]).__doc__ or ""),
                          physics="../physics.md")
        doc = re.sub(r"^(#+) ", r"#\1## ", doc, flags=re.M)  # keep its headings below ours
        lines += [f"## {name}: {info.description}", "",
                  f"Suffixes: {', '.join(f'`{s}`' for s in info.suffixes) or '(by content)'}; "
                  f"read: [`{info.read.__name__}`](api/files.md#brdffit.{info.read.__name__})"
                  if _public(info.read.__name__) else
                  f"Suffixes: {', '.join(f'`{s}`' for s in info.suffixes) or '(by content)'}; "
                  f"read: `{info.read.__name__}`"]
        if info.write is not None:
            wn = info.write.__name__
            lines[-1] += (f"; write: [`{wn}`](api/files.md#brdffit.{wn})" if _public(wn)
                          else f"; write: `{wn}`")
        else:
            lines[-1] += "; read only"
        lines[-1] += "."
        lines += ["", doc, "", "### Tested on", ""]
        tested = [f"- `{d.name}` (`brdffit data fetch {d.name}`): {d.description}; "
                  f"{d.licence}" for d in datasets.REGISTRY.values() if d.format == name]
        tested += [f"- `data/synthetic/{p.name}` (in the repository)" for p in synthetic
                   if p.suffix in info.suffixes and p.name != "README.md"]
        tests = sorted((ROOT / "tests").glob(f"test_io_{name}*.py"))
        tested += [f"- the tests in `tests/{t.name}`" for t in tests]
        lines += tested or ["- round trips written by the tests (`tests/test_io_text_variants.py`)"]
        lines += ["", "### Error messages", ""]
        msgs = error_messages(path)
        lines += [f"- {_md_escape(m)}" for m in msgs] or ["- (only the shared ones above)"]
        lines.append("")
    return "\n".join(lines)


def _public(name: str) -> bool:
    return name in exports()


def _md_escape(text: str) -> str:
    return "`" + text.replace("`", "'") + "`"


# -- all ------------------------------------------------------------------------------------------

def text_pages() -> dict[str, str]:
    pages = {}
    pages.update(api_pages())
    pages.update(model_pages())
    pages["reference/cli.md"] = cli_page()
    pages["reference/formats.md"] = formats_page()
    return pages
