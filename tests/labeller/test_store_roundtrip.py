"""Import then export gives back the same COCO files, up to ids and polygon rounding.

The source folder comes from tests.store_datasets.make_dataset until ``teelab synth``
lands; then make ``_source`` return ``run_teelab("synth", out, "--n", "50")``'s folder
(nothing else in the tests depends on which generator made it).
"""

import json

import numpy as np
from pycocotools.coco import COCO

from model.data import dataset_folder as dsf
from tests.conftest import run_teelab
from tests.store_datasets import make_dataset
from tests.store_support import db_url  # noqa: F401

TASKS = ("state", "layer", "parts")


def _source(out):
    return make_dataset(out, n=12, seed=3)


def _db_args(url):
    return ["--db", url] if url else []


def _coco(folder, task):
    coco = COCO(str(dsf.task_file(folder, task)))
    return coco


def _match(a: COCO, b: COCO, iou_min: float) -> tuple[dict[int, int], list[float]]:
    """Maps each annotation id of ``a`` to the one of ``b`` on the same image (by file name)
    with the same class and the best mask IoU; returns the map and the IoUs."""
    b_images = {img["file_name"]: img["id"] for img in b.dataset["images"]}
    mapping, ious = {}, []
    for image in a.dataset["images"]:
        other = b_images[image["file_name"]]
        b_anns = b.loadAnns(b.getAnnIds(imgIds=[other]))
        a_anns = a.loadAnns(a.getAnnIds(imgIds=[image["id"]]))
        assert len(a_anns) == len(b_anns), image["file_name"]
        for ann in a_anns:
            mask = a.annToMask(ann).astype(bool)
            best = max(((np.logical_and(mask, b.annToMask(o)).sum()
                         / np.logical_or(mask, b.annToMask(o)).sum(), o) for o in b_anns
                        if o["category_id"] == ann["category_id"] and o["id"] not in
                        mapping.values()), key=lambda t: t[0], default=(0.0, None))
            assert best[1] is not None and best[0] >= iou_min, (image["file_name"], ann["id"])
            mapping[ann["id"]] = best[1]["id"]
            ious.append(float(best[0]))
    return mapping, ious


def test_import_then_export_gives_the_same_coco_files(tmp_path, db_url):  # noqa: F811
    src = _source(tmp_path / "src")
    ws = tmp_path / "ws"
    result = run_teelab("import", src, "--workspace", ws, *_db_args(db_url), "--json")
    assert result.returncode == 0, result.stderr
    counts = json.loads(result.stdout)
    source_images = json.loads(dsf.task_file(src, "state").read_text())["images"]
    assert counts["added"] == len(source_images) and counts["refused"] == 0
    out = tmp_path / "out"
    result = run_teelab("export", out, "--workspace", ws, *_db_args(db_url), "--json")
    assert result.returncode == 0, result.stderr

    cocos = {task: (_coco(src, task), _coco(out, task)) for task in TASKS}
    for task, (a, b) in cocos.items():
        a_images = {i["file_name"]: i for i in a.dataset["images"]}
        b_images = {i["file_name"]: i for i in b.dataset["images"]}
        assert a_images.keys() == b_images.keys()
        for name, entry in a_images.items():
            other = b_images[name]
            # Every key comes back, the ones teelab has no use for ("scene") included.
            assert {k: v for k, v in entry.items() if k != "id"} == \
                {k: v for k, v in other.items() if k != "id"}, (task, name)
            assert (src / "images" / name).read_bytes() == (out / "images" / name).read_bytes()
        assert [c["name"] for c in a.dataset["categories"]] == \
            [c["name"] for c in b.dataset["categories"]]
    state_map, ious = _match(*cocos["state"], iou_min=0.99)
    layer_map, layer_ious = _match(*cocos["layer"], iou_min=0.99)
    parts_map, parts_ious = _match(*cocos["parts"], iou_min=0.99)
    # Ids change, relations do not: a layer annotation keeps its garment's id, and a part
    # points at its garment.
    assert all(state_map[a] == b for a, b in layer_map.items())
    a_parts, b_parts = cocos["parts"]
    for a_id, b_id in parts_map.items():
        assert state_map[a_parts.anns[a_id]["garment_id"]] == b_parts.anns[b_id]["garment_id"]
    assert min(ious + layer_ious + parts_ious) >= 0.99
    for task, mapping in (("state", state_map), ("layer", layer_map), ("parts", parts_map)):
        a, b = cocos[task]
        for a_id, b_id in mapping.items():
            old, new = a.anns[a_id], b.anns[b_id]
            derived = ("id", "image_id", "garment_id", "segmentation", "area", "bbox")
            assert {k: v for k, v in old.items() if k not in derived} == \
                {k: v for k, v in new.items() if k not in derived}
            assert abs(old["area"] - new["area"]) <= 0.01 * old["area"] + 2
            assert np.allclose(old["bbox"], new["bbox"], atol=1.0)
    assert [len(ious), len(layer_ious), len(parts_ious)] == \
        [len(cocos[t][0].dataset["annotations"]) for t in TASKS]


def test_export_again_and_reimport_gives_the_same_store(tmp_path, db_url):  # noqa: F811
    src = _source(tmp_path / "src")
    args = _db_args(db_url)
    assert run_teelab("import", src, "--workspace", tmp_path / "a", *args).returncode == 0
    assert run_teelab("export", tmp_path / "e1", "--workspace", tmp_path / "a",
                      *args).returncode == 0
    # A second workspace on SQLite, fed from the first one's export.
    assert run_teelab("import", tmp_path / "e1", "--workspace", tmp_path / "b").returncode == 0
    assert run_teelab("export", tmp_path / "e2", "--workspace", tmp_path / "b").returncode == 0
    for task in TASKS:
        first = json.loads(dsf.task_file(tmp_path / "e1", task).read_text())
        second = json.loads(dsf.task_file(tmp_path / "e2", task).read_text())
        assert first["images"] == second["images"]
        strip = [{k: v for k, v in a.items() if k not in ("id", "image_id", "garment_id")}
                 for a in first["annotations"]]
        assert strip == [{k: v for k, v in a.items() if k not in ("id", "image_id", "garment_id")}
                         for a in second["annotations"]]
