"""The shipped checkpoint on the demo photos, which were left out of its training data."""

import cv2
import numpy as np
from pycocotools.coco import COCO

from labeller.demo import DEMO_PHOTOS, SHIPPED_MODEL
from model.checkpoint import checkpoint_paths, read_meta
from model.predictor import Predictor

GROUND_TRUTH = DEMO_PHOTOS.parent / "state.json"


def _best_iou(instances, truth: np.ndarray) -> float:
    best = 0.0
    for instance in instances:
        union = np.logical_or(instance.mask, truth).sum()
        if union:
            best = max(best, np.logical_and(instance.mask, truth).sum() / union)
    return best


def test_shipped_model_finds_the_shirt_in_most_demo_photos():
    coco = COCO(str(GROUND_TRUTH))
    predictor = Predictor(str(SHIPPED_MODEL), device="cpu", conf=0.25)
    found, ious = 0, []
    for image in coco.dataset["images"]:
        photo = cv2.imread(str(DEMO_PHOTOS / image["file_name"]))
        truth = coco.annToMask(coco.loadAnns(coco.getAnnIds(imgIds=image["id"]))[0]).astype(bool)
        state = predictor.predict(photo)[0]["state"]
        iou = _best_iou(state, truth)
        ious.append(iou)
        found += iou >= 0.5
    print(f"demo photos with the shirt found (mask IoU >= 0.5): {found}/{len(ious)}; "
          f"median best IoU {np.median(ious):.3f}")
    assert found >= 0.8 * len(ious)


def test_shipped_checkpoint_is_small_and_describes_itself():
    weights, meta_file = checkpoint_paths(SHIPPED_MODEL)
    assert weights.stat().st_size <= 20_000_000
    meta = read_meta(SHIPPED_MODEL)
    assert [t["name"] for t in meta["tasks"]] == ["state", "layer", "parts"]
    assert meta["scale"] == "n" and meta["metrics"]["tasks"]["state"]["segm"]["map50"] > 0
    # HyCTAS where it matters most, YOLOv8 heads elsewhere: that is what fits in 20 MB.
    assert {t["name"]: t["head"] for t in meta["tasks"]} == {"state": "hyctas", "layer": "yolov8",
                                                            "parts": "yolov8"}
