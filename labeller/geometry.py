"""Polygon helpers. A polygon is a COCO list of rings, each a flat ``[x1, y1, x2, y2, ...]``
list in image pixels. Masks for comparing two shapes are drawn on a small local canvas
around them, so that a 20-megapixel image costs no more than a thumbnail."""

from __future__ import annotations

import math
from collections.abc import Sequence

import cv2
import numpy as np
from pycocotools import mask as mask_utils

Rings = list[list[float]]

# Pixels a polygon may stray outside the image before it counts as bad input.
OUTSIDE_TOLERANCE = 1.0
# The longest side of the canvas used for IoU and overlap estimates.
CANVAS_SIDE = 512
# Sub-pixel bits for cv2.fillPoly.
SHIFT = 4


class PolygonError(ValueError):
    """A polygon that cannot be stored; the message says why."""


def normalise(segmentation, width: int, height: int, digits: int = 2) -> Rings:
    """Checks a COCO polygon segmentation and clips it to the image by the tolerance.

    Raises :class:`PolygonError` for rings with fewer than 3 points, non-numbers, points
    outside the image or a zero area.
    """
    if not isinstance(segmentation, list) or not segmentation:
        raise PolygonError("segmentation is not a list of polygons")
    if all(isinstance(v, int | float) for v in segmentation):
        segmentation = [segmentation]
    rings: Rings = []
    for ring in segmentation:
        if not isinstance(ring, list) or not all(isinstance(v, int | float) for v in ring):
            raise PolygonError("a polygon ring is not a list of numbers")
        if len(ring) % 2:
            raise PolygonError(f"a polygon ring has an odd number of coordinates ({len(ring)})")
        if len(ring) < 6:
            raise PolygonError(f"a polygon has {len(ring) // 2} points (needs at least 3)")
        if not all(math.isfinite(v) for v in ring):
            raise PolygonError("a polygon has a coordinate that is not finite")
        xs, ys = ring[0::2], ring[1::2]
        if (min(xs) < -OUTSIDE_TOLERANCE or min(ys) < -OUTSIDE_TOLERANCE
                or max(xs) > width + OUTSIDE_TOLERANCE or max(ys) > height + OUTSIDE_TOLERANCE):
            raise PolygonError(f"a polygon lies outside the {width}x{height} image")
        clipped = []
        for x, y in zip(xs, ys, strict=True):
            clipped += [round(min(max(x, 0.0), width), digits),
                        round(min(max(y, 0.0), height), digits)]
        rings.append(clipped)
    if area(rings, width, height) <= 0:
        raise PolygonError("a polygon has zero area")
    return rings


def from_points(points: np.ndarray, digits: int = 2) -> Rings:
    """One ring from a (P, 2) array."""
    flat = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    return [[round(float(v), digits) for v in flat.reshape(-1)]]


def from_mask(mask: np.ndarray, min_area: float = 4.0) -> Rings:
    """Outer contours of a bool (H, W) mask, largest first, as rings."""
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL,
                                   cv2.CHAIN_APPROX_SIMPLE)
    contours = sorted((c for c in contours if len(c) >= 3 and cv2.contourArea(c) >= min_area),
                      key=cv2.contourArea, reverse=True)
    return [[float(v) for v in c.reshape(-1)] for c in contours]


def from_rle(rle: dict, width: int, height: int) -> Rings:
    if isinstance(rle.get("counts"), list):
        rle = mask_utils.frPyObjects(rle, height, width)
    return from_mask(mask_utils.decode(rle).astype(bool))


def bbox(rings: Rings) -> tuple[float, float, float, float]:
    """COCO box ``(x, y, w, h)``."""
    xs = [v for ring in rings for v in ring[0::2]]
    ys = [v for ring in rings for v in ring[1::2]]
    return min(xs), min(ys), max(xs) - min(xs), max(ys) - min(ys)


def area(rings: Rings, width: int, height: int) -> float:
    """The COCO area (pixels of the union of the rings), as pycocotools computes it."""
    rles = mask_utils.frPyObjects(rings, height, width)
    return float(mask_utils.area(mask_utils.merge(rles)))


def rasterize(rings: Rings, height: int, width: int) -> np.ndarray:
    """A full-size bool (H, W) mask."""
    canvas = np.zeros((height, width), np.uint8)
    fill_rings(canvas, rings, 0.0, 0.0, 1.0)
    return canvas.astype(bool)


def fill_rings(canvas: np.ndarray, rings: Rings, x0: float, y0: float, scale: float) -> None:
    """Fills ``rings`` into ``canvas`` (1), whose pixel (0, 0) is image pixel (x0, y0)
    and which is ``scale`` times the image's size."""
    polys = [np.round((np.asarray(r, np.float64).reshape(-1, 2) - (x0, y0)) * scale
                      * (1 << SHIFT)).astype(np.int32) for r in rings]
    cv2.fillPoly(canvas, polys, 1, lineType=cv2.LINE_8, shift=SHIFT)


def _canvas(shapes: Sequence[Rings], margin: float) -> tuple[float, float, float, int, int]:
    boxes = [bbox(r) for r in shapes]
    x0 = min(b[0] for b in boxes) - margin
    y0 = min(b[1] for b in boxes) - margin
    x1 = max(b[0] + b[2] for b in boxes) + margin
    y1 = max(b[1] + b[3] for b in boxes) + margin
    scale = min(1.0, CANVAS_SIDE / max(x1 - x0, y1 - y0, 1.0))
    return x0, y0, scale, int(math.ceil((y1 - y0) * scale)) + 1, int(math.ceil((x1 - x0) * scale)) + 1


def local_masks(shapes: Sequence[Rings], margin: float = 0.0) -> tuple[list[np.ndarray], float]:
    """Masks of several shapes on one shared small canvas, and the canvas scale."""
    x0, y0, scale, h, w = _canvas(shapes, margin)
    masks = []
    for rings in shapes:
        canvas = np.zeros((h, w), np.uint8)
        fill_rings(canvas, rings, x0, y0, scale)
        masks.append(canvas.astype(bool))
    return masks, scale


def boxes_meet(a: Rings, b: Rings, margin: float = 0.0) -> bool:
    ax, ay, aw, ah = bbox(a)
    bx, by, bw, bh = bbox(b)
    return not (ax > bx + bw + margin or bx > ax + aw + margin
                or ay > by + bh + margin or by > ay + ah + margin)


def iou(a: Rings, b: Rings) -> float:
    if not boxes_meet(a, b):
        return 0.0
    (ma, mb), _ = local_masks([a, b])
    union = np.logical_or(ma, mb).sum()
    return float(np.logical_and(ma, mb).sum() / union) if union else 0.0


def inside_fraction(inner: Rings, outer: Rings) -> float:
    """The fraction of ``inner``'s area that lies inside ``outer``."""
    if not boxes_meet(inner, outer):
        return 0.0
    (mi, mo), _ = local_masks([inner, outer])
    total = mi.sum()
    return float(np.logical_and(mi, mo).sum() / total) if total else 0.0


def overlap_fraction(a: Rings, b: Rings) -> float:
    """Intersection over the smaller of the two areas."""
    if not boxes_meet(a, b):
        return 0.0
    (ma, mb), _ = local_masks([a, b])
    smaller = min(ma.sum(), mb.sum())
    return float(np.logical_and(ma, mb).sum() / smaller) if smaller else 0.0


def touch(a: Rings, b: Rings, tolerance_px: float = 3.0) -> bool:
    """Whether the two shapes overlap or come within ``tolerance_px`` of each other."""
    if not boxes_meet(a, b, tolerance_px):
        return False
    (ma, mb), scale = local_masks([a, b], margin=tolerance_px + 1)
    radius = max(1, int(round(tolerance_px * scale)))
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))
    grown = cv2.dilate(ma.astype(np.uint8), kernel).astype(bool)
    return bool(np.logical_and(grown, mb).any())


def mask_iou(a: np.ndarray, b: np.ndarray) -> float:
    union = np.logical_or(a, b).sum()
    return float(np.logical_and(a, b).sum() / union) if union else 0.0


def mask_inside_fraction(inner: np.ndarray, outer: np.ndarray) -> float:
    total = inner.sum()
    return float(np.logical_and(inner, outer).sum() / total) if total else 0.0
