"""Pre-annotation stores predictions as proposals: the same version twice changes nothing,
a new version replaces only the proposals nobody touched.

The predictions come from a predictions folder (DESIGN section 3) through
``import_predictions``, which shares its storing path with ``preannotate``.
"""

import json
import shutil
from dataclasses import dataclass

import numpy as np
import pytest
from sqlalchemy import func, select

from common.files import write_json_atomic
from db.models import AuditEntry
from labeller import edits, geometry
from labeller.importer import import_source
from labeller.preannotate import import_predictions, preannotate
from labeller.records import load_image
from labeller.versions import register_model_version
from model.data import dataset_folder as dsf
from tests.store_datasets import make_dataset
from tests.store_support import db_url, workspace  # noqa: F401

N = 4


def predictions_folder(src, out, score: float, shift: float = 0.0):
    """The dataset's labels as a model would give them: every annotation with a score,
    polygons moved by ``shift`` pixels, no images inside."""
    out.mkdir()
    for task in ("state", "layer", "parts"):
        doc = json.loads(dsf.task_file(src, task).read_text())
        for ann in doc["annotations"]:
            ann["score"] = score
            ann["segmentation"] = [[v + shift if i % 2 == 0 else v for i, v in enumerate(r)]
                                   for r in ann["segmentation"]]
        for image in doc["images"]:
            image.pop("labelled", None)
        write_json_atomic(dsf.task_file(out, task), doc)
    return out


@pytest.fixture
def unlabelled(workspace, tmp_path):  # noqa: F811
    src = make_dataset(tmp_path / "src", n=N)
    shutil.copytree(src / "images", tmp_path / "plain")
    ids = import_source(workspace, tmp_path / "plain").image_ids
    return workspace, src, ids


def _counts(ws):
    with ws.session() as session:
        return session.scalar(select(func.count()).select_from(AuditEntry))


def test_predictions_become_proposals_with_layers_and_parts_linked(unlabelled, tmp_path):
    ws, src, ids = unlabelled
    report = import_predictions(ws, predictions_folder(src, tmp_path / "p1", 0.8), "v1")
    assert report.stored == N and not report.refused and not report.dropped
    truth = {t: json.loads(dsf.task_file(src, t).read_text()) for t in ("state", "layer", "parts")}
    assert dict(report.proposals) == {**{t: len(d["annotations"]) for t, d in truth.items()},
                                      "grasp": report.proposals["grasp"]}
    assert report.proposals["grasp"] > 0  # tests/labeller/test_store_grasp.py checks them
    for image_id in ids:
        rec = load_image(ws, image_id)
        assert rec.model_version == "v1" and rec.status == "unreviewed"
        garments = {s.id: s for s in rec.shapes if s.task == "state"}
        for shape in rec.shapes:
            assert (shape.source, shape.status, shape.model_version) == ("model", "proposed", "v1")
            # A grasp's score is the product of the scores it was built from: the garment's,
            # its layer's and any part's, each 0.8 here.
            scores = [0.8 ** k for k in (2, 3, 4)] if shape.task == "grasp" else [0.8]
            assert all(lb.status == "proposed" and any(lb.score == pytest.approx(s) for s in scores)
                       for lb in shape.labels.values()), shape
            if shape.task == "parts":
                garment = garments[shape.parent_id]
                assert geometry.inside_fraction(shape.polygon, garment.polygon) > 0.9
        for garment in garments.values():
            assert ("layer" in garment.labels) == (garment.labels["state"].class_name != "table")


def test_the_same_version_again_changes_nothing(unlabelled, tmp_path):
    ws, src, ids = unlabelled
    folder = predictions_folder(src, tmp_path / "p1", 0.8)
    import_predictions(ws, folder, "v1")
    before = [load_image(ws, i) for i in ids]
    audit_rows = _counts(ws)
    again = import_predictions(ws, folder, "v1")
    assert again.unchanged == N and again.stored == 0
    assert [load_image(ws, i) for i in ids] == before
    assert _counts(ws) == audit_rows


def test_a_new_version_replaces_only_untouched_proposals(unlabelled, tmp_path):
    ws, src, ids = unlabelled
    import_predictions(ws, predictions_folder(src, tmp_path / "p1", 0.8), "v1")
    image_id = ids[0]
    rec = load_image(ws, image_id)
    g1, g2 = [s for s in rec.shapes if s.task == "state"][:2]
    part = next(s for s in rec.shapes if s.task == "parts" and s.parent_id == g2.id)
    v = edits.accept(ws, "ann", image_id, rec.version, g1.id)
    v = edits.relabel(ws, "ann", image_id, v.version, g2.id, "state", "fold-4")
    v = edits.reject(ws, "ann", image_id, v.version, part.id)
    v = edits.add_shape(ws, "ann", image_id, v.version, "state",
                        [[1, 1, 30, 1, 30, 30, 1, 30]], {"state": "stack", "layer": "top"})
    mine = v.shape_ids[0]
    touched_before = {s.id: s for s in load_image(ws, image_id).shapes
                      if s.id in (g1.id, g2.id, part.id, mine)}
    report = import_predictions(ws, predictions_folder(src, tmp_path / "p2", 0.6, shift=2), "v2")
    assert report.stored == N
    after = load_image(ws, image_id)
    assert {s.id: s for s in after.shapes if s.id in touched_before} == touched_before
    new = [s for s in after.shapes if s.id not in touched_before]
    assert new and all(s.model_version == "v2" and s.status == "proposed" for s in new)
    # v2's copies of the shapes a person kept or rejected are not proposed again.
    assert not any(geometry.iou(s.polygon, k.polygon) > 0.5 for s in new
                   for k in touched_before.values() if s.task == k.task)
    for image_id in ids[1:]:
        shapes = load_image(ws, image_id).shapes
        assert shapes and all(s.model_version == "v2" for s in shapes)


def test_reviewed_images_are_left_alone(unlabelled, tmp_path):
    ws, src, ids = unlabelled
    rec = load_image(ws, ids[0])
    edits.mark_reviewed(ws, "ann", ids[0], rec.version)
    report = import_predictions(ws, predictions_folder(src, tmp_path / "p1", 0.8), "v1")
    assert report.skipped == [(ids[0], "reviewed")] and report.stored == N - 1
    assert load_image(ws, ids[0]).shapes == []


@dataclass
class Instance:
    """The fields of model.predictor.Instance."""

    class_id: int
    class_name: str
    score: float
    box: tuple
    polygon: np.ndarray
    mask: np.ndarray


class TruthPredictor:
    """Answers from a dataset folder's labels, in the Predictor's output format."""

    def __init__(self, src) -> None:
        self.docs = {t: json.loads(dsf.task_file(src, t).read_text())
                     for t in ("state", "layer", "parts")}
        self.calls = 0

    def predict(self, images):
        self.calls += 1
        outputs = []
        for image in images:
            h, w = image.shape[:2]
            names = {i["id"]: i["file_name"] for i in self.docs["state"]["images"]}
            match = [i for i, n in names.items() if np.array_equal(image, self.pixels[n])]
            output = {}
            for task, doc in self.docs.items():
                output[task] = [
                    Instance(a["category_id"] - 1, "", 0.9, (0, 0, 1, 1),
                             np.asarray(a["segmentation"][0], np.float32).reshape(-1, 2),
                             geometry.rasterize(a["segmentation"], h, w))
                    for a in doc["annotations"] if a["image_id"] == match[0]]
            outputs.append(output)
        return outputs


def test_preannotate_runs_a_predictor_and_stores_what_it_says(unlabelled):
    ws, src, ids = unlabelled
    from labeller.media import read_bgr

    predictor = TruthPredictor(src)
    predictor.pixels = {p.name: read_bgr(p) for p in (src / "images").iterdir()}
    register_model_version(ws, "v1")
    report = preannotate(ws, "v1", predictor=predictor, batch_size=3)
    assert report.stored == N and predictor.calls == 2
    again = preannotate(ws, "v1", predictor=predictor)
    assert again.unchanged == N and predictor.calls == 2
    rec = load_image(ws, ids[1])  # a pile: the lower shirt's mask has several rings
    garments = [s for s in rec.shapes if s.task == "state"]
    assert {g.labels["layer"].class_name for g in garments} == {"top", "occluded"}
