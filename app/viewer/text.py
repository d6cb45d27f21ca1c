"""Text that reaches viser's HTML and markdown elements: escaped, one home for the rule.

viser renders ``gui.add_html`` as HTML and ``gui.add_markdown`` as markdown *with raw HTML passed
through unsanitised* (its ``rehypeRawDom``). Every value that came from a request or a message
(patient codes, reasons, notes, event messages, clinical messages, URL parameters) goes through
:func:`md` or :func:`html` before it is interpolated; the markup around it is the viewer's own.
"""

from __future__ import annotations

import html as _html
import re
from typing import Any

#: The markdown punctuation that opens something mid-line (emphasis, code spans, links and images, table
#: cells, strike-through); what only matters at a line's start (``#``, ``-``, ``1.``) cannot occur there, as
#: :func:`md` folds line breaks and its values are interpolated after the viewer's own words.
_MD_PUNCT = re.compile(r"([\\`*_{}\[\]()|~])")


def html(value: Any) -> str:
    """``value`` as text inside HTML: ``& < > " '`` become entities."""
    return _html.escape(str(value), quote=True)


def md(value: Any) -> str:
    """``value`` as literal text inside markdown: markdown punctuation backslash-escaped (no emphasis, links,
    code spans or table cells can be opened) and HTML special characters as entities (no raw tag)."""
    text = " ".join(str(value).split())  # no line breaks: a value cannot start a block (heading, list)
    return html(_MD_PUNCT.sub(r"\\\1", text))
