"""Mask arithmetic behind the pile tools: split a shape along a line, merge two, paint or
erase a brush stroke. Pure functions: COCO rings in, COCO rings out, in full-resolution
image pixels (:mod:`labeller.geometry`'s format).

Each works on a :class:`Frame`: a full-resolution canvas just around the shapes
involved, so a 20-megapixel photo costs no more than the shapes on it. Results go back
to rings through :meth:`Frame.rings`, which keeps every piece and writes a hole as a
zero-width cut into the ring around it, because a COCO polygon has no hole rings (its
rings are unioned).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from labeller import geometry

Point = tuple[float, float]
# Outline simplification (pixels): close to the mask, a fraction of the vertices.
EPSILON_PX = 0.8
# Pieces and holes smaller than this (pixels) are crumbs of the raster, not shapes.
MIN_PIECE_PX = 16
KNIFE_PX = 2  # width of a split line


@dataclass(frozen=True)
class Frame:
    """A full-resolution window (x0, y0, width, height) of an image."""

    x0: int
    y0: int
    width: int
    height: int

    @classmethod
    def around(cls, boxes: Sequence[tuple[float, float, float, float]], image_width: int,
               image_height: int, margin: float = 2.0) -> Frame:
        """The window holding COCO ``boxes`` (x, y, w, h) and ``margin``, inside the image."""
        x0 = max(0, math.floor(min(b[0] for b in boxes) - margin))
        y0 = max(0, math.floor(min(b[1] for b in boxes) - margin))
        x1 = min(image_width, math.ceil(max(b[0] + b[2] for b in boxes) + margin) + 1)
        y1 = min(image_height, math.ceil(max(b[1] + b[3] for b in boxes) + margin) + 1)
        return cls(x0, y0, max(1, x1 - x0), max(1, y1 - y0))

    def local(self, points) -> np.ndarray:
        """(N, 2) image pixels -> this window's pixels (float)."""
        return np.asarray(points, np.float64).reshape(-1, 2) - (self.x0, self.y0)

    def mask(self, rings: geometry.Rings) -> np.ndarray:
        canvas = np.zeros((self.height, self.width), np.uint8)
        geometry.fill_rings(canvas, rings, self.x0, self.y0, 1.0)
        return canvas.astype(bool)

    def rings(self, mask: np.ndarray, epsilon: float = EPSILON_PX) -> geometry.Rings:
        """Rings of every piece of ``mask`` (largest first), holes cut in; [] for none."""
        return [[round(float(v), 2) for v in (ring + (self.x0, self.y0)).reshape(-1)]
                for ring in outlines(mask, epsilon)]


def outlines(mask: np.ndarray, epsilon: float = EPSILON_PX) -> list[np.ndarray]:
    """One (P, 2) ring per piece of a bool mask, largest first, each hole joined to its
    piece's outline by a zero-width cut (so even-odd filling leaves the hole empty)."""
    contours, hierarchy = cv2.findContours(mask.astype(np.uint8), cv2.RETR_CCOMP,
                                           cv2.CHAIN_APPROX_NONE)
    if hierarchy is None:
        return []
    pieces = []
    for index, (_, _, child, parent) in enumerate(hierarchy[0]):
        if parent != -1 or cv2.contourArea(contours[index]) < MIN_PIECE_PX:
            continue
        ring = _simplified(contours[index], epsilon)
        while child != -1:
            if cv2.contourArea(contours[child]) >= MIN_PIECE_PX:
                ring = _join_hole(ring, _simplified(contours[child], epsilon))
            child = hierarchy[0][child][0]
        if len(ring) >= 3:
            pieces.append((cv2.contourArea(contours[index]), ring))
    return [ring for _, ring in sorted(pieces, key=lambda item: -item[0])]


def _simplified(contour: np.ndarray, epsilon: float) -> np.ndarray:
    return cv2.approxPolyDP(contour, epsilon, True).reshape(-1, 2).astype(np.float64)


def _join_hole(ring: np.ndarray, hole: np.ndarray) -> np.ndarray:
    """``ring`` with ``hole`` spliced in at their nearest vertices: out along the cut,
    round the hole, back along the cut."""
    distances = np.linalg.norm(ring[:, None, :] - hole[None, :, :], axis=2)
    i, j = np.unravel_index(int(np.argmin(distances)), distances.shape)
    around = np.roll(hole, -j, axis=0)
    return np.vstack([ring[:i + 1], around, around[:1], ring[i:]])


def _pieces(mask: np.ndarray) -> tuple[int, np.ndarray, np.ndarray]:
    count, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8),
                                                               connectivity=4)
    return count, labels, stats[:, cv2.CC_STAT_AREA]


def _extended(line: np.ndarray, reach: float) -> np.ndarray:
    """The polyline with its first and last segments stretched by ``reach`` pixels, so a
    line drawn from edge to edge cuts right through."""
    line = line.copy()
    for end, inner in ((0, 1), (-1, -2)):
        direction = line[end] - line[inner]
        length = float(np.hypot(*direction))
        if length > 0:
            line[end] = line[end] + direction / length * reach
    return line


def split(rings: geometry.Rings, line: Sequence[Point], width: int,
          height: int) -> list[geometry.Rings]:
    """The pieces a polyline (two or more points, its ends extended) cuts a shape into,
    largest first. The knife's own pixels go back to the nearest piece."""
    if len(line) < 2:
        raise geometry.PolygonError("a split line needs two points")
    frame = Frame.around([geometry.bbox(rings)], width, height)
    mask = frame.mask(rings)
    knife = np.zeros_like(mask, np.uint8)
    reach = float(np.hypot(frame.width, frame.height))
    path = np.round(_extended(frame.local(line), reach)).astype(np.int32)
    cv2.polylines(knife, [path.reshape(-1, 1, 2)], False, 1, thickness=KNIFE_PX)
    count, labels, areas = _pieces(mask & ~knife.astype(bool))
    kept = [k for k in range(1, count) if areas[k] >= max(MIN_PIECE_PX, 0.01 * mask.sum())]
    if len(kept) < 2:
        raise geometry.PolygonError("the line does not cut the shape in two")
    owner = _nearest_label(np.where(np.isin(labels, kept), labels, 0))
    return [frame.rings(mask & (owner == k)) for k in sorted(kept, key=lambda k: -areas[k])]


def _nearest_label(labels: np.ndarray) -> np.ndarray:
    """Every pixel's nearest nonzero label (the labels are kept where they are)."""
    empty = (labels == 0).astype(np.uint8)
    if not empty.any():
        return labels
    _, nearest = cv2.distanceTransformWithLabels(empty, cv2.DIST_L2, 5,
                                                 labelType=cv2.DIST_LABEL_PIXEL)
    seeds = labels[labels != 0]  # DIST_LABEL_PIXEL numbers the zero pixels of ``empty``
    ordered = np.zeros(nearest.max() + 1, labels.dtype)
    ordered[1:len(seeds) + 1] = seeds
    return ordered[nearest]


def merge(a: geometry.Rings, b: geometry.Rings, width: int, height: int) -> geometry.Rings:
    """One shape covering both."""
    frame = Frame.around([geometry.bbox(a), geometry.bbox(b)], width, height)
    return frame.rings(frame.mask(a) | frame.mask(b))


def stroke_mask(frame: Frame, stroke: Sequence[Point], radius: float) -> np.ndarray:
    """The pixels a round brush of ``radius`` covers along ``stroke``."""
    canvas = np.zeros((frame.height, frame.width), np.uint8)
    points = np.round(frame.local(stroke)).astype(np.int32)
    thickness = max(1, int(round(2 * radius)))
    if len(points) > 1:
        cv2.polylines(canvas, [points.reshape(-1, 1, 2)], False, 1, thickness=thickness)
    for x, y in points:
        cv2.circle(canvas, (int(x), int(y)), max(1, int(round(radius))), 1, thickness=-1)
    return canvas.astype(bool)


def paint(rings: geometry.Rings, stroke: Sequence[Point], radius: float, erase: bool,
          width: int, height: int) -> geometry.Rings:
    """A shape with one brush stroke added (or, with ``erase``, taken away)."""
    if not stroke:
        raise geometry.PolygonError("a brush stroke needs at least one point")
    xs, ys = [p[0] for p in stroke], [p[1] for p in stroke]
    stroke_box = (min(xs) - radius, min(ys) - radius, max(xs) - min(xs) + 2 * radius,
                  max(ys) - min(ys) + 2 * radius)
    frame = Frame.around([geometry.bbox(rings), stroke_box], width, height)
    mask, brush = frame.mask(rings), stroke_mask(frame, stroke, radius)
    painted = mask & ~brush if erase else mask | brush
    result = frame.rings(painted)
    if not result:
        raise geometry.PolygonError("the eraser would leave nothing of the shape: delete it "
                                    "instead")
    return result
