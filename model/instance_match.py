"""Which instance of one task shows the same shape as one of another (``layer`` to
``state``), by box IoU. numpy only, so that the labeller's grasp rules and pre-annotation
from a predictions folder never load torch."""

from __future__ import annotations

import numpy as np


def box_iou_matrix(boxes1: np.ndarray, boxes2: np.ndarray) -> np.ndarray:
    """IoU of every (x1, y1, x2, y2) box of ``boxes1`` (N, 4) with every one of ``boxes2`` (M, 4)."""
    a, b = np.asarray(boxes1, np.float64)[:, None, :], np.asarray(boxes2, np.float64)[None, :, :]
    width = np.clip(np.minimum(a[..., 2], b[..., 2]) - np.maximum(a[..., 0], b[..., 0]), 0, None)
    height = np.clip(np.minimum(a[..., 3], b[..., 3]) - np.maximum(a[..., 1], b[..., 1]), 0, None)
    inter = width * height
    area = lambda box: (box[..., 2] - box[..., 0]) * (box[..., 3] - box[..., 1])  # noqa: E731
    return inter / (area(a) + area(b) - inter + 1e-7)


def match_instances(instances: list, targets: list, min_iou: float = 0.5) -> list[int | None]:
    """For each of ``instances`` (e.g. ``layer``), the index of the ``targets`` instance
    (e.g. ``state``) that shows the same shape, or None. Each has a ``box`` (x1, y1, x2, y2).

    One to one, greedily from the highest box IoU down; pairs under ``min_iou`` stay apart.
    """
    matches: list[int | None] = [None] * len(instances)
    if not instances or not targets:
        return matches
    iou = box_iou_matrix(np.array([i.box for i in instances]), np.array([t.box for t in targets]))
    while True:
        row, col = np.unravel_index(int(iou.argmax()), iou.shape)
        if iou[row, col] < min_iou:
            return matches
        matches[row] = int(col)
        iou[row, :] = -1.0
        iou[:, col] = -1.0
