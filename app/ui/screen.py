"""What one browser tab shows: the image and the task in view, the selection, the draft
of draw mode, and the panels that describe them.

:class:`Screen` holds a tab's canvas and panels and what they show; the actions
(:mod:`app.ui.session`, :mod:`app.ui.shape_actions`, :mod:`app.ui.pile_tools`) change
its state and show the result through it. It reads the store only to show an image
(``store_views``).
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Mapping

import viser

from app.ui import store_views
from app.ui.canvas import Canvas
from app.ui.drawing import DrawMode
from app.ui.flush import send_apart
from app.ui.grasp_markers import GraspMarkers
from app.ui.imaging import overlay_frame, pick, render_id_map, render_overlay
from app.ui.instances import InstancePanel
from app.ui.queue_panel import QueuePanel
from app.ui.text import as_text
from app.ui.views import ImageView, Notice, ShapeView
from common.errors import TeelabError
from labeller.workspace import Workspace


class Screen:
    def __init__(self, *, ws: Workspace, layout: store_views.TaskLayout,
                 pixels: store_views.PixelCache, client: viser.ClientHandle, user: str,
                 canvas: Canvas, instances: InstancePanel, queue_panel: QueuePanel,
                 grasps: GraspMarkers, header: viser.GuiMarkdownHandle,
                 progress: Callable[[], Mapping[str, tuple[int, int]]],
                 event_loop: asyncio.AbstractEventLoop | None) -> None:
        self.ws, self.layout, self.pixels = ws, layout, pixels
        self.client, self.user = client, user
        self.canvas, self.instances, self.queue_panel = canvas, instances, queue_panel
        self.grasps = grasps
        self.header, self.progress, self.event_loop = header, progress, event_loop
        self.view: ImageView | None = None
        self.task = layout.view_tasks[0]
        self.selected: int | None = None
        self.vertex: int | None = None
        self.draw = DrawMode()
        self._id_map = None
        self._pickable: list[ShapeView] = []

    def header_text(self) -> str:
        return f"annotator **{as_text(self.user)}** · view: **{as_text(self.task)}** (T) · help: H"

    def notify(self, notice: Notice) -> None:
        self.client.add_notification(notice.title, notice.body, color=notice.color,
                                     auto_close_seconds=6.0)

    # -- the image -----------------------------------------------------------------------
    @property
    def image_id(self) -> int | None:
        return self.view.image_id if self.view is not None else None

    def show(self, image_id: int) -> None:
        """Puts image ``image_id`` on screen (already held for this user)."""
        self.view = store_views.image_view(self.ws, self.layout, self.pixels, image_id)
        self.selected, self.vertex = None, None
        self.draw.cancel()
        self.queue_panel.show_progress(self.progress())
        self.redraw(new_image=True)

    def show_empty(self) -> None:
        self.queue_panel.show_image(None)
        self.queue_panel.show_progress(self.progress())

    def reload(self) -> None:
        """Reads the image on screen again, keeping the selection where it still exists."""
        if self.view is None:
            return
        selected = self.selected
        self.view = store_views.image_view(self.ws, self.layout, self.pixels,
                                           self.view.image_id)
        self.selected = selected if self.view.shape(selected) is not None else None
        self.redraw()

    def redraw(self, new_image: bool = False) -> None:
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
        self.header.content = self.header_text()
        send_apart(self.client, self.event_loop)
        with self.client.atomic():
            if new_image:
                self.canvas.show_image(view)
            self.canvas.set_overlay(overlay)
            self.show_selection()
            self.grasps.show(view)

    # -- the selection -------------------------------------------------------------------
    @property
    def selected_shape(self) -> ShapeView | None:
        return self.view.shape(self.selected) if self.view is not None else None

    def need_view(self) -> ImageView:
        if self.view is None:
            raise TeelabError("no image on screen")
        return self.view

    def need_selection(self) -> ShapeView:
        shape = self.selected_shape
        if shape is None:
            raise TeelabError("select a shape first (click it)")
        return shape

    def task_for(self, shape: ShapeView) -> str:
        """The task an action on ``shape`` means: the task in view, or the shape's own."""
        tasks = self.layout.shape_tasks.get(shape.task, ())
        return self.task if self.task in tasks else shape.task

    def shape_at(self, x: float, y: float) -> ShapeView | None:
        """The top-most shape of the task in view under full-resolution pixel (x, y)."""
        return pick(self._id_map, self._pickable, self.canvas.display, x, y)

    def show_selection(self) -> None:
        shape = self.selected_shape
        if shape is None:
            self.vertex = None
        self.canvas.show_selection(shape, self.vertex)

    def select(self, shape_id: int | None) -> None:
        """Selects a shape (or none): the panel first, in a message window of its own,
        then its outline."""
        self.selected, self.vertex = shape_id, None
        self.instances.show(None, self.selected_shape)
        send_apart(self.client, self.event_loop)
        self.show_selection()

    # -- draw mode -----------------------------------------------------------------------
    def show_draft(self) -> None:
        self.canvas.set_draft(self.draw.points)
        view = self.view
        garments = [g for g in view.shapes if g.task == self.layout.garment_task] if view else []
        self.instances.show_draft(self.draw.active, len(self.draw.points), garments)
