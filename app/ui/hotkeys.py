"""Keyboard commands (viser's command palette, ``gui.add_command(hotkey=...)``) and the help
modal that lists them.

W, A, S, D, Q, E and the arrow keys move viser's camera, so no command uses them.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import viser

from app.ui.actions import Action

CAMERA_KEYS = frozenset("WASDQE") | {"arrowup", "arrowdown", "arrowleft", "arrowright"}


@dataclass(frozen=True)
class Hotkey:
    action: Action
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
    Hotkey(Action.NEXT_IMAGE, "N", "Next image"),
    Hotkey(Action.PREVIOUS_IMAGE, "P", "Previous image"),
    Hotkey(Action.DONE, "N", "Done: mark reviewed, then next", "shift"),
    Hotkey(Action.ACCEPT, "Y", "Accept the selection (every task)"),
    Hotkey(Action.ACCEPT_TASK, "Y", "Accept the selection for the task in view", "shift"),
    Hotkey(Action.REJECT, "X", "Reject the selection (every task)"),
    Hotkey(Action.REJECT_TASK, "X", "Reject the selection for the task in view", "shift"),
    *(Hotkey(Action.SET_CLASS_NUMBER, str(n), f"Class {n} of the task in view", argument=n)
      for n in range(1, 10)),
    Hotkey(Action.DELETE, "delete", "Delete the selected vertex, else the shape"),
    Hotkey(Action.DELETE, "backspace", "Delete the selected vertex, else the shape"),
    Hotkey(Action.START_DRAWING, "C", "Draw a new polygon (click its points)"),
    Hotkey(Action.BOX_TO_MASK, "B", "Box to mask: two drawn points are box corners; GrabCut outlines"),
    Hotkey(Action.FINISH_DRAWING, "enter", "Close the polygon being drawn / split"),
    Hotkey(Action.CANCEL, "escape", "Cancel drawing or a tool / clear the selection"),
    Hotkey(Action.UNDO, "Z", "Undo my last edit"),
    Hotkey(Action.REDO, "Z", "Redo", "shift"),
    Hotkey(Action.CYCLE_TASK, "T", "Cycle the task in view (state, layer, parts, all)"),
    Hotkey(Action.BRING_TO_TOP, "pageup",
           "Bring the selected garment to the top of the pile (it takes back what it hid)"),
    Hotkey(Action.SEND_DOWN, "pagedown",
           "Send the selected garment one down (it loses what the one above covers)"),
    Hotkey(Action.SPLIT_TOOL, "K", "Split: click points across the selection, Enter cuts"),
    Hotkey(Action.MERGE, "U", "Merge the second selection (Shift+click it) into the selection"),
    Hotkey(Action.BRUSH_TOOL, "V", "Brush: drag to add to the selection"),
    Hotkey(Action.ERASER_TOOL, "V", "Eraser: drag to take away from the selection", "shift"),
    Hotkey(Action.BRUSH_BIGGER, "R", "Bigger brush"),
    Hotkey(Action.BRUSH_SMALLER, "R", "Smaller brush", "shift"),
    Hotkey(Action.SEPARATE_TOOL, "I",
           "Separate: click inside one garment of a blob to cut it out"),
    Hotkey(Action.NEXT_GRASP, "J", "Select the next grasp marker"),
    Hotkey(Action.ACCEPT_GRASP, "G", "Accept the selected grasp marker"),
    Hotkey(Action.REJECT_GRASP, "G", "Reject the selected grasp marker", "shift"),
    Hotkey(Action.TOGGLE_GRASPS, "M", "Show or hide the grasp markers"),
    Hotkey(Action.TOGGLE_OVERLAY, "O", "Show or hide the overlay"),
    Hotkey(Action.FIT_VIEW, "F", "Fit the image in the view"),
    Hotkey(Action.SHOW_HELP, "H", "This help"),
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
        if hotkey.action == Action.SET_CLASS_NUMBER:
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
             "an edge: add a vertex there; Shift+click another shape: select it as the "
             "second (for U). With the brush or eraser on (V, Shift+V), a left-drag is a "
             "stroke, applied on release. Click a grasp marker (a diamond with its action's "
             "name) to select it and the shape under it; drag it to move its point. "
             "Right-drag: pan. Wheel: zoom. Ctrl+K: every command.")
    return "| key | does |\n|---|---|\n" + "\n".join(rows) + f"\n\n{mouse}"


def show_help(client: viser.ClientHandle) -> None:
    with client.gui.add_modal("teelab hotkeys") as modal:
        client.gui.add_markdown(help_markdown())
        client.gui.add_button("Close").on_click(lambda _event: modal.close())
