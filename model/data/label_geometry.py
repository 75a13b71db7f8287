"""Labelled instances of one image, and how they follow an affine onto the input canvas.

A :class:`Label` holds one COCO annotation in original image pixels: polygons or an RLE
mask (or just a box for detect tasks), and keypoints for pose tasks. :func:`place_labels`
maps labels through the same 2x3 matrix the image went through, clips them to the
``imgsz`` canvas, and returns boxes recomputed from the clipped shapes, so that a box
always matches its mask whatever the augmentation did.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from pycocotools import mask as mask_utils

from model.data.augment import warp_image

# Instances narrower or lower than this (input pixels) after augmentation are dropped.
MIN_SIDE = 2.0
# fillPoly's sub-pixel bits: vertices are placed to 1/16 of a pixel.
_SHIFT = 4


@dataclass
class Label:
    """One annotation. ``polygons`` are (P, 2) float32 arrays; ``rle`` a compressed RLE."""

    cls: int
    ann_id: int
    box: np.ndarray  # (4,) xyxy, original pixels
    polygons: list[np.ndarray] = field(default_factory=list)
    rle: dict | None = None
    keypoints: np.ndarray | None = None  # (K, 3) x, y, visibility
    garment_id: int | None = None


@dataclass
class PlacedLabels:
    """Labels on the input canvas. Shapes: cls (n,), boxes (n, 4) xyxy input pixels,
    masks (n, imgsz/ratio, imgsz/ratio) uint8 or None, keypoints (n, K, 3) or None."""

    cls: np.ndarray
    boxes: np.ndarray
    masks: np.ndarray | None
    keypoints: np.ndarray | None
    ann_ids: list[int]
    garment_ids: list[int | None]


def parse_segmentation(segmentation, height: int, width: int) -> tuple[list[np.ndarray], dict | None]:
    """COCO polygons or RLE (compressed or not) -> ``(polygons, rle)``; one of them is empty."""
    if isinstance(segmentation, dict):
        rle = segmentation
        if isinstance(rle.get("counts"), list):
            rle = mask_utils.frPyObjects(rle, *rle.get("size", (height, width)))
        elif isinstance(rle.get("counts"), str):
            rle = {"size": rle["size"], "counts": rle["counts"].encode("ascii")}
        return [], rle
    polygons = []
    for flat in segmentation or []:
        points = np.asarray(flat, dtype=np.float32).reshape(-1, 2)
        if len(points) >= 3:
            polygons.append(points)
    return polygons, None


def polygon_area(points: np.ndarray) -> float:
    """Shoelace area of a (P, 2) polygon."""
    if len(points) < 3:
        return 0.0
    x, y = points[:, 0], points[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def clip_polygon(points: np.ndarray, size: float) -> np.ndarray:
    """Sutherland-Hodgman clip of a (P, 2) polygon to the square ``[0, size]^2``."""
    for axis, bound, keep_below in ((0, 0.0, False), (0, size, True), (1, 0.0, False), (1, size, True)):
        if len(points) == 0:
            break
        coord = points[:, axis]
        inside = coord <= bound if keep_below else coord >= bound
        if inside.all():
            continue
        prev = np.roll(points, 1, axis=0)
        crossing = inside != np.roll(inside, 1)
        span = coord - prev[:, axis]
        t = np.divide(bound - prev[:, axis], span, out=np.zeros_like(span), where=crossing)
        cut = prev + t[:, None] * (points - prev)
        cut[:, axis] = bound
        # Per vertex: the crossing into or out of the half-plane, then the vertex if inside.
        points = np.stack([cut, points], axis=1)[np.stack([crossing, inside], axis=1)]
    return points


def transform_points(points: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    return (points @ matrix[:, :2].T + matrix[:, 2]).astype(np.float32)


def rasterize_polygons(polygons: list[np.ndarray], size: int, mask_ratio: int) -> np.ndarray:
    """Fills polygons (input pixels) into a (size/ratio, size/ratio) uint8 mask; union of parts.

    Filled at full resolution, then a mask pixel is set where at least half of the input
    pixels it covers are: fillPoly also paints the outline, which at 1/4 resolution would
    fatten every mask by about half a pixel. Only the window of whole mask pixels around
    the polygons is filled, which keeps small instances cheap.
    """
    side = size // mask_ratio
    mask = np.zeros((side, side), dtype=np.uint8)
    stacked = np.concatenate(polygons)
    lo = np.clip(np.floor(stacked.min(axis=0) / mask_ratio).astype(int), 0, side)
    hi = np.clip(np.ceil(stacked.max(axis=0) / mask_ratio).astype(int) + 1, 0, side)
    if (hi <= lo).any():
        return mask
    window = np.zeros(((hi[1] - lo[1]) * mask_ratio, (hi[0] - lo[0]) * mask_ratio), dtype=np.uint8)
    origin = lo * mask_ratio
    for points in polygons:
        # fillPoly puts pixel i at its centre, i + 0.5 in continuous coordinates.
        scaled = np.round((points - origin - 0.5) * (1 << _SHIFT)).astype(np.int32)
        cv2.fillPoly(window, [scaled], 255, lineType=cv2.LINE_8, shift=_SHIFT)
    mask[lo[1]:hi[1], lo[0]:hi[0]] = downsample_mask(window, mask_ratio)
    return mask


def downsample_mask(full: np.ndarray, mask_ratio: int) -> np.ndarray:
    """A 0/255 (h, w) mask -> 0/1 at 1/ratio: on where half the block is on."""
    shape = (full.shape[1] // mask_ratio, full.shape[0] // mask_ratio)
    small = cv2.resize(full, shape, interpolation=cv2.INTER_AREA)
    return (small >= 128).astype(np.uint8)


def mask_box(mask: np.ndarray) -> np.ndarray | None:
    """xyxy box around the nonzero pixels of a full-resolution mask, or None if empty."""
    rows = np.flatnonzero(mask.any(axis=1))
    if len(rows) == 0:
        return None
    cols = np.flatnonzero(mask.any(axis=0))
    return np.array([cols[0], rows[0], cols[-1] + 1, rows[-1] + 1], dtype=np.float32)


def _place_polygons(label: Label, matrix: np.ndarray, size: int, mask_ratio: int,
                    want_mask: bool, min_visible: float):
    moved = [transform_points(p, matrix) for p in label.polygons]
    clipped = [c for c in (clip_polygon(p, size) for p in moved) if len(c) >= 3]
    full_area = sum(polygon_area(p) for p in moved)
    seen_area = sum(polygon_area(p) for p in clipped)
    if not clipped or seen_area <= 0 or seen_area < min_visible * full_area:
        return None
    stacked = np.concatenate(clipped)
    box = np.concatenate([stacked.min(axis=0), stacked.max(axis=0)]).astype(np.float32)
    mask = rasterize_polygons(clipped, size, mask_ratio) if want_mask else None
    return box, mask


def _place_rle(label: Label, matrix: np.ndarray, size: int, mask_ratio: int,
               want_mask: bool, min_visible: float):
    full = mask_utils.decode(label.rle)
    placed = warp_image(full, matrix, size, interpolation=cv2.INTER_NEAREST, border=0)
    expected = float(mask_utils.area(label.rle)) * abs(float(np.linalg.det(matrix[:, :2])))
    box = mask_box(placed)
    if box is None or placed.sum() < min_visible * expected:
        return None
    mask = downsample_mask(placed * np.uint8(255), mask_ratio) if want_mask else None
    return box, mask


def _place_box(label: Label, matrix: np.ndarray, size: int, min_visible: float):
    x1, y1, x2, y2 = label.box
    corners = transform_points(np.array([[x1, y1], [x2, y1], [x2, y2], [x1, y2]], np.float32), matrix)
    lo, hi = corners.min(axis=0), corners.max(axis=0)
    full_area = float(np.prod(hi - lo))
    lo_c, hi_c = np.clip(lo, 0, size), np.clip(hi, 0, size)
    if float(np.prod(np.maximum(hi_c - lo_c, 0))) < min_visible * full_area:
        return None
    return np.concatenate([lo_c, hi_c]).astype(np.float32), None


def place_labels(labels: list[Label], matrix: np.ndarray, size: int, mask_ratio: int = 4,
                 want_masks: bool = True, num_keypoints: int = 0,
                 min_visible: float = 0.0) -> PlacedLabels:
    """Moves labels by ``matrix`` (original pixels -> input pixels) onto a ``size`` canvas.

    Instances that leave the canvas, shrink below :data:`MIN_SIDE` pixels, or keep less
    than ``min_visible`` of their area are dropped. Masks are built only if ``want_masks``.
    """
    cls, boxes, masks, kpts, ann_ids, garment_ids = [], [], [], [], [], []
    for label in labels:
        if label.polygons:
            placed = _place_polygons(label, matrix, size, mask_ratio, want_masks, min_visible)
        elif label.rle is not None:
            placed = _place_rle(label, matrix, size, mask_ratio, want_masks, min_visible)
        else:
            placed = _place_box(label, matrix, size, min_visible)
        if placed is None:
            continue
        box, mask = placed
        if box[2] - box[0] < MIN_SIDE or box[3] - box[1] < MIN_SIDE:
            continue
        if want_masks and mask is None:
            # A box-only annotation in a segment task: its box is the best mask there is.
            mask = rasterize_polygons([_box_polygon(box)], size, mask_ratio)
        cls.append(label.cls)
        boxes.append(box)
        masks.append(mask)
        ann_ids.append(label.ann_id)
        garment_ids.append(label.garment_id)
        if num_keypoints:
            kpts.append(_place_keypoints(label.keypoints, matrix, size, num_keypoints))
    side = size // mask_ratio
    return PlacedLabels(
        cls=np.asarray(cls, dtype=np.int64),
        boxes=np.asarray(boxes, dtype=np.float32).reshape(-1, 4),
        masks=(np.stack(masks) if masks else np.zeros((0, side, side), np.uint8)) if want_masks else None,
        keypoints=(np.asarray(kpts, np.float32).reshape(-1, num_keypoints, 3) if num_keypoints else None),
        ann_ids=ann_ids,
        garment_ids=garment_ids,
    )


def _box_polygon(box: np.ndarray) -> np.ndarray:
    x1, y1, x2, y2 = box
    return np.array([[x1, y1], [x2, y1], [x2, y2], [x1, y2]], dtype=np.float32)


def _place_keypoints(keypoints: np.ndarray | None, matrix: np.ndarray, size: int, count: int) -> np.ndarray:
    out = np.zeros((count, 3), dtype=np.float32)
    if keypoints is None:
        return out
    out[:, :2] = transform_points(keypoints[:count, :2], matrix)
    out[:, 2] = keypoints[:count, 2]
    outside = (out[:, 0] < 0) | (out[:, 1] < 0) | (out[:, 0] >= size) | (out[:, 1] >= size)
    out[outside | (out[:, 2] <= 0)] = 0.0
    return out
