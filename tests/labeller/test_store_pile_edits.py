"""The pile tools as store edits, on SQLite and PostgreSQL: split, merge, brush and eraser,
separate by click, and the layer order that reshapes visible masks with full outlines.
Each writes one audit row, is undone as one, and is refused on a stale version."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from sqlalchemy import select

from common.errors import TeelabError
from common.files import write_json_atomic
from db.models import AuditEntry
from labeller import edits, geometry, pile_edits
from labeller.exporter import export_store
from labeller.importer import import_source
from labeller.locks import StaleEditError
from labeller.records import load_image
from model.data import dataset_folder as dsf
from tests.store_datasets import make_dataset
from tests.store_support import db_url, workspace  # noqa: F401


@pytest.fixture
def filled(workspace, tmp_path):  # noqa: F811
    report = import_source(workspace, make_dataset(tmp_path / "src", n=3))
    return workspace, report.image_ids


def _garments(record):
    return [s for s in record.shapes if s.task == "state" and not s.rejected]


def _mask(shape, record):
    return geometry.rasterize(shape.polygon, record.height, record.width)


def _actions(ws):
    with ws.session() as session:
        return list(session.scalars(select(AuditEntry.action).order_by(AuditEntry.id)))


def _snapshot(record):
    return sorted((s.id, json.dumps(s.polygon), s.parent_id, s.status) for s in record.shapes)


def test_split_makes_two_garments_with_the_labels_and_parts_follow(filled):
    ws, (gaps, *_rest) = filled
    record = load_image(ws, gaps)
    garment = next(g for g in _garments(record)
                   if any(p.parent_id == g.id for p in record.shapes))
    x, y, w, h = geometry.bbox(garment.polygon)
    line = [(x + w / 2, y - 5), (x + w / 2, y + h + 5)]
    result = pile_edits.split_shape(ws, "ann", gaps, record.version, garment.id, line)
    after = load_image(ws, gaps)
    pieces = [after.shape(i) for i in result.shape_ids]
    assert len(pieces) == 2 and pieces[0].id == garment.id
    for piece in pieces:
        assert {t: lb.class_name for t, lb in piece.labels.items()} == \
            {t: lb.class_name for t, lb in garment.labels.items()}
    total = sum(_mask(p, after).sum() for p in pieces)
    assert total >= 0.95 * _mask(garment, record).sum()
    for part in (s for s in after.shapes if s.parent_id in result.shape_ids):
        owner = after.shape(part.parent_id)
        assert geometry.inside_fraction(part.polygon, owner.polygon) >= 0.5
    assert _actions(ws)[-1] == "split"
    with pytest.raises(StaleEditError):
        pile_edits.split_shape(ws, "ann", gaps, record.version, garment.id, line)
    edits.undo(ws, "ann")
    assert _snapshot(load_image(ws, gaps)) == _snapshot(record)
    with pytest.raises(TeelabError, match="does not cut"):
        pile_edits.split_shape(ws, "ann", gaps, load_image(ws, gaps).version, garment.id,
                               [(x - 50, y - 50), (x - 40, y - 50)])


def test_merge_takes_in_the_second_shape_and_its_parts(filled):
    ws, (gaps, *_rest) = filled
    record = load_image(ws, gaps)
    keep, other = _garments(record)[:2]
    pile_edits.merge_shapes(ws, "ann", gaps, record.version, keep.id, other.id)
    after = load_image(ws, gaps)
    assert other.id not in {s.id for s in after.shapes}  # imported, not a proposal: gone
    merged = after.shape(keep.id)
    union = _mask(keep, record) | _mask(other, record)
    assert geometry.mask_iou(_mask(merged, after), union) > 0.97
    assert all(s.parent_id == keep.id for s in after.shapes if s.task == "parts"
               and s.parent_id in (keep.id, other.id))
    with pytest.raises(TeelabError, match="one task"):
        part = next(s for s in after.shapes if s.task == "parts")
        pile_edits.merge_shapes(ws, "ann", gaps, after.version, keep.id, part.id)
    edits.undo(ws, "ann")
    assert _snapshot(load_image(ws, gaps)) == _snapshot(record)


def test_brush_then_eraser_are_one_edit_each(filled):
    ws, (gaps, *_rest) = filled
    record = load_image(ws, gaps)
    garment = _garments(record)[0]
    x, y, w, h = geometry.bbox(garment.polygon)
    outside = [(x + w + 2, y + h / 2), (x + w + 14, y + h / 2)]
    pile_edits.paint_shape(ws, "ann", gaps, record.version, garment.id, outside, 5.0)
    grown = load_image(ws, gaps)
    assert grown.shape(garment.id).area > garment.area + 100
    hole = [(x + w / 2, y + h / 2)]
    pile_edits.paint_shape(ws, "ann", gaps, grown.version, garment.id, hole, 6.0, erase=True)
    holed = load_image(ws, gaps)
    mask = _mask(holed.shape(garment.id), holed)
    assert not mask[int(y + h / 2), int(x + w / 2)]
    assert _actions(ws)[-2:] == ["brush", "erase"]
    edits.undo(ws, "ann")
    assert load_image(ws, gaps).shape(garment.id).polygon == grown.shape(garment.id).polygon
    edits.undo(ws, "ann")
    assert load_image(ws, gaps).shape(garment.id).polygon == garment.polygon


def test_separate_cuts_a_merged_pile_back_into_two(filled, tmp_path):
    ws, (_gaps, pile, _table) = filled
    record = load_image(ws, pile)
    lower, upper = sorted(_garments(record), key=lambda g: g.class_of("layer") != "occluded")
    v = pile_edits.merge_shapes(ws, "ann", pile, record.version, upper.id, lower.id).version
    merged = load_image(ws, pile)
    pixels = cv2.cvtColor(cv2.imread(str(tmp_path / "src" / "images" / record.file_name)),
                          cv2.COLOR_BGR2RGB)
    truth = _mask(upper, record)
    depth = cv2.distanceTransform(truth.astype(np.uint8), cv2.DIST_L2, 5)
    row, col = np.unravel_index(int(np.argmax(depth)), depth.shape)
    result = pile_edits.separate_shape(ws, "ann", pile, v, upper.id, (float(col), float(row)),
                                       pixels)
    after = load_image(ws, pile)
    cut, rest = (after.shape(i) for i in result.shape_ids)
    assert cut.id == upper.id
    assert geometry.mask_iou(_mask(cut, after), truth) >= 0.8
    assert geometry.mask_iou(_mask(rest, after), _mask(lower, record)) >= 0.7
    assert rest.class_of("state") == upper.class_of("state")  # the blob's labels, to review
    edits.undo(ws, "ann")
    assert _snapshot(load_image(ws, pile)) == _snapshot(merged)


def _amodal_dataset(root):
    """One photo, two squares: B lies on A; A's full outline is known."""
    width, height = 160, 120
    a_full = [[20.0, 20.0, 100.0, 20.0, 100.0, 100.0, 20.0, 100.0]]
    b_full = [[70.0, 40.0, 140.0, 40.0, 140.0, 90.0, 70.0, 90.0]]
    photo = np.full((height, width, 3), 200, np.uint8)
    cv2.rectangle(photo, (20, 20), (100, 100), (40, 40, 200), -1)
    cv2.rectangle(photo, (70, 40), (140, 90), (40, 200, 40), -1)
    (root / dsf.IMAGES_DIR).mkdir(parents=True)
    cv2.imwrite(str(root / dsf.IMAGES_DIR / "pile.png"), photo)
    a_visible = [[20.0, 20.0, 100.0, 20.0, 100.0, 40.0, 70.0, 40.0, 70.0, 90.0, 100.0, 90.0,
                  100.0, 100.0, 20.0, 100.0]]
    images = [{"id": 1, "file_name": "pile.png", "width": width, "height": height}]
    def ann(ann_id, rings, full, category):
        x, y, w, h = geometry.bbox(rings)
        return {"id": ann_id, "image_id": 1, "category_id": category, "segmentation": rings,
                "area": geometry.area(rings, width, height), "bbox": [x, y, w, h],
                "iscrowd": 0, "amodal_segmentation": full}
    state = [ann(1, a_visible, a_full, 1), ann(2, b_full, b_full, 1)]
    layer = [{**ann(1, a_visible, a_full, 2)}, {**ann(2, b_full, b_full, 1)}]
    for item in layer:
        item.pop("amodal_segmentation")
    for task, anns, classes in (("state", state, ["flat", "strip", "fold-2", "fold-4",
                                                  "fold-s", "stack", "table"]),
                                ("layer", layer, ["top", "occluded"])):
        write_json_atomic(dsf.task_file(root, task), dsf.coco_document(images, anns, classes))
    return root, a_full, b_full


def test_bring_to_top_gives_back_the_full_outline_and_sends_the_other_under(workspace, tmp_path):  # noqa: F811
    root, a_full, b_full = _amodal_dataset(tmp_path / "amodal")
    (image_id,) = import_source(workspace, root).image_ids
    record = load_image(workspace, image_id)
    a, b = record.shape(min(s.id for s in record.shapes)), record.shape(max(s.id for s in
                                                                           record.shapes))
    assert a.amodal_polygon == a_full and a.class_of("layer") == "occluded"
    edits.set_layer_order(workspace, "ann", image_id, record.version, [a.id, b.id])
    after = load_image(workspace, image_id)
    new_a, new_b = after.shape(a.id), after.shape(b.id)
    w, h = record.width, record.height
    assert geometry.mask_iou(geometry.rasterize(new_a.polygon, h, w),
                             geometry.rasterize(a_full, h, w)) > 0.97
    b_visible = geometry.rasterize(b_full, h, w) & ~geometry.rasterize(a_full, h, w)
    assert geometry.mask_iou(geometry.rasterize(new_b.polygon, h, w), b_visible) > 0.95
    assert new_a.class_of("layer") == "top" and new_b.class_of("layer") == "occluded"
    assert new_b.amodal_polygon == b_full  # what it showed before is its full outline
    # The full outline goes out with the export.
    out = tmp_path / "out"
    export_store(workspace, out, "coco")
    exported = {a["id"]: a for a in json.loads((out / "state.json").read_text())["annotations"]}
    assert exported[b.id]["amodal_segmentation"] == b_full
    edits.undo(workspace, "ann")
    back = load_image(workspace, image_id)
    assert back.shape(a.id).polygon == a.polygon and back.shape(b.id).polygon == b.polygon
    assert back.shape(b.id).amodal_polygon == b_full and back.shape(a.id).layer_order is None
