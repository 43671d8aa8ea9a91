"""report.html: the report's Markdown as one self-contained HTML page, for MLflow's artifact
viewer (it renders ``.html`` artefacts) and any browser.

The Markdown is rendered with markdown-it-py (CommonMark plus tables; raw HTML in the source
is escaped), which ``rich`` already requires: no new dependency. Every image that names a file
of the report folder is inlined as a base64 ``data:`` URI, so the page needs no other file.
"""

from __future__ import annotations

import base64
import html
import mimetypes
from pathlib import Path

STYLE = """
body { font-family: system-ui, -apple-system, "Segoe UI", sans-serif; margin: 1.5em auto;
       max-width: 1100px; padding: 0 1em; color: #1f2328; line-height: 1.45; }
h1, h2, h3 { border-bottom: 1px solid #d0d7de; padding-bottom: .2em; }
table { border-collapse: collapse; margin: .8em 0; }
th, td { border: 1px solid #d0d7de; padding: .25em .6em; text-align: right; }
th { background: #f6f8fa; }
code { background: #f6f8fa; padding: .1em .3em; border-radius: 4px; }
img { max-width: 100%; height: auto; display: block; margin: .5em 0; }
"""


def data_uri(path: Path) -> str:
    """A file as a ``data:<mime>;base64,...`` URI."""
    mime = mimetypes.guess_type(path.name)[0] or "application/octet-stream"
    return f"data:{mime};base64,{base64.b64encode(path.read_bytes()).decode('ascii')}"


def markdown_to_html(text: str, folder: Path | None = None) -> str:
    """The HTML body of Markdown ``text``; images naming a file in ``folder`` are inlined."""
    from markdown_it import MarkdownIt

    md = MarkdownIt("commonmark", {"html": False}).enable("table")
    tokens = md.parse(text)
    for token in tokens:
        for child in token.children or []:
            if child.type != "image" or folder is None:
                continue
            src = str(child.attrGet("src") or "")
            local = folder / src
            if src and "://" not in src and not src.startswith("data:") and local.is_file():
                child.attrSet("src", data_uri(local))
    return md.renderer.render(tokens, md.options, {})


def html_page(text: str, title: str, folder: Path | None = None) -> str:
    """A whole HTML document of Markdown ``text`` (see :func:`markdown_to_html`)."""
    return (
        '<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n'
        f"<title>{html.escape(title)}</title>\n<style>{STYLE}</style>\n</head>\n<body>\n"
        f"{markdown_to_html(text, folder)}</body>\n</html>\n"
    )
