"""mkdocs build hooks of the flexarm site (mkdocs.yml: ``hooks``).

- The command-line reference in cli.md is generated from the ``flexarm`` argument parser at
  build time, so the page cannot disagree with ``flexarm --help``.
- Pages link files of the repository outside docs/ (``../benchmarks/RESULTS.md``,
  ``../examples``) by relative links, which work in a clone and on a code host. The site has
  no such files: there the links point into the repository if mkdocs.yml sets ``repo_url``,
  and become the file's name as code otherwise.
- Math is rendered at build time: pymdownx.arithmatex (generic mode) wraps it in ``\( \)`` and
  ``\[ \]``, and latex2mathml turns it into MathML, which browsers draw themselves, so the site
  needs no script and no network (a lab machine, a train).
- The docstrings use Sphinx-style roles (``:func:`simulate```), which Markdown renders
  literally; the API pages show them as plain code. Their citations "docs/model.md section N"
  become links to that section of the model page.
"""

from __future__ import annotations

import os
import posixpath
import re

#: The line of docs/cli.md that the generated reference replaces.
CLI_MARKER = "<!-- flexarm-cli-reference -->"
#: Width of the generated help texts (argparse reads COLUMNS).
HELP_WIDTH = "80"

_LINK = re.compile(r"\[([^\]]+)\]\(([^)\s#]+)(#[^)\s]*)?\)")
_CITATION = re.compile(r"docs/model\.md (sections?) (\d+)")
_MODEL_HEADING = re.compile(r"^## (\d+)\. .+$", re.M)
_ROLE = re.compile(r":(?:py:)?(?:func|class|meth|mod|data|attr|obj|exc|const):(<code>)")
#: What pymdownx.arithmatex makes of ``$...$`` (a span) and of a math fence (a div), in generic mode.
_MATH = re.compile(r'<(span|div) class="arithmatex">\\([(\[])(.*?)\\[)\]]</\1>', re.S)


def cli_reference() -> str:
    """Markdown of ``flexarm --help`` and of every ``flexarm COMMAND --help``."""
    import argparse

    from flexarm.cli import _parser

    old = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = HELP_WIDTH
    try:
        parser = _parser()
        parts = ["### flexarm", "", "```text", parser.format_help().rstrip(), "```", ""]
        sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        for name, command in sub.choices.items():
            parts += [f"### flexarm {name}", "", "```text", command.format_help().rstrip(), "```", ""]
    finally:
        if old is None:
            del os.environ["COLUMNS"]
        else:
            os.environ["COLUMNS"] = old
    return "\n".join(parts)


def outside_links(markdown: str, page_dir: str, repo_url: str | None) -> str:
    """Rewrite relative links that leave the docs directory (see the module docstring)."""

    def rewrite(m: re.Match) -> str:
        text, target, anchor = m.group(1), m.group(2), m.group(3) or ""
        if "://" in target or target.startswith(("/", "mailto:")):
            return m.group(0)
        path = posixpath.normpath(posixpath.join(page_dir, target))
        if not path.startswith("../"):
            return m.group(0)
        repo_path = path.removeprefix("../")
        if repo_url:
            return f"[{text}]({repo_url.rstrip('/')}/blob/main/{repo_path}{anchor})"
        return text if repo_path in text else f"{text} (`{repo_path}`)"

    return _LINK.sub(rewrite, markdown)


def on_page_markdown(markdown: str, page, config, **kwargs) -> str:  # noqa: ANN001, ANN003 (mkdocs hook)
    if CLI_MARKER in markdown:
        markdown = markdown.replace(CLI_MARKER, cli_reference())
    return outside_links(markdown, posixpath.dirname(page.file.src_uri), config.get("repo_url"))


def model_anchors(config) -> dict[str, str]:  # noqa: ANN001
    """Section number -> anchor of the numbered sections of docs/model.md (as the toc makes them)."""
    from markdown.extensions.toc import slugify

    text = open(os.path.join(config["docs_dir"], "model.md"), encoding="utf-8").read()
    return {m.group(1): slugify(m.group(0).lstrip("# "), "-") for m in _MODEL_HEADING.finditer(text)}


def mathml(html: str) -> str:
    """The page's math (arithmatex's delimited TeX) as MathML: inline in spans, displayed in divs."""
    from html import unescape

    from latex2mathml.converter import convert

    def render(m: re.Match) -> str:
        tag, tex = m.group(1), unescape(m.group(3))
        return f'<{tag} class="arithmatex">{convert(tex, display="block" if tag == "div" else "inline")}</{tag}>'

    return _MATH.sub(render, html)


def on_page_content(html: str, page, config, **kwargs) -> str:  # noqa: ANN001, ANN003 (mkdocs hook)
    from mkdocs.utils import get_relative_url

    html = mathml(_ROLE.sub(r"\1", html))
    if page.file.src_uri == "model.md":
        return html
    anchors = model_anchors(config)
    model_url = get_relative_url("model/", page.url)

    def link(m: re.Match) -> str:
        anchor = anchors.get(m.group(2))
        return f'<a href="{model_url}#{anchor}">{m.group(0)}</a>' if anchor else m.group(0)

    return _CITATION.sub(link, html)
