"""The actions that change the image on screen: labels, review, vertices, the pile order,
draw mode, undo and redo. Each goes through ``labeller.edits`` with the image version on
screen, then the screen reads the image back, so it shows what was stored.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from app.ui.drawing import flat_ring, garment_under, nearest_on_edges
from app.ui.screen import Screen
from app.ui.views import Notice, ShapeView
from common.errors import TeelabError
from labeller import edits
from labeller.workspace import Workspace

EDGE_REACH_PX = 12.0  # screen-ish distance within which a shift+click adds a vertex


class ShapeActions:
    def __init__(self, *, screen: Screen, ws: Workspace, user: str) -> None:
        self.screen, self.ws, self.user = screen, ws, user

    def edit(self, operation: Callable, *args, **kwargs) -> edits.EditResult:
        """Runs one ``labeller.edits`` operation on the image on screen, then reloads it."""
        view = self.screen.need_view()
        result = operation(self.ws, self.user, view.image_id, view.version, *args, **kwargs)
        self.screen.reload()
        return result

    # -- labels and review ---------------------------------------------------------------
    def relabel(self, task: str, class_name: str) -> None:
        shape = self.screen.need_selection()
        label = shape.label(task)
        if label is not None and label.class_name == class_name and not label.is_proposal:
            return
        self.edit(edits.relabel, shape.shape_id, task, class_name)

    def set_class_number(self, number: int) -> None:
        screen, layout = self.screen, self.screen.layout
        if screen.draw.active:
            task = self._draft_task()
            classes = layout.classes[task]
            if number <= len(classes):
                screen.instances.set_draft_class(task, classes[number - 1])
            return
        shape = screen.need_selection()
        task = screen.task_for(shape)
        classes = layout.classes[task]
        if number > len(classes):
            raise TeelabError(f"task {task} has {len(classes)} classes")
        self.relabel(task, classes[number - 1])

    def accept(self) -> None:
        self.edit(edits.accept, self.screen.need_selection().shape_id)

    def accept_task(self) -> None:
        shape = self.screen.need_selection()
        self.edit(edits.accept, shape.shape_id, task=self.screen.task_for(shape))

    def reject(self) -> None:
        self.edit(edits.reject, self.screen.need_selection().shape_id)
        self.screen.selected = None
        self.screen.redraw()

    def reject_task(self) -> None:
        shape = self.screen.need_selection()
        self.edit(edits.reject, shape.shape_id, task=self.screen.task_for(shape))

    def accept_above(self, min_score: float) -> None:
        """Accepts every proposal on the image, of every task, scoring ``min_score`` or more."""
        self.edit(edits.accept_all, min_score=min_score)

    def mark_done(self) -> None:
        view = self.screen.need_view()
        edits.mark_reviewed(self.ws, self.user, view.image_id, view.version)

    def replay(self, operation: Callable, what: str) -> None:
        """Undo or redo (``what``) of this annotator's last edit, wherever it was."""
        result = operation(self.ws, self.user)
        if result is None:
            self.screen.notify(Notice(f"Nothing to {what}", f"You have no edit to {what}."))
            return
        if result.image_id == self.screen.image_id:
            self.screen.reload()
        else:
            self.screen.notify(Notice(f"{what.capitalize()} done", f"on image #{result.image_id}"))

    # -- geometry ------------------------------------------------------------------------
    def delete(self) -> None:
        screen = self.screen
        if screen.draw.active:
            screen.draw.drop_last()
            screen.show_draft()
            return
        shape = screen.need_selection()
        ring = shape.polygon
        if screen.vertex is not None and len(ring) > 3:
            self._replace_ring(shape, np.delete(ring, screen.vertex, axis=0))
            screen.vertex = None
            screen.show_selection()
            return
        self.delete_shape()

    def delete_shape(self) -> None:
        self.edit(edits.delete_shape, self.screen.need_selection().shape_id)
        self.screen.selected = None
        self.screen.redraw()

    def _replace_ring(self, shape: ShapeView, ring: np.ndarray) -> None:
        edited = shape.polygon
        rings = [ring if r is edited else r for r in shape.rings]
        self.edit(edits.replace_polygon, shape.shape_id, [flat_ring(r) for r in rings])

    def near_edge(self, shape: ShapeView, x: float, y: float) -> bool:
        """Whether (x, y) lies within a shift+click's reach of an edge of ``shape``."""
        _, _, distance = nearest_on_edges(np.asarray(shape.polygon, dtype=np.float64), x, y)
        return distance <= EDGE_REACH_PX / max(self.screen.canvas.display.factor, 1e-6)

    def insert_vertex(self, shape: ShapeView, x: float, y: float) -> None:
        ring = np.asarray(shape.polygon, dtype=np.float64)
        edge, point, distance = nearest_on_edges(ring, x, y)
        if distance > EDGE_REACH_PX / max(self.screen.canvas.display.factor, 1e-6):
            raise TeelabError("shift+click closer to an edge of the selected shape, or on "
                              "another shape to select it as the second")
        self.screen.vertex = edge + 1
        self._replace_ring(shape, np.insert(ring, edge + 1, point, axis=0))

    def move_vertex(self, index: int, x: float, y: float) -> None:
        shape = self.screen.need_selection()
        view = self.screen.need_view()
        ring = np.asarray(shape.polygon, dtype=np.float64).copy()
        if not 0 <= index < len(ring):
            return
        ring[index] = (np.clip(x, 0, view.width), np.clip(y, 0, view.height))
        self.screen.vertex = index
        self._replace_ring(shape, ring)

    def bring_to_top(self) -> None:
        self._reorder(lambda order, i: [order[i]] + order[:i] + order[i + 1:])

    def send_down(self) -> None:
        def down(order: list[int], i: int) -> list[int]:
            if i + 1 < len(order):
                order[i], order[i + 1] = order[i + 1], order[i]
            return order
        self._reorder(down)

    def _reorder(self, move: Callable[[list[int], int], list[int]]) -> None:
        shape = self.screen.need_selection()
        view = self.screen.need_view()
        garments = sorted((s for s in view.shapes if s.task == self.screen.layout.garment_task),
                          key=lambda s: -s.order)
        order = [s.shape_id for s in garments]
        if shape.shape_id not in order:
            raise TeelabError("only garments have a place in the pile")
        self.edit(edits.set_layer_order, move(order, order.index(shape.shape_id)))

    # -- grasp points (app/ui/grasp_markers.py) -------------------------------------------
    def review_grasp(self, operation: Callable) -> None:
        """Accepts or rejects (``edits.accept`` / ``edits.reject``) the selected grasp."""
        grasp = self.screen.grasps.selected_grasp
        if grasp is None:
            raise TeelabError("select a grasp marker first (click it, or press J)")
        self.edit(operation, grasp.shape_id)

    def move_grasp(self, shape_id: int, index: int, x: float, y: float) -> None:
        view = self.screen.need_view()
        grasp = view.grasp(shape_id)
        if grasp is None or not 0 <= index < len(grasp.points):
            return
        points = grasp.points.copy()
        points[index] = (np.clip(x, 0, view.width), np.clip(y, 0, view.height))
        self.screen.grasps.selected = shape_id
        self.edit(edits.move_keypoints, shape_id, points.tolist())

    # -- draw mode -----------------------------------------------------------------------
    def start_drawing(self) -> None:
        screen = self.screen
        screen.need_view()
        screen.selected, screen.vertex = None, None
        screen.show_selection()
        screen.draw.start()
        part = screen.layout.owner(screen.task) == screen.layout.parts_task
        screen.instances.set_draft_kind("part" if part else "garment")
        screen.show_draft()

    def box_to_mask(self) -> None:
        screen = self.screen
        if not screen.draw.active:
            raise TeelabError("box to mask works in draw mode: press C, click two corners, press B")
        screen.draw.box_to_mask(screen.need_view().pixels)
        screen.show_draft()

    def _draft_task(self) -> str:
        """The task whose classes number keys set while drawing."""
        layout, task = self.screen.layout, self.screen.task
        part = self.screen.instances.draft_labels().kind == "part"
        owner = layout.parts_task if part else layout.garment_task
        return task if layout.owner(task) == owner else owner

    def finish_drawing(self) -> None:
        """Stores the drawn polygon with the labels the panel asks for, and selects it."""
        screen, layout = self.screen, self.screen.layout
        if not screen.draw.active:
            return
        view = screen.need_view()
        ring = [screen.draw.ring()]
        labels = screen.instances.draft_labels()
        if labels.kind == "part":
            centre = tuple(np.mean(screen.draw.points, axis=0))
            garment = labels.garment_id or garment_under(view, layout.garment_task,
                                                         screen.canvas.display, centre)
            if garment is None:
                raise TeelabError("a part needs its garment: pick one under 'in garment'")
            result = edits.add_part(self.ws, self.user, view.image_id, view.version, garment,
                                    ring, labels.classes[layout.parts_task])
        else:
            result = edits.add_shape(self.ws, self.user, view.image_id, view.version,
                                     layout.garment_task, ring, labels.classes)
        screen.draw.cancel()
        screen.show_draft()
        screen.selected = result.shape_ids[0] if result.shape_ids else None
        screen.reload()
