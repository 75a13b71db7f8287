"""The export panel: write the store as a dataset folder (COCO per task) or as YOLO-seg.

A browser never names a path on the server: it names an export, and the export goes to
``WORKSPACE/exports/<name>`` (the name made safe), which must not exist yet.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Mapping
from datetime import datetime

import viser

from app.ui.actions import Action
from app.ui.text import as_text

FORMATS = ("coco", "yolo")
_UNSAFE = re.compile(r"[^A-Za-z0-9._-]+")


def export_name(raw: str) -> str:
    """A folder name from what the user typed: no separators, no dot-names, not empty."""
    name = _UNSAFE.sub("-", raw.strip()).strip(".-")
    return name[:80] or datetime.now().strftime("export-%Y%m%d-%H%M%S")


def result_markdown(where: str, counts: Mapping) -> str:
    rows = "\n".join(f"| {as_text(key)} | {as_text(value)} |"
                     for key, value in _flat(counts).items())
    return f"Exported to {as_text(where)}\n\n| what | count |\n|---|---|\n{rows}"


def _flat(counts: Mapping, prefix: str = "") -> dict:
    flat = {}
    for key, value in counts.items():
        if isinstance(value, Mapping):
            flat.update(_flat(value, f"{prefix}{key} "))
        elif isinstance(value, (int, float, str)):
            flat[f"{prefix}{key}"] = value
        elif isinstance(value, (list, tuple)):
            flat[f"{prefix}{key}"] = len(value)
    return flat


class ExportPanel:
    def __init__(self, gui: viser.GuiApi, act: Callable[..., None]) -> None:
        with gui.add_folder("Export", expand_by_default=False):
            self.name = gui.add_text("Name", "", hint="folder under WORKSPACE/exports/")
            self.format = gui.add_dropdown("Format", list(FORMATS))
            self.reviewed_only = gui.add_checkbox("Reviewed only", False)
            gui.add_button("Export").on_click(lambda _e: act(
                Action.EXPORT, export_name(self.name.value), self.format.value,
                bool(self.reviewed_only.value)))
            self.result = gui.add_markdown("")

    def show_result(self, text: str) -> None:
        self.result.content = text
