"""The pile tools in one tab: split along a drawn line, merge with a second selection,
brush and eraser strokes, separate by click.

A tool is on until it has done its edit (or Escape). Every edit goes through
:mod:`labeller.pile_edits` with the image version on screen, through
:meth:`ShapeActions.edit`, so undo and the stale-edit check work as for any other edit.
The rules (what a split or a stroke does to a mask) are the labeller's.
"""

from __future__ import annotations

from enum import StrEnum

from app.ui.screen import Screen
from app.ui.shape_actions import ShapeActions
from app.ui.views import Notice
from common.errors import TeelabError
from labeller import pile_edits

RADIUS_SHARE = 0.015  # a new brush's radius, as a share of the image's longer side
RADIUS_STEP = 1.4     # one press of R (or Shift+R) grows (or shrinks) the brush this much
RADIUS_PX = (1.0, 400.0)


class Tool(StrEnum):
    SPLIT = "split"
    BRUSH = "brush"
    ERASER = "eraser"
    SEPARATE = "separate"


HOW = {
    Tool.SPLIT: "Click points across the selected shape; Enter splits it there. Esc cancels.",
    Tool.BRUSH: "Drag over the image to add to the selected shape (R / Shift+R: brush size).",
    Tool.ERASER: "Drag over the selected shape to take away from it (R / Shift+R: size).",
    Tool.SEPARATE: "Click inside one garment of the blob: it is cut out, the rest becomes a "
                   "second garment.",
}


class PileTools:
    def __init__(self, *, screen: Screen, shapes: ShapeActions) -> None:
        self.screen, self.shapes = screen, shapes
        self.tool: Tool | None = None
        self.line: list[tuple[float, float]] = []
        self.stroke: list[tuple[float, float]] = []
        self.radius: float | None = None  # pixels; None: the image's default
        self.partner: int | None = None

    # -- modes ---------------------------------------------------------------------------
    def start(self, tool: Tool) -> None:
        screen = self.screen
        screen.need_view()
        if tool != Tool.SEPARATE:
            screen.need_selection()
        if screen.draw.active:
            screen.draw.cancel()
            screen.show_draft()
        self.reset()
        self.tool = tool
        self.screen.notify(Notice(f"{tool.value.capitalize()} tool", HOW[tool]))

    def reset(self) -> None:
        """Puts every tool away (a new image, Escape, a finished edit)."""
        self.tool, self.line, self.stroke = None, [], []
        self._show_line()
        self.screen.canvas.set_stroke([], 0.0)
        self.set_partner(None)

    def cancel(self) -> bool:
        """Escape: puts the tool (or the second selection) away; False if there was none."""
        if self.tool is None and self.partner is None:
            return False
        self.reset()
        return True

    def brush_radius(self) -> float:
        view = self.screen.need_view()
        return self.radius or max(2.0, RADIUS_SHARE * max(view.width, view.height))

    def resize(self, factor: float) -> None:
        low, high = RADIUS_PX
        self.radius = min(high, max(low, self.brush_radius() * factor))
        self.screen.notify(Notice("Brush size", f"radius {self.radius:.0f} px"))

    # -- the mouse -----------------------------------------------------------------------
    def click(self, x: float, y: float) -> bool:
        """A click while a tool is on; False where no tool wants it."""
        if self.tool == Tool.SPLIT:
            self.line.append((x, y))
            self._show_line()
            return True
        if self.tool == Tool.SEPARATE:
            self._separate(x, y)
            return True
        if self.tool in (Tool.BRUSH, Tool.ERASER):  # a click is a dab
            self._paint([(x, y)])
            return True
        return False

    def drag(self, phase: str, x: float, y: float) -> None:
        """A left-drag over the photo: a brush stroke, applied on release."""
        if self.tool not in (Tool.BRUSH, Tool.ERASER):
            return
        if phase == "start":
            self.stroke = []
        self.stroke.append((x, y))
        if phase != "end":
            self.screen.canvas.set_stroke(self.stroke, self.brush_radius())
            return
        stroke, self.stroke = self.stroke, []
        self.screen.canvas.set_stroke([], 0.0)
        self._paint(stroke)

    def set_partner(self, shape_id: int | None) -> None:
        """The second selection (Shift+click), the shape a merge takes in."""
        self.partner = shape_id
        view = self.screen.view
        self.screen.canvas.show_partner(view.shape(shape_id) if view and shape_id else None)
        if shape_id is not None:
            self.screen.notify(Notice("Second selection", f"#{shape_id}: U merges it into "
                                                          f"#{self.screen.selected}."))

    # -- the edits -----------------------------------------------------------------------
    def finish(self) -> bool:
        """Enter: splits along the drawn line; False where no split is being drawn."""
        if self.tool != Tool.SPLIT:
            return False
        if len(self.line) < 2:
            raise TeelabError("split: click at least two points across the shape, then Enter")
        shape = self.screen.need_selection()
        self.shapes.edit(pile_edits.split_shape, shape.shape_id, list(self.line))
        self.reset()
        return True

    def merge(self) -> None:
        shape = self.screen.need_selection()
        if self.partner is None:
            raise TeelabError("merge: shift+click a second shape, then press U")
        self.shapes.edit(pile_edits.merge_shapes, shape.shape_id, self.partner)
        self.reset()

    def _paint(self, stroke: list[tuple[float, float]]) -> None:
        shape = self.screen.need_selection()
        self.shapes.edit(pile_edits.paint_shape, shape.shape_id, stroke, self.brush_radius(),
                         erase=self.tool == Tool.ERASER)

    def _separate(self, x: float, y: float) -> None:
        screen = self.screen
        view = screen.need_view()
        shape = screen.selected_shape or screen.shape_at(x, y)
        if shape is None:
            raise TeelabError("separate: click inside the blob to cut a garment out of")
        screen.selected = shape.shape_id
        self.shapes.edit(pile_edits.separate_shape, shape.shape_id, (x, y), view.pixels)
        self.reset()

    def _show_line(self) -> None:
        self.screen.canvas.set_draft(self.line)
