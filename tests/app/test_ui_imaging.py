"""The canvas's pixel work without a browser: down-scaling, the id map, the overlay, and the
pixel <-> world mapping that clicks go through."""

import numpy as np
import pytest

from app.ui.canvas import PixelFrame
from app.ui.imaging import Display, display_copy, pick, render_id_map, render_overlay
from app.ui.views import ALL_TASKS, LabelView, ShapeView

CLASSES = {"state": ["flat", "strip"], "layer": ["top", "occluded"], "parts": ["collar"]}


def square(x0, y0, size, shape_id, status="accepted", cls="flat"):
    ring = np.array([[x0, y0], [x0 + size, y0], [x0 + size, y0 + size], [x0, y0 + size]], float)
    labels = {"state": LabelView("state", cls, 0.8, "model", status)}
    return ShapeView(shape_id, "state", [ring], labels)


def test_large_images_are_sent_at_most_4096_and_clicks_map_back():
    display = Display.for_image(8192, 5000)
    assert max(display.size) == 4096
    pixels = np.zeros((5000, 8192, 3), np.uint8)
    pixels[4000:4100, 7000:7100] = 255
    small = display_copy(pixels, display)
    assert small.shape[:2] == (display.size[1], display.size[0])
    shapes = [square(7000, 4000, 100, 1)]
    id_map = render_id_map(shapes, display)
    assert id_map.shape == small.shape[:2]
    # A full-resolution click inside the square finds it; one beside it does not.
    assert pick(id_map, shapes, display, 7050, 4050).shape_id == 1
    assert pick(id_map, shapes, display, 6900, 4050) is None
    # The world mapping is in full-resolution pixels whatever the display size.
    frame = PixelFrame(8192, 5000)
    world = frame.to_world(np.array([[7050.0, 4050.0]]))[0]
    x, y = frame.ray_to_pixel((world[0], world[1], -5.0), (0.0, 0.0, 1.0))
    assert (x, y) == pytest.approx((7050.0, 4050.0), abs=1e-3)


def test_small_images_are_sent_as_they_are():
    display = Display.for_image(1280, 960)
    assert display.factor == 1.0 and display.size == (1280, 960)
    pixels = np.zeros((960, 1280, 3), np.uint8)
    assert display_copy(pixels, display) is pixels


def test_top_most_shape_wins_the_pick():
    display = Display.for_image(200, 200)
    bottom, top = square(10, 10, 100, 1), square(60, 60, 100, 2)
    shapes = [bottom, top]  # bottom first
    id_map = render_id_map(shapes, display)
    assert pick(id_map, shapes, display, 80, 80).shape_id == 2  # both cover it: top wins
    assert pick(id_map, shapes, display, 20, 20).shape_id == 1
    assert pick(id_map, shapes, display, 190, 20) is None
    assert pick(id_map, shapes, display, -5, 20) is None


def test_overlay_marks_shapes_and_proposals_look_paler():
    display = Display.for_image(300, 200)
    accepted, proposed = square(20, 20, 80, 1), square(160, 20, 80, 2, status="proposed")
    overlay = render_overlay([accepted, proposed], "state", CLASSES, display)
    assert overlay.shape == (200, 300, 4)
    inside_accepted, inside_proposed = overlay[60, 60, 3], overlay[70, 190, 3]
    assert inside_accepted > inside_proposed > 0
    assert overlay[150, 150, 3] == 0  # nothing drawn where there is no shape
    # Outlines only in the "all" view: the inside is clear, the edge is drawn.
    outlines = render_overlay([accepted], ALL_TASKS, CLASSES, display)
    assert outlines[60, 60, 3] == 0 and outlines[20, 60, 3] > 200


def test_rejected_labels_are_not_drawn():
    display = Display.for_image(120, 120)
    overlay = render_overlay([square(10, 10, 80, 1, status="rejected")], "state", CLASSES, display)
    assert not overlay[..., 3].any()


def test_fit_distance_shows_the_whole_image():
    frame = PixelFrame(1280, 960)
    wide, tall = frame.fit_distance(aspect=3.0), frame.fit_distance(aspect=0.5)
    assert tall > wide > 0  # a narrow view must stand further back
