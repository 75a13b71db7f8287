"""The hard-sharing multi-task network: one backbone, then one neck and head per task.

A branch may also serve several segment tasks that label the same shapes (one neck and
one instance head, a class branch each: :mod:`model.net.shared_geometry`).
"""

from __future__ import annotations

from collections.abc import Iterable

import torch
from torch import nn

from common.errors import TeelabError
from model.net.anchors import STRIDES
from model.net.backbone import Backbone
from model.net.heads import Detect
from model.net.neck import PANNeck
from model.net.state_crops import CropStateHead
from model.net.tasks import TaskSpec


class TaskBranch(nn.Module):
    """One task's own layers: backbone features (P3, P4, P5) -> that task's head output."""

    def __init__(self, spec: TaskSpec, neck: PANNeck, head: Detect) -> None:
        super().__init__()
        if head.task_type != spec.type:
            raise TeelabError(f"task {spec.name}: a {spec.type} task needs a {spec.type} head, "
                              f"got {head.task_type}")
        self.spec, self.neck, self.head = spec, neck, head

    @property
    def specs(self) -> dict[str, TaskSpec]:
        return {self.spec.name: self.spec}

    def forward(self, features: tuple[torch.Tensor, torch.Tensor, torch.Tensor]) -> dict:
        return self.head(self.neck(features))

    def task_outputs(self, features: tuple[torch.Tensor, torch.Tensor, torch.Tensor],
                     tasks: list[str]) -> dict:
        """``{task: head output}``, the interface every kind of branch shares."""
        return {self.spec.name: self(features)}


class MultiTaskModel(nn.Module):
    """``model(images (B, 3, H, W), tasks=None) -> {task_name: head_output}``.

    The backbone runs once per call, whatever the number of tasks; ``tasks`` picks a
    subset (all tasks by default). Head outputs are described in :mod:`model.net.heads`.
    ``tasks`` (the module) holds the branches by name: a task's own name, or for a
    shared-geometry branch its tasks joined by ``+`` (``state+layer``).
    """

    strides = STRIDES

    def __init__(self, backbone: Backbone, tasks: nn.ModuleDict,
                 state_crops: CropStateHead | None = None) -> None:
        super().__init__()
        self.backbone = backbone
        self.tasks = tasks
        # Not run by forward: the Predictor feeds it crops' pooled backbone features.
        self.state_crops = state_crops

    @property
    def specs(self) -> dict[str, TaskSpec]:
        return {name: spec for branch in self.tasks.values() for name, spec in branch.specs.items()}

    @property
    def shared_geometry(self) -> list[list[str]]:
        """The groups of tasks that share one instance branch, in branch order."""
        return [list(branch.specs) for branch in self.tasks.values() if len(branch.specs) > 1]

    def branch_name(self, task: str) -> str:
        """The name of the branch that serves ``task`` (its own, or its group's)."""
        for name, branch in self.tasks.items():
            if task in branch.specs:
                return name
        raise TeelabError(f"model has no task {task}; it has {', '.join(self.specs)}")

    def branch_of(self, task: str) -> nn.Module:
        return self.tasks[self.branch_name(task)]

    @property
    def scale(self) -> str:
        return self.backbone.scale.name

    @property
    def head_variant(self) -> str:
        variants = {branch.head.variant for branch in self.tasks.values()}
        return variants.pop() if len(variants) == 1 else "mixed"

    def forward(self, images: torch.Tensor, tasks: Iterable[str] | None = None) -> dict:
        specs = self.specs
        names = list(specs) if tasks is None else list(tasks)
        unknown = [name for name in names if name not in specs]
        if unknown:
            raise TeelabError(f"model has no task {', '.join(unknown)}; "
                              f"it has {', '.join(specs)}")
        return self.heads(self.backbone(images), names)

    def heads(self, features: tuple[torch.Tensor, torch.Tensor, torch.Tensor],
              names: list[str]) -> dict:
        """The head outputs of the tasks ``names`` on backbone ``features`` already computed."""
        outputs = {}
        for branch in self.tasks.values():
            wanted = [name for name in branch.specs if name in names]
            if wanted:
                outputs.update(branch.task_outputs(features, wanted))
        return {name: outputs[name] for name in names}
