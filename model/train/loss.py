"""YOLOv8's loss for each task type (their weighted sum: :mod:`model.train.multitask_loss`).

Per task, from the head's train-mode output (see model/net/heads.py):
- detect: BCE over class scores against the assigner's soft targets, CIoU and DFL on the
  boxes of the positive anchors, each weighted by the anchor's target score and divided
  by the sum of target scores (at least 1);
- segment: plus a per-instance mask BCE (coefficients @ prototypes at H/4), cropped to the
  gt box and divided by the box's area, averaged over the positive anchors;
- pose: plus the OKS keypoint loss and the keypoint-visibility BCE, averaged over them.
Gains: box 7.5 (also used for seg, as YOLOv8 does), cls 0.5, dfl 1.5, pose 12, kobj 1.

Partly labelled data: an image whose ``labelled`` flag is False for a task is cut out of
that task's loss before anything is computed. Its anchors are neither positives nor
negatives, and it does not enter the normalisation. The loss is NOT multiplied by the
batch size (YOLOv8 does; with SGD at YOLOv8's learning rates multiply it in the loop).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from common.errors import TeelabError
from model.net.anchors import STRIDES, bbox2dist, dist2bbox, make_anchors
from model.net.box_ops import bbox_ciou, box_area, crop_mask
from model.net.tasks import TaskSpec
from model.train.assigner import Assignment, TaskAlignedAssigner

__all__ = ["GAINS", "LOSS_BY_TYPE", "REG_MAX", "bbox_ciou", "decode_distances", "dfl_loss"]

REG_MAX = 16
GAINS = {"box": 7.5, "cls": 0.5, "dfl": 1.5, "pose": 12.0, "kobj": 1.0}
# Per-keypoint OKS constants of the COCO person keypoints; other skeletons weigh all equally.
COCO_KEYPOINT_SIGMAS = (0.26, 0.25, 0.25, 0.35, 0.35, 0.79, 0.79, 0.72, 0.72, 0.62, 0.62,
                        1.07, 1.07, 0.87, 0.87, 0.89, 0.89)


def decode_distances(pred_dist: torch.Tensor, reg_max: int = REG_MAX) -> torch.Tensor:
    """DFL logits (..., 4 * reg_max) -> expected (..., 4) left/top/right/bottom distances
    in grid units: a softmax over the bins 0..reg_max-1, then its mean bin."""
    probs = pred_dist.unflatten(-1, (4, reg_max)).softmax(dim=-1)
    bins = torch.arange(reg_max, device=pred_dist.device, dtype=probs.dtype)
    return probs @ bins


def dfl_loss(pred_dist: torch.Tensor, target: torch.Tensor, reg_max: int = REG_MAX) -> torch.Tensor:
    """Distribution focal loss (Li et al. 2020) of ``pred_dist`` (n, 4 * reg_max) logits for
    ``target`` (n, 4) distances in grid units -> (n,), the mean over the four sides.

    A target t between bins l = floor(t) and l + 1 is the cross-entropy to l weighted by
    (l + 1 - t) plus the cross-entropy to l + 1 weighted by (t - l).
    """
    target = target.clamp(0, reg_max - 1 - 0.01)
    left = target.long()
    weight_left = left + 1 - target
    logits = pred_dist.reshape(-1, reg_max)
    ce_left = F.cross_entropy(logits, left.view(-1), reduction="none").view_as(target)
    ce_right = F.cross_entropy(logits, (left + 1).view(-1), reduction="none").view_as(target)
    return (ce_left * weight_left + ce_right * (1 - weight_left)).mean(dim=-1)


@dataclass
class PaddedTargets:
    """The gt instances of the labelled images, padded to M per image.

    ``labels`` (b, M) long, ``boxes`` (b, M, 4) input pixels, ``valid`` (b, M) bool and
    ``rows`` (b, M) long: the instance's row in the task's batch tensors (-1 for padding).
    """

    labels: torch.Tensor
    boxes: torch.Tensor
    valid: torch.Tensor
    rows: torch.Tensor


def gather_targets(task_batch: dict, labelled_images: torch.Tensor, batch_size: int,
                   device: torch.device) -> PaddedTargets:
    """Pads the instances of the images in ``labelled_images`` (b,) into per-image rows."""
    count = labelled_images.numel()
    position = torch.full((batch_size,), -1, dtype=torch.long, device=device)
    position[labelled_images] = torch.arange(count, device=device)
    batch_idx = task_batch["batch_idx"].to(device).long()
    image_of_row = position[batch_idx] if batch_idx.numel() else batch_idx
    rows = (image_of_row >= 0).nonzero().squeeze(1)
    image_of_row = image_of_row[rows]
    order = torch.argsort(image_of_row, stable=True)
    rows, image_of_row = rows[order], image_of_row[order]
    per_image = torch.bincount(image_of_row, minlength=count)
    width = int(per_image.max()) if rows.numel() else 0
    slot = torch.arange(rows.numel(), device=device) - (per_image.cumsum(0) - per_image)[image_of_row]

    labels = torch.zeros(count, width, dtype=torch.long, device=device)
    boxes = torch.zeros(count, width, 4, device=device)
    valid = torch.zeros(count, width, dtype=torch.bool, device=device)
    row_index = torch.full((count, width), -1, dtype=torch.long, device=device)
    labels[image_of_row, slot] = task_batch["cls"].to(device).long()[rows]
    boxes[image_of_row, slot] = task_batch["boxes"].to(device).float()[rows]
    valid[image_of_row, slot] = True
    row_index[image_of_row, slot] = rows
    return PaddedTargets(labels, boxes, valid, row_index)


@dataclass
class LossContext:
    """What the type-specific terms need from the detection part. b labelled images."""

    images: torch.Tensor          # (b,) their indices in the batch
    targets: PaddedTargets
    assignment: Assignment        # boxes in input pixels
    points: torch.Tensor          # (A, 2) anchor centres, grid units
    strides: torch.Tensor         # (A, 1)
    image_shape: tuple[int, int]  # (H, W) of the input

    def assigned_rows(self) -> torch.Tensor:
        """(n,) batch-tensor row of the gt instance of each positive anchor."""
        rows = self.targets.rows.gather(1, self.assignment.gt_index)
        return rows[self.assignment.foreground]


@dataclass
class Predictions:
    """A detection head's train-mode maps of the b labelled images, per anchor."""

    dist: torch.Tensor     # (b, A, 4 * reg_max) DFL logits
    logits: torch.Tensor   # (b, A, nc) class logits
    boxes: torch.Tensor    # (b, A, 4) decoded xyxy, grid units
    points: torch.Tensor   # (A, 2) anchor centres, grid units
    strides: torch.Tensor  # (A, 1)


def split_predictions(feats: list[torch.Tensor], images: torch.Tensor, reg_max: int = REG_MAX,
                      strides: tuple[int, ...] = STRIDES) -> Predictions:
    """The (B, 4 * reg_max + nc, h, w) maps of a head, for the batch rows ``images`` (b,)."""
    pred = torch.cat([f.flatten(2) for f in feats], dim=2)[images].float()       # (b, no, A)
    dist = pred[:, :4 * reg_max].transpose(1, 2)                                  # (b, A, 64)
    logits = pred[:, 4 * reg_max:].transpose(1, 2)                                # (b, A, nc)
    points, anchor_strides = make_anchors([tuple(f.shape[-2:]) for f in feats], strides,
                                          device=pred.device)
    boxes = dist2bbox(decode_distances(dist, reg_max), points)                    # grid units
    return Predictions(dist, logits, boxes, points, anchor_strides)


def box_losses(pred: Predictions, assignment: Assignment, score_sum: torch.Tensor,
               reg_max: int = REG_MAX) -> tuple[torch.Tensor, torch.Tensor]:
    """CIoU and DFL of the positive anchors, each weighted by the anchor's target score
    (summed over classes) and divided by ``score_sum``; gains not applied."""
    foreground = assignment.foreground
    weight = assignment.scores.sum(dim=-1)[foreground]                            # (n,)
    target_grid = assignment.boxes / pred.strides                                 # (b, A, 4)
    ciou = bbox_ciou(pred.boxes[foreground], target_grid[foreground])
    box = ((1.0 - ciou) * weight).sum() / score_sum
    target_dist = bbox2dist(pred.points, target_grid, reg_max)[foreground]
    dfl = (dfl_loss(pred.dist[foreground], target_dist, reg_max) * weight).sum() / score_sum
    return box, dfl


def mask_loss(output: dict, gt_masks: torch.Tensor, context: LossContext) -> torch.Tensor:
    """Per-instance mask BCE (coefficients @ prototypes) of the positive anchors, cropped to
    the gt box and divided by its area, averaged over them; the gain not applied.
    ``gt_masks`` (M, mh, mw): the masks of the rows ``context.targets.rows`` points at."""
    proto = output["proto"][context.images].float()                              # (b, 32, mh, mw)
    coef = output["mask_coef"][context.images].float()                           # (b, 32, A)
    _, num_protos, mask_h, mask_w = proto.shape
    height, width = context.image_shape
    to_mask_units = proto.new_tensor([mask_w / width, mask_h / height] * 2)
    foreground = context.assignment.foreground
    rows = context.targets.rows.gather(1, context.assignment.gt_index)
    gt_masks = gt_masks.to(proto.device)
    if gt_masks.shape[-2:] != (mask_h, mask_w) and gt_masks.shape[0]:
        gt_masks = F.interpolate(gt_masks[None].float(), (mask_h, mask_w), mode="nearest")[0]

    total = proto.sum() * 0.0 + coef.sum() * 0.0
    for i in range(proto.shape[0]):
        positive = foreground[i]
        if not positive.any():
            continue
        logits = coef[i][:, positive].T @ proto[i].view(num_protos, -1)
        logits = logits.view(-1, mask_h, mask_w)                                  # (n, mh, mw)
        target = gt_masks[rows[i][positive]].float()
        bce = F.binary_cross_entropy_with_logits(logits, target, reduction="none")
        boxes = context.assignment.boxes[i][positive] * to_mask_units
        area = box_area(boxes).clamp(min=1.0)
        total = total + (crop_mask(bce, boxes).sum(dim=(1, 2)) / area).sum()
    return total / foreground.sum().clamp(min=1)


def zero_connected(output: dict) -> torch.Tensor:
    """A zero that depends on every tensor of ``output``, so backward sees the whole graph."""
    tensors = [t for value in output.values()
               for t in (value if isinstance(value, (list, tuple)) else [value])]
    return sum(t.float().sum() * 0.0 for t in tensors)


class DetectionLoss:
    """YOLOv8's detection loss for one task: box, cls, dfl."""

    components: tuple[str, ...] = ("box", "cls", "dfl")

    def __init__(self, spec: TaskSpec, reg_max: int = REG_MAX,
                 strides: tuple[int, ...] = STRIDES, gains: dict[str, float] | None = None) -> None:
        self.spec = spec
        self.reg_max = reg_max
        self.strides = strides
        self.gains = {**GAINS, **(gains or {})}
        self.assigner = TaskAlignedAssigner(spec.num_classes, topk=10, alpha=0.5, beta=6.0)

    def __call__(self, output: dict, task_batch: dict | None,
                 image_shape: tuple[int, int]) -> dict[str, torch.Tensor]:
        """Returns each component, gains applied, as a scalar tensor."""
        feats = output["feats"]
        batch_size, channels = feats[0].shape[:2]
        expected = 4 * self.reg_max + self.spec.num_classes
        if channels != expected:
            raise TeelabError(f"task {self.spec.name}: head gives {channels} channels per anchor, "
                              f"the loss expects {expected} (4*{self.reg_max} + {self.spec.num_classes})")
        device = feats[0].device
        labelled = (torch.zeros(batch_size, dtype=torch.bool, device=device) if task_batch is None
                    else task_batch["labelled"].to(device).bool())
        images = labelled.nonzero().squeeze(1)
        if images.numel() == 0:
            zero = zero_connected(output)
            return {name: zero for name in self.components}

        pred = split_predictions(feats, images, self.reg_max, self.strides)
        targets = gather_targets(task_batch, images, batch_size, device)
        assignment = self.assigner(pred.logits.detach().sigmoid(), pred.boxes.detach() * pred.strides,
                                   pred.points * pred.strides, targets.labels, targets.boxes,
                                   targets.valid)
        score_sum = assignment.scores.sum().clamp(min=1.0)
        cls = F.binary_cross_entropy_with_logits(pred.logits, assignment.scores,
                                                 reduction="sum") / score_sum
        box, dfl = box_losses(pred, assignment, score_sum, self.reg_max)
        losses = {"box": box * self.gains["box"], "cls": cls * self.gains["cls"],
                  "dfl": dfl * self.gains["dfl"]}
        context = LossContext(images, targets, assignment, pred.points, pred.strides, image_shape)
        losses.update(self.instance_losses(output, task_batch, context))
        return losses

    def instance_losses(self, output: dict, task_batch: dict, context: LossContext
                        ) -> dict[str, torch.Tensor]:
        """The type's own terms (masks, keypoints) on the positive anchors."""
        return {}


class SegmentationLoss(DetectionLoss):
    """Detection loss plus the per-instance mask BCE: box, cls, dfl, seg."""

    components = ("box", "cls", "dfl", "seg")

    def instance_losses(self, output: dict, task_batch: dict, context: LossContext
                        ) -> dict[str, torch.Tensor]:
        return {"seg": mask_loss(output, task_batch["masks"], context) * self.gains["box"]}


class PoseLoss(DetectionLoss):
    """Detection loss plus OKS keypoint loss and keypoint objectness: box, cls, dfl, pose, kobj."""

    components = ("box", "cls", "dfl", "pose", "kobj")

    def __init__(self, spec: TaskSpec, **kwargs) -> None:
        super().__init__(spec, **kwargs)
        keypoints = spec.kpt_shape[0]
        sigmas = (COCO_KEYPOINT_SIGMAS if keypoints == len(COCO_KEYPOINT_SIGMAS)
                  else (10.0 / keypoints,) * keypoints)
        self.sigmas = torch.tensor(sigmas) / 10.0

    def instance_losses(self, output: dict, task_batch: dict, context: LossContext
                        ) -> dict[str, torch.Tensor]:
        keypoints, dims = self.spec.kpt_shape
        raw = output["kpts"][context.images].float()                             # (b, K*d, A)
        raw = raw.view(raw.shape[0], keypoints, dims, -1).permute(0, 3, 1, 2)     # (b, A, K, d)
        foreground = context.assignment.foreground
        if not foreground.any():
            zero = raw.sum() * 0.0
            return {"pose": zero, "kobj": zero}

        pred = raw[foreground]                                                    # (n, K, d)
        anchor = context.points.expand(raw.shape[0], -1, -1)[foreground]          # (n, 2)
        stride = context.strides.expand(raw.shape[0], -1, -1)[foreground]         # (n, 1)
        pred_xy = pred[..., :2] * 2.0 + (anchor[:, None, :] - 0.5)                 # grid units
        gt = task_batch["keypoints"].to(pred.device).float()[context.assigned_rows()]
        gt_xy = gt[..., :2] / stride[:, None, :]
        visible = gt[..., 2] != 0 if gt.shape[-1] == 3 else torch.ones_like(gt[..., 0], dtype=torch.bool)
        area = box_area(context.assignment.boxes[foreground] / stride)[:, None]   # (n, 1)

        sigmas = self.sigmas.to(pred.device)
        distance_sq = (pred_xy - gt_xy).pow(2).sum(dim=-1)                        # (n, K)
        spread = distance_sq / ((2 * sigmas) ** 2 * (area + 1e-9) * 2)
        per_visible = keypoints / (visible.sum(dim=1, keepdim=True) + 1e-9)
        pose = (per_visible * (1 - torch.exp(-spread)) * visible).mean()
        kobj = (F.binary_cross_entropy_with_logits(pred[..., 2], visible.float())
                if dims == 3 else pred.sum() * 0.0)
        return {"pose": pose * self.gains["pose"], "kobj": kobj * self.gains["kobj"]}


LOSS_BY_TYPE = {"detect": DetectionLoss, "segment": SegmentationLoss, "pose": PoseLoss}
