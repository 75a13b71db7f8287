"""Class-agnostic garment AP and recall by hidden share (model.eval.occlusion_eval via evaluate)."""

from __future__ import annotations

import numpy as np
from pycocotools import mask as mask_utils

from model.eval.evaluate import evaluate_documents

CATS = [{"id": 1, "name": "flat"}, {"id": 2, "name": "fold-2"}, {"id": 3, "name": "table"}]


def _square(x: int, y: int, side: int = 20, size: int = 100) -> list:
    return [[x, y, x + side, y, x + side, y + side, x, y + side]]


def _rle(x: int, y: int, side: int = 20, size: int = 100) -> dict:
    m = np.zeros((size, size), np.uint8, order="F")
    m[y:y + side, x:x + side] = 1
    rle = mask_utils.encode(m)
    rle["counts"] = rle["counts"].decode()
    return rle


def _docs():
    images = [{"id": 1, "file_name": "a.jpg", "width": 100, "height": 100, "split": "val"}]
    gt = [  # three garments hidden 0 %, 30 % and 60 %, and a table without a fraction
        {"id": 1, "image_id": 1, "category_id": 1, "segmentation": _square(0, 0), "occluded_fraction": 0.0},
        {"id": 2, "image_id": 1, "category_id": 1, "segmentation": _square(40, 0), "occluded_fraction": 0.3},
        {"id": 3, "image_id": 1, "category_id": 1, "segmentation": _square(0, 50), "occluded_fraction": 0.6},
        {"id": 4, "image_id": 1, "category_id": 3, "segmentation": _square(70, 70, 30)},
    ]
    for ann in gt:
        ann.update(iscrowd=0, area=400.0, bbox=[0, 0, 1, 1])
    preds = [  # garment 1 found with the wrong class, garment 2 found at a low score, 3 missed
        {"id": 1, "image_id": 1, "category_id": 2, "segmentation": _rle(0, 0), "score": 0.9},
        {"id": 2, "image_id": 1, "category_id": 1, "segmentation": _rle(40, 0), "score": 0.1},
        {"id": 3, "image_id": 1, "category_id": 3, "segmentation": _rle(70, 70, 30), "score": 0.9},
    ]
    return ({"images": images, "annotations": gt, "categories": CATS},
            {"images": images, "annotations": preds, "categories": CATS})


def test_a_garment_found_with_the_wrong_class_counts_as_found():
    gt, pred = _docs()
    report = evaluate_documents({"state": gt}, {"state": pred}, types={"state": "segment"})
    task = report["tasks"]["state"]
    assert task["segm"]["per_class"]["flat"]["map50"] < 0.5  # the class-aware AP misses it
    garments = task["garments"]
    # Ranked by score: the wrong-class hit (0.9) then the low one (0.1); 2 of 3 found.
    assert 0.6 < garments["segm"]["map50"] < 0.7


def test_recall_counts_proposals_a_person_would_see_by_hidden_share():
    gt, pred = _docs()
    recall = evaluate_documents({"state": gt}, {"state": pred},
                                types={"state": "segment"})["tasks"]["state"]["garments"]["recall_by_occlusion"]
    assert recall["0-25"] == {"garments": 1, "recall": 1.0}
    assert recall["25-50"] == {"garments": 1, "recall": 0.0}  # found, but below the UI's 0.25
    assert recall["50-75"] == {"garments": 1, "recall": 0.0}
    assert recall["75-100"]["garments"] == 0


def test_data_without_fractions_gets_no_garment_block():
    gt, pred = _docs()
    for ann in gt["annotations"]:
        ann.pop("occluded_fraction", None)
    task = evaluate_documents({"state": gt}, {"state": pred}, types={"state": "segment"})["tasks"]["state"]
    assert "garments" not in task
