import contextlib
import copy
import hashlib
import io
from dataclasses import dataclass

import cv2
import numpy as np
import pytest
from pycocotools import mask as mask_utils
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval

from common.errors import TeelabError
from common.files import read_json, write_json_atomic
from model.data import dataset_folder as df
from model.data.data_index import DataWarning
from model.eval.evaluate import (
    evaluate_documents,
    evaluate_folders,
    evaluate_model,
    write_predictions,
)
from model.net.tasks import TaskSpec
from tests.dataset_factory import LAYER, PARTS, STATE, make_dataset

SPECS = [TaskSpec("state", "segment", tuple(STATE)), TaskSpec("layer", "segment", tuple(LAYER)),
         TaskSpec("parts", "segment", tuple(PARTS))]


@dataclass
class FakeInstance:
    class_id: int
    class_name: str
    score: float
    box: tuple
    polygon: np.ndarray | None
    mask: np.ndarray | None


def as_predictions(doc: dict, shift=lambda i: (0.0, 0.0), score=lambda i: 1.0) -> dict:
    """The ground truth as a predictions file, annotation i moved by shift(i)."""
    pred = copy.deepcopy(doc)
    for i, ann in enumerate(pred["annotations"]):
        dx, dy = shift(i)
        ann["bbox"] = [ann["bbox"][0] + dx, ann["bbox"][1] + dy, *ann["bbox"][2:]]
        ann["segmentation"] = [[v + (dx if k % 2 == 0 else dy) for k, v in enumerate(p)]
                               for p in ann["segmentation"]]
        ann["score"] = score(i)
        ann.pop("area", None)
    for img in pred["images"]:
        img.pop("split", None)
    return pred


def direct_cocoeval(gt_path, pred: dict, iou_type: str, img_ids: list[int], cat_ids=None):
    """The plain pycocotools recipe, written out independently of model/eval/evaluate.py."""
    with contextlib.redirect_stdout(io.StringIO()):
        gt = COCO(str(gt_path))
        results = []
        for ann in pred["annotations"]:
            if ann["image_id"] not in img_ids:
                continue
            row = {"image_id": ann["image_id"], "category_id": ann["category_id"], "score": ann["score"]}
            if iou_type == "bbox":
                row["bbox"] = ann["bbox"]
            else:
                row["segmentation"] = gt.annToRLE(ann)
            results.append(row)
        evaluator = COCOeval(gt, gt.loadRes(results), iou_type)
        evaluator.params.imgIds = img_ids
        if cat_ids is not None:
            evaluator.params.catIds = cat_ids
        evaluator.evaluate()
        evaluator.accumulate()
        evaluator.summarize()
    return evaluator.stats


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("gt")
    docs = make_dataset(root, n=8, seed=4, garments=3, splits=["train", "val"])
    return root, docs


def test_perfect_predictions_score_one(data, tmp_path):
    root, docs = data
    for task, doc in docs.items():
        write_json_atomic(tmp_path / f"{task}.json", as_predictions(doc))
    report = evaluate_folders(root, tmp_path, split="all")
    assert set(report["tasks"]) == {"state", "layer", "parts"}
    for task in report["tasks"].values():
        for iou_type in ("segm", "bbox"):
            assert task[iou_type]["map50"] == 1.0 and task[iou_type]["map"] == 1.0
            assert task[iou_type]["per_class"]
            assert all(c == {"map50": 1.0, "map": 1.0} for c in task[iou_type]["per_class"].values())
    assert report["tasks"]["parts"]["images"] == 8


def test_known_map_by_hand():
    """Two images, one box each. One prediction is exact, the other has IoU 0.62 and a
    lower score: AP is 1 at IoU 0.50, 0.55, 0.60 and 51/101 at the seven stricter ones."""
    square, low = [0, 0, 100, 100], [0, 0, 100, 62]

    def poly(b):
        x0, y0, x1, y1 = b
        return [[x0, y0, x1, y0, x1, y1, x0, y1]]

    images = [{"id": i, "file_name": f"{i}.png", "width": 200, "height": 200} for i in (1, 2)]
    gt = df.coco_document(images, [
        {"id": i, "image_id": i, "category_id": 1, "iscrowd": 0, "area": 10000.0,
         "bbox": [0, 0, 100, 100], "segmentation": poly(square)} for i in (1, 2)], ["flat"])
    pred = df.coco_document(images, [
        {"id": 1, "image_id": 1, "category_id": 1, "score": 0.9, "bbox": [0, 0, 100, 100],
         "segmentation": poly(square)},
        {"id": 2, "image_id": 2, "category_id": 1, "score": 0.8, "bbox": [0, 0, 100, 62],
         "segmentation": poly(low)}], ["flat"])
    report = evaluate_documents({"state": gt}, {"state": pred}, split="all")
    expected = (3 * 1.0 + 7 * 51 / 101) / 10
    for iou_type in ("bbox", "segm"):
        scores = report["tasks"]["state"][iou_type]
        assert scores["map50"] == 1.0
        assert scores["map"] == pytest.approx(expected, abs=1e-12)
        assert scores["per_class"]["flat"]["map"] == pytest.approx(expected, abs=1e-12)


def test_shifted_predictions_agree_with_direct_cocoeval(data, tmp_path):
    root, docs = data
    preds = {task: as_predictions(doc, shift=lambda i: (2.5 * (i % 5), -1.5 * (i % 3)),
                                  score=lambda i: 0.3 + 0.07 * (i % 10))
             for task, doc in docs.items()}
    for task, pred in preds.items():
        write_json_atomic(tmp_path / f"{task}.json", pred)
    report = evaluate_folders(root, tmp_path, split="val")
    for task, doc in docs.items():
        val_ids = [img["id"] for img in doc["images"] if img["split"] == "val"]
        for iou_type in ("bbox", "segm"):
            ours = report["tasks"][task][iou_type]
            stats = direct_cocoeval(root / f"{task}.json", preds[task], iou_type, val_ids)
            assert (ours["map"], ours["map50"]) == (stats[0], stats[1])
            assert 0.0 < ours["map"] < 1.0
            names = {c["name"]: c["id"] for c in doc["categories"]}
            for name, per_class in ours["per_class"].items():
                one = direct_cocoeval(root / f"{task}.json", preds[task], iou_type, val_ids, [names[name]])
                assert (per_class["map"], per_class["map50"]) == (one[0], one[1])


def test_empty_predictions_score_zero(data, tmp_path):
    root, docs = data
    for task, doc in docs.items():
        write_json_atomic(tmp_path / f"{task}.json", {**as_predictions(doc), "annotations": []})
    report = evaluate_folders(root, tmp_path, split="val", tasks=["state"])
    assert list(report["tasks"]) == ["state"]
    assert report["tasks"]["state"]["segm"]["map"] == 0.0 and report["tasks"]["state"]["bbox"]["map50"] == 0.0


def test_unlabelled_images_are_left_out(tmp_path):
    gt_dir, pred_dir = tmp_path / "gt", tmp_path / "pred"
    docs = make_dataset(gt_dir, n=3, tasks=("state",))
    pred = as_predictions(docs["state"])
    pred["annotations"] = [a for a in pred["annotations"] if a["image_id"] != 2]
    pred_dir.mkdir()
    write_json_atomic(pred_dir / "state.json", pred)
    assert evaluate_folders(gt_dir, pred_dir, split="all")["tasks"]["state"]["bbox"]["map"] < 1.0
    gt = docs["state"]
    gt["images"][1]["labelled"] = False
    write_json_atomic(gt_dir / "state.json", gt)
    report = evaluate_folders(gt_dir, pred_dir, split="all")
    assert report["tasks"]["state"]["bbox"]["map"] == 1.0 and report["tasks"]["state"]["images"] == 2


def test_bad_predictions_are_named(data, tmp_path):
    root, docs = data
    pred = as_predictions(docs["state"])
    del pred["annotations"][3]["score"]
    write_json_atomic(tmp_path / "state.json", pred)
    with pytest.raises(TeelabError, match="annotation .* has no score"):
        evaluate_folders(root, tmp_path, split="all")
    pred = as_predictions(docs["state"])
    pred["images"][0]["width"] = 999
    write_json_atomic(tmp_path / "state.json", pred)
    with pytest.raises(TeelabError, match="img_000.png is 999x120"):
        evaluate_folders(root, tmp_path, split="all")
    with pytest.raises(TeelabError, match="no task file for layer"):
        evaluate_folders(root, tmp_path, tasks=["layer"])


def _instances(doc: dict, as_mask: bool) -> dict[int, list[FakeInstance]]:
    """Perfect Predictor output per image id, from the ground-truth polygons."""
    sizes = {img["id"]: (img["height"], img["width"]) for img in doc["images"]}
    names = {c["id"]: c["name"] for c in doc["categories"]}
    out: dict[int, list[FakeInstance]] = {img["id"]: [] for img in doc["images"]}
    for ann in doc["annotations"]:
        h, w = sizes[ann["image_id"]]
        x, y, bw, bh = ann["bbox"]
        polygon = np.asarray(ann["segmentation"][0], np.float32).reshape(-1, 2)
        rle = mask_utils.merge(mask_utils.frPyObjects(ann["segmentation"], h, w))
        mask = mask_utils.decode(rle).astype(bool) if as_mask else None
        out[ann["image_id"]].append(FakeInstance(ann["category_id"] - 1, names[ann["category_id"]], 0.9,
                                                 (x, y, x + bw, y + bh), polygon, mask))
    return out


@pytest.mark.parametrize("as_mask", [True, False])
def test_write_predictions_round_trip(data, tmp_path, as_mask):
    root, docs = data
    per_task = {task: _instances(doc, as_mask) for task, doc in docs.items()}
    images = docs["state"]["images"]
    results = [{task: per_task[task][img["id"]] for task in docs} for img in images]
    paths = write_predictions(tmp_path, [img["file_name"] for img in images],
                              [(img["height"], img["width"]) for img in images], results, SPECS, fps=12.5)
    assert sorted(p.name for p in paths) == ["layer.json", "parts.json", "state.json"]
    written = read_json(tmp_path / "state.json")
    segmentation = written["annotations"][0]["segmentation"]
    assert isinstance(segmentation, dict) == as_mask
    report = evaluate_folders(root, tmp_path, split="val")
    assert report["fps"] == 12.5
    for task in report["tasks"].values():
        assert task["segm"]["map"] == 1.0 and task["bbox"]["map"] == 1.0


def test_evaluate_model_runs_a_predictor_and_skips_corrupt_images(tmp_path):
    docs = make_dataset(tmp_path, n=4, splits=["val"])
    by_image = {task: _instances(doc, True) for task, doc in docs.items()}
    keyed = {}
    for img in docs["state"]["images"]:
        pixels = cv2.imread(str(tmp_path / "images" / img["file_name"]))
        keyed[hashlib.sha1(pixels.tobytes()).hexdigest()] = {t: by_image[t][img["id"]] for t in docs}
    (tmp_path / "images" / "img_002.png").write_bytes(b"broken")

    def predict(images):
        return [keyed[hashlib.sha1(image.tobytes()).hexdigest()] for image in images]

    with pytest.warns(DataWarning, match="img_002.png"):
        report = evaluate_model(predict, SPECS, tmp_path, split="val", out=tmp_path / "pred")
    assert report["fps"] > 0 and report["tasks"]["state"]["images"] == 3
    assert all(t["segm"]["map"] == 1.0 for t in report["tasks"].values())
    assert len(read_json(tmp_path / "pred" / "parts.json")["images"]) == 3
    with pytest.raises(TeelabError, match="the model has no task pose"):
        evaluate_model(predict, SPECS, tmp_path, tasks=["pose"])
