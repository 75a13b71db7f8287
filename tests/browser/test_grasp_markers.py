"""Reviewing grasp points in a real browser: pre-annotation stored them as a keypoints
task; the page shows each as a marker with its action's name. Dragging a marker moves its
point, G accepts it, and both the store and ``teelab export`` (COCO keypoints) hold the
moved point."""

from __future__ import annotations

import re
import time

import numpy as np
import pytest
from pycocotools.coco import COCO

from labeller.preannotate import import_predictions
from tests.browser import ui
from tests.browser.conftest import Server, run_teelab
from tests.browser.store_reads import StoreReader
from tests.browser.test_proposals import _predictions

pytestmark = pytest.mark.slow
MOVE_PX = (30.0, 22.0)  # screen pixels


@pytest.fixture(scope="module")
def grasps(synth_dataset, tmp_path_factory, browser):
    root = tmp_path_factory.mktemp("grasps")
    landed = run_teelab("import", synth_dataset / "images", "--workspace", root / "workspace",
                        "--format", "images")
    assert landed.returncode == 0, landed.stderr
    _predictions(synth_dataset, root / "predictions")
    store = StoreReader(root / "workspace")
    report = import_predictions(store.ws, root / "predictions", "synth-as-model")
    assert report.proposals["grasp"] > 0, report.to_json()
    server = Server(root / "workspace")
    server.wait_ready()
    context = browser.new_context(viewport={"width": 1280, "height": 800})
    page = context.new_page()
    yield root, page, store, ui.sign_in(page, server.url, "gina")
    context.close()
    server.stop()
    store.close()


def _points(shape) -> np.ndarray:
    return np.asarray(shape.keypoints, float).reshape(-1, 3)[:, :2]


def _grasp_shown(page) -> int | None:
    """The id of the grasp the Grasp points panel names, if any."""
    match = re.search(r"Grasp #(\d+)", ui.panel_text(page))
    return int(match.group(1)) if match else None


def _loneliest(record):
    """The grasp whose first point lies farthest from every other marker (and from the
    image's edge): a drag that starts there can only take that marker."""
    grasps = [s for s in record.shapes if s.task == "grasp" and not s.rejected]
    assert grasps, "the image on screen has no grasp proposal"
    every = np.vstack([_points(s) for s in grasps])

    def room(shape) -> float:
        point = _points(shape)[0]
        others = np.array([p for p in every if not np.allclose(p, point)]).reshape(-1, 2)
        edge = min(point[0], point[1], record.width - point[0], record.height - point[1])
        return min([edge, *np.hypot(*(others - point).T)])
    return max(grasps, key=room)


def test_drag_a_grasp_marker_accept_it_and_find_it_in_store_and_export(grasps):
    root, page, store, image_id = grasps
    record = store.image(image_id)
    grasp = _loneliest(record)
    before = _points(grasp)
    screen, _, _ = ui.measure_image(page, record.width, record.height)
    ui.close_notifications(page)
    sx, sy = screen.to_screen(*before[0])
    dx, dy = MOVE_PX
    ui.drag(page, sx, sy, dx, dy)

    moved = store.wait_for(image_id, lambda r: not np.allclose(_points(r.shape(grasp.id)), before))
    after = _points(moved.shape(grasp.id))
    expected = before[0] + (dx / screen.scale_x, dy / screen.scale_y)
    assert np.abs(after[0] - expected).max() <= 2.0, (after[0], expected)
    assert np.allclose(after[1:], before[1:])  # a pair's other point stays
    assert moved.shape(grasp.id).labels["grasp"].status == "proposed"  # moved, not yet accepted
    assert store.audit("gina", image_id)[-1].action == "move_keypoints"
    # The drag selected the marker: its panel names it, and G accepts it.
    ui.wait_text(page, rf"Grasp #{grasp.id}\b")
    ui.press(page, "g")
    accepted = store.wait_for(image_id, lambda r: r.shape(grasp.id).labels["grasp"].status == "accepted")
    assert np.allclose(_points(accepted.shape(grasp.id)), after)

    exported = run_teelab("export", "out", "--workspace", "workspace", cwd=root)
    assert exported.returncode == 0, exported.stderr
    coco = COCO(str(root / "out" / "grasp.json"))
    (ann,) = coco.loadAnns([grasp.id])
    assert np.allclose(np.asarray(ann["keypoints"], float).reshape(-1, 3)[:, :2], after, atol=0.01)
    assert coco.loadCats(ann["category_id"])[0]["name"] == grasp.labels["grasp"].class_name
    assert ann["garment_id"] == grasp.parent_id


def test_j_selects_an_open_grasp_and_shift_g_rejects_it(grasps):
    _, page, store, image_id = grasps
    ui.press(page, "n")
    other = ui.wait_image(page, other_than=image_id)
    open_ids = {s.id for s in store.image(other).shapes
                if s.task == "grasp" and s.labels["grasp"].status == "proposed"}
    assert open_ids, f"image {other} has no open grasp"
    ui.press(page, "j")
    deadline = time.monotonic() + ui.WAIT_MS / 1000
    while (grasp_id := _grasp_shown(page)) not in open_ids:
        assert time.monotonic() < deadline, f"J selected none of {open_ids}: {ui.panel_text(page)[-600:]}"
        page.wait_for_timeout(50)
    ui.press(page, "Shift+G")
    record = store.wait_for(other, lambda r: r.shape(grasp_id).labels["grasp"].status == "rejected")
    assert record.shape(grasp_id).status == "rejected"
    assert store.audit("gina", other)[-1].action == "reject"


def test_help_lists_the_grasp_hotkeys(grasps):
    _, page, _, _ = grasps
    ui.press(page, "h")
    ui.wait_text(page, "teelab hotkeys")
    text = ui.panel_text(page)
    assert "Accept the selected grasp marker" in text and "Shift+G" in text
    ui.button(page, "Close").click()
