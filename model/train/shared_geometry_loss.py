"""The loss of a shared-geometry group (:mod:`model.net.shared_geometry`): one assignment, a
class loss per task.

A garment is one instance of the group however many of its tasks label it: its ``state``
and ``layer`` annotations carry the same ``id`` (DESIGN section 3), so within an image (and
a mosaic piece) they are paired into one ground-truth instance with one box, one mask and
a class per task (-1 where a task does not label it: the table has no layer). Then:

- the task-aligned assigner runs once, scoring an anchor for a garment by the geometric
  mean of its predicted probabilities of the garment's classes (one per task that labels
  it), so the positives, their boxes and their masks are the same for every task;
- box (CIoU), DFL and mask BCE are computed once, on every image any task labels;
- each task's class BCE uses the shared positives with its own one-hot class targets, on
  the images that task labels; a garment the task does not label is a negative there.

Gains are YOLOv8's, as for separate branches; the geometry terms carry the sum of the
group's task weights (with separate branches each task has its own geometry terms, so the
backbone's balance between geometry and classes stays as it was).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from common.errors import TeelabError
from model.net.anchors import STRIDES
from model.net.shared_geometry import group_name
from model.net.tasks import TaskSpec
from model.train.assigner import Assignment, TaskAlignedAssigner
from model.train.loss import (
    GAINS,
    REG_MAX,
    LossContext,
    PaddedTargets,
    Predictions,
    box_losses,
    gather_targets,
    mask_loss,
    split_predictions,
    zero_connected,
)

GEOMETRY_COMPONENTS = ("box", "dfl", "seg")
LOG_FLOOR = 1e-9  # probabilities below this count as this in the geometric mean


@dataclass
class Garments:
    """The group's ground-truth instances of a batch, each once. G garments.

    ``batch_idx``, ``piece`` (mosaic piece) and ``ann_id`` (G,) long: the key that pairs a
    task's instance with a garment; ``boxes`` (G, 4) input pixels; ``masks`` (G, mh, mw);
    ``labels``: task -> (G,) long class of the garment in that task, -1 where it has none.
    """

    batch_idx: torch.Tensor
    piece: torch.Tensor
    ann_id: torch.Tensor
    boxes: torch.Tensor
    masks: torch.Tensor
    labels: dict[str, torch.Tensor]

    def add(self, rows: dict, chosen: torch.Tensor, task: str) -> None:
        """Appends the task-batch ``rows`` selected by ``chosen`` (M,) bool as new garments."""
        count = int(chosen.sum())
        for other, labels in self.labels.items():
            extra = (rows["cls"].long()[chosen] if other == task
                     else torch.full((count,), -1, dtype=torch.long, device=labels.device))
            self.labels[other] = torch.cat((labels, extra))
        self.batch_idx = torch.cat((self.batch_idx, rows["batch_idx"].long()[chosen]))
        self.piece = torch.cat((self.piece, rows["piece"].long()[chosen]))
        self.ann_id = torch.cat((self.ann_id, rows["ann_id"].long()[chosen]))
        self.boxes = torch.cat((self.boxes, rows["boxes"].float()[chosen]))
        self.masks = torch.cat((self.masks, rows["masks"][chosen].to(self.masks.dtype)))

    def pair(self, rows: dict, chosen: torch.Tensor) -> torch.Tensor:
        """For each row of a task batch, the garment of the same image, mosaic piece and
        annotation id (-1 for none, and for the rows ``chosen`` leaves out)."""
        image, piece, ann = rows["batch_idx"].long(), rows["piece"].long(), rows["ann_id"].long()
        same = ((image[:, None] == self.batch_idx[None, :]) & (piece[:, None] == self.piece[None, :])
                & (ann[:, None] == self.ann_id[None, :]) & (ann >= 0)[:, None] & chosen[:, None])
        if same.shape[1] == 0:
            return torch.full_like(image, -1)
        first = same.to(torch.uint8).argmax(dim=1)
        return torch.where(same.any(dim=1), first, torch.full_like(first, -1))


def collect_garments(tasks: list[str], labels: dict[str, dict], labelled: dict[str, torch.Tensor],
                     mask_shape: tuple[int, int], device: torch.device) -> Garments:
    """Every instance of the group's tasks on the images each labels, paired by annotation
    id: the first task's instances, then each later task's that pair with none before."""
    empty = torch.zeros(0, dtype=torch.long, device=device)
    garments = Garments(empty, empty, empty, torch.zeros(0, 4, device=device),
                        torch.zeros(0, *mask_shape, dtype=torch.uint8, device=device),
                        {task: empty for task in tasks})
    for task in tasks:
        rows = labels.get(task)
        if rows is None:
            continue
        if "ann_id" not in rows or "piece" not in rows:
            raise TeelabError(f"task {task}: the shared-geometry loss pairs instances by "
                              "annotation id, and the batch has no ann_id/piece (model.data.datasets.collate gives them)")
        rows = {key: value.to(device) for key, value in rows.items()}
        image = rows["batch_idx"].long()
        chosen = labelled[task][image] if image.numel() else image.bool()
        paired = garments.pair(rows, chosen)
        garments.labels[task][paired[paired >= 0]] = rows["cls"].long()[paired >= 0]
        garments.add(rows, chosen & (paired < 0), task)
    return garments


@dataclass
class GroupTargets:
    """One batch's targets for a group, over the b images some task of it labels.

    ``shapes``: the one assignment (one class: the garment), whose positives, boxes and
    scores drive box, DFL and mask terms; ``classes``: per task, the same positives with
    that task's class targets; ``labelled``: per task, which of the b images it labels.
    """

    tasks: list[str]
    images: torch.Tensor
    garments: Garments
    padded: PaddedTargets
    labelled: dict[str, torch.Tensor]
    preds: dict[str, Predictions]
    shapes: Assignment
    classes: dict[str, Assignment]


class SharedGeometryLoss:
    """One group's loss: ``{group name: {box, dfl, seg}, task: {cls}, ...}``."""

    def __init__(self, specs: list[TaskSpec], reg_max: int = REG_MAX,
                 strides: tuple[int, ...] = STRIDES, gains: dict[str, float] | None = None) -> None:
        self.specs = {spec.name: spec for spec in specs}
        self.name = group_name(list(self.specs))
        self.reg_max, self.strides = reg_max, strides
        self.gains = {**GAINS, **(gains or {})}
        # Class counts differ per task; the assigner is only asked to match (see __call__).
        self.assigner = TaskAlignedAssigner(1, topk=10, alpha=0.5, beta=6.0)

    def __call__(self, outputs: dict[str, dict], labels: dict[str, dict],
                 image_shape: tuple[int, int]) -> dict[str, dict[str, torch.Tensor]]:
        """``outputs``: the train-mode outputs of the group's tasks that the model ran;
        ``labels``: the batch's ``tasks`` (a task missing there is unlabelled)."""
        found = self.targets(outputs, labels)
        if found is None:
            zero = sum(zero_connected(output) for output in outputs.values())
            return {self.name: {c: zero for c in GEOMETRY_COMPONENTS},
                    **{task: {"cls": zero} for task in outputs}}
        geometry = found.preds[found.tasks[0]]  # every task's boxes are these, by construction
        score_sum = found.shapes.scores.sum().clamp(min=1.0)
        box, dfl = box_losses(geometry, found.shapes, score_sum, self.reg_max)
        context = LossContext(found.images, found.padded, found.shapes, geometry.points,
                              geometry.strides, image_shape)
        seg = mask_loss(outputs[found.tasks[0]], found.garments.masks, context)
        losses = {self.name: {"box": box * self.gains["box"], "dfl": dfl * self.gains["dfl"],
                              "seg": seg * self.gains["box"]}}
        for task in found.tasks:
            chosen = found.labelled[task]
            logits, wanted = found.preds[task].logits[chosen], found.classes[task].scores[chosen]
            cls = (F.binary_cross_entropy_with_logits(logits, wanted, reduction="sum")
                   / wanted.sum().clamp(min=1.0)) if chosen.any() else found.preds[task].logits.sum() * 0.0
            losses[task] = {"cls": cls * self.gains["cls"]}
        return losses

    def targets(self, outputs: dict[str, dict], labels: dict[str, dict]) -> GroupTargets | None:
        """The one assignment of the batch's garments and each task's class targets, or
        None when no task of the group labels any image of the batch."""
        tasks = [task for task in self.specs if task in outputs]
        feats = outputs[tasks[0]]["feats"]
        batch_size, device = feats[0].shape[0], feats[0].device
        labelled = {task: (labels[task]["labelled"].to(device).bool() if task in labels
                           else torch.zeros(batch_size, dtype=torch.bool, device=device))
                    for task in tasks}
        images = torch.stack(list(labelled.values())).any(dim=0).nonzero().squeeze(1)
        if images.numel() == 0:
            return None
        mask_shape = next((tuple(labels[t]["masks"].shape[-2:]) for t in tasks
                           if "masks" in labels.get(t, {})), tuple(outputs[tasks[0]]["proto"].shape[-2:]))
        garments = collect_garments(tasks, labels, labelled, mask_shape, device)
        padded = gather_targets({"batch_idx": garments.batch_idx, "boxes": garments.boxes,
                                 "cls": torch.zeros_like(garments.batch_idx)}, images, batch_size, device)
        rows = padded.rows.clamp(min=0)
        task_labels = {task: torch.where(padded.valid, garments.labels[task][rows],
                                         torch.full_like(rows, -1)) for task in tasks}
        labelled_here = {task: labelled[task][images] for task in tasks}
        preds = {task: split_predictions(outputs[task]["feats"], images, self.reg_max, self.strides)
                 for task in tasks}
        geometry = preds[tasks[0]]
        match = self.assigner.match(self._garment_scores(preds, task_labels, labelled_here),
                                    geometry.boxes.detach() * geometry.strides,
                                    geometry.points * geometry.strides, padded.boxes, padded.valid)
        classes = {task: match.assignment(task_labels[task], padded.boxes, self.specs[task].num_classes)
                   for task in tasks}
        return GroupTargets(tasks, images, garments, padded, labelled_here, preds,
                            match.assignment(torch.zeros_like(rows), padded.boxes, 1), classes)

    @staticmethod
    def _garment_scores(preds: dict, task_labels: dict[str, torch.Tensor],
                        labelled: dict[str, torch.Tensor]) -> torch.Tensor:
        """(b, M, A): per garment and anchor, the geometric mean of the anchor's predicted
        probabilities of the garment's classes, over the tasks that label it there."""
        log_sum, count = 0.0, 0.0
        for task, pred in preds.items():
            probs = pred.logits.detach().sigmoid()                                    # (b, A, nc)
            labels = task_labels[task]                                                # (b, M)
            picked = probs.gather(2, labels.clamp(min=0)[:, None, :].expand(-1, probs.shape[1], -1))
            known = ((labels >= 0) & labelled[task][:, None]).to(probs.dtype)[..., None]  # (b, M, 1)
            log_sum = log_sum + known * picked.transpose(1, 2).clamp(min=LOG_FLOOR).log()
            count = count + known
        return (log_sum / torch.as_tensor(count).clamp(min=1.0)).exp()
