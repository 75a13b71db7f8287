"""Keyboard commands (viser's command palette, ``gui.add_command(hotkey=...)``) and the help
modal that lists them.

W, A, S, D, Q, E and the arrow keys move viser's camera, so no command uses them.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import viser

CAMERA_KEYS = frozenset("WASDQE") | {"arrowup", "arrowdown", "arrowleft", "arrowright"}


@dataclass(frozen=True)
class Hotkey:
    action: str  # the name of the session method it calls
    key: str
    label: str
    modifier: str | None = None
    argument: object = None

    @property
    def shown(self) -> str:
        key = {"delete": "Delete", "enter": "Enter", "escape": "Esc", "pageup": "PgUp",
               "pagedown": "PgDn", "backspace": "Backspace"}.get(self.key, self.key)
        return f"Shift+{key}" if self.modifier == "shift" else key


HOTKEYS: tuple[Hotkey, ...] = (
    Hotkey("next_image", "N", "Next image"),
    Hotkey("previous_image", "P", "Previous image"),
    Hotkey("done", "N", "Done: mark reviewed, then next", "shift"),
    Hotkey("accept", "Y", "Accept the selection (every task)"),
    Hotkey("accept_task", "Y", "Accept the selection for the task in view", "shift"),
    Hotkey("reject", "X", "Reject the selection (every task)"),
    Hotkey("reject_task", "X", "Reject the selection for the task in view", "shift"),
    *(Hotkey("set_class_number", str(n), f"Class {n} of the task in view", argument=n)
      for n in range(1, 10)),
    Hotkey("delete", "delete", "Delete the selected vertex, else the shape"),
    Hotkey("delete", "backspace", "Delete the selected vertex, else the shape"),
    Hotkey("start_drawing", "C", "Draw a new polygon (click its points)"),
    Hotkey("box_to_mask", "B", "Box to mask: two drawn points are box corners; GrabCut outlines"),
    Hotkey("finish_drawing", "enter", "Close the polygon being drawn"),
    Hotkey("cancel", "escape", "Cancel drawing / clear the selection"),
    Hotkey("undo", "Z", "Undo my last edit"),
    Hotkey("redo", "Z", "Redo", "shift"),
    Hotkey("cycle_task", "T", "Cycle the task in view (state, layer, parts, all)"),
    Hotkey("bring_to_top", "pageup", "Bring the selected garment to the top of the pile"),
    Hotkey("send_down", "pagedown", "Send the selected garment one down"),
    Hotkey("next_grasp", "J", "Select the next grasp marker"),
    Hotkey("accept_grasp", "G", "Accept the selected grasp marker"),
    Hotkey("reject_grasp", "G", "Reject the selected grasp marker", "shift"),
    Hotkey("toggle_grasps", "M", "Show or hide the grasp markers"),
    Hotkey("toggle_overlay", "O", "Show or hide the overlay"),
    Hotkey("fit_view", "F", "Fit the image in the view"),
    Hotkey("show_help", "H", "This help"),
)

assert not any(h.key in CAMERA_KEYS for h in HOTKEYS), "a hotkey would move the camera"


def register_hotkeys(gui: viser.GuiApi, dispatch: Callable[[Hotkey], None]) -> list:
    """Adds one command per hotkey; ``dispatch`` runs it (in viser's thread pool)."""
    handles = []
    for hotkey in HOTKEYS:
        handle = gui.add_command(hotkey.label, hotkey=hotkey.key, modifier=hotkey.modifier,
                                 description=hotkey.shown)

        def triggered(_event, hotkey: Hotkey = hotkey) -> None:
            dispatch(hotkey)

        handle.on_trigger(triggered)
        handles.append(handle)
    return handles


def help_markdown() -> str:
    rows, seen = [], set()
    for hotkey in HOTKEYS:
        if hotkey.action == "set_class_number":
            if "class" not in seen:
                rows.append("| 1 … 9 | Set the class (of the task in view) |")
                seen.add("class")
            continue
        if (hotkey.action, hotkey.label) in seen:
            rows[-1] = rows[-1].replace(" |", f" / {hotkey.shown} |", 1)
            continue
        seen.add((hotkey.action, hotkey.label))
        rows.append(f"| {hotkey.shown} | {hotkey.label} |")
    mouse = ("Click: select the top-most shape. Drag a red vertex: move it. Shift+click near "
             "an edge: add a vertex there. Click a grasp marker (a diamond with its action's "
             "name) to select it and the shape under it; drag it to move its point. "
             "Right-drag: pan. Wheel: zoom. "
             "Ctrl+K: every command.")
    return "| key | does |\n|---|---|\n" + "\n".join(rows) + f"\n\n{mouse}"


def show_help(client: viser.ClientHandle) -> None:
    with client.gui.add_modal("teelab hotkeys") as modal:
        client.gui.add_markdown(help_markdown())
        client.gui.add_button("Close").on_click(lambda _event: modal.close())
