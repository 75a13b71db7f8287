"""Box to mask: OpenCV's GrabCut seeded from a box, as a model-free segment tool.

Annotators drag a box and get a polygon; the demo's real photos got their starting
masks the same way.
"""

from __future__ import annotations

import cv2
import numpy as np

from common.errors import TeelabError

WORK_SIDE = 512  # GrabCut is iterative per pixel; a bounded working size keeps it interactive


def box_to_mask(image_bgr: np.ndarray, box: tuple[float, float, float, float],
                iterations: int = 5) -> np.ndarray:
    """The foreground inside ``box`` (x1, y1, x2, y2 in pixels) as a bool (h, w) mask.

    The result is the largest connected foreground piece, with its holes filled, so it
    converts to one polygon.
    """
    h, w = image_bgr.shape[:2]
    x1, y1, x2, y2 = (int(round(v)) for v in box)
    x1, y1 = max(0, min(x1, x2)), max(0, min(y1, y2))
    x2, y2 = min(w, max(x1, x2)), min(h, max(y1, y2))
    if x2 - x1 < 8 or y2 - y1 < 8:
        raise TeelabError(f"box {box} is too small for box-to-mask (needs 8 px a side)")
    scale = min(1.0, WORK_SIDE / max(h, w))
    small = cv2.resize(image_bgr, (max(1, round(w * scale)), max(1, round(h * scale))),
                       interpolation=cv2.INTER_AREA) if scale < 1 else image_bgr
    rect = (int(x1 * scale), int(y1 * scale), max(1, int((x2 - x1) * scale)),
            max(1, int((y2 - y1) * scale)))
    labels = np.zeros(small.shape[:2], np.uint8)
    background, foreground = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
    cv2.grabCut(small, labels, rect, background, foreground, iterations, cv2.GC_INIT_WITH_RECT)
    mask = np.isin(labels, (cv2.GC_FGD, cv2.GC_PR_FGD)).astype(np.uint8)
    if scale < 1:
        mask = cv2.resize(mask, (w, h), interpolation=cv2.INTER_NEAREST)
    return largest_filled_piece(mask)


def largest_filled_piece(mask: np.ndarray) -> np.ndarray:
    """Keeps the largest 8-connected piece of ``mask`` and fills its holes."""
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL,
                                   cv2.CHAIN_APPROX_SIMPLE)
    out = np.zeros(mask.shape[:2], np.uint8)
    if contours:
        cv2.drawContours(out, [max(contours, key=cv2.contourArea)], -1, 1, thickness=cv2.FILLED)
    return out.astype(bool)


def mask_polygon(mask: np.ndarray, epsilon: float = 1.0) -> list[float]:
    """The outline of a one-piece mask as a flat COCO polygon ``[x1, y1, x2, y2, ...]``."""
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL,
                                   cv2.CHAIN_APPROX_SIMPLE)
    if not contours:
        return []
    outline = cv2.approxPolyDP(max(contours, key=cv2.contourArea), epsilon, True).reshape(-1, 2)
    return [float(v) for v in outline.astype(np.float64).ravel()]
