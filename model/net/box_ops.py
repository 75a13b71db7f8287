"""Box geometry shared by the assigner, the loss and post-processing.

Every box is xyxy (x1, y1, x2, y2) in one coordinate system (pixels or grid units); the
functions broadcast over leading dimensions like ordinary tensor arithmetic.
"""

from __future__ import annotations

import math

import torch


def _widths_heights(box: torch.Tensor, eps: float) -> tuple[torch.Tensor, torch.Tensor]:
    return box[..., 2] - box[..., 0], box[..., 3] - box[..., 1] + eps


def _intersection(box1: torch.Tensor, box2: torch.Tensor) -> torch.Tensor:
    width = torch.minimum(box1[..., 2], box2[..., 2]) - torch.maximum(box1[..., 0], box2[..., 0])
    height = torch.minimum(box1[..., 3], box2[..., 3]) - torch.maximum(box1[..., 1], box2[..., 1])
    return width.clamp(min=0) * height.clamp(min=0)


def bbox_iou(box1: torch.Tensor, box2: torch.Tensor, eps: float = 1e-7) -> torch.Tensor:
    """Intersection over union of ``box1`` (..., 4) and ``box2`` (..., 4) -> (...)."""
    w1, h1 = _widths_heights(box1, eps)
    w2, h2 = _widths_heights(box2, eps)
    inter = _intersection(box1, box2)
    return inter / (w1 * h1 + w2 * h2 - inter + eps)


def pairwise_iou(boxes1: torch.Tensor, boxes2: torch.Tensor) -> torch.Tensor:
    """IoU of every box in ``boxes1`` (N, 4) with every box in ``boxes2`` (M, 4) -> (N, M)."""
    return bbox_iou(boxes1[:, None, :], boxes2[None, :, :])


def bbox_ciou(box1: torch.Tensor, box2: torch.Tensor, eps: float = 1e-7) -> torch.Tensor:
    """Complete IoU (Zheng et al. 2020) of ``box1`` (..., 4) and ``box2`` (..., 4) -> (...).

    CIoU = IoU - rho^2 / c^2 - alpha * v, where rho is the distance between the centres,
    c the diagonal of the smallest enclosing box, v = 4 / pi^2 * (atan(w2/h2) - atan(w1/h1))^2
    and alpha = v / (1 - IoU + v). alpha is held constant for the gradient, as in the paper.
    """
    w1, h1 = _widths_heights(box1, eps)
    w2, h2 = _widths_heights(box2, eps)
    inter = _intersection(box1, box2)
    iou = inter / (w1 * h1 + w2 * h2 - inter + eps)

    enclosing_w = torch.maximum(box1[..., 2], box2[..., 2]) - torch.minimum(box1[..., 0], box2[..., 0])
    enclosing_h = torch.maximum(box1[..., 3], box2[..., 3]) - torch.minimum(box1[..., 1], box2[..., 1])
    diagonal_sq = enclosing_w**2 + enclosing_h**2 + eps
    centre_dx = (box2[..., 0] + box2[..., 2] - box1[..., 0] - box1[..., 2]) / 2
    centre_dy = (box2[..., 1] + box2[..., 3] - box1[..., 1] - box1[..., 3]) / 2
    centre_distance_sq = centre_dx**2 + centre_dy**2

    aspect = (4 / math.pi**2) * (torch.atan(w2 / h2) - torch.atan(w1 / h1)) ** 2
    with torch.no_grad():
        alpha = aspect / (aspect - iou + (1 + eps))
    return iou - (centre_distance_sq / diagonal_sq + alpha * aspect)


def box_area(boxes: torch.Tensor) -> torch.Tensor:
    """Area of xyxy ``boxes`` (..., 4) -> (...); inverted boxes count as empty."""
    return (boxes[..., 2] - boxes[..., 0]).clamp(min=0) * (boxes[..., 3] - boxes[..., 1]).clamp(min=0)


def box_interior(boxes: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """(n, height, width) bool: the pixels whose centre lies inside each of ``boxes`` (n, 4),
    i.e. x1 <= col + 0.5 < x2 and y1 <= row + 0.5 < y2."""
    cols = torch.arange(width, device=boxes.device, dtype=boxes.dtype) + 0.5
    rows = torch.arange(height, device=boxes.device, dtype=boxes.dtype) + 0.5
    x1, y1, x2, y2 = (boxes[:, i, None, None] for i in range(4))
    inside_cols = (cols >= x1) & (cols < x2)                      # (n, 1, width)
    inside_rows = (rows[:, None] >= y1) & (rows[:, None] < y2)    # (n, height, 1)
    return inside_cols & inside_rows


def crop_mask(masks: torch.Tensor, boxes: torch.Tensor) -> torch.Tensor:
    """Zeroes ``masks`` (n, h, w) outside ``boxes`` (n, 4), given in the masks' pixel units."""
    return masks * box_interior(boxes, masks.shape[1], masks.shape[2])
