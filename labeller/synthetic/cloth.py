"""Real cloth for synthetic shirts: square patches of garment pixels, and faces tiled from them.

A patch is the largest square that fits well inside one garment's mask (so no table shows
in it), kept with the garment's length so that a shirt drawn at another size gets its
weave, print and wrinkles at the size they had in the photo.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import cv2
import numpy as np

MIN_PATCH = 24  # pixels a side; smaller patches are mostly blur


@dataclass(frozen=True)
class Patch:
    rgb: np.ndarray        # (s, s, 3) uint8 BGR, all inside the garment
    garment_length: float  # the garment's longest side in the photo, pixels


class PatchSource(Protocol):
    """Anything that hands out patches (:class:`labeller.synthetic.textures.TexturePool`)."""

    def sample(self, rng: np.random.Generator) -> Patch: ...


def patch_of(rgb: np.ndarray, mask: np.ndarray) -> Patch | None:
    """The square around the point deepest inside ``mask`` (over ``rgb``), or None if too small."""
    padded = np.pad(mask, 1).astype(np.uint8)
    depth = cv2.distanceTransform(padded, cv2.DIST_L2, 5)[1:-1, 1:-1]
    y, x = np.unravel_index(int(np.argmax(depth)), depth.shape)
    half = int(depth[y, x] / np.sqrt(2.0)) - 1  # a square inscribed in the free circle
    if 2 * half < MIN_PATCH:
        return None
    square = rgb[y - half:y + half, x - half:x + half]
    return Patch(rgb=np.ascontiguousarray(square), garment_length=float(max(mask.shape)))


def photo_face(patch: Patch, size: tuple[int, int], shirt_length: float,
               rng: np.random.Generator) -> np.ndarray:
    """A (h, w, 3) face covered by ``patch`` at the shirt's scale, mirrored to tile seamlessly."""
    h, w = size
    scale = float(np.clip(shirt_length / patch.garment_length * rng.uniform(0.8, 1.25), 0.05, 20.0))
    side = max(4, int(round(patch.rgb.shape[0] * scale)))
    tile = cv2.resize(patch.rgb, (side, side), interpolation=cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR)
    block = np.vstack([np.hstack([tile, tile[:, ::-1]]), np.hstack([tile[::-1], tile[::-1, ::-1]])])
    reps_y, reps_x = h // block.shape[0] + 2, w // block.shape[1] + 2
    big = np.tile(block, (reps_y, reps_x, 1))
    y0, x0 = int(rng.integers(block.shape[0])), int(rng.integers(block.shape[1]))
    return np.ascontiguousarray(big[y0:y0 + h, x0:x0 + w])
