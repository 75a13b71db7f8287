"""The dataset folder of DESIGN section 3: ``images/`` plus one COCO file per task.

This is the one place that knows the folder's layout, the split rule and the
``labelled`` flag. The labeller writes folders through it; training and evaluation
read them through it.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

from common.errors import TeelabError
from common.files import read_json

IMAGES_DIR = "images"
SPLITS = ("train", "val", "test")
TRAIN_PERCENT = 80
# Grasp points (COCO keypoints, DESIGN section 2) are derived from the other tasks'
# instances by rules, never learnt: their file is not a task for training or mAP.
GRASP_TASK = "grasp"
# A garment's full (amodal) outline, polygons as ``segmentation``, where it is known; the
# visible part is ``segmentation``. Synthetic piles write it on ``state`` annotations.
AMODAL_KEY = "amodal_segmentation"


def task_file(folder: Path, task: str) -> Path:
    return Path(folder) / f"{task}.json"


def default_split(file_name: str) -> str:
    """80 % train, 20 % val, drawn from a hash of the file name so it never moves."""
    bucket = int(hashlib.sha1(file_name.encode("utf-8")).hexdigest()[:8], 16) % 100
    return "train" if bucket < TRAIN_PERCENT else "val"


def image_split(image: dict) -> str:
    split = image.get("split")
    return split if split in SPLITS else default_split(image["file_name"])


def is_labelled(image: dict) -> bool:
    """An image entry without ``"labelled": false`` counts as labelled for its task."""
    return image.get("labelled", True) is not False


def categories(classes: list[str] | tuple[str, ...]) -> list[dict]:
    """COCO categories with ids 1..n in schema order."""
    return [{"id": i + 1, "name": name, "supercategory": "tshirt"} for i, name in enumerate(classes)]


def coco_document(images: list[dict], annotations: list[dict], classes: list[str] | tuple[str, ...],
                  info: dict | None = None) -> dict:
    return {
        "info": info or {"description": "teelab dataset"},
        "licenses": [],
        "images": images,
        "annotations": annotations,
        "categories": categories(classes),
    }


def find_tasks(folder: Path) -> list[str]:
    """Task names with a COCO file in ``folder`` (``export.json``, ``grasp.json`` and the like excluded)."""
    folder = Path(folder)
    names = []
    for path in sorted(folder.glob("*.json")):
        if path.name.startswith(".") or path.stem == GRASP_TASK:
            continue
        head = read_json(path)
        if isinstance(head, dict) and isinstance(head.get("images"), list) \
                and isinstance(head.get("annotations"), list):
            names.append(path.stem)
    return names


def check_dataset_folder(folder: Path, need_images: bool = True) -> list[str]:
    """Validates the layout and returns the tasks found; raises one clear error otherwise."""
    folder = Path(folder)
    if not folder.is_dir():
        raise TeelabError(f"{folder}: no such dataset folder")
    if need_images and not (folder / IMAGES_DIR).is_dir():
        raise TeelabError(f"{folder}: not a dataset folder (no {IMAGES_DIR}/ inside)")
    tasks = find_tasks(folder)
    if not tasks:
        raise TeelabError(f"{folder}: no task file (state.json, layer.json, parts.json, ...)")
    return tasks


def safe_image_path(folder: Path, file_name: str) -> Path:
    """Resolves a COCO ``file_name`` inside ``folder/images``; ``..`` and absolute paths are refused."""
    if not file_name or os.path.isabs(file_name) or ".." in Path(file_name).parts:
        raise TeelabError(f"file name {file_name!r} reaches outside the dataset folder")
    return Path(folder) / IMAGES_DIR / file_name
