"""``teelab export --format yolo`` as Ultralytics reads it: every data.yaml loads from any
working directory, and class names that YAML would misread stay strings."""

import json
import os
from pathlib import Path

import pytest
import yaml
from pycocotools.coco import COCO

from tests import ultralytics_rule as ur
from tests.conftest import run_teelab
from tests.store_datasets import make_dataset

TRICKY = ["yes", "null", "1", "a: b", "- x", "#c", "[x]", "ünï"]


def _tricky_yolo_folder(root: Path, image: Path) -> Path:
    """A one-image YOLO folder whose class names YAML would read as other types."""
    (root / "images/train").mkdir(parents=True)
    (root / "labels/train").mkdir(parents=True)
    (root / "images/train" / image.name).write_bytes(image.read_bytes())
    (root / "labels/train" / (image.stem + ".txt")).write_text(
        "".join(f"{k} 0.1 0.1 0.3 0.1 0.2 0.3\n" for k in range(len(TRICKY))))
    (root / "data.yaml").write_text(yaml.safe_dump(
        {"train": "images/train", "val": "images/train", "names": TRICKY}, allow_unicode=True),
        encoding="utf-8")
    return root


def _project(tmp_path: Path) -> tuple[Path, Path]:
    """A project folder holding ``ws`` (the README's relative paths) with a labelled
    dataset and an extra task ``tricky``; returns it and the source dataset."""
    project = tmp_path / "project"
    src = make_dataset(tmp_path / "src", n=6)
    (project / "ws").mkdir(parents=True)
    (project / "ws/schema.json").write_text(json.dumps({"tasks": [
        {"name": "tricky", "type": "segment", "classes": TRICKY, "shapes": "own"}]}))
    done = run_teelab("import", src, "--workspace", "ws", cwd=project)
    assert done.returncode == 0, done.stderr
    image = next((src / "images").iterdir())
    tricky = _tricky_yolo_folder(tmp_path / "tricky", image)
    done = run_teelab("import", tricky, "--workspace", "ws", "--task", "tricky", cwd=project)
    assert done.returncode == 0, done.stdout + done.stderr
    return project, src


@pytest.mark.slow  # three teelab processes
def test_every_export_data_yaml_loads_from_any_working_directory(tmp_path, monkeypatch):
    project, src = _project(tmp_path)
    done = run_teelab("export", "out", "--workspace", "ws", "--format", "yolo", cwd=project)
    assert done.returncode == 0, done.stderr
    truth = COCO(str(src / "state.json"))
    per_file = {i["file_name"]: len(truth.getAnnIds(imgIds=[i["id"]]))
                for i in truth.dataset["images"]}
    elsewhere = tmp_path / "elsewhere" / "deeper"
    elsewhere.mkdir(parents=True)
    for cwd, prefix in ((project, "out"), (elsewhere, os.path.relpath(project / "out", elsewhere)),
                        (elsewhere, str(project / "out"))):
        monkeypatch.chdir(cwd)
        for task in ("state", "layer", "parts", "tricky"):
            data_yaml = f"{prefix}/{task}/data.yaml"
            assert "path" not in yaml.safe_load(Path(data_yaml).read_text())
            splits = ur.images_and_labels(data_yaml)
            assert {"train", "val"} <= splits.keys()
            pairs = [pair for split in splits.values() for pair in split]
            assert pairs, f"{data_yaml}: no images"
            for image, label in pairs:
                assert image.is_file() and label.is_file(), (cwd, image, label)
                assert label.parent.parent.parent == (project / "out" / task).resolve()
            if task == "state":  # the state folder holds every image, each with its labels
                found = {image.name: len(label.read_text().splitlines()) for image, label in pairs}
                assert found == per_file
        assert ur.names(f"{prefix}/tricky/data.yaml") == TRICKY
        assert ur.names(f"{prefix}/parts/data.yaml") == ["collar", "sleeve", "top-half",
                                                         "bottom-half"]


@pytest.mark.slow  # two teelab processes
def test_absolute_path_behind_a_flag(tmp_path, monkeypatch):
    src = make_dataset(tmp_path / "src", n=3)
    assert run_teelab("import", src, "--workspace", "ws", cwd=tmp_path).returncode == 0
    done = run_teelab("export", "out", "--workspace", "ws", "--format", "yolo",
                      "--yolo-absolute-path", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    data_yaml = tmp_path / "out/state/data.yaml"
    data = yaml.safe_load(data_yaml.read_text())
    assert data["path"] == str((tmp_path / "out/state").resolve())
    # The YAML copied anywhere else still finds its images.
    moved = tmp_path / "configs" / "state.yaml"
    moved.parent.mkdir()
    moved.write_text(data_yaml.read_text())
    monkeypatch.chdir(moved.parent)
    pairs = [p for split in ur.images_and_labels("state.yaml").values() for p in split]
    assert len(pairs) == 3 and all(i.is_file() and lb.is_file() for i, lb in pairs)
