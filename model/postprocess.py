"""From a head's decoded output to final detections, masks and polygons.

Steps per image and task: keep each anchor's best class, drop scores under ``conf``,
keep the ``max_candidates`` best, run greedy NMS (class-aware by default), keep
``max_det``. Masks are decoded from the prototypes straight onto the original image's
pixel grid, in one bilinear resample that also undoes the letterbox, and only inside
each instance's box (see :mod:`model.mask_crops`).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import torch

from model.mask_crops import MaskCrop, largest_outline


@dataclass
class Detections:
    """One image's kept detections for one task, in letterboxed input pixels, best first.

    ``boxes`` (n, 4) xyxy, ``scores`` (n,), ``classes`` (n,) long, ``mask_coef`` (n, 32)
    for segment tasks, ``keypoints`` (n, K, 3) for pose tasks (x, y, visibility),
    ``margins`` (n,) the best class score less the second best (the score itself where the
    task has one class): near 0 where two classes tie.
    ``anchors`` (n,) long: the anchor each detection came from.
    """

    boxes: torch.Tensor
    scores: torch.Tensor
    classes: torch.Tensor
    mask_coef: torch.Tensor | None = None
    keypoints: torch.Tensor | None = None
    margins: torch.Tensor | None = None
    anchors: torch.Tensor | None = None


def nms(boxes: torch.Tensor, scores: torch.Tensor, iou_threshold: float,
        max_keep: int | None = None) -> torch.Tensor:
    """Greedy non-maximum suppression. ``boxes`` (N, 4) xyxy, ``scores`` (N,).

    Walks the boxes from the highest score down, keeping a box unless its IoU with an
    already kept box is above ``iou_threshold``. Returns the kept indices (best first).
    Costs O(N) memory and one vectorised step per kept box, in NumPy: at a thousand
    candidates a step is a few microseconds there, against tens for torch's per-op cost.
    IoU is :func:`model.net.box_ops.bbox_iou`'s, in the same float32 order of operations.
    """
    order = scores.argsort(descending=True)
    eps = np.float32(1e-7)
    x1, y1, x2, y2 = boxes[order].detach().cpu().float().numpy().T
    areas = (x2 - x1) * (y2 - y1 + eps)
    remaining = np.arange(len(order))
    kept: list[int] = []
    while remaining.size and (max_keep is None or len(kept) < max_keep):
        best, rest = remaining[0], remaining[1:]
        kept.append(int(best))
        width = np.minimum(x2[best], x2[rest]) - np.maximum(x1[best], x1[rest])
        height = np.minimum(y2[best], y2[rest]) - np.maximum(y1[best], y1[rest])
        inter = width.clip(min=0) * height.clip(min=0)
        iou = inter / (areas[best] + areas[rest] - inter + eps)
        remaining = rest[iou <= iou_threshold]
    return order[torch.tensor(kept, dtype=torch.long, device=order.device)]


def batched_nms(boxes: torch.Tensor, scores: torch.Tensor, classes: torch.Tensor,
                iou_threshold: float, max_keep: int | None = None) -> torch.Tensor:
    """NMS within each class only: boxes of different classes are shifted apart by a
    per-class offset larger than any coordinate, so they never overlap."""
    if boxes.numel() == 0:
        return torch.zeros(0, dtype=torch.long, device=boxes.device)
    offset = boxes.abs().max() * 2 + 1
    shifted = boxes + (classes.to(boxes.dtype) * offset)[:, None]
    return nms(shifted, scores, iou_threshold, max_keep)


def select_detections(output: dict, conf: float = 0.25, iou: float = 0.7, max_det: int = 300,
                      agnostic: bool = False, max_candidates: int = 3000) -> list[Detections]:
    """Filters a head's eval-mode output (boxes (B, A, 4), scores (B, A, nc), optional
    mask_coef (B, A, 32) and kpts (B, A, K, 3)) into per-image Detections."""
    results = []
    for i in range(output["boxes"].shape[0]):
        best_score, best_class = output["scores"][i].max(dim=-1)                 # (A,)
        candidates = (best_score > conf).nonzero().squeeze(1)
        if candidates.numel() > max_candidates:
            candidates = candidates[best_score[candidates].topk(max_candidates).indices]
        boxes, scores, classes = (output["boxes"][i][candidates], best_score[candidates],
                                  best_class[candidates])
        if agnostic:
            keep = nms(boxes, scores, iou, max_det)
        else:
            keep = batched_nms(boxes, scores, classes, iou, max_det)
        anchors = candidates[keep]
        results.append(Detections(
            boxes=boxes[keep], scores=scores[keep], classes=classes[keep],
            mask_coef=output["mask_coef"][i][anchors] if "mask_coef" in output else None,
            keypoints=output["kpts"][i][anchors] if "kpts" in output else None,
            margins=_margins(output["scores"][i][anchors]),
            anchors=anchors,
        ))
    return results


def _margins(scores: torch.Tensor) -> torch.Tensor:
    """(n, nc) class scores -> (n,) best less second best."""
    if scores.shape[-1] < 2:
        return scores[:, 0] if scores.numel() else scores.new_zeros(0)
    top = scores.topk(2, dim=-1).values
    return top[:, 0] - top[:, 1]


def detections_at(output: dict, lead: list[Detections], conf: float = 0.25) -> list[Detections]:
    """Another task's detections at the anchors ``lead`` kept, per image: the same boxes and
    mask coefficients, this task's best class and score, those under ``conf`` dropped, best
    first. For tasks that share one instance branch (``model.net.shared_geometry``), so that
    each of their instances has exactly the shape of one of the lead task's."""
    results = []
    for i, kept in enumerate(lead):
        score, cls = output["scores"][i][kept.anchors].max(dim=-1)
        order = score.argsort(descending=True)
        order = order[score[order] > conf]
        results.append(Detections(
            boxes=kept.boxes[order], scores=score[order], classes=cls[order],
            mask_coef=None if kept.mask_coef is None else kept.mask_coef[order],
            margins=_margins(output["scores"][i][kept.anchors[order]]),
            anchors=kept.anchors[order]))
    return results


def decode_masks(proto: torch.Tensor, coef: torch.Tensor, boxes: torch.Tensor,
                 input_shape: tuple[int, int], orig_shape: tuple[int, int], ratio: float,
                 pad: tuple[float, float], threshold: float = 0.5) -> torch.Tensor:
    """The masks of :func:`decode_mask_crops` as one (n, h, w) bool tensor."""
    crops = decode_mask_crops(proto, coef, boxes, input_shape, orig_shape, ratio, pad, threshold)
    full = np.stack([crop.full() for crop in crops]) if crops else np.zeros((0, *orig_shape), bool)
    return torch.from_numpy(full).to(proto.device)


def decode_mask_crops(proto: torch.Tensor, coef: torch.Tensor, boxes: torch.Tensor,
                      input_shape: tuple[int, int], orig_shape: tuple[int, int], ratio: float,
                      pad: tuple[float, float], threshold: float = 0.5,
                      with_quality: bool = False) -> list[MaskCrop]:
    """Instance masks on the original image, each as the window of its box.

    proto (32, mh, mw) prototypes of one image; coef (n, 32) mask coefficients; boxes
    (n, 4) xyxy in ORIGINAL pixels; input_shape (H, W) of the letterboxed input; orig_shape
    (h, w); ratio and pad of the letterbox.

    The probability maps sigmoid(coef @ proto) of all instances come from one matrix
    product. Each is sampled bilinearly (grid_sample's align_corners=False, border
    padding) at the centre of every original pixel inside the instance's box, mapped
    through the letterbox: input = original * ratio + pad, proto = input * mh / H. A
    pixel whose centre is outside the box stays False.

    The sampling is an affine map, so one ``cv2.warpAffine`` per instance fills its
    window. OpenCV rounds bilinear positions to 1/32 of a prototype cell; against exact
    sampling that flips about one pixel in ten million.

    ``with_quality``: also fill each crop's ``quality`` from its window's probabilities
    (one more pass over the window, so only where a caller asks; pre-annotation does).
    """
    count = coef.shape[0]
    if count == 0:
        return []
    num_protos, mask_h, mask_w = proto.shape
    probs = (coef.float() @ proto.float().view(num_protos, -1)).sigmoid()
    probs = probs.view(count, mask_h, mask_w).cpu().numpy()
    scale_x, scale_y = ratio * mask_w / input_shape[1], ratio * mask_h / input_shape[0]
    crops = []
    for k, (col0, row0, col1, row1) in enumerate(_pixel_windows(boxes, orig_shape).tolist()):
        if col1 <= col0 or row1 <= row0:
            crops.append(MaskCrop.empty(orig_shape))
            continue
        # Window pixel (c, r) -> prototype cell coordinates (cell centres at integers).
        to_proto = np.array([
            [scale_x, 0.0, (col0 + 0.5 + pad[0] / ratio) * scale_x - 0.5],
            [0.0, scale_y, (row0 + 0.5 + pad[1] / ratio) * scale_y - 0.5]])
        sampled = cv2.warpAffine(probs[k], to_proto, (col1 - col0, row1 - row0),
                                 flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                 borderMode=cv2.BORDER_REPLICATE)
        quality = float(np.abs(2.0 * sampled - 1.0).mean()) if with_quality else 1.0
        crops.append(MaskCrop(sampled > threshold, row0, col0, orig_shape, quality))
    return crops


def _pixel_windows(boxes: torch.Tensor, orig_shape: tuple[int, int]) -> np.ndarray:
    """(n, 4) int col0, row0, col1, row1: the pixels whose centres lie inside each box."""
    height, width = orig_shape
    edges = np.ceil(boxes.detach().cpu().double().numpy().reshape(-1, 4) - 0.5)
    limits = np.array([width, height, width, height], dtype=np.float64)
    return np.clip(edges, 0, limits).astype(np.int64)


def box_mask_crops(boxes: torch.Tensor, orig_shape: tuple[int, int]) -> list[MaskCrop]:
    """The masks of a detect task's boxes (original pixels): each box's pixel window, filled."""
    crops = []
    for col0, row0, col1, row1 in _pixel_windows(boxes, orig_shape).tolist():
        window = np.ones((max(row1 - row0, 0), max(col1 - col0, 0)), dtype=bool)
        crops.append(MaskCrop(window, row0, col0, orig_shape))
    return crops


# The outline a segment instance gets as its polygon.
mask_to_polygon = largest_outline
