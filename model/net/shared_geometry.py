"""Shared garment geometry: segment tasks that label the same shapes on one instance branch.

``state`` and ``layer`` label the same garments. In the paper's model each task has its
own neck, boxes, mask coefficients and Proto, so the two can disagree on a garment's
shape. :class:`SharedGeometryBranch` gives such tasks one neck and one
:class:`SharedSegment` head: one box branch, one mask-coefficient branch and one Proto,
and a class branch per task. Every anchor then proposes one box and one mask, scored
once per task, and every label of every task trains the same instance segmenter
(:mod:`model.train.shared_geometry_loss`: one assignment, a class loss per task).

The head's outputs per task have the shape of :class:`model.net.heads.Segment`'s, so the
post-processing, the Predictor and evaluation treat them as any segment task's; the
box, ``mask_coef`` and ``proto`` tensors are the same objects in every task's output.
"""

from __future__ import annotations

import torch
from torch import nn

from common.errors import TeelabError
from model.net.anchors import STRIDES, make_anchors
from model.net.blocks import DFL, Proto
from model.net.heads import (
    MASK_COEFFICIENTS,
    REG_MAX,
    box_branches,
    class_branches,
    coefficient_branches,
    decode_box_logits,
    init_head_biases,
    refine_cells,
    refined,
)
from model.net.neck import PANNeck
from model.net.tasks import TaskSpec

GROUP_SEPARATOR = "+"  # a shared branch is named after its tasks: "state+layer"


def group_name(tasks: list[str] | tuple[str, ...]) -> str:
    return GROUP_SEPARATOR.join(tasks)


class SharedSegment(nn.Module):
    """One Segment head's boxes, mask coefficients and Proto; a class branch per task.

    ``task_classes``: task name -> its number of classes, in the group's order. Tensor
    names are Segment's (``box``, ``coef``, ``proto``, ``dfl``, ``refine``) but for
    ``cls.<task>``, so a separate task's geometry weights load by name.
    """

    task_type = "segment"

    def __init__(self, *, task_classes: dict[str, int], in_channels: tuple[int, int, int],
                 variant: str = "yolov8", proto_channels: int = 256,
                 strides: tuple[int, ...] = STRIDES) -> None:
        super().__init__()
        self.task_classes, self.variant, self.strides = dict(task_classes), variant, tuple(strides)
        self.reg_max = REG_MAX
        self.refine = refine_cells(in_channels, variant)
        self.box = box_branches(in_channels)
        self.cls = nn.ModuleDict({task: class_branches(in_channels, count)
                                  for task, count in self.task_classes.items()})
        self.dfl = DFL(REG_MAX)
        self.coef = coefficient_branches(in_channels)
        self.proto = Proto(in_channels[0], proto_channels, MASK_COEFFICIENTS)
        self.init_biases()

    def init_biases(self, image_size: int = 640) -> None:
        for task, count in self.task_classes.items():
            init_head_biases(self.box, self.cls[task], count, self.strides, image_size)

    def forward(self, feats: list[torch.Tensor], tasks: list[str] | None = None) -> dict:
        """``{task: Segment-shaped output}`` for ``tasks`` (default: all of the group)."""
        names = list(self.task_classes) if tasks is None else list(tasks)
        feats = refined(self.refine, feats)
        box = [head(x) for head, x in zip(self.box, feats, strict=True)]
        coef = torch.cat([head(x).flatten(2) for head, x in zip(self.coef, feats, strict=True)], 2)
        proto = self.proto(feats[0])
        logits = {task: [head(x) for head, x in zip(self.cls[task], feats, strict=True)]
                  for task in names}
        if self.training:
            return {task: {"feats": [torch.cat(pair, 1) for pair in zip(box, logits[task], strict=True)],
                           "mask_coef": coef, "proto": proto} for task in names}
        points, stride = make_anchors([x.shape[-2:] for x in box], self.strides,
                                      device=box[0].device, dtype=box[0].dtype)
        boxes = decode_box_logits(self.dfl, torch.cat([x.flatten(2) for x in box], 2), points, stride)
        coef = coef.transpose(1, 2)
        return {task: {"boxes": boxes,
                       "scores": torch.cat([x.flatten(2) for x in logits[task]], 2).sigmoid().transpose(1, 2),
                       "mask_coef": coef, "proto": proto} for task in names}


class SharedGeometryBranch(nn.Module):
    """Several segment tasks' layers: backbone features -> ``{task: head output}``."""

    def __init__(self, specs: list[TaskSpec], neck: PANNeck, head: SharedSegment) -> None:
        super().__init__()
        check_group([spec.name for spec in specs], {spec.name: spec for spec in specs})
        if list(head.task_classes) != [spec.name for spec in specs] or any(
                head.task_classes[spec.name] != spec.num_classes for spec in specs):
            raise TeelabError(f"shared head classes {head.task_classes} do not fit the tasks "
                              f"{[spec.name for spec in specs]}")
        self.specs = {spec.name: spec for spec in specs}
        self.neck, self.head = neck, head

    def task_outputs(self, features: tuple[torch.Tensor, torch.Tensor, torch.Tensor],
                     tasks: list[str]) -> dict:
        return self.head(self.neck(features), tasks)


def check_group(group: list[str], specs: dict[str, TaskSpec]) -> None:
    """A group is two or more distinct segment tasks of ``specs``."""
    label = group_name(group)
    if len(group) < 2 or len(set(group)) != len(group):
        raise TeelabError(f"shared geometry {label!r}: needs two or more different tasks")
    unknown = [task for task in group if task not in specs]
    if unknown:
        raise TeelabError(f"shared geometry {label!r}: no task {', '.join(unknown)} "
                          f"(tasks: {', '.join(specs)})")
    not_segment = [task for task in group if specs[task].type != "segment"]
    if not_segment:
        raise TeelabError(f"shared geometry {label!r}: only segment tasks share boxes and "
                          f"masks; {', '.join(not_segment)} is not one")


def check_groups(groups: list[list[str]], specs: dict[str, TaskSpec]) -> list[list[str]]:
    """``groups`` as lists of task names, each valid and no task in two of them."""
    if not isinstance(groups, (list, tuple)) or not all(
            isinstance(g, (list, tuple)) and all(isinstance(t, str) for t in g) for g in groups):
        raise TeelabError("shared geometry must be a list of task-name lists")
    seen: set[str] = set()
    for group in groups:
        check_group(list(group), specs)
        twice = seen.intersection(group)
        if twice:
            raise TeelabError(f"task {', '.join(sorted(twice))} is in two shared-geometry groups")
        seen.update(group)
    return [list(group) for group in groups]
