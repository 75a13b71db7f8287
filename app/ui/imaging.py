"""Pixels for the canvas: the down-scaled image, the one RGBA overlay and the id map.

Everything here is numpy and OpenCV only, so it is tested without a browser. Sizes:
``full`` is the stored image (W, H); ``display`` is what the browser gets, at most
:data:`MAX_SIDE` pixels per side. Polygons always arrive in full-resolution pixels.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from app.ui.views import ALL_TASKS, ShapeView
from common.status import Review

MAX_SIDE = 4096
# The overlay is only colour over the photo: a smaller copy, stretched over it, costs the
# browser a quarter of the texture upload of a full one and looks the same at fit.
OVERLAY_MAX_SIDE = 1024
SUBPIXEL_BITS = 4  # cv2 polygon fill at 1/16 px, so small images keep their shape
FILL_ALPHA = 110
PROPOSAL_ALPHA = 55

# Distinct, colour-blind-friendlier colours (RGB); class i of any task takes colour i.
PALETTE = np.array([
    (230, 159, 0), (86, 180, 233), (0, 158, 115), (240, 228, 66), (0, 114, 178),
    (213, 94, 0), (204, 121, 167), (120, 120, 120), (170, 255, 195), (128, 0, 0),
], dtype=np.uint8)


@dataclass(frozen=True)
class Display:
    """How the full image maps to the browser's copy: display = full * ``factor``."""

    full_width: int
    full_height: int
    factor: float

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) of the copy sent to the browser."""
        return (max(1, round(self.full_width * self.factor)),
                max(1, round(self.full_height * self.factor)))

    @classmethod
    def for_image(cls, width: int, height: int, max_side: int = MAX_SIDE) -> Display:
        return cls(width, height, min(1.0, max_side / max(width, height)))


def display_copy(pixels: np.ndarray, display: Display) -> np.ndarray:
    """The RGB image the browser gets, shrunk with area averaging when it is too big."""
    width, height = display.size
    if pixels.shape[:2] == (height, width):
        return pixels
    return cv2.resize(pixels, display.size, interpolation=cv2.INTER_AREA)


def class_color(classes: Sequence[str], class_name: str) -> tuple[int, int, int]:
    index = classes.index(class_name) if class_name in classes else len(PALETTE) - 3
    return tuple(int(c) for c in PALETTE[index % len(PALETTE)])


def _fixed_point(ring: np.ndarray, factor: float) -> np.ndarray:
    scaled = np.asarray(ring, dtype=np.float64) * factor * (1 << SUBPIXEL_BITS)
    return np.round(scaled).astype(np.int32).reshape(-1, 1, 2)


def render_id_map(shapes: Sequence[ShapeView], display: Display) -> np.ndarray:
    """(H, W) at display size: 1 + the index into ``shapes`` of the top-most shape
    covering each pixel, 0 for none. ``shapes`` come bottom first. uint8 while fewer
    than 255 shapes (the usual case, and cheap to colour with a lookup table), else int32."""
    width, height = display.size
    id_map = np.zeros((height, width), dtype=np.uint8 if len(shapes) < 255 else np.int32)
    for index, shape in enumerate(shapes):
        rings = [_fixed_point(r, display.factor) for r in shape.rings if len(r) >= 3]
        if rings:
            cv2.fillPoly(id_map, rings, int(index + 1), lineType=cv2.LINE_8, shift=SUBPIXEL_BITS)
    return id_map


def pick(id_map: np.ndarray, shapes: Sequence[ShapeView], display: Display,
         x: float, y: float) -> ShapeView | None:
    """The top-most shape under full-resolution pixel (x, y), or None."""
    col, row = int(x * display.factor), int(y * display.factor)
    if not (0 <= row < id_map.shape[0] and 0 <= col < id_map.shape[1]):
        return None
    index = int(id_map[row, col])
    return shapes[index - 1] if index else None


def overlay_frame(display: Display, id_map: np.ndarray) -> tuple[Display, np.ndarray]:
    """The overlay's own (smaller) display and the id map resampled to it."""
    width, height = display.size
    small = Display.for_image(display.full_width, display.full_height,
                              min(OVERLAY_MAX_SIDE, max(width, height)))
    if small.size == display.size:
        return display, id_map
    return small, cv2.resize(id_map, small.size, interpolation=cv2.INTER_NEAREST)


def _dashed(image: np.ndarray, points: np.ndarray, color: tuple, thickness: int,
            dash: float = 9.0) -> None:
    """A closed dashed outline: proposals are drawn dashed, accepted shapes solid."""
    closed = np.vstack([points, points[:1]]).astype(np.float64)
    carry = 0.0  # distance already walked into the current dash period
    for start, end in zip(closed[:-1], closed[1:], strict=True):
        length = float(np.hypot(*(end - start)))
        walked = 0.0
        while walked < length:
            in_period = (carry + walked) % (2 * dash)
            step = min(dash - in_period % dash, length - walked)
            if in_period < dash:
                a = start + (end - start) * (walked / length)
                b = start + (end - start) * ((walked + step) / length)
                cv2.line(image, tuple(np.round(a).astype(int)), tuple(np.round(b).astype(int)),
                         color, thickness, cv2.LINE_AA)
            walked += step
        carry += length


def _caption(image: np.ndarray, text: str, at: tuple[int, int], scale: float) -> None:
    for color, weight in (((0, 0, 0, 255), 3), ((255, 255, 255, 255), 1)):
        cv2.putText(image, text, at, cv2.FONT_HERSHEY_SIMPLEX, scale, color, weight, cv2.LINE_AA)


def render_overlay(shapes: Sequence[ShapeView], task: str, classes: dict[str, Sequence[str]],
                   display: Display, id_map: np.ndarray | None = None) -> np.ndarray:
    """The one RGBA overlay (display size) for a task's view.

    One task: every shape filled in its class colour, the top-most winning where they
    overlap; proposals paler, outlined dashed and captioned with class and score. The
    ``all`` view draws outlines only, garments by state and parts by part class.
    """
    width, height = display.size
    overlay = np.zeros((height, width, 4), dtype=np.uint8)
    outline_only = task == ALL_TASKS
    if not outline_only:
        if id_map is None:
            id_map = render_id_map(shapes, display)
        lut = np.zeros((len(shapes) + 1, 4), dtype=np.uint8)
        for index, shape in enumerate(shapes):
            label = shape.label(task)
            if label is None or label.status == Review.REJECTED:
                continue
            alpha = PROPOSAL_ALPHA if label.is_proposal else FILL_ALPHA
            lut[index + 1] = (*class_color(classes[task], label.class_name), alpha)
        if id_map.dtype == np.uint8:  # OpenCV's table lookup: ~10x numpy's take here
            table = np.zeros((256, 1, 4), np.uint8)
            table[: len(lut), 0] = lut
            overlay = cv2.LUT(cv2.merge([id_map] * 4), table)
        else:
            overlay[:] = lut[id_map]
    thickness = max(1, round(max(width, height) / 640))
    font = max(0.4, max(width, height) / 2200)
    for shape in shapes:
        label = shape.label(shape.task if outline_only else task)
        if label is None or label.status == Review.REJECTED:
            continue
        color = (*class_color(classes.get(label.task, ()), label.class_name), 255)
        for ring in shape.rings:
            if len(ring) < 3:
                continue
            points = np.asarray(ring, dtype=np.float64) * display.factor
            if label.is_proposal:
                _dashed(overlay, points, color, thickness)
            else:
                cv2.polylines(overlay, [np.round(points).astype(np.int32).reshape(-1, 1, 2)],
                              True, color, thickness, cv2.LINE_AA)
        if label.is_proposal and not outline_only:
            centre = np.asarray(shape.polygon, dtype=np.float64).mean(axis=0) * display.factor
            score = "" if label.score is None else f" {label.score:.2f}"
            _caption(overlay, f"{label.class_name}{score}", tuple(int(v) for v in centre), font)
    return overlay
