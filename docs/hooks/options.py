"""MkDocs hook: the table of the run's options, rendered from their declarations.

Replaces the `<!-- options -->` marker of `reference/python-api.md` with one row per field
of `dexdash.spec.EvalSpec`: its `dexdash eval` flag, its default in `dexdash.evaluate`,
whether a server job takes it (or why not), and its help. So the page lists exactly the
options of this commit.
"""

from __future__ import annotations

from mkdocs.config.defaults import MkDocsConfig
from mkdocs.structure.files import Files
from mkdocs.structure.pages import Page

MARKER = "<!-- options -->"
PAGE = "reference/python-api.md"


def _cell(text: object) -> str:
    return str(text).replace("|", "\\|").replace("<", "&lt;").replace(">", "&gt;")


def render() -> str:
    from dexdash.options.keywords import evaluate_defaults
    from dexdash.options.option import Server, options_of
    from dexdash.spec import EvalSpec

    defaults = evaluate_defaults(EvalSpec)
    rows = [
        "| option | `dexdash eval` | `evaluate` default | server job | what |",
        "| --- | --- | --- | --- | --- |",
    ]
    for each, declared in options_of(EvalSpec):
        flags = ", ".join(f"`{f}`" for f in (f"--{each.name}", *declared.flags))
        default = "required" if each.name not in defaults else f"`{defaults[each.name]!r}`"
        server = "yes" if isinstance(declared.server, Server) else f"no: {declared.server}"
        rows.append(
            f"| `{each.name}` | {flags} | {_cell(default)} | {_cell(server)} | "
            f"{_cell(declared.help)} |"
        )
    return "\n".join(rows)


def on_page_markdown(markdown: str, page: Page, config: MkDocsConfig, files: Files) -> str:
    if page.file.src_uri != PAGE:
        return markdown
    if MARKER not in markdown:
        raise ValueError(f"{PAGE} has no {MARKER} marker for the options table")
    return markdown.replace(MARKER, render())
