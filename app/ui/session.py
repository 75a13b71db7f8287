"""One annotator in one browser tab: builds its panels, and runs every action a click, a
button or a hotkey asks for.

Panels and hotkeys name an :class:`~app.ui.actions.Action`; :attr:`AnnotatorSession.actions`
maps each one to the bound method that does it, a table a linter follows. Actions run in
viser's thread pool; ``act`` serialises them per client with a lock and turns refusals
from the store (a stale edit, an image someone else holds, bad input) into a
notification.

The pieces it wires are plain: :class:`~app.ui.screen.Screen` shows, the
:class:`~app.ui.queue_panel.QueueWalker` says which image comes next, and
:class:`~app.ui.shape_actions.ShapeActions` changes the image through ``labeller.edits``.
"""

from __future__ import annotations

import os
import threading
import time
import traceback
from collections.abc import Callable
from functools import partial

import viser

from app.ui import auth, panel_actions
from app.ui.actions import Action
from app.ui.canvas import Canvas
from app.ui.export_panel import ExportPanel
from app.ui.grasp_markers import GraspMarkers
from app.ui.hotkeys import Hotkey, register_hotkeys, show_help
from app.ui.instances import InstancePanel
from app.ui.model_panel import ModelPanel
from app.ui.pile_tools import RADIUS_STEP, PileTools, Tool
from app.ui.queue_panel import Move, QueuePanel, QueueWalker
from app.ui.screen import Screen
from app.ui.shape_actions import ShapeActions
from app.ui.views import ALL_TASKS, Notice
from common.errors import TeelabError
from labeller import edits, locks

TRACE = bool(os.environ.get("TEELAB_UI_TRACE"))  # print each action's server time

# The first screen's one line on what to do (a constant: nothing from the store in it).
FIRST_STEPS = ("Click a garment to select it, press **Y** to accept its proposal, **N** for "
               "the next image, **H** for help.")


class AnnotatorSession:
    def __init__(self, hub, client: viser.ClientHandle, user: str) -> None:
        self.hub, self.client, self.user = hub, client, user
        self.lock = threading.RLock()
        self.walker = QueueWalker(hub.ws, user, hub.queue)
        self.screen: Screen | None = None
        self.actions: dict[Action, Callable[..., None]] = {}

    # -- set-up --------------------------------------------------------------------------
    def build(self) -> None:
        hub, gui = self.hub, self.client.gui
        header = gui.add_markdown("")
        gui.add_markdown(FIRST_STEPS)
        gui.add_button("Not you? Switch annotator", color="gray").on_click(
            lambda _e: self.act(Action.SWITCH_ANNOTATOR))
        queue_panel = QueuePanel(gui, self.act, self.walker.mode)
        instances = InstancePanel(gui, hub.layout.classes, hub.layout.shape_tasks, self.act)
        self.model_panel = ModelPanel(gui, self.act)
        self.model_panel.show(hub.model_summary())
        self.export_panel = ExportPanel(gui, self.act)
        canvas = Canvas(self.client, partial(self.act, Action.CLICK),
                        partial(self.act, Action.MOVE_VERTEX), partial(self.act, Action.STROKE))
        grasps = GraspMarkers(self.client, canvas, hub.ws.grasp_task.classes, self.act)
        self.screen = Screen(ws=hub.ws, layout=hub.layout, pixels=hub.pixels,
                             client=self.client, user=self.user, canvas=canvas,
                             instances=instances, queue_panel=queue_panel, grasps=grasps,
                             header=header, progress=hub.progress, event_loop=hub.event_loop)
        header.content = self.screen.header_text()
        self.shapes = ShapeActions(screen=self.screen, ws=hub.ws, user=self.user)
        self.tools = PileTools(screen=self.screen, shapes=self.shapes)
        self.actions = self._action_table()
        self.commands = register_hotkeys(gui, self._hotkey)
        self.act(Action.FIRST_IMAGE)

    def _action_table(self) -> dict[Action, Callable[..., None]]:
        walker, screen, shapes, tools = self.walker, self.screen, self.shapes, self.tools
        table = {
            Action.FIRST_IMAGE: lambda: self._go(walker.first()),
            Action.NEXT_IMAGE: lambda: self._go(walker.next(screen.image_id)),
            Action.PREVIOUS_IMAGE: lambda: self._go(walker.previous()),
            Action.OPEN_IMAGE: lambda text: self._go(walker.open(text, screen.image_id)),
            Action.SET_MODE: lambda mode: self._go(walker.set_mode(mode, screen.image_id)),
            Action.DONE: self.done,
            Action.RELOAD_IMAGE: screen.reload,
            Action.RELABEL: shapes.relabel,
            Action.SET_CLASS_NUMBER: shapes.set_class_number,
            Action.ACCEPT: shapes.accept,
            Action.ACCEPT_TASK: shapes.accept_task,
            Action.REJECT: shapes.reject,
            Action.REJECT_TASK: shapes.reject_task,
            Action.ACCEPT_ABOVE: shapes.accept_above,
            Action.SELECT_FINDING: self.select_finding,
            Action.DELETE: shapes.delete,
            Action.DELETE_SHAPE: shapes.delete_shape,
            Action.BRING_TO_TOP: shapes.bring_to_top,
            Action.SEND_DOWN: shapes.send_down,
            Action.CLICK: self.click,
            Action.MOVE_VERTEX: shapes.move_vertex,
            Action.START_DRAWING: self.start_drawing,
            Action.BOX_TO_MASK: shapes.box_to_mask,
            Action.FINISH_DRAWING: lambda: tools.finish() or shapes.finish_drawing(),
            Action.CANCEL: self.cancel,
            Action.SPLIT_TOOL: partial(tools.start, Tool.SPLIT),
            Action.MERGE: tools.merge,
            Action.BRUSH_TOOL: partial(tools.start, Tool.BRUSH),
            Action.ERASER_TOOL: partial(tools.start, Tool.ERASER),
            Action.BRUSH_BIGGER: partial(tools.resize, RADIUS_STEP),
            Action.BRUSH_SMALLER: partial(tools.resize, 1 / RADIUS_STEP),
            Action.STROKE: tools.drag,
            Action.SEPARATE_TOOL: partial(tools.start, Tool.SEPARATE),
            Action.NEXT_GRASP: screen.grasps.select_next,
            Action.ACCEPT_GRASP: partial(shapes.review_grasp, edits.accept),
            Action.REJECT_GRASP: partial(shapes.review_grasp, edits.reject),
            Action.MOVE_GRASP: shapes.move_grasp,
            Action.TOGGLE_GRASPS: screen.grasps.toggle,
            Action.UNDO: partial(shapes.replay, edits.undo, "undo"),
            Action.REDO: partial(shapes.replay, edits.redo, "redo"),
            Action.CYCLE_TASK: self.cycle_task,
            Action.TOGGLE_OVERLAY: screen.canvas.toggle_overlay,
            Action.FIT_VIEW: screen.canvas.fit,
            Action.SHOW_HELP: partial(show_help, self.client),
            Action.SWITCH_ANNOTATOR: self.switch_annotator,
            Action.PREANNOTATE: partial(self.hub.preannotate, self),
            Action.RETRAIN: partial(panel_actions.retrain_now, self.hub.ws, self.user,
                                    self.model_panel),
            Action.EXPORT: partial(panel_actions.export_store, self.hub.ws, self.client,
                                   self.export_panel),
        }
        missing = set(Action) - set(table)
        assert not missing, f"actions without a handler: {sorted(missing)}"
        return table

    # -- dispatch ------------------------------------------------------------------------
    def act(self, action: Action, *args) -> None:
        """Runs ``action``; a refusal becomes a notification, never a lost edit."""
        with self.lock:
            start = time.perf_counter()
            try:
                self.actions[action](*args)
            except locks.StaleEditError as exc:
                self.notify(Notice("Someone else changed this image", f"{exc}. Reloaded.",
                                   "yellow"))
                self.screen.reload()
            except locks.ImageHeldError as exc:
                self.notify(Notice("Image held", str(exc), "yellow"))
            except TeelabError as exc:
                self.notify(Notice("Not done", str(exc), "red"))
            except Exception as exc:  # a bug: say so, keep the session alive
                traceback.print_exc()
                self.notify(Notice("Internal error", repr(exc), "red"))
            finally:
                if TRACE:
                    print(f"teelab-ui: {self.user} {action.value} "
                          f"{1000 * (time.perf_counter() - start):.1f} ms", flush=True)

    def _hotkey(self, hotkey: Hotkey) -> None:
        args = () if hotkey.argument is None else (hotkey.argument,)
        self.act(hotkey.action, *args)

    def notify(self, notice: Notice) -> None:
        self.screen.notify(notice)

    @property
    def view(self):
        """The image on screen (the hub renews its lock while the tab stays)."""
        return self.screen.view if self.screen is not None else None

    # -- the queue -----------------------------------------------------------------------
    def _go(self, move: Move) -> None:
        """Shows what a queue step says: its notices, its mode, its image or the empty queue."""
        for notice in move.notices:
            self.notify(notice)
        if move.mode is not None:
            self.screen.queue_panel.mode.value = move.mode
        self.screen.queue_panel.show_order(self.walker.mode)
        if move.image_id is not None:
            self.tools.reset()
            self.screen.show(move.image_id)
        elif move.empty:
            self.screen.show_empty()

    def done(self) -> None:
        self.shapes.mark_done()
        self._go(self.walker.next(self.screen.image_id))

    # -- the mouse and the selection -----------------------------------------------------
    def click(self, x: float, y: float, modifier: str | None) -> None:
        screen = self.screen
        view = screen.view
        if view is None:
            return
        if screen.draw.active:
            screen.draw.add(x, y, view.width, view.height)
            screen.show_draft()
            return
        if self.tools.click(x, y):
            return
        shape = screen.selected_shape
        if shape is not None and modifier == "shift":
            hit = screen.shape_at(x, y)
            if self.shapes.near_edge(shape, x, y) or hit is None or hit.shape_id == shape.shape_id:
                self.shapes.insert_vertex(shape, x, y)
            else:
                self.tools.set_partner(hit.shape_id)
            return
        vertex = screen.canvas.vertex_near(x, y) if shape is not None else None
        if vertex is not None:
            screen.vertex = vertex
            screen.show_selection()
            return
        grasp = screen.grasps.marker_near(x, y)
        if grasp is not None:  # the marker, and (below) the cloth under it, as everywhere
            screen.grasps.select(grasp)
        hit = screen.shape_at(x, y)
        if self.tools.partner is not None:
            self.tools.set_partner(None)
        screen.select(hit.shape_id if hit is not None else None)

    def select_finding(self, index: int) -> None:
        view = self.screen.need_view()
        if index >= len(view.findings):
            return
        finding = view.findings[index]
        self.screen.select(finding.shape_ids[0] if finding.shape_ids else None)
        self.notify(Notice(finding.kind, finding.message))

    def start_drawing(self) -> None:
        self.tools.reset()
        self.shapes.start_drawing()

    def cancel(self) -> None:
        screen = self.screen
        if self.tools.cancel():
            return
        if screen.draw.active:
            screen.draw.cancel()
            screen.show_draft()
            return
        screen.select(None)
        screen.grasps.select(None)

    # -- the view ------------------------------------------------------------------------
    def cycle_task(self) -> None:
        screen = self.screen
        tasks = [*screen.layout.view_tasks, ALL_TASKS]
        screen.task = tasks[(tasks.index(screen.task) + 1) % len(tasks)]
        if screen.view is not None and screen.selected not in {
                s.shape_id for s in screen.view.shapes_for(screen.task)}:
            screen.selected = None
        screen.redraw()

    def switch_annotator(self) -> None:
        """Forgets the name this browser keeps; the next page load asks again."""
        self.client.local_storage.remove_item(auth.NAME_KEY)
        self.notify(Notice("Signed out", f"Reload the page to sign in as someone else than "
                                         f"{self.user}."))

    def close(self) -> None:
        with self.lock:
            if self.view is not None:
                locks.release_image(self.hub.ws, self.user, self.view.image_id)
