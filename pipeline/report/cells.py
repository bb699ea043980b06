"""Every value the report page shows from an input, escaped: the page runs no script but the
vendored model-viewer, and a name in a metrics.json, a report.json or a library
(``<script>…``) is text on it, not markup.

:func:`e` escapes any value (``&``, ``<``, ``>``, ``"``, ``'``); :func:`num` formats a number
and escapes anything else (a damaged work-directory record shows as its text, not a
traceback); :func:`table` escapes its header, and its cells are markup the caller built from
escaped values.
"""

from __future__ import annotations

import html
import numbers


def e(v) -> str:
    """``str(v)`` with HTML's special characters (quotes too) as entities."""
    return html.escape(str(v), quote=True)


def isnum(v) -> bool:
    """A real number (numpy's too), not a bool."""
    return isinstance(v, numbers.Real) and not isinstance(v, bool)


def num(v, spec: str = ".2f") -> str:
    """``format(v, spec)`` of a number (not a bool); any other value escaped as text."""
    return format(v, spec) if isnum(v) else e(v)


def table(header: list[str], rows: list[list], cls: str = "") -> str:
    """A ``<table>``: ``header`` escaped, the cells of ``rows`` as they are (markup)."""
    head = "".join(f"<th>{e(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{c}</td>" for c in r) + "</tr>" for r in rows)
    c = f' class="{e(cls)}"' if cls else ""
    return f"<table{c}><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"
