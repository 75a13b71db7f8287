"""Grasp markers: each grasp proposal's points as draggable diamonds with the action's
name beside them, and a "Grasp points" panel for the selected one (its action, score,
status and the rule that made it, with Accept and Reject).

The markers are one batched mesh (a power-of-two number of slots, unused ones at scale
0), refilled rather than rebuilt, like the selection's vertex quads. A drag moves the
marker in the browser while it lasts and reports the full-resolution pixel it ended on;
the session stores it through ``labeller.edits.move_keypoints``.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import viser

from app.ui.actions import Action
from app.ui.canvas import Canvas, add_drag_points, slot_count
from app.ui.text import as_text
from app.ui.views import GraspView, ImageView

Z_MARKER, Z_MARKER_LABEL = -0.007, -0.009  # above the selection's vertices
MARKER_HALF = 0.07  # world units: about 8 screen pixels at the fitted zoom
# One colour per action, in the store's action order (colour-blind safe palette).
ACTION_COLORS = ((230, 159, 0), (204, 121, 167), (86, 180, 233), (0, 158, 115), (240, 228, 66))
SELECTED_COLOR = (255, 255, 255)
ACCEPTED_MARK = " ✓"
NO_GRASP = "_Click a grasp marker (or press **J**) to select it._"

# A diamond: the vertex quad turned by 45 degrees, wound the same way (to face -z).
_DIAMOND = np.array([[0, -1, 0], [1, 0, 0], [0, 1, 0], [-1, 0, 0]], np.float32)


def grasp_summary(grasp: GraspView | None) -> str:
    """The panel's markdown for the selected grasp; every value from the store is text."""
    if grasp is None:
        return NO_GRASP
    score = "–" if grasp.score is None else f"{grasp.score:.2f}"
    points = ", ".join(f"({x:.0f}, {y:.0f})" for x, y in grasp.points)
    moved = " · moved" if grasp.moved else ""
    garment = f" of garment #{grasp.garment_id}" if grasp.garment_id is not None else ""
    return (f"**Grasp #{grasp.shape_id}** · **{as_text(grasp.action)}**{garment}\n\n"
            f"score {score} · {as_text(grasp.status)}{moved} · points {points}\n\n"
            f"_{as_text(grasp.rule)}_")


class GraspMarkers:
    """The grasp markers of one client, and the panel for the selected one."""

    def __init__(self, client: viser.ClientHandle, canvas: Canvas, actions: tuple[str, ...],
                 act: Callable[..., None]) -> None:
        self.client, self.canvas, self.actions, self._act = client, canvas, actions, act
        self.visible = True
        self.selected: int | None = None
        self._grasps: list[GraspView] = []
        self._slots: list[tuple[int, int]] = []  # marker slot -> (grasp index, point index)
        self._xy = np.zeros((0, 2))  # full-res pixels of the markers shown
        self._mesh: viser.BatchedMeshHandle | None = None
        self._labels: list[viser.LabelHandle] = []
        self._shown_labels: tuple = ()
        gui = client.gui
        with gui.add_folder("Grasp points"):
            self.summary = gui.add_markdown(NO_GRASP)
            self.review = gui.add_button_group("Grasp", ["Accept grasp", "Reject grasp"], visible=False)
            self.review.on_click(lambda event: self._act(
                Action.ACCEPT_GRASP if event.target.value == "Accept grasp"
                else Action.REJECT_GRASP))

    # -- what is shown -----------------------------------------------------------------
    def show(self, view: ImageView | None) -> None:
        """Markers for ``view``'s grasps (none while hidden); keeps the selection if it lives."""
        self._grasps = list(view.grasps) if view is not None else []
        if self.grasp(self.selected) is None:
            self.selected = None
        self._slots = [(g, p) for g, grasp in enumerate(self._grasps) for p in range(len(grasp.points))]
        self._xy = np.array([self._grasps[g].points[p] for g, p in self._slots]).reshape(-1, 2)
        self._draw()
        self._show_panel()

    def grasp(self, shape_id: int | None) -> GraspView | None:
        return next((g for g in self._grasps if g.shape_id == shape_id), None)

    @property
    def selected_grasp(self) -> GraspView | None:
        return self.grasp(self.selected)

    def select(self, shape_id: int | None) -> None:
        self.selected = shape_id
        self._draw()
        self._show_panel()

    def select_next(self) -> None:
        """Selects the next grasp, open proposals first, in the order they are listed."""
        if not self._grasps:
            return
        ids = [g.shape_id for g in sorted(self._grasps, key=lambda g: not g.is_proposal)]
        index = ids.index(self.selected) + 1 if self.selected in ids else 0
        self.select(ids[index % len(ids)])

    def toggle(self) -> bool:
        self.visible = not self.visible
        self._draw()
        return self.visible

    def marker_near(self, x: float, y: float, radius_scale: float = 1.4) -> int | None:
        """The grasp whose marker lies within about a marker's reach of pixel (x, y)."""
        frame = self.canvas.frame
        if not self.visible or not len(self._xy) or frame is None:
            return None
        reach = radius_scale * MARKER_HALF / frame.units_per_pixel
        distances = np.hypot(*(self._xy - np.array([x, y])).T)
        best = int(np.argmin(distances))
        return self._grasps[self._slots[best][0]].shape_id if distances[best] <= reach else None

    def _show_panel(self) -> None:
        grasp = self.selected_grasp
        self.summary.content = grasp_summary(grasp)
        self.review.visible = grasp is not None

    def _color(self, grasp: GraspView) -> tuple[int, int, int]:
        if grasp.shape_id == self.selected:
            return SELECTED_COLOR
        index = self.actions.index(grasp.action) if grasp.action in self.actions else 0
        return ACTION_COLORS[index % len(ACTION_COLORS)]

    # -- scene nodes -------------------------------------------------------------------
    def _draw(self) -> None:
        frame = self.canvas.frame
        if frame is None:
            return
        count = len(self._slots) if self.visible else 0
        slots = slot_count(count, least=16)
        positions = np.zeros((slots, 3), np.float32)
        scales = np.zeros(slots, np.float32)
        colors = np.zeros((slots, 3), np.uint8)
        if count:
            positions[:count] = frame.to_world(self._xy, Z_MARKER)
            scales[:count] = 1.0
            colors[:count] = [self._color(self._grasps[g]) for g, _ in self._slots]
        with self.client.atomic():
            if self._mesh is None or len(self._mesh.batched_positions) != slots:
                if self._mesh is not None:
                    self._mesh.remove()
                self._mesh = self._add_mesh(positions, scales, colors)
            else:
                self._mesh.batched_positions = positions
                self._mesh.batched_scales = scales
                self._mesh.batched_colors = colors
            self._draw_labels(frame)

    def _draw_labels(self, frame) -> None:
        """One text label per grasp, beside its first point: rebuilt only when they change
        (a label's text cannot be changed in place)."""
        wanted = tuple((g.action + (ACCEPTED_MARK if not g.is_proposal else ""),
                        tuple(np.round(g.points[0], 1))) for g in self._grasps) if self.visible else ()
        if wanted == self._shown_labels:
            return
        for handle in self._labels:
            handle.remove()
        # Action names come from the grasp profile; a scene label shows plain text.
        self._labels = [self.client.scene.add_label(
            f"/grasps/label-{i}", text, position=tuple(frame.to_world(np.array([point]), Z_MARKER_LABEL)[0]),
            font_screen_scale=0.8, anchor="bottom-left") for i, (text, point) in enumerate(wanted)]
        self._shown_labels = wanted

    def _add_mesh(self, positions: np.ndarray, scales: np.ndarray, colors: np.ndarray):
        return add_drag_points(self.client, "/grasps/markers", _DIAMOND * MARKER_HALF, positions, scales,
                               colors, lambda: self._xy, lambda: self.canvas.frame, self._preview, self._moved)

    def _moved(self, index: int, x: float, y: float) -> None:
        grasp, point = self._slots[index]
        self._act(Action.MOVE_GRASP, self._grasps[grasp].shape_id, point, x, y)

    def _preview(self, index: int, x: float, y: float) -> None:
        """Moves one marker in the browser only, while the drag lasts."""
        if self._mesh is None or self.canvas.frame is None:
            return
        positions = np.array(self._mesh.batched_positions)
        positions[index] = self.canvas.frame.to_world(np.array([[x, y]]), Z_MARKER)[0]
        self._mesh.batched_positions = positions
