"""One annotator in one browser tab: the image on screen, the selection, draw mode, and
every action a click, a button or a hotkey asks for.

Actions run in viser's thread pool; ``act`` serialises them per client with a lock and
turns refusals from the store (a stale edit, an image someone else holds, bad input)
into a notification. Each change goes through ``labeller.edits`` with the image version
on screen; afterwards the image is read back from the store, so the screen shows what
was stored.
"""

from __future__ import annotations

import os
import threading
import time
import traceback
from collections.abc import Callable

import numpy as np
import viser

from app.ui import auth, store_views
from app.ui.canvas import Canvas
from app.ui.drawing import DrawMode, flat_ring, nearest_on_edges
from app.ui.export_panel import ExportPanel
from app.ui.flush import send_apart
from app.ui.hotkeys import Hotkey, register_hotkeys, show_help
from app.ui.imaging import overlay_frame, pick, render_id_map, render_overlay
from app.ui.instances import InstancePanel
from app.ui.model_panel import ModelPanel
from app.ui.queue import QueuePanel, QueueWalker
from app.ui.text import as_text
from app.ui.views import ALL_TASKS, ImageView, ShapeView
from common.errors import TeelabError
from labeller import edits, locks
from labeller.workspace import Workspace

TRACE = bool(os.environ.get("TEELAB_UI_TRACE"))  # print each action's server time
EDGE_REACH_PX = 12.0  # screen-ish distance within which a shift+click adds a vertex

# The first screen's one line on what to do (a constant: nothing from the store in it).
FIRST_STEPS = ("Click a garment to select it, press **Y** to accept its proposal, **N** for "
               "the next image, **H** for help.")


class AnnotatorSession:
    def __init__(self, hub, client: viser.ClientHandle, user: str) -> None:
        self.hub, self.client, self.user = hub, client, user
        self.ws: Workspace = hub.ws
        self.layout: store_views.TaskLayout = hub.layout
        self.lock = threading.RLock()
        self.view: ImageView | None = None
        self.task = self.layout.view_tasks[0]
        self.selected: int | None = None
        self.vertex: int | None = None
        self.draw = DrawMode(self)
        self.walker = QueueWalker(self, hub.queue)
        self._id_map = None
        self._pickable: list[ShapeView] = []

    # -- set-up --------------------------------------------------------------------------
    def build(self) -> None:
        gui = self.client.gui
        self.header = gui.add_markdown(self._header())
        gui.add_markdown(FIRST_STEPS)
        gui.add_button("Not you? Switch annotator", color="gray").on_click(
            lambda _e: self.act("switch_annotator"))
        self.queue_panel = QueuePanel(gui, self.act, self.walker.mode)
        self.instances = InstancePanel(gui, self.layout.classes, self.layout.shape_tasks,
                                       self.act)
        self.model_panel = ModelPanel(gui, self.act)
        self.model_panel.show(self.hub.model_summary())
        self.export_panel = ExportPanel(gui, self.act)
        self.canvas = Canvas(self.client, self._clicked, self._vertex_moved)
        self.commands = register_hotkeys(gui, self._hotkey)
        self.act("first_image")

    def _header(self) -> str:
        return f"annotator **{as_text(self.user)}** · view: **{as_text(self.task)}** (T) · help: H"

    # -- dispatch ------------------------------------------------------------------------
    def act(self, name: str, *args) -> None:
        """Runs action ``name``; a refusal becomes a notification, never a lost edit."""
        if name.startswith("_"):
            raise ValueError(f"not an action: {name}")
        with self.lock:
            start = time.perf_counter()
            try:
                getattr(self, name)(*args)
            except locks.StaleEditError as exc:
                self.notify("Someone else changed this image", f"{exc}. Reloaded.", "yellow")
                self._reload()
            except locks.ImageHeldError as exc:
                self.notify("Image held", str(exc), "yellow")
            except TeelabError as exc:
                self.notify("Not done", str(exc), "red")
            except Exception as exc:  # a bug: say so, keep the session alive
                traceback.print_exc()
                self.notify("Internal error", repr(exc), "red")
            finally:
                if TRACE:
                    print(f"teelab-ui: {self.user} {name} {1000 * (time.perf_counter() - start):.1f} ms",
                          flush=True)

    def _hotkey(self, hotkey: Hotkey) -> None:
        args = () if hotkey.argument is None else (hotkey.argument,)
        self.act(hotkey.action, *args)

    def notify(self, title: str, body: str, color: str = "blue") -> None:
        self.client.add_notification(title, body, color=color, auto_close_seconds=6.0)

    # -- showing -------------------------------------------------------------------------
    def show(self, image_id: int) -> None:
        """Puts image ``image_id`` on screen (already held for this user)."""
        self.view = store_views.image_view(self.ws, self.layout, self.hub.pixels, image_id)
        self.selected, self.vertex = None, None
        self.draw.active, self.draw.points = False, []
        self.queue_panel.show_progress(self.hub.progress())
        self._redraw(new_image=True)

    def reload_image(self) -> None:
        self._reload()

    def _reload(self) -> None:
        """Reads the image on screen again, keeping the selection where it still exists."""
        if self.view is None:
            return
        selected = self.selected
        self.view = store_views.image_view(self.ws, self.layout, self.hub.pixels,
                                           self.view.image_id)
        self.selected = selected if self.view.shape(selected) is not None else None
        self._redraw()

    def _redraw(self, new_image: bool = False) -> None:
        """Shows ``self.view``: the panels first, in a message window of their own (see
        app/ui/flush.py), then every scene change in one window, so that the browser
        applies the photo, the overlay and the selection in the same frame."""
        view = self.view
        if view is None:
            return
        self._pickable = view.shapes_for(self.task)
        display = self.canvas.display_for(view)
        self._id_map = render_id_map(self._pickable, display)
        overlay = render_overlay(self._pickable, self.task, self.layout.classes,
                                 *overlay_frame(display, self._id_map))
        self.instances.show(view, self.selected_shape)
        self.queue_panel.show_image(view, f"· image #{view.image_id}")
        self.header.content = self._header()
        send_apart(self.client)
        with self.client.atomic():
            if new_image:
                self.canvas.show_image(view)
            self.canvas.set_overlay(overlay)
            self._show_selection()

    def _show_selection(self) -> None:
        shape = self.selected_shape
        if shape is None:
            self.vertex = None
        self.canvas.show_selection(shape, self.vertex)

    @property
    def selected_shape(self) -> ShapeView | None:
        return self.view.shape(self.selected) if self.view is not None else None

    def _need_selection(self) -> ShapeView:
        shape = self.selected_shape
        if shape is None:
            raise TeelabError("select a shape first (click it)")
        return shape

    def _task_for(self, shape: ShapeView) -> str:
        """The task an action on ``shape`` means: the task in view, or the shape's own."""
        tasks = self.layout.shape_tasks.get(shape.task, ())
        return self.task if self.task in tasks else shape.task

    # -- the queue -----------------------------------------------------------------------
    def first_image(self) -> None:
        self.walker.first()

    def next_image(self) -> None:
        self.walker.next()

    def previous_image(self) -> None:
        self.walker.previous()

    def open_image(self, text: str) -> None:
        self.walker.open(text)

    def set_mode(self, mode: str) -> None:
        self.walker.set_mode(mode)

    def done(self) -> None:
        view = self._need_view()
        edits.mark_reviewed(self.ws, self.user, view.image_id, view.version)
        self.next_image()

    def _need_view(self) -> ImageView:
        if self.view is None:
            raise TeelabError("no image on screen")
        return self.view

    # -- edits ---------------------------------------------------------------------------
    def _edit(self, operation: Callable, *args, **kwargs) -> edits.EditResult:
        view = self._need_view()
        result = operation(self.ws, self.user, view.image_id, view.version, *args, **kwargs)
        self._reload()
        return result

    def relabel(self, task: str, class_name: str) -> None:
        shape = self._need_selection()
        label = shape.label(task)
        if label is not None and label.class_name == class_name and not label.is_proposal:
            return
        self._edit(edits.relabel, shape.shape_id, task, class_name)

    def set_class_number(self, number: int) -> None:
        if self.draw.active:
            task = self.draw.task()
            classes = self.layout.classes[task]
            if number <= len(classes):
                self.instances.set_draft_class(task, classes[number - 1])
            return
        shape = self._need_selection()
        task = self._task_for(shape)
        classes = self.layout.classes[task]
        if number > len(classes):
            raise TeelabError(f"task {task} has {len(classes)} classes")
        self.relabel(task, classes[number - 1])

    def accept(self) -> None:
        self._edit(edits.accept, self._need_selection().shape_id)

    def accept_task(self) -> None:
        shape = self._need_selection()
        self._edit(edits.accept, shape.shape_id, task=self._task_for(shape))

    def reject(self) -> None:
        self._edit(edits.reject, self._need_selection().shape_id)
        self.selected = None
        self._redraw()

    def reject_task(self) -> None:
        shape = self._need_selection()
        self._edit(edits.reject, shape.shape_id, task=self._task_for(shape))

    def accept_above(self, min_score: float) -> None:
        """Accepts every proposal on the image, of every task, scoring ``min_score`` or more."""
        self._edit(edits.accept_all, min_score=min_score)

    def delete(self) -> None:
        if self.draw.active:
            self.draw.drop_last()
            return
        shape = self._need_selection()
        ring = shape.polygon
        if self.vertex is not None and len(ring) > 3:
            self._replace_ring(shape, np.delete(ring, self.vertex, axis=0))
            self.vertex = None
            self._show_selection()
            return
        self.delete_shape()

    def delete_shape(self) -> None:
        self._edit(edits.delete_shape, self._need_selection().shape_id)
        self.selected = None
        self._redraw()

    def _replace_ring(self, shape: ShapeView, ring: np.ndarray) -> None:
        edited = shape.polygon
        rings = [ring if r is edited else r for r in shape.rings]
        polygon = [flat_ring(r) for r in rings]
        self._edit(edits.replace_polygon, shape.shape_id, polygon)

    def bring_to_top(self) -> None:
        self._reorder(lambda order, i: [order[i]] + order[:i] + order[i + 1:])

    def send_down(self) -> None:
        def down(order: list[int], i: int) -> list[int]:
            if i + 1 < len(order):
                order[i], order[i + 1] = order[i + 1], order[i]
            return order
        self._reorder(down)

    def _reorder(self, move: Callable[[list[int], int], list[int]]) -> None:
        shape = self._need_selection()
        view = self._need_view()
        garments = sorted((s for s in view.shapes if s.task == self.layout.garment_task),
                          key=lambda s: -s.order)
        order = [s.shape_id for s in garments]
        if shape.shape_id not in order:
            raise TeelabError("only garments have a place in the pile")
        self._edit(edits.set_layer_order, move(order, order.index(shape.shape_id)))

    def undo(self) -> None:
        self._replay(edits.undo, "undo")

    def redo(self) -> None:
        self._replay(edits.redo, "redo")

    def _replay(self, operation: Callable, what: str) -> None:
        result = operation(self.ws, self.user)
        if result is None:
            self.notify(f"Nothing to {what}", f"You have no edit to {what}.")
            return
        if self.view is not None and result.image_id == self.view.image_id:
            self._reload()
        else:
            self.notify(f"{what.capitalize()} done", f"on image #{result.image_id}")

    # -- selection and the mouse ---------------------------------------------------------
    def _clicked(self, x: float, y: float, modifier: str | None) -> None:
        self.act("click", x, y, modifier)

    def click(self, x: float, y: float, modifier: str | None) -> None:
        view = self.view
        if view is None:
            return
        if self.draw.active:
            self.draw.add(x, y)
            return
        shape = self.selected_shape
        if shape is not None and modifier == "shift":
            self._insert_vertex(shape, x, y)
            return
        vertex = self.canvas.vertex_near(x, y) if shape is not None else None
        if vertex is not None:
            self.vertex = vertex
            self._show_selection()
            return
        hit = pick(self._id_map, self._pickable, self.canvas.display, x, y)
        self.selected = hit.shape_id if hit is not None else None
        self.vertex = None
        # The panel first, in a message window of its own (see app/ui/flush.py).
        self.instances.show(None, self.selected_shape)
        send_apart(self.client)
        self._show_selection()

    def _insert_vertex(self, shape: ShapeView, x: float, y: float) -> None:
        ring = np.asarray(shape.polygon, dtype=np.float64)
        edge, point, distance = nearest_on_edges(ring, x, y)
        if distance > EDGE_REACH_PX / max(self.canvas.display.factor, 1e-6):
            raise TeelabError("shift+click closer to an edge of the selected shape")
        self.vertex = edge + 1
        self._replace_ring(shape, np.insert(ring, edge + 1, point, axis=0))

    def _vertex_moved(self, index: int, x: float, y: float) -> None:
        self.act("move_vertex", index, x, y)

    def move_vertex(self, index: int, x: float, y: float) -> None:
        shape = self._need_selection()
        view = self._need_view()
        ring = np.asarray(shape.polygon, dtype=np.float64).copy()
        if not 0 <= index < len(ring):
            return
        ring[index] = (np.clip(x, 0, view.width), np.clip(y, 0, view.height))
        self.vertex = index
        self._replace_ring(shape, ring)

    def select_finding(self, index: int) -> None:
        view = self._need_view()
        if index >= len(view.findings):
            return
        finding = view.findings[index]
        self.selected = finding.shape_ids[0] if finding.shape_ids else None
        self.vertex = None
        self._show_selection()
        self.instances.show(None, self.selected_shape)
        self.notify(finding.kind, finding.message)

    def cancel(self) -> None:
        if self.draw.active:
            self.draw.cancel()
            return
        self.selected, self.vertex = None, None
        self._show_selection()
        self.instances.show(None, None)

    # -- draw mode -----------------------------------------------------------------------
    def start_drawing(self) -> None:
        self._need_view()
        self.selected, self.vertex = None, None
        self._show_selection()
        self.draw.start()

    def cancel_drawing(self) -> None:
        self.draw.cancel()

    def box_to_mask(self) -> None:
        if not self.draw.active:
            raise TeelabError("box to mask works in draw mode: press C, click two corners, press B")
        self.draw.box_to_mask()

    def finish_drawing(self) -> None:
        if self.draw.active:
            self.selected = self.draw.finish()
            self._reload()

    # -- view ----------------------------------------------------------------------------
    def cycle_task(self) -> None:
        tasks = [*self.layout.view_tasks, ALL_TASKS]
        self.task = tasks[(tasks.index(self.task) + 1) % len(tasks)]
        if self.view is not None and self.selected not in {
                s.shape_id for s in self.view.shapes_for(self.task)}:
            self.selected = None
        self._redraw()

    def toggle_overlay(self) -> None:
        self.canvas.toggle_overlay()

    def fit_view(self) -> None:
        self.canvas.fit()

    def show_help(self) -> None:
        show_help(self.client)

    def switch_annotator(self) -> None:
        """Forgets the name this browser keeps; the next page load asks again."""
        self.client.local_storage.remove_item(auth.NAME_KEY)
        self.notify("Signed out", f"Reload the page to sign in as someone else than {self.user}.")

    # -- side panels ---------------------------------------------------------------------
    def preannotate(self) -> None:
        self.hub.preannotate(self)

    def retrain(self) -> None:
        self.hub.retrain(self)

    def export(self, name: str, fmt: str, reviewed_only: bool) -> None:
        self.hub.export(self, name, fmt, reviewed_only)

    def close(self) -> None:
        with self.lock:
            if self.view is not None:
                locks.release_image(self.ws, self.user, self.view.image_id)
