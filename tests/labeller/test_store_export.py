"""Export: reviewed-only, YOLO-seg folders, export.json, name clashes, no silent overwrite."""

import json
import shutil

import cv2
import numpy as np
import pytest
from pycocotools.coco import COCO

from common.errors import TeelabError
from labeller import edits, geometry
from labeller.exporter import export_store, unique_names
from labeller.importer import import_source
from labeller.preannotate import import_predictions
from labeller.records import load_image
from labeller.workspace import Workspace
from labeller.yolo import read_data_yaml, split_folders
from model.data import dataset_folder as dsf
from tests.conftest import run_teelab
from tests.labeller.test_store_preannotate import predictions_folder
from tests.store_datasets import make_dataset
from tests.store_support import db_url, workspace  # noqa: F401


def test_unique_names_keep_originals_and_number_clashes():
    assert unique_names(["a.jpg", "b.png", "a.jpg", "A.png", "sub/a.jpg", "a-2.jpg"]) == \
        ["a.jpg", "b.png", "a-2.jpg", "A-3.png", "sub/a.jpg", "a-2-2.jpg"]


def test_clashing_original_names_are_made_unique(workspace, tmp_path):  # noqa: F811
    for k in range(2):
        folder = tmp_path / f"f{k}"
        folder.mkdir()
        cv2.imwrite(str(folder / "shirt.png"), np.full((20, 30, 3), 40 * (k + 1), np.uint8))
        import_source(workspace, folder)
    report = export_store(workspace, tmp_path / "out")
    assert report.renamed == {"shirt.png": "shirt-2.png"}
    names = [i["file_name"] for i in json.loads((tmp_path / "out/state.json").read_text())["images"]]
    assert names == ["shirt.png", "shirt-2.png"]
    assert {p.name for p in (tmp_path / "out/images").iterdir()} == set(names)


def test_export_never_overwrites_a_non_empty_folder_without_force(workspace, tmp_path):  # noqa: F811
    import_source(workspace, make_dataset(tmp_path / "src", n=2))
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    with pytest.raises(TeelabError, match="not empty; pass --force"):
        export_store(workspace, out)
    assert sorted(p.name for p in out.iterdir()) == ["keep.txt"]
    export_store(workspace, out, force=True)
    # --force leaves exactly the new export (DESIGN section 9)
    assert not (out / "keep.txt").exists() and (out / "state.json").is_file()
    result = run_teelab("export", out, "--workspace", tmp_path / "missing")
    assert result.returncode == 2 and "no teelab workspace" in result.stderr


def test_reviewed_only_keeps_what_a_person_accepted_or_edited(workspace, tmp_path):  # noqa: F811
    ws = workspace
    src = make_dataset(tmp_path / "src", n=3)
    shutil.copytree(src / "images", tmp_path / "plain")
    ids = import_source(ws, tmp_path / "plain").image_ids
    import_predictions(ws, predictions_folder(src, tmp_path / "pred", 0.7), "v1")
    rec = load_image(ws, ids[0])
    g1, g2 = [s for s in rec.shapes if s.task == "state"]
    v = edits.accept(ws, "ann", rec.id, rec.version, g1.id, task="state")
    v = edits.relabel(ws, "ann", rec.id, v.version, g2.id, "state", "stack")
    edits.mark_reviewed(ws, "ann", ids[1], load_image(ws, ids[1]).version)

    everything = export_store(ws, tmp_path / "all")
    reviewed = export_store(ws, tmp_path / "reviewed", reviewed_only=True)
    state = COCO(str(tmp_path / "reviewed/state.json"))
    kept = {(a["image_id"], a["id"]) for a in state.dataset["annotations"]}
    image_two = {s.id for s in load_image(ws, ids[1]).shapes if s.task == "state"}
    assert kept == {(ids[0], g1.id), (ids[0], g2.id)} | {(ids[1], i) for i in image_two}
    stack = next(a for a in state.dataset["annotations"] if a["id"] == g2.id)
    assert stack["category_id"] == 6 and "score" not in stack
    layer = json.loads((tmp_path / "reviewed/layer.json").read_text())
    assert {a["image_id"] for a in layer["annotations"]} == {ids[1]}  # image 1's layer: proposed
    assert everything.annotations["state"] > reviewed.annotations["state"]
    scored = json.loads((tmp_path / "all/state.json").read_text())["annotations"]
    assert all(a["score"] == 0.7 for a in scored if a["image_id"] == ids[2])
    flags = {i["id"]: dsf.is_labelled(i) for i in state.dataset["images"]}
    assert flags == {ids[0]: False, ids[1]: True, ids[2]: False}

    info = json.loads((tmp_path / "all/export.json").read_text())
    assert info["schema"]["tasks"][0]["name"] == "state" and info["format"] == "coco"
    assert info["review_status"]["state"]["accepted"] >= 1
    assert info["review_status"]["state"]["edited"] == 1
    assert info["proposals_by_model_version"]["v1"] > 0
    proposed_state = {a["id"] for a in scored if a.get("model_version") == "v1"}
    assert set(info["proposals"]["v1"]["state"]) == proposed_state and proposed_state
    assert [v["name"] for v in info["model_versions"]] == ["v1"]
    assert "created" in info and info["images"] == 3


def test_yolo_export_is_a_folder_per_task_that_imports_again(tmp_path, db_url):  # noqa: F811
    src = make_dataset(tmp_path / "src", n=6)
    with Workspace.create(tmp_path / "a", db_url) as ws:
        import_source(ws, src)
        report = export_store(ws, tmp_path / "yolo", fmt="yolo")
    assert report.images == 6
    for task, classes in (("state", 7), ("layer", 2), ("parts", 4)):
        folder = tmp_path / "yolo" / task
        data = read_data_yaml(folder / "data.yaml")
        assert len(data["names"]) == classes and {"train", "val"} <= data.keys()
        for split, [images] in split_folders(folder / "data.yaml").items():
            assert images.is_dir()
            for image in images.iterdir():
                label = folder / "labels" / split / (image.stem + ".txt")
                for line in label.read_text().splitlines():
                    cls, *coords = line.split()
                    assert 0 <= int(cls) < classes and len(coords) % 2 == 0 and len(coords) >= 6
                    assert all(0.0 <= float(c) <= 1.0 for c in coords)
    # parts is unlabelled on scene_003: YOLO would read a missing part as background, so
    # only an export that asks for everything carries the image (with the parts it has).
    parts_images = {p.name for p in (tmp_path / "yolo/parts/images").rglob("*.*")}
    assert {"scene_003.png", "scene_002.jpg"} <= parts_images
    with Workspace.open(tmp_path / "a", db_url) as ws:
        export_store(ws, tmp_path / "yolo-reviewed", fmt="yolo", reviewed_only=True)
    parts_images = {p.name for p in (tmp_path / "yolo-reviewed/parts/images").rglob("*.*")}
    assert "scene_003.png" not in parts_images and "scene_002.jpg" in parts_images

    with Workspace.create(tmp_path / "b") as ws:
        again = import_source(ws, tmp_path / "yolo" / "state", task="state")
        assert len(again.added) == 6 and not again.refused
        truth = COCO(str(src / "state.json"))
        for image_id in again.image_ids:
            rec = load_image(ws, image_id)
            entry = next(i for i in truth.dataset["images"] if i["file_name"] == rec.file_name)
            originals = truth.loadAnns(truth.getAnnIds(imgIds=[entry["id"]]))
            assert len(rec.shapes) == len(originals)
            for ann in originals:
                best = max(geometry.iou(ann["segmentation"], s.polygon) for s in rec.shapes)
                assert best > 0.97  # several rings merge into one YOLO polygon
