"""Anchor points and the box <-> distance transforms shared by the heads and the loss.

An anchor point sits at the centre of each grid cell of each level, in that level's grid
units; multiplying by the level's stride gives input pixels.
"""

from __future__ import annotations

import torch

STRIDES = (8, 16, 32)


def make_anchors(shapes: list[tuple[int, int]], strides: tuple[int, ...] = STRIDES,
                 offset: float = 0.5, device: torch.device | str = "cpu",
                 dtype: torch.dtype = torch.float32) -> tuple[torch.Tensor, torch.Tensor]:
    """Anchor centres for feature maps of the given ``(h, w)`` shapes.

    Returns ``points`` (A, 2) as (x, y) in grid units and ``stride`` (A, 1), where
    A = sum(h * w) over the levels, ordered level by level, row-major inside a level.
    """
    points, stride_column = [], []
    for (h, w), stride in zip(shapes, strides, strict=True):
        ys = torch.arange(h, device=device, dtype=dtype) + offset
        xs = torch.arange(w, device=device, dtype=dtype) + offset
        grid_y, grid_x = torch.meshgrid(ys, xs, indexing="ij")
        points.append(torch.stack((grid_x, grid_y), -1).view(-1, 2))
        stride_column.append(torch.full((h * w, 1), float(stride), device=device, dtype=dtype))
    return torch.cat(points), torch.cat(stride_column)


def dist2bbox(distance: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """(..., 4) left/top/right/bottom distances from ``points`` (..., 2) to xyxy boxes."""
    left_top, right_bottom = distance.chunk(2, dim=-1)
    return torch.cat((points - left_top, points + right_bottom), dim=-1)


def bbox2dist(points: torch.Tensor, boxes: torch.Tensor, reg_max: int) -> torch.Tensor:
    """xyxy ``boxes`` (..., 4) to distances from ``points``, clipped into DFL's bin range."""
    x1y1, x2y2 = boxes.chunk(2, dim=-1)
    distance = torch.cat((points - x1y1, x2y2 - points), dim=-1)
    return distance.clamp(0, reg_max - 1 - 0.01)
