"""Seeded training augmentations: HSV jitter, and one affine (flip, scale, rotation, shift).

Every random choice is drawn from a ``numpy.random.Generator`` that the dataset makes
from ``(seed, epoch, index)``, so a sample never depends on which worker builds it.
Geometry moves through a single 2x3 matrix: the image is warped by it, and polygons,
RLE masks, boxes and keypoints are mapped by the very same matrix (see
:mod:`model.data.label_geometry`), which keeps labels and pixels in step.

Matrices here act on *continuous* pixel coordinates, where pixel ``i`` covers
``[i, i + 1)``; :func:`warp_image` turns them into OpenCV's centre-indexed convention.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from model.data.letterbox import PAD_VALUE


@dataclass(frozen=True)
class AugmentConfig:
    """Strengths of each augmentation; zero switches one off.

    hsv_*: largest relative change of hue (fraction of the colour wheel), saturation and
    value. fliplr: probability of a horizontal flip. scale: the zoom is drawn from
    ``[1 - scale, 1 + scale]``. translate: largest shift as a fraction of imgsz.
    degrees: largest rotation. mosaic: probability of a 2x2 mosaic of four images.
    min_visible: an instance cut down to less than this fraction of its area is dropped.
    """

    hsv_h: float = 0.015
    hsv_s: float = 0.7
    hsv_v: float = 0.4
    fliplr: float = 0.5
    scale: float = 0.3
    translate: float = 0.1
    degrees: float = 5.0
    mosaic: float = 0.0
    min_visible: float = 0.1

    @classmethod
    def off(cls) -> AugmentConfig:
        """No augmentation at all: the sample is the plain letterbox."""
        return cls(hsv_h=0.0, hsv_s=0.0, hsv_v=0.0, fliplr=0.0, scale=0.0, translate=0.0,
                   degrees=0.0, mosaic=0.0)

    @property
    def is_off(self) -> bool:
        return not any((self.hsv_h, self.hsv_s, self.hsv_v, self.fliplr, self.scale,
                        self.translate, self.degrees, self.mosaic))


def identity() -> np.ndarray:
    return np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def compose(outer: np.ndarray, inner: np.ndarray) -> np.ndarray:
    """The 2x3 matrix that applies ``inner`` first, then ``outer``."""
    full = np.vstack([outer, [0.0, 0.0, 1.0]]) @ np.vstack([inner, [0.0, 0.0, 1.0]])
    return full[:2]


def scale_shift(ratio: float, shift_x: float, shift_y: float) -> np.ndarray:
    """``x -> x * ratio + shift``: a letterbox or a crop as a matrix."""
    return np.array([[ratio, 0.0, shift_x], [0.0, ratio, shift_y]])


def random_affine(rng: np.random.Generator, config: AugmentConfig, imgsz: int,
                  allow_flip: bool = True) -> tuple[np.ndarray, bool]:
    """Draws flip, zoom, rotation and shift about the canvas centre.

    Returns ``(matrix 2x3, flipped)``. ``allow_flip=False`` (pose tasks without a flip
    index) never flips but still draws, so the other choices do not move.
    """
    flip_draw = rng.random()
    flipped = allow_flip and flip_draw < config.fliplr
    zoom = 1.0 + rng.uniform(-config.scale, config.scale)
    angle = math.radians(rng.uniform(-config.degrees, config.degrees))
    shift = rng.uniform(-config.translate, config.translate, size=2) * imgsz
    centre = imgsz / 2.0
    cos, sin = math.cos(angle) * zoom, math.sin(angle) * zoom
    mirror = -1.0 if flipped else 1.0
    # Move the centre to the origin, mirror, rotate and zoom, then move it back and shift.
    linear = np.array([[cos * mirror, -sin], [sin * mirror, cos]])
    offset = np.array([centre, centre]) + shift - linear @ np.array([centre, centre])
    return np.hstack([linear, offset[:, None]]), flipped


def warp_image(image: np.ndarray, matrix: np.ndarray, size: int,
               interpolation: int = cv2.INTER_LINEAR, border: int = PAD_VALUE) -> np.ndarray:
    """Warps ``image`` by a continuous-coordinate ``matrix`` into a ``size x size`` canvas."""
    to_index = compose(scale_shift(1.0, -0.5, -0.5), compose(matrix, scale_shift(1.0, 0.5, 0.5)))
    channels = image.shape[2] if image.ndim == 3 else 0
    value = (border,) * channels if channels else border
    return cv2.warpAffine(image, to_index, (size, size), flags=interpolation,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=value)


def hsv_jitter(image_bgr: np.ndarray, rng: np.random.Generator, config: AugmentConfig) -> np.ndarray:
    """Shifts hue and scales saturation and value by seeded random amounts (uint8 BGR in/out)."""
    gains = rng.uniform(-1.0, 1.0, size=3) * np.array([config.hsv_h, config.hsv_s, config.hsv_v])
    if not gains.any():
        return image_bgr
    hue, sat, val = cv2.split(cv2.cvtColor(image_bgr, cv2.COLOR_BGR2HSV))
    levels = np.arange(256, dtype=np.float32)
    # OpenCV keeps 8-bit hue in 0..179, so the wheel wraps at 180.
    hue_lut = np.mod(levels + gains[0] * 180.0, 180.0).astype(np.uint8)
    sat_lut = np.clip(levels * (1.0 + gains[1]), 0, 255).astype(np.uint8)
    val_lut = np.clip(levels * (1.0 + gains[2]), 0, 255).astype(np.uint8)
    hsv = cv2.merge([cv2.LUT(hue, hue_lut), cv2.LUT(sat, sat_lut), cv2.LUT(val, val_lut)])
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)
