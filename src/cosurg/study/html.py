"""The HTML of the self-contained pages (report, sweep summary, power): one style, one
table and figure writer, and figures inlined as base64 PNG (a page stays one file)."""

from __future__ import annotations

import base64
import html
import io
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["CSS", "Cell", "img", "page", "para", "png_uri", "table"]

CSS = """
body{font-family:system-ui,-apple-system,"Segoe UI",Roboto,sans-serif;margin:0 auto;
max-width:1200px;padding:1em 2em;color:#222;line-height:1.4}
h1{font-size:1.6em;margin-bottom:.2em}h2{border-bottom:2px solid #ddd;padding-bottom:.2em;
margin-top:2em}h3{margin-bottom:.3em}
table{border-collapse:collapse;margin:.5em 0 1em;font-size:.9em}
th,td{border:1px solid #ccc;padding:.25em .5em;text-align:left;vertical-align:top}
th{background:#f3f3f3}tbody tr:nth-child(even){background:#fafafa}td.n{text-align:right}
figure{margin:1em 0}img{max-width:100%;height:auto;border:1px solid #eee}
figcaption{font-size:.85em;color:#555}
pre{background:#f6f6f6;padding:.6em;overflow-x:auto;font-size:.8em;max-height:24em}
.banner{background:#fff4d6;border:1px solid #e6c35c;padding:.6em 1em;font-weight:600}
.reproduced{background:#d9f2d9;font-weight:600}
.not-reproduced{background:#f8d7d7;font-weight:600}
.not-testable{background:#e8e8e8;font-weight:600}
.better{background:#d9f2d9;font-weight:600}.worse{background:#f8d7d7;font-weight:600}
.no-significant-difference{background:#e8e8e8;font-weight:600}
.note{color:#555;font-size:.9em}nav ol{columns:2}
.grid{display:grid;grid-template-columns:repeat(auto-fill,minmax(480px,1fr));gap:.5em}
"""


def page(title: str, body: str) -> str:
    """A whole page: ``title`` as its title and heading, then ``body`` (HTML)."""
    t = html.escape(title)
    return (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        '<meta name="viewport" content="width=device-width, initial-scale=1">'
        f"<title>{t}</title><style>{CSS}</style></head><body><h1>{t}</h1>{body}</body></html>\n"
    )


def png_uri(fig: Figure, dpi: int = 100, **savefig: Any) -> str:
    """A figure as a ``data:image/png;base64,...`` URI (``savefig`` goes to matplotlib)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, **savefig)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


@dataclass(frozen=True)
class Cell:
    """A table cell with a CSS class."""

    text: str
    cls: str = ""


def table(head: Sequence[str], rows: Iterable[Sequence[str | Cell]], cls: str = "") -> str:
    """A table; every text is escaped."""
    e = html.escape
    out = [f'<table class="{cls}">' if cls else "<table>", "<thead><tr>"]
    out += [f"<th>{e(h)}</th>" for h in head]
    out.append("</tr></thead><tbody>")
    for row in rows:
        out.append("<tr>")
        for c in row:
            if isinstance(c, Cell):
                out.append(f'<td class="{e(c.cls)}">{e(c.text)}</td>')
            else:
                out.append(f"<td>{e(c)}</td>")
        out.append("</tr>")
    out.append("</tbody></table>")
    return "".join(out)


def img(uri: str, alt: str) -> str:
    """A figure with its caption."""
    e = html.escape(alt)
    return f'<figure><img src="{uri}" alt="{e}"><figcaption>{e}</figcaption></figure>'


def para(text: str, cls: str = "") -> str:
    """A paragraph of escaped text."""
    return f'<p class="{cls}">{html.escape(text)}</p>' if cls else f"<p>{html.escape(text)}</p>"
