"""The hard-sharing multi-task network: one backbone, then one neck and head per task."""

from __future__ import annotations

from collections.abc import Iterable

import torch
from torch import nn

from common.errors import TeelabError
from model.net.anchors import STRIDES
from model.net.backbone import Backbone
from model.net.heads import Detect
from model.net.neck import PANNeck
from model.net.tasks import TaskSpec


class TaskBranch(nn.Module):
    """One task's own layers: backbone features (P3, P4, P5) -> that task's head output."""

    def __init__(self, spec: TaskSpec, neck: PANNeck, head: Detect) -> None:
        super().__init__()
        if head.task_type != spec.type:
            raise TeelabError(f"task {spec.name}: a {spec.type} task needs a {spec.type} head, "
                              f"got {head.task_type}")
        self.spec, self.neck, self.head = spec, neck, head

    def forward(self, features: tuple[torch.Tensor, torch.Tensor, torch.Tensor]) -> dict:
        return self.head(self.neck(features))


class MultiTaskModel(nn.Module):
    """``model(images (B, 3, H, W), tasks=None) -> {task_name: head_output}``.

    The backbone runs once per call, whatever the number of tasks; ``tasks`` picks a
    subset (all tasks by default). Head outputs are described in :mod:`model.net.heads`.
    """

    strides = STRIDES

    def __init__(self, backbone: Backbone, tasks: nn.ModuleDict) -> None:
        super().__init__()
        self.backbone = backbone
        self.tasks = tasks

    @property
    def specs(self) -> dict[str, TaskSpec]:
        return {name: branch.spec for name, branch in self.tasks.items()}

    @property
    def scale(self) -> str:
        return self.backbone.scale.name

    @property
    def head_variant(self) -> str:
        variants = {branch.head.variant for branch in self.tasks.values()}
        return variants.pop() if len(variants) == 1 else "mixed"

    def forward(self, images: torch.Tensor, tasks: Iterable[str] | None = None) -> dict:
        names = list(self.tasks) if tasks is None else list(tasks)
        unknown = [name for name in names if name not in self.tasks]
        if unknown:
            raise TeelabError(f"model has no task {', '.join(unknown)}; "
                              f"it has {', '.join(self.tasks)}")
        features = self.backbone(images)
        return {name: self.tasks[name](features) for name in names}
