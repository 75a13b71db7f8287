"""Importing YOLO-seg folders as Ultralytics and Roboflow users have them: data.yaml in
each spelling, Roboflow's ``../train/images`` layout, list-valued splits, and the three
task folders of one export imported one after another into one workspace."""

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from common.errors import TeelabError
from labeller import geometry
from labeller.exporter import export_store
from labeller.importer import import_source
from labeller.locks import lock_image
from labeller.records import image_ids, load_image
from labeller.workspace import Workspace
from labeller.yolo import read_data_yaml, split_folders
from model.data import dataset_folder as dsf
from tests import ultralytics_rule as ur
from tests.conftest import run_teelab
from tests.store_datasets import make_dataset
from tests.store_support import db_url, workspace  # noqa: F401

W, H = 200, 100
# Two triangles per image, in 0..1 coordinates: class 0 (flat) and class 1 (strip).
LINES = ["0 0.100000 0.100000 0.400000 0.100000 0.250000 0.600000",
         "1 0.500000 0.300000 0.900000 0.300000 0.700000 0.900000"]


def _image(path: Path, shade: int) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), np.full((H, W, 3), shade, np.uint8))


def _labelled_image(images: Path, name: str, shade: int) -> None:
    _image(images / name, shade)
    label = ur.label_file(images / name)
    label.parent.mkdir(parents=True, exist_ok=True)
    label.write_text("\n".join(LINES) + "\n")


def _expected_rings() -> list[tuple[int, list[float]]]:
    out = []
    for line in LINES:
        cls, *coords = line.split()
        out.append((int(cls), [float(v) * (W if k % 2 == 0 else H) for k, v in enumerate(coords)]))
    return out


def _assert_labels(ws: Workspace, file_name: str) -> None:
    rec = next(load_image(ws, i) for i in image_ids(ws) if load_image(ws, i).file_name == file_name)
    got = sorted((s.labels["state"].class_index, s.polygon[0]) for s in rec.shapes)
    assert [c for c, _ in got] == [0, 1]
    for (cls, ring), (want_cls, want) in zip(got, _expected_rings(), strict=True):
        assert cls == want_cls and np.allclose(ring, want, atol=0.01)
    assert rec.labelled == {"state": True}


@pytest.mark.parametrize("names", ["names: [flat, strip]", "names:\n  - flat\n  - strip",
                                   "names: {0: flat, 1: strip}", "names: ['flat', \"strip\"]",
                                   "names:\n  0: flat\n  1: 'strip'", "names:\n  '0': flat\n  '1': strip"])
def test_data_yaml_names_in_each_spelling(names, tmp_path):
    (tmp_path / "images" / "train").mkdir(parents=True)
    (tmp_path / "data.yaml").write_text(f"path: /somewhere/else  # another machine\n"
                                        f"train: images/train\nnc: 2\n{names}\n")
    assert read_data_yaml(tmp_path / "data.yaml")["names"] == ["flat", "strip"]
    assert split_folders(tmp_path / "data.yaml") == {"train": [(tmp_path / "images/train").resolve()]}


@pytest.mark.parametrize("text, error", [
    ("train: images\nnames: [a, b]\nnc: 3\n", "nc is 3 but names lists 2"),
    ("train: images\nnc: 2\n", "no class names"),
    ("train: images\nnames: {0: a, 2: b}\n", "numbered 0..n-1"),
    ("train: images\nnames: [a, null]\n", "non-empty string"),
    ("train: [images\nnames: [a]\n", "malformed YAML at line"),
    ("- just\n- a list\n", "holds one mapping"),
    ("train: " + "[" * 5000 + "\n", "nested too deeply"),
    ("train: images\nnames: [a, [b, c]]\n", "non-empty string"),
    ("names: [a]\n", "names no train, val or test folder"),
    ("train: ../../etc\nnames: [a]\n", "lies outside the folder"),
    ("train: /etc\nnames: [a]\n", "lies outside the folder"),
    ("train: [images, ../../../etc]\nnames: [a]\n", "lies outside the folder"),
])
def test_bad_data_yaml_is_named(text, error, tmp_path):
    (tmp_path / "images").mkdir()
    (tmp_path / "data.yaml").write_text(text)
    with pytest.raises(TeelabError, match=error):
        split_folders(tmp_path / "data.yaml")


def _roboflow(root: Path) -> Path:
    """Roboflow's YOLOv8 export: data.yaml at the root, splits as ``../<split>/images``."""
    for k, folder in enumerate(("train", "valid", "test")):
        _labelled_image(root / folder / "images", f"{folder}_{k}.jpg", 60 + 40 * k)
    (root / "data.yaml").write_text(
        "train: ../train/images\nval: ../valid/images\ntest: ../test/images\n\nnc: 2\n"
        "names: ['flat', 'strip']\n\nroboflow:\n  workspace: shirts\n  project: folds\n"
        "  version: 3\n  license: CC BY 4.0\n  url: https://universe.roboflow.com/x\n")
    (root / "README.roboflow.txt").write_text("exported from roboflow")
    return root


@pytest.mark.slow  # two teelab processes
def test_roboflow_layout_imports_with_the_readme_arguments(tmp_path):
    _roboflow(tmp_path / "folds-3")
    done = run_teelab("import", "folds-3", "--workspace", "ws", cwd=tmp_path)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "imported 3 images" in done.stdout and "6 state" in done.stdout
    with Workspace.open(tmp_path / "ws") as ws:
        splits = {load_image(ws, i).file_name: load_image(ws, i).split for i in image_ids(ws)}
        assert splits == {"train_0.jpg": "train", "valid_1.jpg": "val", "test_2.jpg": "test"}
        for name in splits:
            _assert_labels(ws, name)
    # The same folder again adds nothing, and says so.
    again = run_teelab("import", "folds-3", "--workspace", "ws", cwd=tmp_path)
    assert again.returncode == 0, again.stderr
    assert "nothing added to ws" in again.stdout and "skipped 3" in again.stdout


def test_a_split_that_really_leaves_the_folder_is_refused(workspace, tmp_path):  # noqa: F811
    root = _roboflow(tmp_path / "rf")
    # ../train/images exists outside rf/ and not inside: it is never read.
    (root / "train").rename(tmp_path / "train")
    with pytest.raises(TeelabError, match="train: folder '../train/images' lies outside"):
        import_source(workspace, root)
    (root / "data.yaml").write_text("train: ../../elsewhere/images\nnames: [flat]\n")
    with pytest.raises(TeelabError, match="lies outside the folder"):
        import_source(workspace, root)
    assert image_ids(workspace) == []


def test_inline_names_and_list_valued_splits(workspace, tmp_path):  # noqa: F811
    root = tmp_path / "multi"
    _labelled_image(root / "images/part1", "a.png", 50)
    _labelled_image(root / "images/part2", "b.png", 90)
    _labelled_image(root / "images/val", "c.png", 130)
    (root / "data.yaml").write_text("path: .\ntrain: [images/part1, images/part2]\n"
                                    "val: images/val\nnames: {0: flat, 1: strip}\n")
    report = import_source(workspace, root)
    assert sorted(report.added) == ["a.png", "b.png", "c.png"] and not report.refused
    assert report.annotations == {"state": 6}
    for name in ("a.png", "b.png", "c.png"):
        _assert_labels(workspace, name)
    # A list of folders one of which is missing: that one is named, the rest lands.
    (root / "data.yaml").write_text("train: [images/part1, images/gone]\nnames: [flat, strip]\n")
    again = import_source(workspace, root)
    assert again.refused == [("images/gone", "split folder missing")]


def test_yolo_labels_land_on_bare_images_already_stored(workspace, tmp_path):  # noqa: F811
    root = tmp_path / "y"
    for k, name in enumerate(("a.png", "b.png")):
        _labelled_image(root / "images/train", name, 40 + 50 * k)
    (root / "data.yaml").write_text("train: images/train\nnames: [flat, strip]\n")
    bare = import_source(workspace, root / "images/train", "images")
    first, second = bare.image_ids
    versions = {i: load_image(workspace, i).version for i in bare.image_ids}
    lock_image(workspace, "ann", second)
    report = import_source(workspace, root)
    assert report.attached == ["a.png"] and not report.added
    assert report.refused == [("b.png", "held by ann in the store; import it again later")]
    _assert_labels(workspace, "a.png")
    assert load_image(workspace, first).version > versions[first]  # an open editor goes stale
    held = load_image(workspace, second)
    assert held.shapes == [] and held.version == versions[second]


# -- three task folders of one export into one workspace ---------------------------------
def _garments(rec):
    return [s for s in rec.shapes if s.task == "state" and not s.rejected]


def _match(a_shapes, b_shapes, iou_min=0.95):
    """A one-to-one map from shapes of ``a`` to shapes of ``b`` with the same polygon."""
    pairs = {}
    for a in a_shapes:
        best = max(b_shapes, key=lambda b, a=a: geometry.iou(a.polygon, b.polygon))
        assert geometry.iou(a.polygon, best.polygon) > iou_min, (a.id, a.polygon)
        assert best.id not in pairs.values()
        pairs[a.id] = best.id
    assert len(a_shapes) == len(b_shapes)
    return pairs


def _assert_same_labels(source: Workspace, target: Workspace) -> None:
    a_recs = {r.file_name: r for r in map(lambda i: load_image(source, i), image_ids(source))}
    b_recs = {r.file_name: r for r in map(lambda i: load_image(target, i), image_ids(target))}
    assert a_recs.keys() == b_recs.keys()
    for name, a in a_recs.items():
        b = b_recs[name]
        assert b.split == (a.split or dsf.default_split(name))
        garments = _match(_garments(a), _garments(b))
        b_by_id = {s.id: s for s in b.shapes}
        for a_id, b_id in garments.items():
            a_shape = a.shape(a_id)
            for task in ("state", "layer"):
                assert a_shape.class_of(task) == b_by_id[b_id].class_of(task), (name, task)
        a_parts = [s for s in a.shapes if s.task == "parts"]
        b_parts = [s for s in b.shapes if s.task == "parts"]
        for a_id, b_id in _match(a_parts, b_parts).items():
            a_part, b_part = a.shape(a_id), b_by_id[b_id]
            assert a_part.class_of("parts") == b_part.class_of("parts")
            assert garments[a_part.parent_id] == b_part.parent_id, name
        for task in ("state", "layer", "parts"):
            # YOLO has no "labelled: false": a task travels where it is labelled or has labels.
            has = any(task in s.labels for s in a.shapes)
            assert b.labelled.get(task, False) == (a.labelled.get(task, False) or has), (name, task)


def test_three_task_folders_of_one_export_import_into_one_workspace(tmp_path, db_url):  # noqa: F811
    src = make_dataset(tmp_path / "src", n=6)
    with Workspace.create(tmp_path / "a") as a:  # the source; the target runs on each backend
        import_source(a, src)
        export_store(a, tmp_path / "yolo", fmt="yolo")
        with Workspace.create(tmp_path / "b", db_url) as b:
            reports = {task: import_source(b, tmp_path / "yolo" / task)
                       for task in ("state", "layer", "parts")}
            assert all(not r.refused and not r.skipped for r in reports.values()), reports
            assert len(reports["state"].added) == 6
            for task in ("layer", "parts"):
                assert not reports[task].added and reports[task].attached
            assert reports["parts"].annotations["parts"] == export_store(
                a, tmp_path / "count", fmt="yolo").annotations["parts"]
            _assert_same_labels(a, b)
            # Each folder again: nothing added, nothing refused, every image named.
            for task in ("state", "layer", "parts"):
                again = import_source(b, tmp_path / "yolo" / task)
                assert not again.added and not again.attached and not again.refused
                assert all("with these" in reason for _, reason in again.skipped)
            _assert_same_labels(a, b)


@pytest.mark.slow  # three teelab processes
def test_task_folders_out_of_order_are_refused_not_dropped(tmp_path):
    src = make_dataset(tmp_path / "src", n=3)
    with Workspace.create(tmp_path / "a") as a:
        import_source(a, src)
        export_store(a, tmp_path / "yolo", fmt="yolo")
    done = run_teelab("import", "yolo/layer", "--workspace", "b", "--json", cwd=tmp_path)
    assert done.returncode == 2 and done.stderr.startswith("teelab: error: refused")
    assert "import the state folder first" in done.stderr
    report = json.loads(done.stdout)
    assert report["added"] == report["attached"] == 0 and report["refused"] == 3
    with Workspace.open(tmp_path / "b") as b:
        parts = import_source(b, tmp_path / "yolo/parts")
        assert not parts.added and len(parts.refused) == 3
        assert all("need the image's state shapes" in reason for _, reason in parts.refused)
        assert image_ids(b) == []
        assert len(import_source(b, tmp_path / "yolo/state").added) == 3
    done = run_teelab("import", "yolo/parts", "--workspace", "b", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert "imported 0 images, labels added to 3 stored images" in done.stdout
    # The state folder again, over other labels than the store's: refused by name.
    labels_file = next((tmp_path / "yolo/state/labels").rglob("*.txt"))
    labels_file.write_text(labels_file.read_text().splitlines()[0] + "\n")
    with Workspace.open(tmp_path / "b") as b:
        before = [load_image(b, i) for i in image_ids(b)]
    done = run_teelab("import", "yolo/state", "--workspace", "b", cwd=tmp_path)
    assert done.returncode == 2 and "already has other state labels" in done.stderr
    assert "nothing added to b" in done.stdout
    with Workspace.open(tmp_path / "b") as b:
        assert [load_image(b, i) for i in image_ids(b)] == before
