"""COCO mAP per task with ``pycocotools.cocoeval.COCOeval``, for segm and bbox.

Ground truth is a dataset folder; predictions are a predictions folder (DESIGN section
3: the same COCO shape with a ``score`` on every annotation, matched to the ground truth
by ``file_name``). Images outside the split, images whose task entry says
``"labelled": false`` and ground-truth images the predictions do not list are left out
of that task's score. The numbers are COCOeval's own: ``map`` is its AP at IoU
0.50:0.95 (area "all", 100 detections), ``map50`` its AP at IoU 0.50, per class read
from ``eval['precision']`` the way ``summarize`` reads it.

Predictions are written (:func:`write_predictions`) with compressed-RLE masks (counts
as an ASCII string) when an instance has a mask, else with its polygon.
"""

from __future__ import annotations

import contextlib
import copy
import io
import time
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path

import cv2
import numpy as np
from pycocotools import mask as mask_utils
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval
from tqdm import tqdm

from common.errors import TeelabError
from common.files import read_json, write_json_atomic
from model.data import dataset_folder as df
from model.data.data_index import DataWarning, index_dataset, warn_skipped
from model.eval import occlusion_eval
from model.net.tasks import TaskSpec

IOU_TYPES = {"segment": ("segm", "bbox"), "detect": ("bbox",), "pose": ("bbox",)}


def _quiet_coco(doc: dict) -> COCO:
    coco = COCO()
    coco.dataset = doc
    with contextlib.redirect_stdout(io.StringIO()):
        coco.createIndex()
    return coco


def _has_segmentation(doc: dict) -> bool:
    return any(a.get("segmentation") for a in doc.get("annotations", []))


def _ground_truth(doc: dict, split: str | None, files: set[str] | None) -> dict:
    """The task file cut down to the scored images; missing ``iscrowd``/``area``/``bbox`` filled."""
    images = [img for img in doc.get("images", [])
              if (split in (None, "all") or df.image_split(img) == split) and df.is_labelled(img)
              and (files is None or img["file_name"] in files)]
    for img in images:
        if not isinstance(img.get("height"), int) or not isinstance(img.get("width"), int):
            raise TeelabError(f"image {img.get('file_name')!r} has no integer width and height")
    keep = {img["id"] for img in images}
    sizes = {img["id"]: (img["height"], img["width"]) for img in images}
    annotations = []
    for ann in doc.get("annotations", []):
        if ann.get("image_id") not in keep:
            continue
        ann = dict(ann)
        ann.setdefault("iscrowd", 0)
        seg = ann.get("segmentation")
        rle = segmentation_rle(seg, *sizes[ann["image_id"]]) if seg else None
        if "bbox" not in ann and rle is not None:
            ann["bbox"] = mask_utils.toBbox(rle).tolist()
        if "area" not in ann:
            ann["area"] = float(mask_utils.area(rle)) if rle is not None else float(ann["bbox"][2] * ann["bbox"][3])
        annotations.append(ann)
    return {"info": doc.get("info", {}), "images": images, "annotations": annotations,
            "categories": doc.get("categories", [])}


def segmentation_rle(segmentation, height: int, width: int) -> dict:
    """Polygons, uncompressed or compressed RLE -> one compressed RLE of an ``height x width`` image."""
    if isinstance(segmentation, dict):
        if isinstance(segmentation.get("counts"), list):
            return mask_utils.frPyObjects(segmentation, height, width)
        return segmentation
    polygons = [p for p in segmentation if len(p) >= 6]
    if not polygons:
        return mask_utils.encode(np.zeros((height, width), np.uint8, order="F"))
    return mask_utils.merge(mask_utils.frPyObjects(polygons, height, width))


def _results(pred_doc: dict, gt: dict, where: str) -> dict[str, list[dict]]:
    """Prediction annotations as COCO result lists per IoU type, on the ground truth's ids."""
    gt_images = {img["file_name"]: img for img in gt["images"]}
    gt_cats = {c["name"]: c["id"] for c in gt["categories"]}
    pred_cats = {c["id"]: c.get("name") for c in pred_doc.get("categories", [])}
    image_of = {}
    for img in pred_doc.get("images", []):
        target = gt_images.get(img["file_name"])
        if target is None:
            continue
        if (img.get("width"), img.get("height")) not in ((target["width"], target["height"]), (None, None)):
            raise TeelabError(f"{where}: {img['file_name']} is {img.get('width')}x{img.get('height')} "
                              f"in the predictions but {target['width']}x{target['height']} in the data")
        image_of[img["id"]] = target
    segm, bbox = [], []
    for ann in pred_doc.get("annotations", []):
        target = image_of.get(ann.get("image_id"))
        if target is None:
            continue
        if "score" not in ann:
            raise TeelabError(f"{where}: annotation {ann.get('id')} has no score")
        name = pred_cats.get(ann.get("category_id"))
        category = gt_cats.get(name) if name is not None else ann.get("category_id")
        if category is None:
            raise TeelabError(f"{where}: category {name!r} is not in the ground truth "
                              f"({', '.join(gt_cats)})")
        base = {"image_id": target["id"], "category_id": category, "score": float(ann["score"])}
        rle = None
        if ann.get("segmentation"):
            rle = segmentation_rle(ann["segmentation"], target["height"], target["width"])
            if list(rle["size"]) != [target["height"], target["width"]]:
                raise TeelabError(f"{where}: annotation {ann.get('id')} has a mask of size "
                                  f"{rle['size']} on a {target['height']}x{target['width']} image")
            segm.append({**base, "segmentation": rle})
        box = ann.get("bbox") or (mask_utils.toBbox(rle).tolist() if rle is not None else None)
        if box is not None:
            bbox.append({**base, "bbox": [float(v) for v in box]})
    return {"segm": segm, "bbox": bbox}


def coco_scores(gt: COCO, results: list[dict], iou_type: str) -> dict:
    """``{"map50", "map", "per_class": {name: {"map50", "map"}}}`` of one COCOeval run.

    An empty ``results`` list scores 0 (COCO's ``loadRes`` cannot take one). Classes
    without ground truth in the scored images are left out of ``per_class``.
    """
    with contextlib.redirect_stdout(io.StringIO()):
        if results:
            dt = gt.loadRes(copy.deepcopy(results))
        else:
            dt = _quiet_coco({"images": list(gt.dataset["images"]), "annotations": [],
                              "categories": copy.deepcopy(gt.dataset["categories"])})
        evaluator = COCOeval(gt, dt, iou_type)
        evaluator.params.imgIds = sorted(gt.getImgIds())
        evaluator.evaluate()
        evaluator.accumulate()
    params = evaluator.params
    # precision: (IoU thresholds, recall points, classes, area ranges, max detections).
    precision = evaluator.eval["precision"][:, :, :, params.areaRngLbl.index("all"), -1]
    at50 = np.flatnonzero(params.iouThrs == 0.5)[0]
    names = {c["id"]: c["name"] for c in gt.dataset["categories"]}
    per_class = {}
    for k, cat_id in enumerate(params.catIds):
        if (precision[:, :, k] > -1).any():
            per_class[names[cat_id]] = {"map50": _mean_valid(precision[at50, :, k]),
                                        "map": _mean_valid(precision[:, :, k])}
    return {"map50": _mean_valid(precision[at50]), "map": _mean_valid(precision), "per_class": per_class}


def _mean_valid(values: np.ndarray) -> float:
    """Mean over the entries COCOeval filled in (-1 marks "no ground truth"), as ``summarize``."""
    valid = values[values > -1]
    return float(np.mean(valid)) if valid.size else 0.0


def evaluate_task(gt_doc: dict, pred_doc: dict, iou_types: Sequence[str], split: str | None = "val",
                  where: str = "predictions") -> dict:
    """Scores one task; ``{iou_type: coco_scores(...), "images": n, "instances": m}``."""
    predicted = {img["file_name"] for img in pred_doc.get("images", [])}
    gt_all = _ground_truth(gt_doc, split, None)
    gt = _ground_truth(gt_doc, split, predicted)
    missing = len(gt_all["images"]) - len(gt["images"])
    if missing:
        warnings.warn(f"{where}: {missing} scored image(s) have no entry in the predictions; "
                      "left out", DataWarning, stacklevel=2)
    out: dict = {"images": len(gt["images"]), "instances": len(gt["annotations"])}
    results = _results(pred_doc, gt, where)
    coco = _quiet_coco(gt)
    empty = {"map50": 0.0, "map": 0.0, "per_class": {}}
    for iou_type in iou_types:
        out[iou_type] = coco_scores(coco, results[iou_type], iou_type) if gt["images"] else dict(empty)
    if gt["images"] and occlusion_eval.has_fractions(gt):
        out["garments"] = _garment_scores(gt, results, iou_types)
    return out


def _garment_scores(gt: dict, results: dict[str, list[dict]], iou_types: Sequence[str]) -> dict:
    """Class-agnostic AP and recall by hidden share (see :mod:`model.eval.occlusion_eval`)."""
    gt_one, merged = occlusion_eval.agnostic(gt, results)
    coco = _quiet_coco(gt_one)
    scores: dict = {}
    for iou_type in iou_types:
        full = coco_scores(coco, merged[iou_type], iou_type)
        scores[iou_type] = {"map50": full["map50"], "map": full["map"]}
    if "segm" in iou_types:
        sizes = {img["id"]: (img["height"], img["width"]) for img in gt["images"]}
        scores["recall_by_occlusion"] = occlusion_eval.recall_by_occlusion(
            gt, results["segm"], lambda ann: segmentation_rle(ann["segmentation"], *sizes[ann["image_id"]]))
        scores["recall_conf"] = occlusion_eval.RECALL_CONF
    return scores


def _iou_types(spec_type: str, gt_doc: dict) -> tuple[str, ...]:
    if spec_type == "segment" and not _has_segmentation(gt_doc):
        return ("bbox",)
    return IOU_TYPES[spec_type]


def evaluate_documents(gt_docs: dict[str, dict], pred_docs: dict[str, dict], split: str | None = "val",
                       types: dict[str, str] | None = None, fps: float = 0.0, where: str = "predictions") -> dict:
    """The ``eval`` JSON of DESIGN section 5 from COCO documents keyed by task name."""
    tasks = {}
    for name, gt_doc in gt_docs.items():
        kind = (types or {}).get(name) or ("segment" if _has_segmentation(gt_doc) else "detect")
        tasks[name] = evaluate_task(gt_doc, pred_docs[name], _iou_types(kind, gt_doc), split,
                                    f"{where}/{name}.json")
    return {"tasks": tasks, "fps": float(fps)}


def evaluate_folders(data: Path, predictions: Path, split: str | None = "val",
                     tasks: list[str] | None = None) -> dict:
    """Scores a predictions folder against a dataset folder (tasks present in both)."""
    gt_tasks = df.check_dataset_folder(Path(data))
    pred_tasks = df.check_dataset_folder(Path(predictions), need_images=False)
    names = tasks or [t for t in gt_tasks if t in pred_tasks]
    for name in names:
        for folder, found in ((data, gt_tasks), (predictions, pred_tasks)):
            if name not in found:
                raise TeelabError(f"{folder}: no task file for {name} (found: {', '.join(found)})")
    if not names:
        raise TeelabError(f"{predictions}: no task in common with {data} "
                          f"({', '.join(pred_tasks)} vs {', '.join(gt_tasks)})")
    gt_docs = {n: read_json(df.task_file(data, n)) for n in names}
    pred_docs = {n: read_json(df.task_file(predictions, n)) for n in names}
    fps = next((d.get("info", {}).get("fps") for d in pred_docs.values() if d.get("info", {}).get("fps")), 0.0)
    conf = max((d.get("info", {}).get("conf") or 0.0 for d in pred_docs.values()), default=0.0)
    if conf > 0.01:
        warnings.warn(f"{predictions}: predicted at conf {conf:g}; mAP also counts the low-score "
                      "tail, so `predict --conf 0.001` gives the numbers `eval --weights` gives",
                      DataWarning, stacklevel=2)
    return evaluate_documents(gt_docs, pred_docs, split, fps=fps, where=str(predictions))


def _instance_annotation(inst, task_type: str, height: int, width: int) -> dict:
    x1, y1, x2, y2 = (float(v) for v in inst.box)
    ann = {"category_id": int(inst.class_id) + 1, "bbox": [x1, y1, x2 - x1, y2 - y1],
           "score": float(inst.score), "iscrowd": 0, "area": (x2 - x1) * (y2 - y1)}
    if task_type == "segment":
        # The Predictor's Instance makes its RLE from its box's window; read it first.
        rle = getattr(inst, "rle", None)
        mask = getattr(inst, "mask", None) if rle is None else None
        polygon = getattr(inst, "polygon", None) if rle is None else None
        if rle is not None or mask is not None:
            if rle is None:
                rle = mask_utils.encode(np.asfortranarray(np.asarray(mask, dtype=np.uint8)))
            ann["segmentation"] = {"size": [int(v) for v in rle["size"]], "counts": rle["counts"].decode("ascii")}
            ann["area"] = float(mask_utils.area(rle))
        elif polygon is not None and len(polygon) >= 3:
            flat = [float(v) for v in np.asarray(polygon, dtype=np.float64).reshape(-1)]
            ann["segmentation"] = [flat]
            ann["area"] = float(mask_utils.area(segmentation_rle([flat], height, width)))
    keypoints = getattr(inst, "keypoints", None)
    if keypoints is not None:
        ann["keypoints"] = [float(v) for v in np.asarray(keypoints).reshape(-1)]
        ann["num_keypoints"] = int((np.asarray(keypoints).reshape(-1, 3)[:, 2] > 0).sum())
    garment = getattr(inst, "garment_id", None)
    if garment is not None:
        ann["garment_id"] = int(garment)
    return ann


class PredictionCollector:
    """Builds one predictions COCO document per task, image by image.

    Each image's instances become annotations (masks as compressed RLE) as soon as they
    are added, so a long run never holds more than one batch of full-size masks.
    """

    def __init__(self, specs: Sequence[TaskSpec], info: dict | None = None) -> None:
        self.specs, self.info = list(specs), dict(info or {})
        self.images: list[dict] = []
        self.annotations: dict[str, list[dict]] = {spec.name: [] for spec in self.specs}

    def add(self, file_name: str, image_size: tuple[int, int], per_task: dict) -> None:
        """One image: its ``file_name``, (height, width) and ``{task: [Instance]}``."""
        height, width = (int(v) for v in image_size)
        image = {"id": len(self.images) + 1, "file_name": file_name, "height": height, "width": width}
        self.images.append(image)
        for spec in self.specs:
            annotations = self.annotations[spec.name]
            for inst in per_task.get(spec.name, []):
                ann = _instance_annotation(inst, spec.type, height, width)
                annotations.append({"id": len(annotations) + 1, "image_id": image["id"], **ann})

    def documents(self) -> dict[str, dict]:
        info = {"description": "teelab predictions", **self.info}
        return {spec.name: df.coco_document([dict(img) for img in self.images],
                                            self.annotations[spec.name], spec.classes, info=dict(info))
                for spec in self.specs}


def prediction_documents(file_names: Sequence[str], image_sizes: Sequence[tuple[int, int]],
                         results: Sequence[dict], specs: Sequence[TaskSpec],
                         info: dict | None = None) -> dict[str, dict]:
    """One predictions COCO document per task; ``image_sizes`` are (height, width)."""
    if not len(file_names) == len(image_sizes) == len(results):
        raise ValueError("file_names, image_sizes and results must have one entry per image")
    collector = PredictionCollector(specs, info)
    for name, size, per_task in zip(file_names, image_sizes, results, strict=True):
        collector.add(name, size, per_task)
    return collector.documents()


def write_predictions(out: Path, file_names: Sequence[str], image_sizes: Sequence[tuple[int, int]],
                      results: Sequence[dict], specs: Sequence[TaskSpec], fps: float | None = None,
                      info: dict | None = None) -> list[Path]:
    """Writes ``out/<task>.json`` predictions files (no images); returns their paths.

    ``info`` (e.g. the weights, conf and imgsz used) goes into each file's ``info``."""
    info = {**(info or {}), **({"fps": float(fps)} if fps else {})}
    return write_documents(out, prediction_documents(file_names, image_sizes, results, specs, info))


def write_documents(out: Path, docs: dict[str, dict]) -> list[Path]:
    """Writes ``out/<task>.json`` for each document (atomically); returns their paths."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, doc in docs.items():
        path = df.task_file(out, name)
        write_json_atomic(path, doc)
        paths.append(path)
    return paths


def evaluate_model(predict: Callable[[list[np.ndarray]], list[dict]], specs: Sequence[TaskSpec],
                   data: Path, split: str | None = "val", tasks: list[str] | None = None,
                   batch: int = 8, out: Path | None = None, max_images: int | None = None) -> dict:
    """Runs ``predict`` (BGR images -> per-image ``{task: [Instance]}``) over a split and scores it.

    ``fps`` counts images per second of ``predict`` alone (pre- and post-processing
    included, image decoding not). Unreadable images are skipped with a warning.
    ``out``, if given, also receives the predictions folder. ``max_images`` scores only
    the split's first images by file name (a cheap check during training).
    """
    known = {s.name: s for s in specs}
    missing = [t for t in (tasks or []) if t not in known]
    if missing:
        raise TeelabError(f"the model has no task {', '.join(missing)} (it has: {', '.join(known)})")
    present = df.check_dataset_folder(Path(data))
    absent = [t for t in (tasks or []) if t not in present]
    if absent:
        raise TeelabError(f"{data}: no task file for {', '.join(absent)} (found: {', '.join(present)})")
    chosen = [known[t] for t in (tasks or [n for n in known if n in present])]
    if not chosen:
        raise TeelabError(f"{data}: no task file for the model's tasks ({', '.join(known)})")
    records = index_dataset(Path(data), chosen, split)
    if max_images is not None:
        records = sorted(records, key=lambda r: r.file_name)[:max_images]
    collector, elapsed = PredictionCollector(chosen), 0.0
    for start in tqdm(range(0, len(records), batch), desc="eval", unit="batch", leave=False):
        images, kept = [], []
        for record in records[start:start + batch]:
            image = cv2.imread(record.path, cv2.IMREAD_COLOR)
            if image is None:
                warn_skipped(record.path, "cannot be decoded")
                continue
            images.append(image)
            kept.append(record)
        if not images:
            continue
        tick = time.perf_counter()
        results = predict(images)
        elapsed += time.perf_counter() - tick
        for record, image, per_task in zip(kept, images, results, strict=True):
            collector.add(record.file_name, image.shape[:2], per_task)
    fps = len(collector.images) / elapsed if elapsed > 0 else 0.0
    collector.info["fps"] = fps
    pred_docs = collector.documents()
    if out is not None:
        write_documents(out, pred_docs)
    gt_docs = {s.name: read_json(df.task_file(data, s.name)) for s in chosen}
    if max_images is not None:
        scored = {r.file_name for r in records}
        gt_docs = {name: {**doc, "images": [i for i in doc.get("images", []) if i["file_name"] in scored]}
                   for name, doc in gt_docs.items()}
    return evaluate_documents(gt_docs, pred_docs, split, types={s.name: s.type for s in chosen}, fps=fps,
                              where="model")
