"""Small dataset folders for tests: coloured polygons drawn with OpenCV, labels exact."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from common.files import write_json_atomic
from model.data import dataset_folder as df

STATE = ["flat", "strip", "fold-2", "fold-4", "fold-s", "stack", "table"]
LAYER = ["top", "occluded"]
PARTS = ["collar", "sleeve", "top-half", "bottom-half"]


def _flat(points) -> list[float]:
    return [float(v) for xy in points for v in xy]


def _box(points) -> list[float]:
    pts = np.asarray(points, dtype=float)
    x0, y0 = pts.min(axis=0)
    x1, y1 = pts.max(axis=0)
    return [x0, y0, x1 - x0, y1 - y0]


def garment_polygon(rng: np.random.Generator, width: int, height: int) -> list[tuple[float, float]]:
    """A slightly skewed quadrilateral well inside the image."""
    w = rng.uniform(0.25, 0.4) * width
    h = rng.uniform(0.25, 0.4) * height
    x = rng.uniform(0.05 * width, width - w - 0.05 * width)
    y = rng.uniform(0.05 * height, height - h - 0.05 * height)
    skew = rng.uniform(-0.1, 0.1) * w
    return [(x + skew, y), (x + w + skew, y), (x + w, y + h), (x, y + h)]


def make_dataset(root: Path, n: int = 4, size: tuple[int, int] = (120, 160), garments: int = 2,
                 seed: int = 0, splits: list[str] | None = None, tasks=("state", "layer", "parts"),
                 unlabelled: dict[str, set[int]] | None = None) -> dict:
    """Writes ``root/images`` and one COCO file per task; returns the documents by task.

    Garments do not overlap (each gets its own horizontal band), so every label is exact.
    ``unlabelled[task]`` holds image indices written with ``"labelled": false``.
    """
    root = Path(root)
    (root / "images").mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    height, width = size
    images, state, layer, parts = [], [], [], []
    ann_id = part_id = 1
    for i in range(n):
        name = f"img_{i:03d}.png"
        canvas = np.full((height, width, 3), (40, 90, 140), np.uint8)
        entry = {"id": i + 1, "file_name": name, "width": width, "height": height}
        if splits:
            entry["split"] = splits[i % len(splits)]
        images.append(entry)
        band = width // garments
        for g in range(garments):
            poly = [(x / garments + g * band, y) for x, y in garment_polygon(rng, width, height)]
            colour = tuple(int(c) for c in rng.integers(120, 255, size=3))
            cv2.fillPoly(canvas, [np.round(np.array(poly)).astype(np.int32)], colour)
            cls = int(rng.integers(1, 7))
            common = {"image_id": i + 1, "iscrowd": 0, "segmentation": [_flat(poly)], "bbox": _box(poly),
                      "area": float(cv2.contourArea(np.array(poly, np.float32)))}
            state.append({"id": ann_id, "category_id": cls, **common})
            layer.append({"id": ann_id, "category_id": 1, **common})
            (x0, y0), (x1, y1) = np.min(poly, axis=0), np.max(poly, axis=0)
            mid = (y0 + y1) / 2
            for part_cls, (a, b) in ((3, (y0, mid)), (4, (mid, y1))):
                rect = [(x0, a), (x1, a), (x1, b), (x0, b)]
                parts.append({"id": part_id, "image_id": i + 1, "category_id": part_cls, "iscrowd": 0,
                              "segmentation": [_flat(rect)], "bbox": _box(rect),
                              "area": (x1 - x0) * (b - a), "garment_id": ann_id})
                part_id += 1
            ann_id += 1
        cv2.imwrite(str(root / "images" / name), canvas)
    docs = {"state": (state, STATE), "layer": (layer, LAYER), "parts": (parts, PARTS)}
    written = {}
    for task in tasks:
        anns, classes = docs[task]
        task_images = [dict(img) for img in images]
        for index in (unlabelled or {}).get(task, set()):
            task_images[index]["labelled"] = False
        skip = {img["id"] for img in task_images if img.get("labelled") is False}
        doc = df.coco_document(task_images, [a for a in anns if a["image_id"] not in skip], classes)
        write_json_atomic(df.task_file(root, task), doc)
        written[task] = doc
    return written
