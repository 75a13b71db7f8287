"""Test datasets made from ``teelab synth`` output."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np


def _scaled(annotation: dict, sx: float, sy: float) -> dict:
    scaled = dict(annotation)
    scaled["segmentation"] = [
        (np.asarray(ring, float).reshape(-1, 2) * (sx, sy)).round(2).reshape(-1).tolist()
        for ring in annotation["segmentation"]]
    x, y, w, h = annotation["bbox"]
    scaled["bbox"] = [x * sx, y * sy, w * sx, h * sy]
    scaled["area"] = annotation["area"] * sx * sy
    return scaled


def stretched(src: Path, out: Path, width: int = 1280, height: int = 960,
              instances: int = 10) -> int:
    """Writes a copy of the synthetic dataset ``src`` whose images are stretched to
    ``width`` x ``height`` and hold exactly ``instances`` shapes each (garments first, then
    their parts). Images with fewer shapes are left out. Returns how many images it wrote."""
    docs = {task: json.loads((src / f"{task}.json").read_text()) for task in
            ("state", "layer", "parts")}
    (out / "images").mkdir(parents=True)
    kept_images, kept = [], {task: [] for task in docs}
    for image in docs["state"]["images"]:
        sx, sy = width / image["width"], height / image["height"]
        garments = [a for a in docs["state"]["annotations"] if a["image_id"] == image["id"]]
        parts = [a for a in docs["parts"]["annotations"] if a["image_id"] == image["id"]]
        if len(garments) + len(parts) < instances:
            continue
        chosen = garments[:instances]
        chosen_ids = {a["id"] for a in chosen}
        chosen_parts = [p for p in parts if p["garment_id"] in chosen_ids]
        chosen_parts = chosen_parts[: instances - len(chosen)]
        pixels = cv2.imread(str(src / "images" / image["file_name"]), cv2.IMREAD_COLOR)
        cv2.imwrite(str(out / "images" / image["file_name"]),
                    cv2.resize(pixels, (width, height), interpolation=cv2.INTER_LINEAR))
        kept_images.append({**image, "width": width, "height": height})
        kept["state"] += [_scaled(a, sx, sy) for a in chosen]
        kept["layer"] += [_scaled(a, sx, sy) for a in docs["layer"]["annotations"]
                          if a["id"] in chosen_ids]
        kept["parts"] += [_scaled(a, sx, sy) for a in chosen_parts]
    for task, doc in docs.items():
        (out / f"{task}.json").write_text(json.dumps(
            {**doc, "images": kept_images, "annotations": kept[task]}))
    return len(kept_images)
