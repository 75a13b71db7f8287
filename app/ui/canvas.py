"""The image view of one client: the photo, one RGBA overlay, the selected shape's outline
and draggable vertex quads, and the draft polygon of draw mode.

World frame: the image lies in the plane z = 0, centred on the origin, with image
columns along +x and rows along +y, ``WORLD_SIDE`` units across its longer side. The
scene's up direction is -y and the camera sits at -z looking along +z, so the screen
shows the image upright. Clicks arrive as rays; a ray meets z = 0 at a world point,
which maps back to a full-resolution pixel whatever size the browser's copy has.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import viser

from app.ui.imaging import Display, display_copy
from app.ui.views import ImageView, ShapeView

WORLD_SIDE = 10.0
FOV = math.radians(40.0)
FIT_MARGIN = 1.04
JPEG_QUALITY = 88
# Nearer the camera (which sits at -z) means drawn on top; the gaps stay far above
# depth-buffer resolution at the fitted distance.
Z_OVERLAY, Z_OUTLINE, Z_VERTEX, Z_DRAFT = -0.002, -0.004, -0.006, -0.008
VERTEX_HALF = 0.045  # world units: about 5 screen pixels at the fitted zoom
SELECTED_COLOR = (255, 255, 255)
PARTNER_COLOR = (255, 140, 0)  # the second selection, the one a merge takes in
STROKE_COLOR = (255, 60, 200)
VERTEX_COLOR = (255, 60, 60)
ACTIVE_VERTEX_COLOR = (255, 230, 0)
DRAFT_COLOR = (0, 230, 255)

_QUAD_VERTICES = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], np.float32)
# Wound to face -z, the camera's side.
_QUAD_FACES = np.array([[0, 2, 1], [0, 3, 2]], np.uint32)


@dataclass(frozen=True)
class PixelFrame:
    """Full-resolution pixels <-> world units for an image of ``width`` x ``height``."""

    width: int
    height: int

    @property
    def units_per_pixel(self) -> float:
        return WORLD_SIDE / max(self.width, self.height)

    def to_world(self, points: np.ndarray, z: float = 0.0) -> np.ndarray:
        """(N, 2) pixels -> (N, 3) world."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        centre = np.array([self.width / 2, self.height / 2])
        xy = (pts - centre) * self.units_per_pixel
        return np.hstack([xy, np.full((len(xy), 1), z)]).astype(np.float32)

    def to_pixel(self, world_x: float, world_y: float) -> tuple[float, float]:
        k = self.units_per_pixel
        return world_x / k + self.width / 2, world_y / k + self.height / 2

    def ray_to_pixel(self, origin, direction) -> tuple[float, float] | None:
        """Where a click ray meets the image plane, in full-resolution pixels."""
        if abs(direction[2]) < 1e-9:
            return None
        t = -origin[2] / direction[2]
        if t < 0:
            return None
        return self.to_pixel(origin[0] + t * direction[0], origin[1] + t * direction[1])

    def fit_distance(self, aspect: float, fov: float = FOV) -> float:
        """Camera distance at which the whole image fits a view of ``aspect`` (w / h)."""
        k = self.units_per_pixel
        half_h, half_w = self.height * k / 2, self.width * k / 2
        tan = math.tan(fov / 2)
        return FIT_MARGIN * max(half_h / tan, half_w / (tan * max(aspect, 1e-3)))


def _reported_aspect(camera: viser.CameraHandle) -> float | None:
    """The browser canvas's width / height, or None before the browser has reported it."""
    try:
        width, height = camera.image_width, camera.image_height
    except AssertionError:  # viser asserts until the first camera message arrives
        return None
    return width / height if width and height else None


def slot_count(count: int, least: int = 64) -> int:
    """Room for ``count`` items: a power of two, at least ``least``."""
    return max(least, 1 << max(count - 1, 0).bit_length())


ClickHandler = Callable[[float, float, str | None], None]
VertexHandler = Callable[[int, float, float], None]
DragHandler = Callable[[str, float, float], None]  # phase (start, update, end), pixel x, y


def add_drag_points(client: viser.ClientHandle, name: str, vertices: np.ndarray, positions: np.ndarray,
                    scales: np.ndarray, colors: np.ndarray, points: Callable[[], np.ndarray],
                    frame: Callable[[], PixelFrame | None], preview: VertexHandler,
                    moved: VertexHandler):
    """One flat mesh (``vertices``, wound to face the camera) per point, as a batch a drag
    can take: ``preview(index, x, y)`` follows the drag in the browser, ``moved(index, x,
    y)`` gets the full-resolution pixel it ended on (in viser's thread pool). ``points()``
    and ``frame()`` give the pixels shown and the frame when the drag happens."""
    handle = client.scene.add_batched_meshes_simple(
        name, vertices, _QUAD_FACES, np.tile(np.array([1.0, 0.0, 0.0, 0.0], np.float32), (len(positions), 1)),
        positions, batched_scales=scales, batched_colors=colors, side="double", lod="off",
        material="toon3", cast_shadow=False, receive_shadow=False)
    grab: dict[int, np.ndarray] = {}

    @handle.on_drag
    async def dragged(event: viser.SceneNodeDragEvent) -> None:
        index, pixel_frame, shown = event.instance_index, frame(), points()
        if index is None or index >= len(shown) or pixel_frame is None:
            return
        if event.phase == "start":
            grab[index] = np.asarray(event.start_position[:2], dtype=np.float64)
            return
        if index not in grab:
            return
        step = (np.asarray(event.end_position[:2]) - grab[index]) / pixel_frame.units_per_pixel
        x, y = shown[index] + step
        if event.phase == "update":
            preview(index, x, y)
            return
        del grab[index]
        # The store write blocks; keep it off the event loop.
        await asyncio.get_running_loop().run_in_executor(None, moved, index, float(x), float(y))

    return handle


class Canvas:
    """Scene nodes of one client. Handlers get full-resolution pixels."""

    def __init__(self, client: viser.ClientHandle, on_click: ClickHandler,
                 on_vertex_moved: VertexHandler, on_photo_drag: DragHandler) -> None:
        self.client = client
        self.frame: PixelFrame | None = None
        self.display: Display | None = None
        self._on_vertex_moved = on_vertex_moved
        self._on_photo_drag = on_photo_drag
        self._image: viser.ImageHandle | None = None
        self._overlay: viser.ImageHandle | None = None
        self._outline: viser.LineSegmentsHandle | None = None
        self._vertices: viser.BatchedMeshHandle | None = None
        self._vertex_xy = np.zeros((0, 2))  # full-res pixels of the quads shown
        self._ring_offset = 0
        self._draft: list[viser.SceneNodeHandle] = []
        self._stroke: viser.LineSegmentsHandle | None = None
        self._partner: viser.LineSegmentsHandle | None = None
        self.overlay_visible = True
        self._fit_aspect = 1.4
        self._fit_position: np.ndarray | None = None
        client.camera.on_update(self._camera_reported)
        for modifier in (None, "shift"):
            client.scene.on_click(modifier=modifier)(self._clicked(on_click))

    def _clicked(self, handler: ClickHandler):
        def on_scene_click(event: viser.SceneClickEvent) -> None:
            if self.frame is None:
                return
            pixel = self.frame.ray_to_pixel(event.ray_origin, event.ray_direction)
            if pixel is not None:
                handler(pixel[0], pixel[1], event.modifier)
        return on_scene_click

    # -- image and overlay -------------------------------------------------------------
    @staticmethod
    def display_for(view: ImageView) -> Display:
        """The size the browser gets ``view``'s photo at."""
        return Display.for_image(view.width, view.height)

    def show_image(self, view: ImageView) -> None:
        """Puts a new photo in place (down-scaled to the display size) and fits the view."""
        changed_size = self.frame != PixelFrame(view.width, view.height)
        self.frame = PixelFrame(view.width, view.height)
        self.display = self.display_for(view)
        k = self.frame.units_per_pixel
        pixels = display_copy(view.pixels, self.display)
        with self.client.atomic():
            self.clear_selection()
            self.set_draft([])
            self.set_stroke([], 0.0)
            self.show_partner(None)
            if self._image is not None and not changed_size:
                self._image.image = pixels
            else:
                if self._image is not None:
                    self._image.remove()
                self._image = self.client.scene.add_image(
                    "/image", pixels, view.width * k, view.height * k, format="jpeg",
                    jpeg_quality=JPEG_QUALITY, cast_shadow=False, receive_shadow=False)
                # A left-drag bound to the photo is one the camera does not get: viser
                # would orbit, tilting the page out of its flat, straight-down view.
                # Right-drag still pans and the wheel zooms; clicks still arrive. The
                # drag itself is a brush stroke where a brush is on.
                self._image.on_drag(self._photo_dragged)
        if changed_size:
            self.fit()

    async def _photo_dragged(self, event: viser.SceneNodeDragEvent) -> None:
        if self.frame is None or event.button != "left":
            return
        x, y = self.frame.to_pixel(event.end_position[0], event.end_position[1])
        # The handler takes the session's lock and may write the store: off the event loop.
        await asyncio.get_running_loop().run_in_executor(
            None, self._on_photo_drag, event.phase, float(x), float(y))

    def set_overlay(self, rgba: np.ndarray) -> None:
        assert self.frame is not None
        if self._overlay is not None and self._overlay.image.shape == rgba.shape:
            self._overlay.image = rgba
        else:
            if self._overlay is not None:
                self._overlay.remove()
            k = self.frame.units_per_pixel
            self._overlay = self.client.scene.add_image(
                "/overlay", rgba, self.frame.width * k, self.frame.height * k, format="png",
                position=(0.0, 0.0, Z_OVERLAY), cast_shadow=False, receive_shadow=False)
        self._overlay.visible = self.overlay_visible

    def toggle_overlay(self, visible: bool | None = None) -> bool:
        self.overlay_visible = (not self.overlay_visible) if visible is None else visible
        if self._overlay is not None:
            self._overlay.visible = self.overlay_visible
        return self.overlay_visible

    def fit(self) -> None:
        """Looks straight at the whole image, rows running down the screen."""
        if self.frame is None:
            return
        camera = self.client.camera
        self._fit_aspect = _reported_aspect(camera) or 1.4
        distance = self.frame.fit_distance(self._fit_aspect)
        self._fit_position = np.array([0.0, 0.0, -distance])
        camera.fov = FOV
        camera.near = distance / 100
        camera.far = distance * 10
        camera.up_direction = (0.0, -1.0, 0.0)
        camera.position = tuple(self._fit_position)
        camera.look_at = (0.0, 0.0, 0.0)

    def _camera_reported(self, camera: viser.CameraHandle) -> None:
        """Refits when the canvas changes shape (the side panel lays out after connect),
        unless the person has moved the view since the last fit."""
        aspect = _reported_aspect(camera)
        if self.frame is None or aspect is None or self._fit_position is None:
            return
        untouched = np.allclose(camera.position, self._fit_position, atol=1e-3)
        if untouched and abs(aspect - self._fit_aspect) > 0.01 * self._fit_aspect:
            self.fit()

    # -- the selection -----------------------------------------------------------------
    # The outline and the quads are made once and then only refilled: a new node costs a
    # software-rendered browser far more than new numbers in an existing one. Each holds
    # a power-of-two number of slots; the unused ones repeat the first slot (outline) or
    # have scale 0 (quads).
    def clear_selection(self) -> None:
        for handle in (self._outline, self._vertices):
            if handle is not None:
                handle.visible = False
        self._vertex_xy = np.zeros((0, 2))

    def show_selection(self, shape: ShapeView | None, active_vertex: int | None = None) -> None:
        """Outline for the selected shape and a quad per vertex of its edited ring."""
        if shape is None or self.frame is None:
            self.clear_selection()
            return
        ring = np.asarray(shape.polygon, dtype=np.float64)
        rings = [r for r in shape.rings if len(r) >= 2]
        # Where the edited ring's edges start in the outline, for the live drag preview.
        self._ring_offset = sum(len(r) for r in rings[:next(
            i for i, r in enumerate(rings) if r is shape.polygon)])
        segments = np.concatenate([self._segments(r) for r in rings])
        with self.client.atomic():
            self._fill_outline(segments)
            self._fill_vertices(ring, active_vertex)
        self._vertex_xy = ring

    def _segments(self, ring: np.ndarray, z: float = Z_OUTLINE) -> np.ndarray:
        world = self.frame.to_world(ring, z)
        return np.stack([world, np.roll(world, -1, axis=0)], axis=1)

    def _fill_outline(self, segments: np.ndarray) -> None:
        slots = slot_count(len(segments))
        points = np.repeat(segments[:1], slots, axis=0)
        points[: len(segments)] = segments
        if self._outline is None or len(self._outline.points) != slots:
            if self._outline is not None:
                self._outline.remove()
            self._outline = self.client.scene.add_line_segments(
                "/selection/outline", points, SELECTED_COLOR, thickness=2.0,
                thickness_units="screen")
        else:
            self._outline.points = points
            self._outline.visible = True

    def _fill_vertices(self, ring: np.ndarray, active: int | None) -> None:
        count, slots = len(ring), slot_count(len(ring))
        positions = np.repeat(self.frame.to_world(ring[:1], Z_VERTEX), slots, axis=0)
        positions[:count] = self.frame.to_world(ring, Z_VERTEX)
        scales = np.zeros(slots, np.float32)
        scales[:count] = 1.0
        colors = np.tile(np.array(VERTEX_COLOR, np.uint8), (slots, 1))
        if active is not None and 0 <= active < count:
            colors[active] = ACTIVE_VERTEX_COLOR
        if self._vertices is None or len(self._vertices.batched_positions) != slots:
            if self._vertices is not None:
                self._vertices.remove()
            self._vertices = self._add_vertex_quads(positions, scales, colors)
        else:
            self._vertices.batched_positions = positions
            self._vertices.batched_scales = scales
            self._vertices.batched_colors = colors
            self._vertices.visible = True

    def _add_vertex_quads(self, positions: np.ndarray, scales: np.ndarray, colors: np.ndarray):
        return add_drag_points(self.client, "/selection/vertices", _QUAD_VERTICES * VERTEX_HALF, positions,
                               scales, colors, lambda: self._vertex_xy, lambda: self.frame,
                               self._preview_vertex, self._on_vertex_moved)

    def _preview_vertex(self, index: int, x: float, y: float) -> None:
        """Moves one quad and its two edges in the browser only, while the drag lasts."""
        if self._vertices is None or self._outline is None:
            return
        world = self.frame.to_world(np.array([[x, y]]), Z_VERTEX)[0]
        positions = np.array(self._vertices.batched_positions)
        positions[index] = world
        self._vertices.batched_positions = positions
        points = np.array(self._outline.points)
        count, offset = len(self._vertex_xy), self._ring_offset
        points[offset + index, 0, :2] = world[:2]
        points[offset + (index - 1) % count, 1, :2] = world[:2]
        self._outline.points = points

    def vertex_near(self, x: float, y: float, radius_scale: float = 1.6) -> int | None:
        """Index of the shown vertex within about a quad's reach of pixel (x, y)."""
        if not len(self._vertex_xy) or self.frame is None:
            return None
        reach = radius_scale * VERTEX_HALF / self.frame.units_per_pixel
        distances = np.hypot(*(self._vertex_xy - np.array([x, y])).T)
        best = int(np.argmin(distances))
        return best if distances[best] <= reach else None

    # -- draw mode ---------------------------------------------------------------------
    def set_draft(self, points: list[tuple[float, float]]) -> None:
        """Shows the polygon being drawn: its clicked points and the edges between them."""
        for handle in self._draft:
            handle.remove()
        self._draft = []
        if not points or self.frame is None:
            return
        ring = np.asarray(points, dtype=np.float64)
        world = self.frame.to_world(ring, Z_DRAFT)
        count = len(world)
        self._draft.append(self.client.scene.add_batched_meshes_simple(
            "/draft/points", _QUAD_VERTICES * VERTEX_HALF * 0.8, _QUAD_FACES,
            np.tile(np.array([1.0, 0.0, 0.0, 0.0], np.float32), (count, 1)), world,
            batched_colors=DRAFT_COLOR, side="double", lod="off", material="toon3",
            cast_shadow=False, receive_shadow=False))
        if count >= 2:
            self._draft.append(self.client.scene.add_line_segments(
                "/draft/edges", np.stack([world[:-1], world[1:]], axis=1), DRAFT_COLOR,
                thickness=2.0, thickness_units="screen"))

    # -- the pile tools ----------------------------------------------------------------
    def set_stroke(self, points: list[tuple[float, float]], radius: float) -> None:
        """Shows a brush stroke being drawn, as wide as the brush (pixels)."""
        if self._stroke is not None:
            self._stroke.remove()
            self._stroke = None
        if not points or self.frame is None:
            return
        world = self.frame.to_world(np.asarray(points, dtype=np.float64), Z_DRAFT)
        ends = np.stack([world[:-1], world[1:]], axis=1) if len(world) > 1 else \
            np.stack([world, world + (1e-4, 0.0, 0.0)], axis=1)
        self._stroke = self.client.scene.add_line_segments(
            "/draft/stroke", ends, STROKE_COLOR,
            thickness=max(2 * radius * self.frame.units_per_pixel, 1e-3), thickness_units="world")

    def show_partner(self, shape: ShapeView | None) -> None:
        """Outlines the second selection (the shape a merge takes in), or none."""
        if self._partner is not None:
            self._partner.remove()
            self._partner = None
        if shape is None or self.frame is None:
            return
        rings = [r for r in shape.rings if len(r) >= 2]
        if rings:
            self._partner = self.client.scene.add_line_segments(
                "/selection/partner", np.concatenate([self._segments(r) for r in rings]),
                PARTNER_COLOR, thickness=3.0, thickness_units="screen")
