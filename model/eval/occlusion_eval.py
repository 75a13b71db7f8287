"""Garment-level scores for ground truth that says how much of each garment is hidden.

Where a task's ground-truth annotations carry ``occluded_fraction`` (``teelab synth`` writes
it; the pile benchmark is built on it), the task's report gains ``garments``:

- ``segm``/``bbox``: class-agnostic COCO AP (every garment class counted as one), so a
  garment found with the wrong state still counts as found;
- ``recall_by_occlusion``: per bin of hidden share (0-25 %, 25-50 %, 50-75 %, 75-100 %), how
  many garments there are and the share that a proposal an annotator would see (score at
  least ``RECALL_CONF``, the UI's threshold) covers at mask IoU 0.5 or more.

Classes whose ground truth is there but never carries the key (the table) are left out on
both sides; a garment proposed under any other class counts.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable

import numpy as np
from pycocotools import mask as mask_utils

FRACTION_KEY = "occluded_fraction"
RECALL_CONF = 0.25
RECALL_IOU = 0.5
BINS = ((0.0, 0.25, "0-25"), (0.25, 0.5, "25-50"), (0.5, 0.75, "50-75"), (0.75, 1.01, "75-100"))


def has_fractions(gt: dict) -> bool:
    return any(FRACTION_KEY in a for a in gt.get("annotations", []))


def _not_garments(gt: dict) -> set[int]:
    """Classes whose ground truth is there but never says how hidden it is (the table)."""
    with_key = {a["category_id"] for a in gt["annotations"] if FRACTION_KEY in a}
    return {a["category_id"] for a in gt["annotations"]} - with_key


def agnostic(gt: dict, results: dict[str, list[dict]]) -> tuple[dict, dict[str, list[dict]]]:
    """``gt`` and ``results`` with every garment class merged into category 1 (others dropped)."""
    drop = _not_garments(gt)
    gt_one = {**gt, "categories": [{"id": 1, "name": "garment"}],
              "annotations": [{**a, "category_id": 1} for a in gt["annotations"] if FRACTION_KEY in a]}
    merged = {kind: [{**r, "category_id": 1} for r in rows if r["category_id"] not in drop]
              for kind, rows in results.items()}
    return gt_one, merged


def recall_by_occlusion(gt: dict, segm: list[dict], rle_of: Callable[[dict], dict]) -> dict:
    """``{bin: {"garments": n, "recall": share found}}`` over the garments of ``gt``;
    ``rle_of(annotation)`` gives a ground-truth annotation's mask as one RLE."""
    drop = _not_garments(gt)
    proposals = defaultdict(list)
    for row in segm:
        if row["category_id"] not in drop and row["score"] >= RECALL_CONF:
            proposals[row["image_id"]].append(row["segmentation"])
    counts = {label: [0, 0] for _, _, label in BINS}
    for ann in gt["annotations"]:
        if FRACTION_KEY not in ann:
            continue
        label = next(lab for low, high, lab in BINS if low <= float(ann[FRACTION_KEY]) < high)
        counts[label][0] += 1
        found = proposals.get(ann["image_id"])
        if found:
            ious = mask_utils.iou(found, [rle_of(ann)], [0])
            counts[label][1] += int(np.max(ious) >= RECALL_IOU)
    return {label: {"garments": n, "recall": (hit / n) if n else 0.0} for label, (n, hit) in counts.items()}
