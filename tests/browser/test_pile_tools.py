"""The pile tools in a real browser, on ``teelab synth`` piles: split, merge, brush then
erase, separate by click, bring to top. Each checks the store, then the undo (Z).

One server and one page for the module; each test opens its own image by id and leaves
the store as it found it (its undo)."""

from __future__ import annotations

import json
from dataclasses import dataclass

import cv2
import numpy as np
import pytest

from labeller import geometry, pile_edits
from tests.browser import ui
from tests.browser.conftest import Server, run_teelab
from tests.browser.store_reads import StoreReader, clear_points, garments, mask_of

pytestmark = pytest.mark.slow
USER = "pia"
WAIT_S = 60.0  # a loaded CI machine can take seconds per action


@dataclass
class Piles:
    page: object
    store: StoreReader
    truth: dict[int, np.ndarray]  # shape id -> its true (imported) visible mask
    two_shirts: int               # a same-colour image of two touching shirts, one blob now
    blob: int                     # that blob's shape id (the first shirt's, before)
    second: int                   # the second shirt's id, before the blob took it in
    pile: int                     # a pile image with an occluded garment
    screens: dict


def _scene(dataset, kind: str, garment_count: int) -> str:
    doc = json.loads((dataset / "state.json").read_text())
    for image in doc["images"]:
        anns = [a for a in doc["annotations"] if a["image_id"] == image["id"]]
        if image["synth"]["scene"] == kind and len(anns) == garment_count:
            return image["file_name"]
    raise AssertionError(f"no {kind} image with {garment_count} garments in {dataset}")


@pytest.fixture(scope="module")
def piles(browser, tmp_path_factory):
    root = tmp_path_factory.mktemp("piles")
    made = run_teelab("synth", root / "data", "--n", "6", "--seed", "11", "--scenes",
                      "same-color,pile")
    assert made.returncode == 0, made.stderr
    landed = run_teelab("import", root / "data", "--workspace", root / "workspace")
    assert landed.returncode == 0, landed.stderr
    store = StoreReader(root / "workspace")
    by_name = {store.image(i).file_name: i for i in store.image_ids()}
    two_shirts = by_name[_scene(root / "data", "same-color", 2)]
    pile = by_name[_scene(root / "data", "pile", 3)]
    truth = {}
    for image_id in (two_shirts, pile):
        record = store.image(image_id)
        truth.update({g.id: mask_of(g, record.width, record.height) for g in garments(record)})
    # The model's commonest error on piles: one mask over both shirts.
    record = store.image(two_shirts)
    first, second = garments(record)
    pile_edits.merge_shapes(store.ws, "model-stand-in", two_shirts, record.version, first.id,
                            second.id)
    server = Server(root / "workspace")
    server.wait_ready()
    context = browser.new_context(viewport={"width": 1280, "height": 800})
    page = context.new_page()
    ui.sign_in(page, server.url, USER)
    ui.close_notifications(page)
    yield Piles(page, store, truth, two_shirts, first.id, second.id, pile, {})
    context.close()
    server.stop()
    store.close()


def _show(piles: Piles, image_id: int) -> tuple[ui.ImageOnScreen, object]:
    page = piles.page
    ui.close_notifications(page)
    ui.open_image(page, image_id)
    record = piles.store.image(image_id)
    if image_id not in piles.screens:
        piles.screens[image_id], _, _ = ui.measure_image(page, record.width, record.height)
    return piles.screens[image_id], record


def _select(piles: Piles, screen, shape_id: int, point) -> None:
    piles.page.mouse.click(*screen.to_screen(*point))
    ui.wait_text(piles.page, rf"Shape #{shape_id}\b")


def _undo(piles: Piles, image_id: int, before) -> None:
    """Z, then the store holds the image's shapes as they were."""
    def restored(record):
        return sorted((s.id, json.dumps(s.polygon)) for s in record.shapes if not s.rejected) \
            == sorted((s.id, json.dumps(s.polygon)) for s in before.shapes if not s.rejected)
    ui.press(piles.page, "z")
    piles.store.wait_for(image_id, restored, timeout_s=WAIT_S)
    assert piles.store.audit(USER, image_id)[-1].action == "undo"


def test_split_a_blob_into_two(piles):
    screen, record = _show(piles, piles.two_shirts)
    blob = record.shape(piles.blob)
    x, y, w, h = geometry.bbox(blob.polygon)
    point = clear_points(record)[blob.id]
    _select(piles, screen, blob.id, point[:2])
    ui.press(piles.page, "k")
    ui.wait_text(piles.page, "Split tool")
    for fraction in (0.3, 0.7):  # a line across the middle; its ends are extended
        piles.page.mouse.click(*screen.to_screen(x + w / 2, y + h * fraction))
        piles.page.wait_for_timeout(300)
    ui.press(piles.page, "Enter")
    after = piles.store.wait_for(piles.two_shirts, lambda r: len(garments(r)) == 2,
                                 timeout_s=WAIT_S)
    pieces = garments(after)
    assert {p.class_of("state") for p in pieces} == {blob.class_of("state")}
    total = sum(mask_of(p, after.width, after.height).sum() for p in pieces)
    assert total >= 0.95 * mask_of(blob, record.width, record.height).sum()
    assert piles.store.audit(USER, piles.two_shirts)[-1].action == "split"
    _undo(piles, piles.two_shirts, record)


def test_merge_two_masks(piles):
    screen, record = _show(piles, piles.pile)
    points = clear_points(record)
    first, second = sorted(garments(record), key=lambda g: -points[g.id][2])[:2]
    _select(piles, screen, first.id, points[first.id][:2])
    piles.page.keyboard.down("Shift")
    piles.page.mouse.click(*screen.to_screen(*points[second.id][:2]))
    piles.page.keyboard.up("Shift")
    ui.wait_text(piles.page, "Second selection")
    ui.press(piles.page, "u")
    after = piles.store.wait_for(piles.pile, lambda r: second.id not in {s.id for s in r.shapes},
                                 timeout_s=WAIT_S)
    union = mask_of(first, record.width, record.height) | mask_of(second, record.width,
                                                                  record.height)
    merged = mask_of(after.shape(first.id), after.width, after.height)
    assert geometry.mask_iou(merged, union) >= 0.95
    assert piles.store.audit(USER, piles.pile)[-1].action == "merge"
    _undo(piles, piles.pile, record)


def _way_out(record, garment) -> tuple[tuple[float, float], tuple[float, float]]:
    """A stroke from deep inside ``garment`` out onto free table, as pixel end points."""
    taken = np.zeros((record.height, record.width), bool)
    for shape in record.shapes:
        taken |= mask_of(shape, record.width, record.height)
    mine = mask_of(garment, record.width, record.height)
    x, y, _ = clear_points(record)[garment.id]
    for angle in np.linspace(0, 2 * np.pi, 24, endpoint=False):
        step = np.array([np.cos(angle), np.sin(angle)])
        for distance in range(1, max(record.width, record.height)):
            px, py = np.array([x, y]) + step * distance
            if not (0 <= px < record.width and 0 <= py < record.height) or not mine[int(py), int(px)]:
                break
        end = np.array([px, py]) + step * 25
        if 0 <= end[0] < record.width and 0 <= end[1] < record.height and \
                not taken[int(end[1]), int(end[0])] and not taken[int(py + step[1] * 8),
                                                                   int(px + step[0] * 8)]:
            return (x, y), (float(end[0]), float(end[1]))
    raise AssertionError("no free table beside the garment for a brush stroke")


def test_brush_then_erase(piles):
    screen, record = _show(piles, piles.pile)
    garment = max(garments(record), key=lambda g: clear_points(record)[g.id][2])
    start, end = _way_out(record, garment)
    _select(piles, screen, garment.id, start)
    ui.press(piles.page, "v")
    ui.wait_text(piles.page, "Brush tool")
    (sx, sy), (ex, ey) = screen.to_screen(*start), screen.to_screen(*end)
    ui.drag(piles.page, sx, sy, ex - sx, ey - sy)
    brushed = piles.store.wait_for(piles.pile, lambda r: r.shape(garment.id).area
                                   > garment.area + 50, timeout_s=WAIT_S)
    assert piles.store.audit(USER, piles.pile)[-1].action == "brush"
    ui.press(piles.page, "Shift+V")
    ui.wait_text(piles.page, "Eraser tool")
    x, y = start
    (sx, sy), (ex, ey) = screen.to_screen(x - 12, y), screen.to_screen(x + 12, y)
    ui.drag(piles.page, sx, sy, ex - sx, ey - sy)
    erased = piles.store.wait_for(piles.pile, lambda r: r.shape(garment.id).area
                                  < brushed.shape(garment.id).area - 50, timeout_s=WAIT_S)
    mask = mask_of(erased.shape(garment.id), erased.width, erased.height)
    assert not mask[int(y), int(x)]
    assert piles.store.audit(USER, piles.pile)[-1].action == "erase"
    _undo(piles, piles.pile, brushed)  # one stroke is one edit
    ui.press(piles.page, "Escape")


def test_separate_a_garment_out_of_two_touching_same_coloured_shirts(piles):
    screen, record = _show(piles, piles.two_shirts)
    blob = record.shape(piles.blob)
    truth = piles.truth[piles.blob]  # the first shirt: the blob kept its id
    depth = cv2.distanceTransform(truth.astype(np.uint8), cv2.DIST_L2, 5)
    row, col = np.unravel_index(int(np.argmax(depth)), depth.shape)
    _select(piles, screen, blob.id, clear_points(record)[blob.id][:2])
    ui.press(piles.page, "i")
    ui.wait_text(piles.page, "Separate tool")
    piles.page.mouse.click(*screen.to_screen(float(col), float(row)))
    after = piles.store.wait_for(piles.two_shirts, lambda r: len(garments(r)) == 2,
                                 timeout_s=WAIT_S)
    cut = mask_of(after.shape(blob.id), after.width, after.height)
    iou = geometry.mask_iou(cut, truth)
    print(f"\n[separate] cut-out IoU against the true garment: {iou:.3f}")
    assert iou >= 0.8
    rest = next(g for g in garments(after) if g.id != blob.id)
    assert geometry.mask_iou(mask_of(rest, after.width, after.height),
                             piles.truth[piles.second]) >= 0.8
    assert piles.store.audit(USER, piles.two_shirts)[-1].action == "separate"
    _undo(piles, piles.two_shirts, record)


def test_bring_to_top_reshapes_the_garment_below_and_labels_it(piles):
    screen, record = _show(piles, piles.pile)
    lower = next(g for g in garments(record) if g.class_of("layer") == "occluded"
                 and g.amodal_polygon)
    full = geometry.rasterize(lower.amodal_polygon, record.height, record.width)
    covering = [g for g in garments(record) if g.id != lower.id
                and (mask_of(g, record.width, record.height) & full).sum() > 50]
    assert covering, "the occluded garment should lie under another"
    _select(piles, screen, lower.id, clear_points(record)[lower.id][:2])
    ui.press(piles.page, "PageUp")
    after = piles.store.wait_for(piles.pile, lambda r: r.shape(lower.id).layer_order == 0,
                                 timeout_s=WAIT_S)
    raised = after.shape(lower.id)
    assert raised.class_of("layer") == "top"
    assert geometry.mask_iou(mask_of(raised, after.width, after.height), full) >= 0.95
    for upper in covering:  # now below: it lost what the raised garment covers
        stored = after.shape(upper.id)
        expected = mask_of(upper, record.width, record.height) & ~full
        assert geometry.mask_iou(mask_of(stored, after.width, after.height), expected) >= 0.9
        assert stored.class_of("layer") == "occluded"
    assert piles.store.audit(USER, piles.pile)[-1].action == "set_layer_order"
    _undo(piles, piles.pile, record)
    assert piles.store.image(piles.pile).shape(lower.id).class_of("layer") == "occluded"
