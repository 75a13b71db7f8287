"""Small labelled dataset folders (DESIGN section 3) drawn with cv2 for the store tests.

Until ``teelab synth`` lands, :func:`make_dataset` stands in for it: shirts with parts,
piles whose lower shirt is only partly visible (a mask with several rings), a table in
some views, ``labelled: false`` and ``split`` keys, PNG and JPEG files. To test against
the real generator instead, build the folder with ``run_teelab("synth", out, "--n", "50")``.
"""

from __future__ import annotations

import math
import random
from pathlib import Path

import cv2
import numpy as np

from common.files import write_json_atomic
from labeller import geometry
from model.data import dataset_folder as dsf

STATE = ["flat", "strip", "fold-2", "fold-4", "fold-s", "stack", "table"]
LAYER = ["top", "occluded"]
PARTS = ["collar", "sleeve", "top-half", "bottom-half"]

OUTLINE = [(-0.15, -0.6), (-0.5, -0.55), (-0.85, -0.3), (-0.7, -0.1), (-0.5, -0.25),
           (-0.5, 0.6), (0.5, 0.6), (0.5, -0.25), (0.7, -0.1), (0.85, -0.3), (0.5, -0.55),
           (0.15, -0.6), (0.0, -0.45)]
PART_OUTLINES = {
    "collar": [(-0.13, -0.57), (0.0, -0.43), (0.13, -0.57), (0.2, -0.55), (0.0, -0.37),
               (-0.2, -0.55)],
    "sleeve_l": [(-0.5, -0.54), (-0.83, -0.3), (-0.7, -0.12), (-0.5, -0.26)],
    "sleeve_r": [(0.5, -0.54), (0.83, -0.3), (0.7, -0.12), (0.5, -0.26)],
    "top-half": [(-0.49, -0.54), (-0.16, -0.58), (0.0, -0.44), (0.16, -0.58), (0.49, -0.54),
                 (0.49, 0.0), (-0.49, 0.0)],
    "bottom-half": [(-0.49, 0.0), (0.49, 0.0), (0.49, 0.59), (-0.49, 0.59)],
}


def place(points, cx: float, cy: float, size: float, angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    pts = np.asarray(points, np.float64) * size
    return np.stack([cx + pts[:, 0] * c - pts[:, 1] * s, cy + pts[:, 0] * s + pts[:, 1] * c], 1)


def ring(points: np.ndarray) -> list[float]:
    return [round(float(v), 2) for v in points.reshape(-1)]


class _Doc:
    def __init__(self) -> None:
        self.images = {t: [] for t in ("state", "layer", "parts")}
        self.anns = {t: [] for t in ("state", "layer", "parts")}
        self.next_id = 1

    def add(self, task: str, image_id: int, category: int, rings: list[list[float]], w: int,
            h: int, ann_id: int | None = None, **extra) -> int:
        ann_id = ann_id or self.next_id
        self.next_id = max(self.next_id, ann_id) + 1
        x, y, bw, bh = geometry.bbox(rings)
        self.anns[task].append({"id": ann_id, "image_id": image_id, "category_id": category,
                                "segmentation": rings, "area": geometry.area(rings, w, h),
                                "bbox": [x, y, bw, bh], "iscrowd": 0, "source": "drawn", **extra})
        return ann_id


def _colour(rng: random.Random) -> tuple[int, int, int]:
    return tuple(rng.randrange(40, 255) for _ in range(3))


def make_dataset(out: Path, n: int = 12, seed: int = 0, width: int = 320,
                 height: int = 240) -> Path:
    """Writes ``n`` scenes to ``out`` and returns it."""
    rng = random.Random(seed)
    out = Path(out)
    (out / dsf.IMAGES_DIR).mkdir(parents=True, exist_ok=True)
    doc = _Doc()
    for index in range(n):
        image_id = index + 1
        scene = ("gaps", "pile", "table")[index % 3]
        canvas = np.full((height, width, 3), (rng.randrange(60, 200),) * 3, np.uint8)
        if scene == "table":
            quad = np.array([[10, 20], [width - 12, 16], [width - 8, height - 10],
                             [14, height - 14]], np.float64)
            cv2.fillPoly(canvas, [np.round(quad).astype(np.int32)], (90, 120, 160))
            doc.add("state", image_id, STATE.index("table") + 1, [ring(quad)], width, height)
        if scene == "pile":
            shirts = [(width * 0.42, height * 0.5, 120, rng.uniform(-0.3, 0.3)),
                      (width * 0.6, height * 0.52, 110, rng.uniform(-0.3, 0.3))]
        else:
            shirts = [(width * 0.27, height * 0.5, 90, rng.uniform(-0.4, 0.4)),
                      (width * 0.73, height * 0.5, 90, rng.uniform(-0.4, 0.4))]
        outlines = [place(OUTLINE, *s) for s in shirts]
        masks = [geometry.rasterize([ring(o)], height, width) for o in outlines]
        for outline in outlines:
            cv2.fillPoly(canvas, [np.round(outline).astype(np.int32)], _colour(rng))
        for k, (outline, shirt) in enumerate(zip(outlines, shirts, strict=True)):
            covered = scene == "pile" and k == 0
            if covered:
                visible = masks[0] & ~masks[1]
                rings = geometry.from_mask(visible)
            else:
                rings = [ring(outline)]
            state = rng.choice(STATE[:6]) if covered else "flat"
            garment = doc.add("state", image_id, STATE.index(state) + 1, rings, width, height)
            doc.add("layer", image_id, LAYER.index("occluded" if covered else "top") + 1, rings,
                    width, height, ann_id=garment)
            if covered:
                continue
            for name, points in PART_OUTLINES.items():
                cls = "sleeve" if name.startswith("sleeve") else name
                doc.add("parts", image_id, PARTS.index(cls) + 1, [ring(place(points, *shirt))],
                        width, height, garment_id=garment)
        file_name = f"scene_{index:03d}.{'png' if index % 2 else 'jpg'}"
        cv2.imwrite(str(out / dsf.IMAGES_DIR / file_name), canvas)
        for task in doc.images:
            entry = {"id": image_id, "file_name": file_name, "width": width, "height": height,
                     "scene": {"kind": scene}}
            if index % 5 == 4:
                entry["split"] = "test"
            if task == "parts" and index % 4 == 3:
                entry["labelled"] = False
            doc.images[task].append(entry)
    for task, classes in (("state", STATE), ("layer", LAYER), ("parts", PARTS)):
        write_json_atomic(dsf.task_file(out, task),
                              dsf.coco_document(doc.images[task], doc.anns[task], classes))
    return out
