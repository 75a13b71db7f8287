"""The workspace folder, its schema file and its model versions."""

import json

import pytest

from common.errors import TeelabError
from common.files import write_json_atomic
from labeller.importer import import_source
from labeller.opening import open_workspace
from labeller.records import load_image
from labeller.schema import load_schema
from labeller.versions import (
    active_model_version,
    list_model_versions,
    promote,
    register_model_version,
)
from labeller.workspace import Workspace
from model.data import dataset_folder as dsf
from tests.conftest import run_teelab
from tests.store_datasets import make_dataset
from tests.store_support import db_url, workspace  # noqa: F401


def test_create_lays_out_the_folder_and_refuses_twice(tmp_path, db_url):  # noqa: F811
    with Workspace.create(tmp_path / "ws", db_url) as ws:
        assert {p.name for p in ws.path.iterdir()} >= {"media", "models", "runs",
                                                        "workspace.json"}
        # the schema's tasks, then the grasp points' store task (one class per robot action)
        assert list(ws.catalog.task_ids) == ["state", "layer", "parts", "grasp"]
    with pytest.raises(TeelabError, match="is a workspace already"):
        Workspace.create(tmp_path / "ws", db_url)
    with pytest.raises(TeelabError, match="no teelab workspace"):
        Workspace.open(tmp_path / "elsewhere")


def test_a_workspace_schema_file_adds_tasks_and_classes(tmp_path, db_url):  # noqa: F811
    path = tmp_path / "ws"
    Workspace.create(path, db_url).close()
    (path / "schema.json").write_text(json.dumps({
        "parts_convention": "actual",
        "tasks": [{"name": "parts", "type": "segment", "shapes": "own", "parent": "state",
                   "classes": ["collar", "sleeve", "top-half", "bottom-half", "pocket"]},
                  {"name": "stain", "type": "detect", "classes": ["dirt", "ink"]}]}))
    with Workspace.open(path, db_url) as ws:  # opening alone leaves the store's tasks be
        assert "stain" in ws.schema.names and "stain" not in ws.catalog.task_ids
    with open_workspace(path, db_url) as ws:
        assert ws.schema.parts_convention == "actual"
        assert ws.schema.names == ["state", "layer", "parts", "stain"]
        assert ws.catalog.class_id("parts", "pocket") and ws.catalog.class_id("stain", "ink")
        src = make_dataset(tmp_path / "src", n=1)
        entry = json.loads((src / "state.json").read_text())["images"]
        write_json_atomic(src / "stain.json", dsf.coco_document(entry, [
            {"id": 1, "image_id": 1, "category_id": 2, "bbox": [10, 10, 20, 20], "area": 400,
             "iscrowd": 0}], ["dirt", "ink"]))
        (image_id,) = import_source(ws, src).image_ids
        stain = [s for s in load_image(ws, image_id).shapes if s.task == "stain"]
        assert [s.labels["stain"].class_name for s in stain] == ["ink"]
    (path / "schema.json").write_text(json.dumps({"tasks": [
        {"name": "layer", "type": "segment", "shapes": "state", "classes": ["occluded", "top"]}]}))
    with pytest.raises(TeelabError, match="must keep the classes top, occluded"):
        Workspace.open(path, db_url)


def test_the_default_schema_is_the_tshirt_profile():
    schema = load_schema()
    assert schema.profile == "tshirt" and schema.parts_convention == "visual"
    assert schema.task("state").classes == ("flat", "strip", "fold-2", "fold-4", "fold-s",
                                            "stack", "table")
    assert (schema.garment_task.name, schema.layer_task.name, schema.parts_task.name) == \
        ("state", "layer", "parts")
    assert [s.name for s in schema.specs()] == ["state", "layer", "parts"]


def test_model_versions_register_list_and_promote(workspace):  # noqa: F811
    register_model_version(workspace, "v1", status="active", metrics={"state": 0.4})
    register_model_version(workspace, "v2", parent="v1", checkpoint=workspace.path / "models/v2")
    assert active_model_version(workspace).name == "v1"
    v2 = promote(workspace, "v2")
    assert (v2.status, v2.parent, v2.checkpoint) == ("active", "v1", "models/v2")
    assert [(v.name, v.status) for v in list_model_versions(workspace)] == \
        [("v1", "candidate"), ("v2", "active")]
    with pytest.raises(TeelabError, match="exists already"):
        register_model_version(workspace, "v1")


def test_models_command_lists_and_promotes(workspace):  # noqa: F811
    register_model_version(workspace, "v1", status="active")
    register_model_version(workspace, "v2", parent="v1")
    args = ["--workspace", workspace.path, *(["--db", workspace.db_url]
                                             if "postgresql" in workspace.db_url else [])]
    result = run_teelab("models", "promote", "v2", *args)
    assert result.returncode == 0, result.stderr
    listing = json.loads(run_teelab("models", "list", *args, "--json").stdout)
    assert [(v["name"], v["status"], v["parent"]) for v in listing["versions"]] == \
        [("v1", "candidate", None), ("v2", "active", "v1")]
    result = run_teelab("models", "promote", "v9", *args)
    assert result.returncode == 2 and "unknown model version 'v9'" in result.stderr
