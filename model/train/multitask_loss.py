"""The weighted sum of a multi-task model's task losses (one per task, or one per
shared-geometry group; see :mod:`model.train.loss` and :mod:`model.train.shared_geometry_loss`).

Its own module so that the shared-geometry loss, which is built from the per-task terms,
and this sum, which uses both, import in one direction.
"""

from __future__ import annotations

import torch

from common.errors import TeelabError
from model.net.shared_geometry import check_groups
from model.net.tasks import TaskSpec
from model.train.loss import LOSS_BY_TYPE
from model.train.shared_geometry_loss import SharedGeometryLoss


class MultiTaskLoss:
    """The weighted sum of the task losses of a multi-task model.

    ``model_or_specs``: a model with ``.specs`` (dict name -> TaskSpec), such a dict, or a
    list of TaskSpecs. ``weights``: per-task multipliers (default 1). ``shared_geometry``:
    the groups of tasks that share one instance branch (default: the model's), each scored
    by :class:`model.train.shared_geometry_loss.SharedGeometryLoss`.
    """

    def __init__(self, model_or_specs, weights: dict[str, float] | None = None,
                 gains: dict[str, float] | None = None,
                 shared_geometry: list[list[str]] | None = None) -> None:
        specs = getattr(model_or_specs, "specs", model_or_specs)
        if not isinstance(specs, dict):
            specs = {spec.name: spec for spec in specs}
        unknown = sorted(set(weights or {}) - set(specs))
        if unknown:
            raise TeelabError(f"loss weights name unknown tasks: {', '.join(unknown)}")
        if shared_geometry is None:
            shared_geometry = getattr(model_or_specs, "shared_geometry", [])
        groups = check_groups(shared_geometry, specs)
        grouped = {task for group in groups for task in group}
        self.specs: dict[str, TaskSpec] = dict(specs)
        self.weights = {name: float((weights or {}).get(name, 1.0)) for name in specs}
        self.task_losses = {name: LOSS_BY_TYPE[spec.type](spec, gains=gains)
                            for name, spec in specs.items() if name not in grouped}
        self.group_losses = [SharedGeometryLoss([specs[t] for t in group], gains=gains)
                             for group in groups]

    def __call__(self, outputs: dict[str, dict], batch: dict
                 ) -> tuple[torch.Tensor, dict[str, dict[str, float]]]:
        """outputs: the model's train-mode ``{task: head_output}``; batch: the training batch.

        A task missing from ``batch["tasks"]`` counts as unlabelled on every image. Returns
        the total (scalar tensor) and, per task, each component as a float (gains applied,
        task weight not); a shared-geometry group reports its box, dfl and seg under its
        name (``state+layer``) and each task's cls under the task.
        """
        image_shape = tuple(batch["images"].shape[-2:])
        labels = batch.get("tasks", {})
        total = batch["images"].new_zeros(())
        named_parts: list[tuple[str, str, torch.Tensor]] = []
        for name, output in outputs.items():
            if name not in self.specs:
                raise TeelabError(f"the model gave an output for task {name!r}, which the loss "
                                  f"does not know (known: {', '.join(self.specs)})")
            if name not in self.task_losses:
                continue
            parts = self.task_losses[name](output, labels.get(name), image_shape)
            total = total + self.weights[name] * sum(parts.values())
            named_parts += [(name, component, value) for component, value in parts.items()]
        for group in self.group_losses:
            present = {task: outputs[task] for task in group.specs if task in outputs}
            if not present:
                continue
            for key, parts in group(present, labels, image_shape).items():
                weight = self.weights.get(key, sum(self.weights[task] for task in present))
                total = total + weight * sum(parts.values())
                named_parts += [(key, component, value) for component, value in parts.items()]
        values = torch.stack([v.detach() for *_, v in named_parts]).tolist() if named_parts else []
        report: dict[str, dict[str, float]] = {name: {} for name in outputs}
        for (name, component, _), value in zip(named_parts, values, strict=True):
            report.setdefault(name, {})[component] = value
        return total, report
