"""The training set holds only what a person accepted or edited, says per image and task
whether it is labelled, and freezes each image's split in the store."""

import json
import shutil

import pytest
from pycocotools.coco import COCO
from sqlalchemy import select

from common.errors import TeelabError
from common.files import write_json_atomic
from db.models import Image
from labeller import edits
from labeller.importer import import_source
from labeller.preannotate import import_predictions
from labeller.records import load_image
from labeller.training_set import build_training_set
from model.data import dataset_folder as dsf
from tests.labeller.test_store_preannotate import predictions_folder
from tests.store_datasets import make_dataset
from tests.store_support import db_url, workspace  # noqa: F401


def _entries(folder, task):
    return {e["id"]: e for e in json.loads(dsf.task_file(folder, task).read_text())["images"]}


def _anns(folder, task, image_id):
    doc = json.loads(dsf.task_file(folder, task).read_text())
    return {a["id"]: a for a in doc["annotations"] if a["image_id"] == image_id}


@pytest.fixture
def store(workspace, tmp_path):  # noqa: F811
    """Four pre-annotated images (a, b, c, e), one imported labelled image (d)."""
    src = make_dataset(tmp_path / "src", n=4, seed=3)
    shutil.copytree(src / "images", tmp_path / "plain")
    a, b, c, e = import_source(workspace, tmp_path / "plain").image_ids
    import_predictions(workspace, predictions_folder(src, tmp_path / "pred", 0.6), "v1")
    labelled = make_dataset(tmp_path / "labelled", n=1, seed=11)
    (d,) = import_source(workspace, labelled).image_ids
    return workspace, {"a": a, "b": b, "c": c, "d": d, "e": e}


def test_only_accepted_or_edited_labels_and_per_task_flags(store, tmp_path):
    ws, ids = store
    # a: one garment rejected, one relabelled, then "done" (the rest accepted by it).
    rec = load_image(ws, ids["a"])
    garments = [s for s in rec.shapes if s.task == "state"]
    v = edits.reject(ws, "ann", rec.id, rec.version, garments[0].id)
    v = edits.relabel(ws, "ann", rec.id, v.version, garments[1].id, "state", "stack")
    edits.mark_reviewed(ws, "ann", rec.id, v.version)
    # b: one label accepted, never marked done: no task is labelled on it.
    rec = load_image(ws, ids["b"])
    first = next(s for s in rec.shapes if s.task == "state")
    edits.accept(ws, "ann", rec.id, rec.version, first.id, task="state")
    # c: done for state only; layer and parts proposals stay open.
    rec = load_image(ws, ids["c"])
    edits.mark_reviewed(ws, "ann", rec.id, rec.version, tasks=["state"])

    built = build_training_set(ws, ["state", "layer", "parts"], out=tmp_path / "set")
    folder = built.folder
    for task in ("state", "layer", "parts"):
        COCO(str(dsf.task_file(folder, task)))  # loads as it is
    entries = _entries(folder, "state")
    assert set(entries) == {ids["a"], ids["c"], ids["d"]}  # b and e: nothing reviewed
    assert built.images == 3 and built.labelled == {"state": 3, "layer": 2, "parts": 2}

    state_a = _anns(folder, "state", ids["a"])
    assert garments[0].id not in state_a and state_a[garments[1].id]["category_id"] == 6
    assert "score" not in state_a[garments[1].id]  # a person's class, not the model's
    assert all("model_version" not in a for t in ("state", "layer", "parts")
               for a in _anns(folder, t, ids["c"]).values())
    assert dsf.is_labelled(entries[ids["c"]])
    assert not dsf.is_labelled(_entries(folder, "layer")[ids["c"]])
    assert not dsf.is_labelled(_entries(folder, "parts")[ids["c"]])
    assert _anns(folder, "layer", ids["c"]) == {}
    truth = COCO(str(dsf.task_file(tmp_path / "labelled", "state")))
    assert len(_anns(folder, "state", ids["d"])) == len(truth.dataset["annotations"])


def test_a_task_with_open_proposals_is_not_labelled(workspace, tmp_path):  # noqa: F811
    """An image imported with state labels, then pre-annotated: the new state proposals
    nobody looked at may be real garments, so the image must not teach their absence."""
    src = make_dataset(tmp_path / "src", n=1, seed=5)
    partial = tmp_path / "partial"
    shutil.copytree(src, partial)
    (partial / "layer.json").unlink()
    (partial / "parts.json").unlink()
    (image_id,) = import_source(workspace, partial).image_ids
    assert load_image(workspace, image_id).labelled["state"]
    # The model sees one more garment, in a corner where nobody drew one.
    entry = dict(json.loads(dsf.task_file(src, "state").read_text())["images"][0])
    corner = {"id": 1, "image_id": entry["id"], "category_id": 1, "score": 0.5, "iscrowd": 0,
              "segmentation": [[4, 4, 40, 4, 40, 40, 4, 40]], "bbox": [4, 4, 36, 36],
              "area": 1296}
    pred = tmp_path / "pred"
    pred.mkdir()
    write_json_atomic(dsf.task_file(pred, "state"),
                          dsf.coco_document([entry], [corner], workspace.schema.task("state").classes))
    report = import_predictions(workspace, pred, "v1")
    assert report.proposals["state"] == 1
    built = build_training_set(workspace, ["state"], out=tmp_path / "set")
    (entry,) = _entries(built.folder, "state").values()
    assert not dsf.is_labelled(entry) and built.labelled["state"] == 0


def test_splits_are_frozen_in_the_store_without_staling_edits(store, tmp_path):
    ws, ids = store
    rec = load_image(ws, ids["a"])
    edits.mark_reviewed(ws, "ann", rec.id, rec.version)
    before = {i: load_image(ws, i) for i in ids.values()}
    assert before[ids["a"]].split is None
    built = build_training_set(ws, out=tmp_path / "one")
    assert built.frozen_now == 2  # a (hash rule) and d (its own file had no split either)
    with ws.session() as session:
        stored = dict(session.execute(select(Image.id, Image.split)).all())
    entries = _entries(built.folder, "state")
    for image_id, entry in entries.items():
        assert entry["split"] == stored[image_id] == dsf.default_split(before[image_id].file_name)
    assert stored[ids["b"]] is None  # not in a training set: nothing frozen yet
    # Splitting is not an edit: an annotator's edit made on the old version still lands.
    rec = before[ids["a"]]
    garment = next(s for s in load_image(ws, rec.id).shapes if s.task == "state")
    edits.relabel(ws, "ann", rec.id, load_image(ws, rec.id).version, garment.id, "state", "flat")
    assert load_image(ws, ids["a"]).version == before[ids["a"]].version + 1

    # A stored split wins over the hash rule from then on, in every later set.
    flipped = {"train": "val", "val": "train"}[stored[ids["a"]]]
    with ws.write() as session:
        session.get(Image, ids["a"]).split = flipped
    again = build_training_set(ws, out=tmp_path / "two")
    assert again.frozen_now == 0
    assert _entries(again.folder, "state")[ids["a"]]["split"] == flipped


def test_media_are_linked_not_copied_and_names_stay_inside(store, tmp_path):
    ws, ids = store
    built = build_training_set(ws, out=tmp_path / "set")
    for entry in _entries(built.folder, "state").values():
        path = dsf.safe_image_path(built.folder, entry["file_name"])
        media = ws.media_dir / load_image(ws, entry["id"]).media_name
        assert path.read_bytes() == media.read_bytes()
        assert path.stat().st_ino == media.stat().st_ino  # same file system: a hard link


def test_default_folder_is_new_under_runs_and_bad_tasks_are_refused(store):
    ws, _ = store
    first = build_training_set(ws)
    second = build_training_set(ws)
    assert first.folder.parent == ws.runs_dir and first.folder != second.folder
    with pytest.raises(TeelabError, match="unknown task 'nope'|unknown task nope"):
        build_training_set(ws, ["nope"])


def test_nothing_reviewed_is_refused(workspace, tmp_path):  # noqa: F811
    src = make_dataset(tmp_path / "src", n=2)
    shutil.copytree(src / "images", tmp_path / "plain")
    import_source(workspace, tmp_path / "plain")
    with pytest.raises(TeelabError, match="no reviewed images"):
        build_training_set(workspace, ["state"])
    assert not any(workspace.runs_dir.iterdir())
