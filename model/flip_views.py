"""Test-time flip: one head output from an image and its mirror image, before NMS.

The two views are averaged anchor by anchor. Anchor grids are symmetric, so each anchor
of the image has a mirror anchor in the mirror image (same level and row, column
``w - 1 - c``): their class scores are averaged, and so are their boxes once the mirror's
is mirrored back (x -> W - x in letterboxed input pixels). Masks are averaged in logit
space through the prototypes: a mask is sigmoid(coef @ proto), and mirroring the
prototype grid mirrors every mask made from it, so the two views' prototypes stand side by
side (2 x 32 channels) and each anchor takes half of each view's coefficients. NMS and
the mask decoder (:mod:`model.postprocess`) then see one ordinary output.

A garment that only one view finds keeps half its score, which is what moves the average
precision: on the tuning pile sets it ranks those below the ones both views agree on.
"""

from __future__ import annotations

import torch

from model.net.anchors import STRIDES


def mirrored_boxes(boxes: torch.Tensor, width: int) -> torch.Tensor:
    """(..., 4) xyxy boxes of a mirrored image -> the same boxes on the original."""
    x1, y1, x2, y2 = boxes.unbind(-1)
    return torch.stack((width - x2, y1, width - x1, y2), dim=-1)


def mirror_order(height: int, width: int, strides: tuple[int, ...] = STRIDES) -> torch.Tensor:
    """(A,) for each anchor of an input, the anchor at its mirror position, in
    :func:`~model.net.anchors.make_anchors`' order (level by level, row-major)."""
    order, start = [], 0
    for stride in strides:
        rows, cols = height // stride, width // stride
        order.append(torch.arange(rows * cols).view(rows, cols).flip(-1).reshape(-1) + start)
        start += rows * cols
    return torch.cat(order)


def can_flip(output: dict) -> bool:
    """Keypoints have sides (a left sleeve's end is a right one in the mirror): a task with
    them keeps its first view only."""
    return "kpts" not in output and "boxes" in output and "scores" in output


def mean_of_views(output: dict, mirror: dict, height: int, width: int) -> dict:
    """One eval-mode head output (``boxes`` (B, A, 4), ``scores`` (B, A, nc), optional
    ``mask_coef`` (B, A, C) and ``proto`` (B, C, h, w)) from ``output`` (the image) and
    ``mirror`` (its mirror image), for an input of ``height`` x ``width`` px."""
    if not can_flip(output):
        return output
    order = mirror_order(height, width).to(output["boxes"].device)
    if order.numel() != output["boxes"].shape[1]:
        raise ValueError(f"{output['boxes'].shape[1]} anchors, but a {height} x {width} input "
                         f"has {order.numel()} at strides {STRIDES}")
    merged = {"boxes": (output["boxes"] + mirrored_boxes(mirror["boxes"][:, order], width)) / 2,
              "scores": (output["scores"] + mirror["scores"][:, order]) / 2}
    if "mask_coef" in output:
        merged["mask_coef"] = torch.cat((output["mask_coef"], mirror["mask_coef"][:, order]), dim=2) / 2
        merged["proto"] = torch.cat((output["proto"], mirror["proto"].flip(-1)), dim=1)
    return merged


def merge_outputs(outputs: dict[str, dict], mirrors: dict[str, dict], height: int,
                  width: int) -> dict[str, dict]:
    """:func:`mean_of_views` for every task of a model's output."""
    return {task: mean_of_views(output, mirrors[task], height, width) for task, output in outputs.items()}
