"""Reads a dataset folder (DESIGN section 3) into picklable per-image records.

One :class:`IndexedImage` per image of the chosen split holds, per task, whether the image
is labelled for it and its :class:`~model.data.label_geometry.Label` list. A task whose file is
missing, an image that a task file does not list, and an image entry with
``"labelled": false`` are all "not labelled" for that task. Images that cannot be read
(missing, not an image, a file name that leaves the folder) are skipped with a
:class:`DataWarning` that names the file.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from pycocotools import mask as mask_utils

from common.errors import TeelabError
from common.files import read_json
from model.data import dataset_folder as df
from model.data.label_geometry import Label, parse_segmentation
from model.net.tasks import TaskSpec

SPLIT_CHOICES = (*df.SPLITS, "all")


class DataWarning(UserWarning):
    """A file of the dataset was skipped; the message names it and says why."""


def warn_skipped(path: Path | str, reason: str) -> None:
    warnings.warn(f"{path}: {reason}; skipped", DataWarning, stacklevel=3)


@dataclass
class IndexedImage:
    """One image and its labels per task, in original pixels."""

    file_name: str
    path: str
    image_id: int
    width: int
    height: int
    split: str
    labelled: dict[str, bool] = field(default_factory=dict)
    labels: dict[str, list[Label]] = field(default_factory=dict)


def specs_from_folder(folder: Path, tasks: list[str] | None = None) -> list[TaskSpec]:
    """TaskSpecs read from the task files: classes in category-id order, type from the shapes.

    A task is ``pose`` if its categories name keypoints, ``detect`` if no annotation has a
    segmentation, and ``segment`` otherwise (an empty file counts as segment).
    """
    found = df.check_dataset_folder(folder, need_images=False)
    names = tasks or found
    missing = [name for name in names if name not in found]
    if missing:
        raise TeelabError(f"{folder}: no task file for {', '.join(missing)} (found: {', '.join(found)})")
    specs = []
    for name in names:
        doc = read_json(df.task_file(folder, name))
        cats = sorted(doc.get("categories", []), key=lambda c: c["id"])
        keypoints = next((c["keypoints"] for c in cats if c.get("keypoints")), None)
        if keypoints:
            specs.append(TaskSpec(name, "pose", tuple(c["name"] for c in cats),
                                  kpt_shape=(len(keypoints), 3)))
            continue
        anns = doc.get("annotations", [])
        kind = "segment" if not anns or any(a.get("segmentation") for a in anns) else "detect"
        specs.append(TaskSpec(name, kind, tuple(c["name"] for c in cats)))
    return specs


def readable_image(path: Path) -> str | None:
    """Cheap up-front check (the header, not a full decode); returns why not, or None."""
    if not path.is_file():
        return "image file is missing"
    if path.stat().st_size == 0:
        return "image file is empty"
    if not cv2.haveImageReader(str(path)):
        return "not an image OpenCV can read"
    return None


def _class_map(doc: dict, spec: TaskSpec, path: Path) -> dict[int, int]:
    """COCO category id -> 0-based class index of ``spec``, matched by name."""
    index = {name: i for i, name in enumerate(spec.classes)}
    mapping = {}
    for cat in doc.get("categories", []):
        if cat.get("name") not in index:
            raise TeelabError(f"{path}: category {cat.get('name')!r} is not a class of task "
                              f"{spec.name} ({', '.join(spec.classes)})")
        mapping[int(cat["id"])] = index[cat["name"]]
    return mapping


def parse_annotation(ann: dict, cls: int, height: int, width: int) -> Label | None:
    """One COCO annotation as a :class:`Label`; None for crowd regions and empty shapes."""
    if ann.get("iscrowd"):
        return None
    polygons, rle = parse_segmentation(ann.get("segmentation"), height, width)
    if polygons:
        stacked = np.concatenate(polygons)
        box = np.concatenate([stacked.min(axis=0), stacked.max(axis=0)])
    elif rle is not None:
        x, y, w, h = mask_utils.toBbox(rle)
        box = np.array([x, y, x + w, y + h])
    elif ann.get("bbox"):
        x, y, w, h = ann["bbox"]
        box = np.array([x, y, x + w, y + h])
    else:
        return None
    keypoints = None
    if ann.get("keypoints"):
        keypoints = np.asarray(ann["keypoints"], dtype=np.float32).reshape(-1, 3)
    garment = ann.get("garment_id")
    return Label(cls=cls, ann_id=int(ann.get("id", -1)), box=box.astype(np.float32),
                 polygons=polygons, rle=rle, keypoints=keypoints,
                 garment_id=int(garment) if garment is not None else None)


def _task_tables(folder: Path, spec: TaskSpec):
    """``(images by file_name, labels by image id)`` of one task file, or None if absent."""
    path = df.task_file(folder, spec.name)
    if not path.is_file():
        return None
    doc = read_json(path)
    if not isinstance(doc, dict) or not isinstance(doc.get("images"), list):
        raise TeelabError(f"{path}: not a COCO instances file (no images list)")
    classes = _class_map(doc, spec, path)
    images = {img["file_name"]: img for img in doc["images"]}
    sizes = {img["id"]: (int(img.get("height", 0)), int(img.get("width", 0))) for img in doc["images"]}
    labels: dict[int, list[Label]] = {}
    for ann in doc.get("annotations", []):
        if ann.get("category_id") not in classes:
            raise TeelabError(f"{path}: annotation {ann.get('id')} has unknown category_id "
                              f"{ann.get('category_id')}")
        height, width = sizes.get(ann.get("image_id"), (0, 0))
        label = parse_annotation(ann, classes[ann["category_id"]], height, width)
        if label is not None:
            labels.setdefault(ann["image_id"], []).append(label)
    return images, labels


def index_dataset(folder: Path, specs: list[TaskSpec], split: str | None = "train") -> list[IndexedImage]:
    """Every readable image of ``split`` ("all" or None: every split) with its labels per task."""
    folder = Path(folder)
    df.check_dataset_folder(folder)
    if split not in (*SPLIT_CHOICES, None):
        raise TeelabError(f"split must be one of {', '.join(SPLIT_CHOICES)}, got {split!r}")
    tables = {spec.name: _task_tables(folder, spec) for spec in specs}
    if all(table is None for table in tables.values()):
        raise TeelabError(f"{folder}: no task file for {', '.join(s.name for s in specs)}")
    # The first task file that lists an image gives its id, size and split.
    entries: dict[str, dict] = {}
    for table in tables.values():
        for name, image in (table[0] if table else {}).items():
            entries.setdefault(name, image)
    records = []
    for name, image in entries.items():
        if split not in ("all", None) and df.image_split(image) != split:
            continue
        try:
            path = df.safe_image_path(folder, name)
        except TeelabError as exc:
            warn_skipped(name, str(exc))
            continue
        problem = readable_image(path)
        if problem:
            warn_skipped(path, problem)
            continue
        record = IndexedImage(file_name=name, path=str(path), image_id=int(image["id"]),
                             width=int(image.get("width", 0)), height=int(image.get("height", 0)),
                             split=df.image_split(image))
        for task, table in tables.items():
            entry = table[0].get(name) if table else None
            record.labelled[task] = entry is not None and df.is_labelled(entry)
            record.labels[task] = table[1].get(entry["id"], []) if record.labelled[task] else []
        records.append(record)
    return records


def garment_boxes(folder: Path, garment_task: str, records: list[IndexedImage],
                  exclude_classes: tuple[str, ...] = ()) -> dict[str, list[tuple[int, np.ndarray]]]:
    """Per file name, ``(annotation id, xyxy box)`` of each garment in ``garment_task``'s file."""
    path = df.task_file(folder, garment_task)
    if not path.is_file():
        raise TeelabError(f"{folder}: cropped parts need the garments of {path.name}, which is missing")
    doc = read_json(path)
    names = {cat["id"]: cat.get("name") for cat in doc.get("categories", [])}
    file_of = {img["id"]: img["file_name"] for img in doc.get("images", [])}
    wanted = {record.file_name for record in records}
    boxes: dict[str, list[tuple[int, np.ndarray]]] = {}
    for ann in doc.get("annotations", []):
        name = file_of.get(ann.get("image_id"))
        if name not in wanted or names.get(ann.get("category_id")) in exclude_classes:
            continue
        label = parse_annotation(ann, 0, 0, 0)
        if label is not None:
            boxes.setdefault(name, []).append((label.ann_id, label.box))
    return boxes
