"""Grasp points in the loop: pre-annotation stores them as a keypoints task under their
garments, a person moves, accepts or rejects them, undo brings the model's points back,
and ``teelab export`` writes them as COCO keypoints that pycocotools loads.

Predictions are the drawn dataset's own labels with a score (``import_predictions``, the
same storing path as ``preannotate``), on SQLite and PostgreSQL.
"""

import shutil

import numpy as np
import pytest
from pycocotools.coco import COCO

from common.errors import TeelabError
from labeller import edits, geometry
from labeller.exporter import export_store
from labeller.importer import import_source
from labeller.preannotate import import_predictions
from labeller.records import load_image
from model.data import dataset_folder as dsf
from tests.labeller.test_store_preannotate import predictions_folder
from tests.store_datasets import make_dataset
from tests.store_support import db_url, workspace  # noqa: F401

N = 3


@pytest.fixture
def proposed(workspace, tmp_path):  # noqa: F811
    src = make_dataset(tmp_path / "src", n=N)
    shutil.copytree(src / "images", tmp_path / "plain")
    ids = import_source(workspace, tmp_path / "plain").image_ids
    report = import_predictions(workspace, predictions_folder(src, tmp_path / "pred", 0.8), "v1")
    assert report.stored == N
    return workspace, ids, report


def _grasps(record):
    return [s for s in record.shapes if s.task == "grasp"]


def _points(shape) -> np.ndarray:
    return np.asarray(shape.keypoints, float).reshape(-1, 3)


def test_grasp_proposals_lie_on_their_garment_with_the_rule_that_made_them(proposed):
    ws, ids, report = proposed
    assert report.proposals["grasp"] > 0
    actions = set()
    for image_id in ids:
        record = load_image(ws, image_id)
        garments = {s.id: s for s in record.shapes if s.task == "state"}
        for grasp in _grasps(record):
            label = grasp.labels["grasp"]
            actions.add(label.class_name)
            assert (grasp.source, grasp.status, label.status) == ("model", "proposed", "proposed")
            assert label.extra["rule"].startswith(f"{label.class_name}: ")
            assert grasp.polygon == [] and 0 < label.score <= 0.8 * 0.8
            garment = garments[grasp.parent_id]
            assert garment.labels["layer"].class_name == "top"  # no action takes an occluded one
            mask = geometry.rasterize(garment.polygon, record.height, record.width)
            points = _points(grasp)
            assert (points[:, 2] == 2).all()
            assert all(mask[int(y), int(x)] for x, y, _ in points), (points, label.extra["rule"])
        # The queue's summary counts cloth, not the points derived from it.
        with ws.session() as session:
            from db.models import Image
            assert session.get(Image, image_id).n_shapes == sum(
                1 for s in record.shapes if s.task != "grasp" and not s.rejected)
    assert {"pick-top", "spread", "fold-across"} <= actions


def test_moved_and_accepted_grasp_is_what_export_writes(proposed, tmp_path):
    ws, ids, _ = proposed
    record = load_image(ws, ids[0])
    grasp = next(s for s in _grasps(record) if s.labels["grasp"].class_name == "pick-top")
    old = _points(grasp)
    moved = [[old[0, 0] + 7.5, old[0, 1] - 4.0]]
    result = edits.move_keypoints(ws, "ann", ids[0], record.version, grasp.id, moved)
    result = edits.accept(ws, "ann", ids[0], result.version, grasp.id)
    after = load_image(ws, ids[0]).shape(grasp.id)
    assert np.allclose(_points(after)[:, :2], moved) and after.status == "edited"
    assert np.allclose(np.asarray(after.model_keypoints).reshape(-1, 3), old)
    assert after.labels["grasp"].status == "accepted"
    rejected = next(s for s in _grasps(record) if s.id != grasp.id)
    result = edits.reject(ws, "ann", ids[0], result.version, rejected.id)

    report = export_store(ws, tmp_path / "out")
    assert report.annotations["grasp"] > 0
    coco = COCO(str(dsf.task_file(tmp_path / "out", "grasp")))
    assert [c["name"] for c in coco.loadCats(coco.getCatIds())] == ["pick-top", "spread", "fold-across"]
    assert len(coco.loadCats(2)[0]["keypoints"]) == 2  # spread takes two points
    written = {a["id"]: a for a in coco.loadAnns(coco.getAnnIds())}
    assert np.allclose(np.asarray(written[grasp.id]["keypoints"]).reshape(-1, 3)[:, :2], moved)
    assert written[grasp.id]["garment_id"] == grasp.parent_id
    assert rejected.id not in written
    state = COCO(str(dsf.task_file(tmp_path / "out", "state")))
    garment = state.loadAnns(grasp.parent_id)[0]
    assert written[grasp.id]["bbox"] == garment["bbox"] and written[grasp.id]["state"] == "flat"

    # Reviewed only: a grasp is written where a person accepted it and its garment.
    only = export_store(ws, tmp_path / "reviewed", reviewed_only=True)
    assert not dsf.task_file(tmp_path / "reviewed", "grasp").exists()
    assert only.left_out["grasp: its garment is not exported"] == 1
    edits.accept(ws, "ann", ids[0], result.version, grasp.parent_id)
    only = export_store(ws, tmp_path / "reviewed", reviewed_only=True, force=True)
    reviewed = COCO(str(dsf.task_file(tmp_path / "reviewed", "grasp")))
    assert reviewed.getAnnIds() == [grasp.id] and only.left_out["grasp: proposed"] > 0


def test_undo_brings_the_models_points_back(proposed):
    ws, ids, _ = proposed
    record = load_image(ws, ids[1])
    grasp = _grasps(record)[0]
    count = len(grasp.keypoints) // 3
    edits.move_keypoints(ws, "ann", ids[1], record.version, grasp.id, [[5.0, 6.0]] * count)
    edits.undo(ws, "ann")
    back = load_image(ws, ids[1]).shape(grasp.id)
    assert back.keypoints == grasp.keypoints and back.model_keypoints is None
    assert back.status == "proposed"


def test_bad_moves_are_refused_and_change_nothing(proposed):
    ws, ids, _ = proposed
    record = load_image(ws, ids[0])
    grasp = _grasps(record)[0]
    garment = next(s for s in record.shapes if s.task == "state")
    count = len(grasp.keypoints) // 3
    bad = [([[record.width + 5.0, 10.0]] * count, "outside"), ([[1.0, 1.0]] * (count + 1), "points, not"),
           ([["x", 1.0]] * count, "numbers")]
    for points, message in bad:
        with pytest.raises(TeelabError, match=message):
            edits.move_keypoints(ws, "ann", ids[0], record.version, grasp.id, points)
    with pytest.raises(TeelabError, match="no points to move"):
        edits.move_keypoints(ws, "ann", ids[0], record.version, garment.id, [[1.0, 1.0]])
    assert load_image(ws, ids[0]).version == record.version


def test_a_new_model_keeps_a_reviewed_grasp_and_does_not_propose_it_again(proposed, tmp_path):
    ws, ids, _ = proposed
    record = load_image(ws, ids[0])
    grasp = next(s for s in _grasps(record) if s.labels["grasp"].class_name == "pick-top")
    edits.accept(ws, "ann", ids[0], record.version, grasp.id)
    src = tmp_path / "src"
    report = import_predictions(ws, predictions_folder(src, tmp_path / "pred2", 0.9), "v2")
    assert report.dropped["grasp: a person reviewed that grasp"] >= 1
    after = load_image(ws, ids[0])
    picks = [s for s in _grasps(after) if s.labels["grasp"].class_name == "pick-top"
             and s.parent_id == grasp.parent_id]
    assert [s.id for s in picks] == [grasp.id]
    assert {s.model_version for s in _grasps(after) if s.id != grasp.id} == {"v2"}
