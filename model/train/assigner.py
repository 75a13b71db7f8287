"""The task-aligned assigner of TOOD (Feng et al. 2021), as YOLOv8 configures it.

For every ground-truth box it picks, among the anchors whose centre lies inside the box,
the ``topk`` with the highest alignment ``score ** alpha * IoU ** beta`` (score: the
predicted probability of the box's class; IoU: of the predicted box with the gt box).
An anchor picked by several boxes goes to the one its prediction overlaps most. The
target score of a positive anchor is its alignment, rescaled per gt box so that the
best-aligned anchor of that box gets the box's best IoU.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from model.net.box_ops import bbox_iou


@dataclass
class Assignment:
    """Targets per anchor. B images, A anchors, C classes.

    ``labels`` (B, A) long, ``boxes`` (B, A, 4), ``scores`` (B, A, C) soft targets (zero
    for background), ``foreground`` (B, A) bool, ``gt_index`` (B, A) long: which gt box
    (column of the padded gt tensors) the anchor was given; meaningful where foreground.
    """

    labels: torch.Tensor
    boxes: torch.Tensor
    scores: torch.Tensor
    foreground: torch.Tensor
    gt_index: torch.Tensor


@dataclass
class Match:
    """Which gt box each anchor was given, before class targets. B images, A anchors.

    ``foreground`` (B, A) bool, ``gt_index`` (B, A) long (meaningful where foreground) and
    ``quality`` (B, A): the anchor's alignment rescaled per gt box so that the box's
    best-aligned anchor gets the box's best IoU (zero for background).
    """

    foreground: torch.Tensor
    gt_index: torch.Tensor
    quality: torch.Tensor

    def assignment(self, gt_labels: torch.Tensor, gt_boxes: torch.Tensor,
                   num_classes: int) -> Assignment:
        """The targets of one task: its labels (B, M) long of its ``num_classes`` classes,
        where -1 (a garment this task does not label) makes the anchor a negative."""
        batch, anchors = self.gt_index.shape
        labels = gt_labels.gather(1, self.gt_index)
        target_labels = labels.clamp(0, num_classes - 1)
        target_boxes = gt_boxes.gather(1, self.gt_index[..., None].expand(batch, anchors, 4))
        target_scores = F.one_hot(target_labels, num_classes).to(self.quality.dtype)
        target_scores = target_scores * (self.foreground & (labels >= 0))[..., None]
        target_scores = target_scores * self.quality[..., None]
        return Assignment(target_labels, target_boxes, target_scores, self.foreground, self.gt_index)


class TaskAlignedAssigner:
    """Assigns gt boxes to anchors from the current predictions. Holds no parameters."""

    def __init__(self, num_classes: int, topk: int = 10, alpha: float = 0.5, beta: float = 6.0,
                 eps: float = 1e-9) -> None:
        self.num_classes = num_classes
        self.topk = topk
        self.alpha = alpha
        self.beta = beta
        self.eps = eps

    @torch.no_grad()
    def __call__(self, pred_scores: torch.Tensor, pred_boxes: torch.Tensor,
                 anchor_points: torch.Tensor, gt_labels: torch.Tensor, gt_boxes: torch.Tensor,
                 gt_valid: torch.Tensor) -> Assignment:
        """Assigns targets.

        pred_scores (B, A, C) probabilities; pred_boxes (B, A, 4) and anchor_points (A, 2)
        in the same units as gt_boxes (B, M, 4); gt_labels (B, M) long; gt_valid (B, M)
        bool marks the real boxes among the padding.
        """
        batch, anchors, classes = pred_scores.shape
        gts = gt_boxes.shape[1]
        if gts == 0:
            return self._background(pred_scores)
        labels = gt_labels.clamp(0, classes - 1)
        class_score = pred_scores.gather(2, labels[:, None, :].expand(batch, anchors, gts))
        match = self.match(class_score.transpose(1, 2), pred_boxes, anchor_points, gt_boxes, gt_valid)
        return match.assignment(gt_labels, gt_boxes, classes)

    @torch.no_grad()
    def match(self, class_score: torch.Tensor, pred_boxes: torch.Tensor,
              anchor_points: torch.Tensor, gt_boxes: torch.Tensor, gt_valid: torch.Tensor) -> Match:
        """The assignment from ``class_score`` (B, M, A): each anchor's predicted
        probability of each gt box's class (or of whatever the caller scores a gt by)."""
        batch, anchors = pred_boxes.shape[:2]
        if gt_boxes.shape[1] == 0:
            return Match(torch.zeros(batch, anchors, dtype=torch.bool, device=pred_boxes.device),
                         torch.zeros(batch, anchors, dtype=torch.long, device=pred_boxes.device),
                         pred_boxes.new_zeros(batch, anchors))
        candidate = self._centres_inside(anchor_points, gt_boxes) & gt_valid[:, :, None]
        iou = bbox_iou(gt_boxes[:, :, None, :], pred_boxes[:, None, :, :]).clamp(min=0)
        iou = iou * candidate                                                 # (B, M, A)
        alignment = class_score.pow(self.alpha) * iou.pow(self.beta) * candidate

        positive = self._top_candidates(alignment) & candidate
        positive = self._one_gt_per_anchor(positive, iou)

        foreground = positive.any(dim=1)                                      # (B, A)
        gt_index = positive.to(torch.uint8).argmax(dim=1)                     # (B, A)
        alignment = alignment * positive
        best_alignment = alignment.amax(dim=2, keepdim=True)                  # (B, M, 1)
        best_iou = (iou * positive).amax(dim=2, keepdim=True)                 # (B, M, 1)
        quality = (alignment * best_iou / (best_alignment + self.eps)).amax(dim=1)
        return Match(foreground, gt_index, quality)

    def _centres_inside(self, anchor_points: torch.Tensor, gt_boxes: torch.Tensor) -> torch.Tensor:
        """(B, M, A) bool: anchor centre strictly inside the gt box."""
        points = anchor_points[None, None, :, :]
        left_top = points - gt_boxes[:, :, None, :2]
        right_bottom = gt_boxes[:, :, None, 2:] - points
        return torch.cat((left_top, right_bottom), dim=-1).amin(dim=-1) > self.eps

    def _top_candidates(self, alignment: torch.Tensor) -> torch.Tensor:
        """(B, M, A) bool: the ``topk`` anchors of each gt box by alignment."""
        k = min(self.topk, alignment.shape[-1])
        top = alignment.topk(k, dim=-1).indices
        return torch.zeros_like(alignment, dtype=torch.bool).scatter_(-1, top, True)

    @staticmethod
    def _one_gt_per_anchor(positive: torch.Tensor, iou: torch.Tensor) -> torch.Tensor:
        """Where an anchor is positive for several gt boxes, keeps the one of highest IoU."""
        shared = positive.sum(dim=1, keepdim=True) > 1                        # (B, 1, A)
        if not shared.any():
            return positive
        # -1 off the anchor's own positives, so the winner is always one of them.
        best = torch.where(positive, iou, torch.full_like(iou, -1.0)).argmax(dim=1)
        best = F.one_hot(best, iou.shape[1]).transpose(1, 2).bool()
        return torch.where(shared, best, positive)

    def _background(self, pred_scores: torch.Tensor) -> Assignment:
        batch, anchors, _ = pred_scores.shape
        device = pred_scores.device
        return Assignment(
            labels=torch.zeros(batch, anchors, dtype=torch.long, device=device),
            boxes=torch.zeros(batch, anchors, 4, dtype=pred_scores.dtype, device=device),
            scores=torch.zeros_like(pred_scores),
            foreground=torch.zeros(batch, anchors, dtype=torch.bool, device=device),
            gt_index=torch.zeros(batch, anchors, dtype=torch.long, device=device),
        )
