"""The one way untrusted text reaches the GUI's markdown (DESIGN section 8).

viser renders markdown with raw HTML enabled, so a file named
``<img src=x onerror=...>.jpg`` would run script in every reviewer's page. Every string
that comes from the store or from files (file names, task and class names, annotator
names, model names, error messages that quote input) goes through :func:`as_text` before
it is put in a markdown element; the markup around it (bold, tables) is the app's own.
Notifications, button labels, dropdown options and text fields render as plain text in
viser's client (React escapes them), so they take the raw string.
"""

from __future__ import annotations

import string

# HTML's special characters become character references (which markdown shows as the
# character and never parses as a tag); every other ASCII punctuation mark is
# backslash-escaped, so that no emphasis, link, code span, heading or table cell starts.
_ENTITIES = {"&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;"}
_TABLE = {ord(c): _ENTITIES.get(c, "\\" + c) for c in string.punctuation}
# A line break would start a new block (a heading, a list, a table row).
_TABLE.update({ord("\n"): " ", ord("\r"): " ", ord("\0"): " "})


def as_text(value: object) -> str:
    """``value`` as markdown that shows exactly its characters."""
    return str(value).translate(_TABLE)
