"""Letterboxing: the one resize that training and inference share.

An image of size (h, w) is scaled by r = min(S / h, S / w) to (round(h r), round(w r)),
then padded with grey 114 to S x S. The pad is split evenly, the odd pixel going right
and bottom, so ``pad = (px, py)`` are the left and top pads in whole pixels. A point
(x, y) of the original lands at (x r + px, y r + py).
"""

from __future__ import annotations

import cv2
import numpy as np
import torch

PAD_VALUE = 114


def letterbox_bgr(image_bgr: np.ndarray, imgsz: int) -> tuple[np.ndarray, float, tuple[int, int]]:
    """Resizes and pads a (h, w, 3) uint8 BGR image -> ((S, S, 3) uint8 BGR, r, (px, py))."""
    if image_bgr.ndim != 3 or image_bgr.shape[2] != 3:
        raise ValueError(f"expected an (h, w, 3) BGR image, got shape {image_bgr.shape}")
    height, width = image_bgr.shape[:2]
    ratio = min(imgsz / height, imgsz / width)
    new_w = min(imgsz, max(1, round(width * ratio)))
    new_h = min(imgsz, max(1, round(height * ratio)))
    if (new_w, new_h) != (width, height):
        image_bgr = cv2.resize(image_bgr, (new_w, new_h), interpolation=cv2.INTER_LINEAR)
    pad_x, pad_y = (imgsz - new_w) // 2, (imgsz - new_h) // 2
    canvas = np.full((imgsz, imgsz, 3), PAD_VALUE, dtype=np.uint8)
    canvas[pad_y:pad_y + new_h, pad_x:pad_x + new_w] = image_bgr
    return canvas, ratio, (pad_x, pad_y)


def to_model_input(image_bgr: np.ndarray) -> np.ndarray:
    """(S, S, 3) uint8 BGR -> (3, S, S) float32 RGB in 0..1, the layout of ``batch["images"]``."""
    rgb = image_bgr[:, :, ::-1].transpose(2, 0, 1)
    return np.ascontiguousarray(rgb, dtype=np.float32) / 255.0


def letterbox(image_bgr: np.ndarray, imgsz: int) -> tuple[np.ndarray, float, tuple[int, int]]:
    """Letterboxes a BGR image straight to the model's input: ((3, S, S) float32 RGB 0..1, r, pad)."""
    canvas, ratio, pad = letterbox_bgr(image_bgr, imgsz)
    return to_model_input(canvas), ratio, pad


def boxes_to_original(boxes: torch.Tensor, ratio: float, pad: tuple[float, float],
                      orig_shape: tuple[int, int]) -> torch.Tensor:
    """Maps xyxy ``boxes`` (n, 4) from letterboxed input pixels back to the original image,
    clipped to its (h, w)."""
    height, width = orig_shape
    offset = boxes.new_tensor([pad[0], pad[1], pad[0], pad[1]])
    original = (boxes - offset) / ratio
    limits = boxes.new_tensor([width, height, width, height])
    return torch.minimum(original.clamp(min=0), limits)


def points_to_original(points: torch.Tensor, ratio: float, pad: tuple[float, float]) -> torch.Tensor:
    """Maps (..., 2) x, y points from letterboxed input pixels back to the original image."""
    return (points - points.new_tensor([pad[0], pad[1]])) / ratio
