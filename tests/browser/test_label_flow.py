"""One annotator labelling in a real browser, on a workspace made with ``teelab synth``.

The tests run in order on one server and one page: see the overlay, select a garment,
relabel and accept it, draw a polygon, drag one of its vertices, undo that, set the pile
order, add and delete a vertex, cycle the view. Each checks the store.
"""

from __future__ import annotations

import statistics
from dataclasses import dataclass, field

import numpy as np
import pytest

from tests.browser import ui
from tests.browser.store_reads import (
    StoreReader,
    clear_points,
    garments,
    inner_point,
    largest_ring,
    mask_of,
)

pytestmark = pytest.mark.slow
STATE_CLASSES = ["flat", "strip", "fold-2", "fold-4", "fold-s", "stack", "table"]


@dataclass
class Flow:
    page: object
    store: StoreReader
    image_id: int
    width: int = 0
    height: int = 0
    screen: ui.ImageOnScreen | None = None
    garment_id: int | None = None
    garment_point: tuple[float, float] = (0.0, 0.0)  # a pixel deep inside that garment
    added_id: int | None = None
    drawn_ring: np.ndarray | None = None
    timings: dict = field(default_factory=dict)


@pytest.fixture(scope="module")
def flow(browser, module_server, synth_workspace):
    context = browser.new_context(viewport={"width": 1280, "height": 800})
    page = context.new_page()
    image_id = ui.sign_in(page, module_server.url, "alice")
    ui.close_notifications(page)
    store = StoreReader(synth_workspace)
    record = store.image(image_id)
    state = Flow(page, store, image_id, record.width, record.height)
    yield state
    for name, values in state.timings.items():
        print(f"\n[ui timing] {name}: median {statistics.median(values) * 1000:.0f} ms "
              f"over {len(values)} (min {min(values) * 1000:.0f}, max {max(values) * 1000:.0f})")
    store.close()
    context.close()


def test_overlay_is_drawn_over_the_image(flow):
    page = flow.page
    flow.screen, with_overlay, bare = ui.measure_image(page, flow.width, flow.height)
    # Inside garments the overlay tints the photo; the table around them stays the same.
    record = flow.store.image(flow.image_id)
    covered = np.zeros((flow.height, flow.width), bool)
    for garment in garments(record):
        covered |= mask_of(garment, flow.width, flow.height)
    box = page.locator("canvas").first.bounding_box()
    ys, xs = np.nonzero(covered[::4, ::4])
    sx, sy = flow.screen.to_screen(xs * 4.0, ys * 4.0)
    sx, sy = np.round(sx - box["x"]).astype(int), np.round(sy - box["y"]).astype(int)
    inside = (sx >= 0) & (sy >= 0) & (sx < bare.shape[1]) & (sy < bare.shape[0])
    diff = np.abs(with_overlay.astype(int) - bare.astype(int)).sum(axis=2)
    assert diff[sy[inside], sx[inside]].mean() > 20, "the overlay does not show on the garments"
    assert diff.mean() > 2


def test_click_selects_the_garment_and_shows_its_labels(flow):
    page, record = flow.page, flow.store.image(flow.image_id)
    points = clear_points(record)  # deep inside each garment, away from every other one
    clicks = [g for g in garments(record) if points[g.id][2] >= 4]
    candidates = [g for g in clicks if g.class_of("state") != "strip"]
    assert candidates, "the synthetic image has no garment to relabel"
    target = max(candidates, key=lambda g: points[g.id][2])
    order = [g for g in clicks if g.id != target.id][:4] * 2 + [target]
    flow.timings.setdefault("click -> selection", []).extend(ui.time_clicks(page, [
        (g.id, flow.screen.to_screen(*points[g.id][:2])) for g in order]))
    text = ui.panel_text(page)
    for task, label in target.labels.items():
        assert label.class_name in text, f"{task} label {label.class_name} not shown"
    assert target.labels["state"].source in text
    flow.garment_id = target.id
    flow.garment_point = points[target.id][:2]


def test_number_then_y_relabels_and_accepts(flow):
    page = flow.page
    before = len(flow.store.audit("alice", flow.image_id))
    ui.press(page, "2")
    ui.wait_text(page, r"\bstrip\b")
    ui.press(page, "y")

    def accepted_after_relabel(_record):
        return len(flow.store.audit("alice", flow.image_id)) >= before + 2

    record = flow.store.wait_for(flow.image_id, accepted_after_relabel)
    label = record.shape(flow.garment_id).labels["state"]
    # The store calls a class a person changed "edited"; both count as a person's verdict.
    assert label.class_name == STATE_CLASSES[1] and label.status in ("accepted", "edited")
    assert label.source == "person"
    rows = flow.store.audit("alice", flow.image_id)[before:]
    assert [r.action for r in rows] == ["relabel", "accept"]


def test_drawing_four_points_and_enter_stores_a_polygon(flow):
    page = flow.page
    record = flow.store.image(flow.image_id)
    taken = np.zeros((record.height, record.width), bool)
    for shape in record.shapes:
        taken |= mask_of(shape, record.width, record.height)
    x, y, room = inner_point(~taken)
    half = min(room * 0.6, 40.0)
    assert half >= 8, "no free table area to draw on"
    corners = [(x - half, y - half), (x + half, y - half), (x + half, y + half), (x - half, y + half)]
    known = {s.id for s in record.shapes}
    ui.close_notifications(page)
    ui.press(page, "c")
    ui.wait_text(page, "New shape")
    for count, corner in enumerate(corners, start=1):
        # At a person's pace: viser keeps only the latest of clicks that reach the page
        # within 20 ms, which a busy software-rendered page can bunch together.
        page.mouse.click(*flow.screen.to_screen(*corner))
        ui.wait_text(page, rf"\b{count} point\(s\)")
    ui.press(page, "Enter")
    record = flow.store.wait_for(flow.image_id, lambda r: {s.id for s in r.shapes} - known != set())
    (added,) = [s for s in record.shapes if s.id not in known]
    stored = largest_ring(added)
    assert len(stored) == 4 and added.source == "person"
    for corner in corners:
        assert np.hypot(*(stored - corner).T).min() <= 2.0, (stored, corners)
    assert added.labels["state"].class_name in STATE_CLASSES
    flow.added_id = added.id


def test_dragging_a_vertex_moves_the_stored_polygon(flow):
    """Drags a corner of the square just drawn (selected now): its corners lie far apart,
    where a synthetic garment's vertices can be closer than a quad is wide."""
    page = flow.page
    ring = largest_ring(flow.store.image(flow.image_id).shape(flow.added_id))
    # The panel names the new shape once its quads reached the page (one message stream).
    ui.wait_text(page, rf"Shape #{flow.added_id}\b")
    page.wait_for_timeout(500)
    ui.close_notifications(page)
    on_screen = np.stack(flow.screen.to_screen(ring[:, 0], ring[:, 1]), axis=1)
    index = int(np.argmax(np.hypot(*on_screen.T)))  # away from the notices at the top left
    sx, sy = on_screen[index]
    dx, dy = 24.0, 18.0
    ui.drag(page, sx, sy, dx, dy)

    def moved(record):
        return not np.allclose(largest_ring(record.shape(flow.added_id)), ring)

    after = largest_ring(flow.store.wait_for(flow.image_id, moved).shape(flow.added_id))
    assert after.shape == ring.shape
    expected = ring[index] + (dx / flow.screen.scale_x, dy / flow.screen.scale_y)
    assert np.abs(after[index] - expected).max() <= 2.0, (after[index], expected)
    others = np.delete(np.arange(len(ring)), index)
    assert np.abs(after[others] - ring[others]).max() <= 0.01
    flow.drawn_ring = ring


def test_z_undoes_the_last_edit(flow):
    ui.press(flow.page, "z")  # the drag
    record = flow.store.wait_for(flow.image_id, lambda r: np.allclose(
        largest_ring(r.shape(flow.added_id)), flow.drawn_ring))
    assert flow.store.audit("alice", flow.image_id)[-1].action == "undo"
    assert record.shape(flow.garment_id).labels["state"].class_name == STATE_CLASSES[1]


def test_page_up_brings_the_garment_to_the_top_of_the_pile(flow):
    before = len(flow.store.audit("alice", flow.image_id))
    flow.page.mouse.click(*flow.screen.to_screen(*flow.garment_point))  # undo left none
    ui.wait_text(flow.page, rf"Shape #{flow.garment_id}\b")
    ui.press(flow.page, "PageUp")
    record = flow.store.wait_for(
        flow.image_id, lambda r: r.shape(flow.garment_id).layer_order == 0)
    assert record.shape(flow.garment_id).labels["layer"].class_name == "top"
    assert flow.store.audit("alice", flow.image_id)[before:][-1].action == "set_layer_order"


def test_shift_click_adds_a_vertex_and_delete_removes_it(flow):
    page = flow.page
    ring = largest_ring(flow.store.image(flow.image_id).shape(flow.garment_id))
    # The middle of the longest edge, so the click is nearer the edge than any vertex.
    lengths = np.hypot(*(np.roll(ring, -1, axis=0) - ring).T)
    edge = int(np.argmax(lengths))
    middle = (ring[edge] + ring[(edge + 1) % len(ring)]) / 2
    page.keyboard.down("Shift")
    page.mouse.click(*flow.screen.to_screen(*middle))
    page.keyboard.up("Shift")
    grown = largest_ring(flow.store.wait_for(
        flow.image_id, lambda r: len(largest_ring(r.shape(flow.garment_id))) == len(ring) + 1
    ).shape(flow.garment_id))
    assert np.hypot(*(grown[edge + 1] - middle)) <= 2.0
    ui.press(page, "Delete")  # the new vertex is the selected one
    back = largest_ring(flow.store.wait_for(
        flow.image_id, lambda r: len(largest_ring(r.shape(flow.garment_id))) == len(ring)
    ).shape(flow.garment_id))
    assert np.abs(back - ring).max() <= 0.01


def test_box_to_mask_outlines_the_garment_in_a_box(flow):
    """C, two box corners, B: GrabCut's outline becomes the draft; Enter stores it."""
    page = flow.page
    record = flow.store.image(flow.image_id)
    garment = mask_of(record.shape(flow.garment_id), record.width, record.height)
    ys, xs = np.nonzero(garment)
    margin = 0.1 * max(xs.max() - xs.min(), ys.max() - ys.min())
    box = (max(0.0, xs.min() - margin), max(0.0, ys.min() - margin),
           min(record.width - 1.0, xs.max() + margin), min(record.height - 1.0, ys.max() + margin))
    known = {s.id for s in record.shapes}
    ui.close_notifications(page)
    ui.press(page, "c")
    ui.wait_text(page, "New shape")
    for count, corner in enumerate([(box[0], box[1]), (box[2], box[3])], start=1):
        page.mouse.click(*flow.screen.to_screen(*corner))
        ui.wait_text(page, rf"\b{count} point\(s\)")
    ui.press(page, "b")
    ui.wait_text(page, r"\b([6-9]|\d{2,}) point\(s\)")
    ui.press(page, "Enter")
    record = flow.store.wait_for(flow.image_id, lambda r: {s.id for s in r.shapes} - known != set())
    (added,) = [s for s in record.shapes if s.id not in known]
    outline = largest_ring(added)
    assert len(outline) >= 6 and added.source == "person"
    assert outline[:, 0].min() >= box[0] - 2 and outline[:, 0].max() <= box[2] + 2
    assert outline[:, 1].min() >= box[1] - 2 and outline[:, 1].max() <= box[3] + 2
    covered = mask_of(added, record.width, record.height) & garment
    assert covered.sum() >= 0.5 * garment.sum()


def test_t_cycles_the_task_in_view(flow):
    for task in ("layer", "parts", "all", "state"):
        ui.press(flow.page, "t")
        ui.wait_text(flow.page, rf"view: {task}\b")


def test_h_shows_the_hotkeys(flow):
    ui.press(flow.page, "h")
    ui.wait_text(flow.page, "teelab hotkeys")
    text = ui.panel_text(flow.page)
    assert "Undo my last edit" in text and "Shift+Z" in text
    ui.button(flow.page, "Close").click()
    flow.page.get_by_text("teelab hotkeys").wait_for(state="hidden")
