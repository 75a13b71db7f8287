"""Instance masks kept as their box's window, and what callers make of them.

A predicted mask is False outside its box, so only the window of pixels inside the box
is decoded and kept. The full-size mask, its COCO RLE and its polygon are made from the
window on demand: at scoring settings (100 instances a task on a 640 px photo) a
full-size bool mask per instance would cost 40 MB a task to allocate and scan, which
used to be most of the time ``predict`` took.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from pycocotools import mask as mask_utils


@dataclass(frozen=True)
class MaskCrop:
    """``window`` (rows, cols) bool is the mask at rows ``row0:row0 + rows`` and columns
    ``col0:col0 + cols`` of an image of ``shape`` (h, w); the rest is False. ``quality``
    is how sure the mask's pixels are, 0..1: the mean of ``|2p - 1|`` over the window's
    probabilities (1 where every pixel is clearly in or out; a box's filled mask is 1)."""

    window: np.ndarray
    row0: int
    col0: int
    shape: tuple[int, int]
    quality: float = 1.0

    @classmethod
    def empty(cls, shape: tuple[int, int]) -> MaskCrop:
        return cls(np.zeros((0, 0), dtype=bool), 0, 0, shape, 0.0)

    def full(self) -> np.ndarray:
        """The (h, w) bool mask."""
        mask = np.zeros(self.shape, dtype=bool)
        rows, cols = self.window.shape
        mask[self.row0:self.row0 + rows, self.col0:self.col0 + cols] = self.window
        return mask

    def within(self, x0: int, y0: int, x1: int, y1: int) -> np.ndarray:
        """The (y1 - y0, x1 - x0) bool mask of the image window at columns x0:x1, rows y0:y1,
        made from the window alone (what a garment's crop shows of its mask)."""
        out = np.zeros((y1 - y0, x1 - x0), dtype=bool)
        rows, cols = self.window.shape
        top, left = max(self.row0, y0), max(self.col0, x0)
        bottom, right = min(self.row0 + rows, y1), min(self.col0 + cols, x1)
        if bottom > top and right > left:
            out[top - y0:bottom - y0, left - x0:right - x0] = \
                self.window[top - self.row0:bottom - self.row0, left - self.col0:right - self.col0]
        return out

    def area(self) -> int:
        return int(np.count_nonzero(self.window))

    def rle(self) -> dict:
        """The compressed COCO RLE of the full mask, equal to ``mask_utils.encode`` of
        :meth:`full` in Fortran order, computed from the window alone."""
        height, width = self.shape
        uncompressed = {"size": [height, width], "counts": self.run_lengths()}
        return mask_utils.frPyObjects(uncompressed, height, width)

    def run_lengths(self) -> list[int]:
        """Uncompressed COCO counts: alternating runs of 0 and 1, column-major, from 0."""
        height, width = self.shape
        rows, cols = self.window.shape
        if not self.window.any():
            return [height * width]
        # Column-major with one False row after each column, so a run never spans two
        # columns of the window (outside the window the mask is False anyway).
        strip = np.zeros((rows + 1, cols), dtype=np.int8)
        strip[:rows] = self.window
        flat = strip.ravel(order="F")
        steps = np.flatnonzero(np.diff(flat, prepend=0))
        col, row = np.divmod(steps, rows + 1)
        positions = (self.col0 + col) * height + self.row0 + row
        if rows == height:
            # A window of full height: the end of one column's run and the start of the
            # next column's fall on the same pixel; such a pair is no change at all.
            same = np.flatnonzero(positions[1:] == positions[:-1])
            positions = np.delete(positions, np.concatenate([same, same + 1]))
        # A run that ends at the last pixel ends with the image, not with a change.
        positions = positions[positions < height * width]
        bounds = np.concatenate([[0], positions, [height * width]])
        return np.diff(bounds).tolist()

    def polygon(self) -> np.ndarray:
        """The largest outline, (P, 2) float32 x, y in image pixels (see
        :func:`largest_outline`)."""
        if not self.window.any():
            return np.zeros((0, 2), dtype=np.float32)
        # One False pixel around the window, so that an outline along the window's edge
        # is traced as it would be on the full image.
        padded = cv2.copyMakeBorder(self.window.astype(np.uint8), 1, 1, 1, 1, cv2.BORDER_CONSTANT,
                                    value=0)
        outline = largest_outline(padded)
        if len(outline):
            outline += np.array([self.col0 - 1, self.row0 - 1], dtype=np.float32)
        return outline


def largest_outline(mask: np.ndarray) -> np.ndarray:
    """The outline of a binary mask's largest piece, (P, 2) float32 x, y in the mask's pixels.

    Only the largest external contour is kept: one polygon per instance, holes ignored,
    small stray pieces dropped. Vertices are the integer indices of the boundary pixels,
    so ``cv2.fillPoly`` of the polygon gives the piece back. An empty mask gives (0, 2).
    """
    contours, _ = cv2.findContours(np.ascontiguousarray(mask, dtype=np.uint8), cv2.RETR_EXTERNAL,
                                   cv2.CHAIN_APPROX_SIMPLE)
    if not contours:
        return np.zeros((0, 2), dtype=np.float32)
    largest = max(contours, key=cv2.contourArea)
    return largest.reshape(-1, 2).astype(np.float32)
